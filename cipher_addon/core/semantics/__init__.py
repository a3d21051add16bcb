"""Semantic Gaussians: the frame segmenter, labels fused into 3D, the defect list, its file and its scores."""
