"""Two-view reconstruction into 3D Gaussians: the method, the renderer, the reconstruction folder on disk."""
