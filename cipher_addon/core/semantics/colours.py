"""Display colours of the classes and of per-Gaussian semantic features: the colour of the most likely class, or a
PCA of the feature vectors (the add-on's *Colour By* Label and Features)."""
from __future__ import annotations

import numpy as np

from ..base.errors import ConfigError
from ..base.labels import NUM_CLASSES

LABEL_COLOURS = np.array([[0, 0, 0], [128, 128, 128], [60, 160, 230], [230, 110, 20], [240, 220, 30],
                          [120, 80, 40], [30, 60, 200], [200, 40, 160], [90, 200, 90]], np.uint8)
"""Display colours (sRGB, uint8 RGB) of the classes, in ``CLASS_NAMES`` order (contact sheets, label colouring of
imported Gaussians)."""
LABEL_FEATURES = NUM_CLASSES
"""The first features of a semantic PLY: the class probabilities (``base.labels.CLASS_NAMES`` order)."""


def feature_colours(features: np.ndarray | None, mode: str) -> np.ndarray:
    """(M, F) per-Gaussian features -> (M, 3) float32 display (sRGB-encoded) colours in [0, 1] for ``mode``
    LABEL (``LABEL_COLOURS`` of the argmax of the first 9 features) or FEATURES (the features after the
    first 9, all of them when F < 10, centred and projected on their first 3 principal components (SVD; each
    component's sign set so its largest loading is positive), each channel min-max normalised to [0, 1]; a
    constant channel is 0.5, a missing one (fewer than 3 components) 0). ``ConfigError`` when the features
    cannot give that mode."""
    f = np.zeros((0, 0), np.float64) if features is None else np.asarray(features, np.float64)
    if f.ndim != 2:
        f = f.reshape(len(f), -1)
    m, n = f.shape
    if mode == "LABEL":
        if n < LABEL_FEATURES:
            raise ConfigError(f"Colour by label needs the {LABEL_FEATURES} class probabilities as the first "
                              f"features (semantic_0..{LABEL_FEATURES - 1}); this file has {n} feature"
                              f"{'' if n == 1 else 's'}")
        labels = np.argmax(f[:, :LABEL_FEATURES], axis=1)
        return LABEL_COLOURS[labels].astype(np.float32) / np.float32(255.0)
    if mode != "FEATURES":
        raise ConfigError(f"feature colours: mode must be LABEL or FEATURES, got {mode!r}")
    if n == 0:
        raise ConfigError("Colour by features needs per-Gaussian features (semantic_* fields); this file has none")
    x = f[:, LABEL_FEATURES:] if n > LABEL_FEATURES else f
    out = np.zeros((m, 3), np.float32)
    if m == 0:
        return out
    x = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    k = min(3, vt.shape[0])
    vt = vt[:k]
    vt *= np.where(vt[np.arange(k), np.abs(vt).argmax(axis=1)] < 0, -1.0, 1.0)[:, None]
    proj = x @ vt.T
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    span = hi - lo
    flat = span <= 1e-12 * np.maximum(1.0, np.abs(hi))
    out[:, :k] = np.where(flat, 0.5, (proj - lo) / np.where(flat, 1.0, span))
    return np.clip(out, 0.0, 1.0)
