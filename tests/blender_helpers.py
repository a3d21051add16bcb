"""Reading Blender data back in the Blender tests, independently of the add-on's own writer."""
import numpy as np


def attribute(ob, name, width=1):
    """A point attribute of ``ob``'s mesh -> float32 array (M,) or (M, width)."""
    attr = ob.data.attributes[name]
    key = {"FLOAT": "value", "FLOAT_VECTOR": "vector", "FLOAT_COLOR": "color", "QUATERNION": "value"}[attr.data_type]
    out = np.empty(len(attr.data) * width, np.float32)
    attr.data.foreach_get(key, out)
    return out.reshape(-1, width) if width > 1 else out
