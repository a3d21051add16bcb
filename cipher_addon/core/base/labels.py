"""The semantic classes, one list for all: the generator's masks (``masks/*.png`` hold the index), the segmenter's
output channels, the fused Gaussian labels and the defect list."""

CLASS_NAMES = ("background", "wall", "joint", "corrosion", "pole", "sediment", "water", "deformation", "debris")
"""Class index -> name; 0 is a pixel with no surface."""
NUM_CLASSES = len(CLASS_NAMES)
LABEL_ID = {name: i for i, name in enumerate(CLASS_NAMES)}
"""Name -> class index."""
DEFECT_CLASSES = ("corrosion", "pole", "debris", "deformation")
"""The classes that are defects (each instance one entry of the defect list)."""
