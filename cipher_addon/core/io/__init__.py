"""Files in and out: PLY and 3DGS PLY, cameras (``transforms.json``), frame sources (video, image folder, dataset)."""
