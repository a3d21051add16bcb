"""Input checks at the public boundary of the numeric modules, raising ``InputError`` that names the input."""
from __future__ import annotations

import numpy as np

from .errors import InputError


def points3(points, name: str) -> np.ndarray:
    """(N, 3) finite points -> float64 array; ``InputError`` naming ``name`` otherwise."""
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name} must be (N, 3) points, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise InputError(f"{name} holds non-finite coordinates")
    return p
