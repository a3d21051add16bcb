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


# ------------------------------------------------------------------------------------------------- palette
# Solid shading (Workbench, colour from the material) draws one colour per material: a viewer quantises the shown
# colours to a palette of materials (the add-on's import).
PALETTE_SIZE = 32
"""Most materials an import makes for Solid shading: the Gaussians' display colours are quantised to this many."""
PALETTE_GRID = 32
"""Levels per sRGB channel of the colour histogram the palette is fitted to (its quantisation: 1/64 at most)."""
PALETTE_ITERATIONS = 16
"""k-means rounds of the palette fit (the real donut splat's error changes by under 1 % after 10)."""
PALETTE_SEED = 0
"""Seed of the palette's k-means++ start: the same colours always give the same palette."""

_LMS_FROM_LINEAR = np.array([[0.4122214708, 0.5363325363, 0.0514459929],
                             [0.2119034982, 0.6806995451, 0.1073969566],
                             [0.0883024619, 0.2817188376, 0.6299787005]])
_OKLAB_FROM_LMS = np.array([[0.2104542553, 0.7936177850, -0.0040720468],
                            [1.9779984951, -2.4285922050, 0.4505937099],
                            [0.0259040371, 0.7827717662, -0.8086757660]])


def oklab_from_linear(linear: np.ndarray) -> np.ndarray:
    """(..., 3) linear sRGB -> (..., 3) Oklab (L in [0, 1]; a Euclidean distance of 0.01 is about one
    just-noticeable difference)."""
    return np.cbrt(np.asarray(linear, np.float64) @ _LMS_FROM_LINEAR.T) @ _OKLAB_FROM_LMS.T


def linear_from_oklab(lab: np.ndarray) -> np.ndarray:
    """(..., 3) Oklab -> (..., 3) linear sRGB, clipped to [0, 1]."""
    lms = (np.asarray(lab, np.float64) @ np.linalg.inv(_OKLAB_FROM_LMS).T) ** 3
    return np.clip(lms @ np.linalg.inv(_LMS_FROM_LINEAR).T, 0.0, 1.0)


def colour_palette(srgb: np.ndarray, size: int = PALETTE_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) display (sRGB-encoded) colours in [0, 1] -> ((P, 3) float32 linear palette, P <= ``size``;
    (M,) int32 index into it). Weighted k-means (seeded k-means++, ``PALETTE_ITERATIONS`` rounds) in Oklab over the
    occupied cells of a ``PALETTE_GRID``^3 histogram of the colours, each cell at the mean of its colours; a palette
    colour is the mean (in Oklab) of its Gaussians' cells. Fewer distinct cells than ``size``: one entry each."""
    level = np.clip((np.asarray(srgb, np.float32) * PALETTE_GRID).astype(np.int32), 0, PALETTE_GRID - 1)
    grid_cell = (level[:, 0] * PALETTE_GRID + level[:, 1]) * PALETTE_GRID + level[:, 2]
    occupied = np.bincount(grid_cell, minlength=PALETTE_GRID ** 3) > 0
    cell_of = (np.cumsum(occupied) - 1)[grid_cell]  # numbered in grid order: no sort
    weight = np.bincount(cell_of).astype(np.float64)
    cell_srgb = np.stack([np.bincount(cell_of, srgb[:, c], len(weight)) for c in range(3)], 1) / weight[:, None]
    lab = oklab_from_linear(srgb_to_linear(cell_srgb))
    centres = _kmeans_plus_plus(lab, weight, min(size, len(weight)))
    for _ in range(PALETTE_ITERATIONS):
        nearest = _nearest(lab, centres)
        total = np.bincount(nearest, weight, len(centres))
        used = total > 0
        centres = np.stack([np.bincount(nearest, weight * lab[:, c], len(centres)) for c in range(3)], 1)[used] \
            / total[used, None]
    nearest = _nearest(lab, centres)
    used, nearest = np.unique(nearest, return_inverse=True)
    return linear_from_oklab(centres[used]).astype(np.float32), nearest[cell_of].astype(np.int32)


def _nearest(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(C, 3), (K, 3) -> (C,) index of each point's nearest centre."""
    return np.argmin((centres ** 2).sum(1) - 2.0 * points @ centres.T, axis=1)  # |p - c|^2 less |p|^2


def _kmeans_plus_plus(points: np.ndarray, weight: np.ndarray, k: int) -> np.ndarray:
    """k of the (C, 3) ``points`` as starting centres, each drawn with probability weight x squared distance to
    the centres drawn before (the first: the heaviest point)."""
    rng = np.random.default_rng(PALETTE_SEED)
    chosen = [int(np.argmax(weight))]
    d2 = ((points - points[chosen[0]]) ** 2).sum(1)
    for _ in range(1, k):
        p = weight * d2
        chosen.append(int(rng.choice(len(points), p=p / p.sum())) if p.sum() > 0 else int(np.argmax(d2)))
        d2 = np.minimum(d2, ((points - points[chosen[-1]]) ** 2).sum(1))
    return points[chosen]
