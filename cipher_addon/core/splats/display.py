"""Gaussians as a viewer shows them (the add-on's import): which of a file's Gaussians are shown, their per-point
display attributes, and the way back from the shown points to the file's Gaussians.

Conventions: colours are the 3DGS base colour, a display (sRGB-encoded) value in [0, 1], stored linear (viewers'
colour attributes are scene-linear); rotations are unit quaternions (w, x, y, z), local to world; scales are
standard deviations along the local axes (linear, not log).
"""
from __future__ import annotations

import numpy as np

from ..base.errors import InputError
from ..io.gaussians import Gaussians

SUBSAMPLE_SEED = 0
"""Seed of the display density's random subsample (the same file always shows the same Gaussians)."""
RESERVED_ATTRIBUTES = {"position", "colour", "colour_rgb", "opacity", "scale", "rotation", "radius", "id"}
"""Attribute names of the display itself: a file field of such a name is shown as ``ply_<name>``."""


def select_gaussians(opacities: np.ndarray, opacity_threshold: float = 0.0, density: float = 1.0) -> np.ndarray:
    """(N,) opacities in [0, 1] -> sorted indices of the Gaussians to show: opacity >= ``opacity_threshold``,
    then a fraction ``density`` in (0, 1] of those (``round(density * M)``, at least 1 when M > 0), drawn with
    ``SUBSAMPLE_SEED``."""
    keep = np.flatnonzero(opacities >= opacity_threshold)
    if density < 1.0 and len(keep):
        k = max(1, int(round(density * len(keep))))
        pick = np.random.default_rng(SUBSAMPLE_SEED).permutation(len(keep))[:k]
        keep = keep[np.sort(pick)]
    return keep


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear float32 (the IEC 61966-2-1 curve), any shape."""
    c = np.asarray(c, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def quaternion_to_euler_xyz(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3) float32 XYZ Euler angles (R = Rz @ Ry @ Rx, Blender's
    XYZ order), radians."""
    w, x, y, z = (q[:, i].astype(np.float64) for i in range(4))
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    r10 = 2 * (x * y + w * z)
    r00 = 1 - 2 * (y * y + z * z)
    return np.stack([np.arctan2(r21, r22), np.arcsin(np.clip(-r20, -1, 1)), np.arctan2(r10, r00)],
                    axis=1).astype(np.float32)


def point_attributes(g: Gaussians, index: np.ndarray, quaternions: bool = True, keep_sh: bool = False,
                     shown: np.ndarray | None = None) -> list:
    """The per-point attributes of the Gaussians ``g[index]`` (M of them): [(name, data type, (M,) or (M, C)
    float32 array)], data types named as Blender's attributes are (FLOAT, FLOAT_VECTOR, FLOAT_COLOR, QUATERNION).

    ``colour`` (M, 4) linear RGBA, alpha 1: the base colour, or the (M, 3) display colours ``shown`` when given
    (the base colour is then kept as ``colour_rgb``); ``opacity`` (M,); ``scale`` (M, 3); ``rotation``: (M, 4)
    QUATERNION, or without ``quaternions`` (M, 3) XYZ Euler radians; with ``keep_sh`` the SH coefficients as in the
    PLY (``f_dc_0..2``, channel-major ``f_rest_*``); ``feature_0..F-1``; every extra field of the file by its
    name (``ply_<name>`` where that is taken: ``RESERVED_ATTRIBUTES``, a leading '.', ``feature_``, ``ply_``)."""
    m = len(index)
    colour = np.ones((m, 4), np.float32)
    colour[:, :3] = srgb_to_linear(g.colours[index])
    extra_colour = []
    if shown is not None:
        base, colour = colour, np.ones((m, 4), np.float32)
        colour[:, :3] = srgb_to_linear(shown)
        extra_colour = [("colour_rgb", "FLOAT_COLOR", base)]
    rotations = g.rotations[index]
    attrs = [("colour", "FLOAT_COLOR", colour), *extra_colour,
             ("opacity", "FLOAT", g.opacities[index]),
             ("scale", "FLOAT_VECTOR", g.scales[index]),
             ("rotation", "QUATERNION", rotations) if quaternions else
             ("rotation", "FLOAT_VECTOR", quaternion_to_euler_xyz(rotations))]
    if keep_sh:
        k = g.sh.shape[1]
        attrs += [(f"f_dc_{c}", "FLOAT", g.sh[index, 0, c]) for c in range(3)]
        attrs += [(f"f_rest_{c * (k - 1) + j - 1}", "FLOAT", g.sh[index, j, c]) for c in range(3) for j in range(1, k)]
    if g.features is not None:
        attrs += [(f"feature_{j}", "FLOAT", g.features[index, j]) for j in range(g.features.shape[1])]
    for name, values in g.extra.items():
        if name in RESERVED_ATTRIBUTES or name.startswith((".", "feature_", "ply_")):
            name = f"ply_{name}"
        attrs.append((name, "FLOAT", np.asarray(values)[index]))
    return [(name, kind, np.ascontiguousarray(a, np.float32)) for name, kind, a in attrs]


def imported_indices(positions: np.ndarray, means: np.ndarray) -> np.ndarray:
    """(M,) int64 index into the file's (N, 3) Gaussian ``means`` of each of the (M, 3) shown ``positions`` (the
    display copies them exactly, float32; the first of equal means); ``InputError`` when a point matches none
    (the shown points were edited)."""
    a = np.ascontiguousarray(means, np.float32).reshape(-1, 3).view(np.uint32)
    b = np.ascontiguousarray(positions, np.float32).reshape(-1, 3).view(np.uint32)
    if len(b) == 0:
        return np.zeros(0, np.int64)
    _, inverse = np.unique(np.concatenate([a, b]), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    first = np.full(inverse.max() + 1, -1, np.int64)
    first[inverse[: len(a)][::-1]] = np.arange(len(a))[::-1]
    index = first[inverse[len(a):]]
    if (index < 0).any():
        raise InputError(f"{int((index < 0).sum())} points of the Gaussians object are not in gaussians.ply "
                         "(was the mesh edited?): import the reconstruction again")
    return index
