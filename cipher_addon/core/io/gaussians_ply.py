"""3D Gaussian splat PLY files (the INRIA 3DGS layout that the reference code, gsplat and LSM write).

``write_gaussians(path, g)`` and ``read_gaussians(path)`` are inverses: reading what was written gives back
``means``, ``sh``, ``features`` and ``extra`` bit for bit, and ``opacities``, ``scales``, ``rotations`` to
float32 rounding (they pass through logit/sigmoid, log/exp and a renormalisation).

The file written: binary little-endian, one ``vertex`` element, float32 properties in the order
``x y z nx ny nz f_dc_0..2 f_rest_0..(3*(K-1)-1) opacity scale_0..2 rot_0..3 semantic_0..F-1``, then the
``extra`` fields with their own dtypes (``f_rest`` only when the SH degree is above 0, ``semantic`` only when
there are features).

Reading accepts files in the wild: properties in any order, any numeric PLY type (converted to float32),
no normals, no ``f_rest`` (SH degree 0), ``red green blue`` colours instead of ``f_dc`` (integer types scaled by
their maximum, 255 for uchar, float types taken as [0, 1]), unknown properties (kept in ``extra``), comments,
ASCII and big-endian files, other elements (``face`` ...) as ``ply.read_elements`` describes. Required:
``x y z``, ``opacity``, ``scale_0..2``, ``rot_0..3`` and a colour (``f_dc_0..2`` or ``red green blue``);
``f_rest_*`` and ``semantic_*`` numbered from 0 without gaps or leading zeros. Every value read must give a
finite Gaussian (no NaN, no infinite position, colour, rotation or scale; an infinite opacity logit is opacity 0
or 1). PlayCanvas's compressed PLY (``chunk`` and ``packed_*`` elements, as SuperSplat exports) is read too,
decoded by ``compressed_ply`` into the properties above. Not read: ``.splat``, ``.spz``, ``.sog``, ``.ksplat``.
Anything else wrong raises ``InputError`` naming the problem (never another exception, whatever the file). Write errors (folder not writable ...) propagate
as ``OSError``, with the target untouched (the write is atomic); invalid in-memory Gaussians raise ``ValueError``.
"""
from __future__ import annotations

import os
import re

import numpy as np

from . import compressed_ply, ply
from ..base.errors import InputError
from .gaussians import SH_C0, Gaussians

# ---------------------------------------------------------------------------------------------------------------
# The mapping between the file and memory, written once: nothing else in CIPHER converts these conventions.
#
#   file property (float32)        memory (Gaussians)          memory -> file                 file -> memory
#   x, y, z                        means[:, 0:3]               as is                          as is
#   nx, ny, nz                     extra["nx"...] if non-zero  extra's (float32), else zeros  dropped if all zero
#   f_dc_c                         sh[:, 0, c]                 as is                          as is
#   f_rest_{c*(K-1) + k-1}         sh[:, k, c], k = 1..K-1     channel-major: all red coefficients, then green,
#                                                              then blue
#   opacity                        opacities                   logit(clip(o, OPACITY_CLIP))   sigmoid
#   scale_i                        scales[:, i]                log(max(s, SCALE_MIN))         exp
#   rot_0..3                       rotations (w, x, y, z)      as is                          normalised (zero:
#                                                                                             identity)
#   semantic_j                     features[:, j]              as is                          as is
#   red, green, blue (read only,   sh[:, 0, c]                 -                              (v - 0.5) / SH_C0,
#     when there is no f_dc)                                                                  v in [0, 1]
#   anything else                  extra[name], own dtype      as is                          as is
# ---------------------------------------------------------------------------------------------------------------
OPACITY_CLIP = (1e-7, float(np.nextafter(np.float32(1), np.float32(0))))
"""Opacities are clipped to this before the logit, so 0 and 1 give finite logits (about -16.1 and 16.6); the
upper bound is the largest float32 below 1, so only opacity 1 itself is changed there."""
SCALE_MIN = 1e-12
"""Scales are clipped up to this before the log (zero scales, flat Gaussians: log about -27.6)."""

NORMALS = ("nx", "ny", "nz")
RGB = ("red", "green", "blue")
_RESERVED = re.compile(r"(x|y|z|opacity|(f_dc|f_rest|scale|rot|semantic)_\d+)\Z")
"""Names an ``extra`` field may not have: the standard properties and their look-alikes."""
_STANDARD = re.compile(r"(x|y|z|opacity|f_dc_[0-2]|scale_[0-2]|rot_[0-3]|(f_rest|semantic)_(0|[1-9][0-9]*))\Z")
"""The standard properties themselves; a file's other look-alikes (``f_rest_00``, ``scale_3``) are refused."""


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, np.float64), *OPACITY_CLIP)
    return np.log(p) - np.log1p(-p)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-np.asarray(x, np.float64)))


def _to_file(g: Gaussians) -> list:
    """In-memory Gaussians -> [(property name, (N,) array)] in the standard order."""
    n, k = len(g), g.sh.shape[1]
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    cols = [(name, f32(g.means[:, i])) for i, name in enumerate("xyz")]
    cols += [(name, f32(g.extra[name]) if name in g.extra else np.zeros(n, np.float32)) for name in NORMALS]
    cols += [(f"f_dc_{c}", f32(g.sh[:, 0, c])) for c in range(3)]
    cols += [(f"f_rest_{c * (k - 1) + j - 1}", f32(g.sh[:, j, c])) for c in range(3) for j in range(1, k)]
    cols.append(("opacity", f32(_logit(g.opacities))))
    cols += [(f"scale_{i}", f32(np.log(np.maximum(np.asarray(g.scales[:, i], np.float64), SCALE_MIN))))
             for i in range(3)]
    cols += [(f"rot_{i}", f32(g.rotations[:, i])) for i in range(4)]
    if g.features is not None:
        cols += [(f"semantic_{j}", f32(g.features[:, j])) for j in range(g.features.shape[1])]
    cols += [(name, _extra_column(name, v, n)) for name, v in g.extra.items() if name not in NORMALS]
    return cols


def _from_file(data: np.ndarray, path) -> Gaussians:
    """A PLY vertex table (structured array) -> in-memory Gaussians."""
    names = list(data.dtype.names or ())
    have = set(names)
    colour = [f"f_dc_{c}" for c in range(3)]
    if not any(re.fullmatch(r"f_dc_\d+", name) for name in names) and set(RGB) <= have:
        colour = list(RGB)
    required = ["x", "y", "z", "opacity", *[f"scale_{i}" for i in range(3)], *[f"rot_{i}" for i in range(4)]]
    missing = [p for p in required + colour if p not in have]
    if missing:
        raise InputError(f"{path}: not a 3D Gaussian splat PLY: missing vertex properties {' '.join(missing)}")
    misnamed = [name for name in names if _RESERVED.match(name) and not _STANDARD.match(name)]
    if misnamed:
        raise InputError(f"{path}: vertex property {misnamed[0]} is no 3DGS property (3DGS numbers f_rest_0, "
                         f"f_rest_1 ... without leading zeros, f_dc_0..2, scale_0..2, rot_0..3)")
    rest = _numbered(names, "f_rest", path)
    if len(rest) % 3 or not _is_square(len(rest) // 3 + 1):
        raise InputError(f"{path}: {len(rest)} f_rest properties: expected 3 * ((degree + 1)^2 - 1) "
                         f"(0, 9, 24, 45 ...)")
    semantic = _numbered(names, "semantic", path)
    f64 = lambda name: data[name].astype(np.float64)  # noqa: E731
    n, k = len(data), len(rest) // 3 + 1

    with np.errstate(all="ignore"):  # values that overflow or give NaN are refused below, naming the vertex
        sh = np.empty((n, k, 3), np.float32)
        if colour == list(RGB):
            for c, name in enumerate(RGB):
                kind = data.dtype[name]
                v = f64(name) / (np.iinfo(kind).max if kind.kind in "iu" else 1.0)
                sh[:, 0, c] = (v - 0.5) / SH_C0
        else:
            for c in range(3):
                sh[:, 0, c] = data[f"f_dc_{c}"]
        for c in range(3):
            for j in range(1, k):
                sh[:, j, c] = data[rest[c * (k - 1) + j - 1]]

        q = np.stack([f64(f"rot_{i}") for i in range(4)], axis=1)
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        zero = norm[:, 0] == 0
        q[zero], norm[zero] = (1.0, 0.0, 0.0, 0.0), 1.0
        scales = np.exp(np.stack([f64(f"scale_{i}") for i in range(3)], axis=1))

        used = set(required) | set(colour) | set(rest) | set(semantic)
        if all(p in have for p in NORMALS) and not any(np.any(data[p] != 0) for p in NORMALS):
            used |= set(NORMALS)  # zero normals, as 3DGS writes them: dropped
        g = Gaussians(
            means=np.stack([data[p] for p in "xyz"], axis=1).astype(np.float32),
            scales=scales.astype(np.float32),
            rotations=(q / norm).astype(np.float32),
            opacities=_sigmoid(data["opacity"]).astype(np.float32),
            sh=sh,
            features=np.stack([data[p] for p in semantic], axis=1).astype(np.float32) if semantic else None,
            extra={name: data[name].copy() for name in names if name not in used},
        )
    g.validate()
    _check_finite(g, colour, path)
    return g


def _check_finite(g: Gaussians, colour: list, path) -> None:
    """InputError naming the first vertex and its properties where ``g`` holds NaN or infinity. The file's
    opacity logits may be infinite (opacity 0 or 1) and its log scales -inf (scale 0); a log scale above 88
    overflows float32 (an infinite scale)."""
    sources = {"means": "x y z", "scales": "scale_0..2", "rotations": "rot_0..3", "opacities": "opacity",
               "sh": f"{' '.join(colour)} or f_rest_*", "features": "semantic_*"}
    for name, props in sources.items():
        v = getattr(g, name)
        if v is None:
            continue
        bad = ~np.isfinite(v).all(axis=tuple(range(1, v.ndim)))
        if bad.any():
            raise InputError(f"{path}: vertex {int(np.argmax(bad))} of {len(g)} holds a value in {props} that "
                             f"is no finite number (NaN, infinity, or a log scale too large for exp)")


# ---------------------------------------------------------------------------------------------------------------


def write_gaussians(path: str | os.PathLike, g: Gaussians, file_values: dict | None = None) -> None:
    """Write ``g`` as a standard 3DGS PLY (see the module docstring), atomically: on any failure the target is
    left as it was. The inverse of ``read_gaussians``. ``file_values`` ({property name: (N,) float32}) are written
    as given instead of the values ``g`` gives those properties: a file's own ``opacity``, ``scale_i`` ... kept
    elsewhere, so that writing them back is bit for bit."""
    g.validate()
    if np.any(g.scales < 0):
        raise ValueError("gaussians.scales must be >= 0 (standard deviations)")
    if g.features is not None and g.features.shape[1] == 0:
        raise ValueError("gaussians.features has no columns: use None for no features")
    for name in g.extra:
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
            raise ValueError(f"gaussians.extra name {name!r} cannot be a PLY property name")
        if _RESERVED.match(name):
            raise ValueError(f"gaussians.extra name {name!r} clashes with a standard 3DGS property")
    if 0 < sum(name in g.extra for name in NORMALS) < 3:
        raise ValueError("gaussians.extra holds some of nx ny nz: give all three normals or none")
    columns, file_values = _to_file(g), file_values or {}
    unknown = sorted(set(file_values) - {name for name, _ in columns})
    if unknown:
        raise ValueError(f"file_values names properties these Gaussians do not have: {' '.join(unknown)}")
    ply.write_vertices(path, [(name, np.asarray(file_values[name], np.float32) if name in file_values else v)
                              for name, v in columns])


def read_gaussians(path: str | os.PathLike) -> Gaussians:
    """Read a 3DGS PLY file into in-memory ``Gaussians`` (see the module docstring for what is accepted); raises
    ``InputError`` naming the problem when the file is not one. The inverse of ``write_gaussians``."""
    tables, _ = ply.read_elements(path, optional=compressed_ply.ELEMENTS)
    vertex = tables["vertex"]
    if compressed_ply.is_compressed(vertex):
        vertex = compressed_ply.decompress(tables, path)
    return _from_file(vertex, path)


def _numbered(names: list, prefix: str, path) -> list:
    """Property names ``prefix_0 .. prefix_{M-1}`` in index order; InputError when the indices have gaps (the
    work is bounded by the number of names, whatever the indices)."""
    found = {int(m.group(1)): name for name in names if (m := re.fullmatch(rf"{prefix}_(0|[1-9][0-9]*)", name))}
    gap = next((i for i in range(len(found)) if i not in found), None)
    if gap is not None:
        raise InputError(f"{path}: {prefix}_* properties are not numbered 0..{len(found) - 1} "
                         f"(missing {prefix}_{gap})")
    return [found[i] for i in range(len(found))]


def _is_square(m: int) -> bool:
    return int(round(np.sqrt(m))) ** 2 == m


def _extra_column(name: str, v, n: int) -> np.ndarray:
    v = np.asarray(v)
    if v.shape != (n,):
        raise ValueError(f"gaussians.extra[{name!r}] must have shape ({n},), got {v.shape}")
    if v.dtype == np.bool_:
        return v.astype(np.uint8)
    if v.dtype.kind in "iu" and v.dtype.itemsize == 8:
        small = np.int32 if v.dtype.kind == "i" else np.uint32
        if n and (v.min() < np.iinfo(small).min or v.max() > np.iinfo(small).max):
            raise ValueError(f"gaussians.extra[{name!r}] holds 64-bit integers that do not fit in 32 bits")
        return v.astype(small)
    if v.dtype.str[1:] not in ply.NUMPY_TO_PLY:
        raise ValueError(f"gaussians.extra[{name!r}] has dtype {v.dtype}, which PLY cannot store")
    return v.astype(v.dtype.newbyteorder("<"))
