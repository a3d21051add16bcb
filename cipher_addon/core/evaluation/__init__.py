"""A reconstruction against the ground truth: image, depth and surface metrics, LPIPS, the evaluation of a folder."""
