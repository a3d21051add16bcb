"""Experiments on generated culverts, using the core and the generator: the selection ablation, the COLMAP peer,
the segmenter's training."""
