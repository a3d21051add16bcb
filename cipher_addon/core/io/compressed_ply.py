"""PlayCanvas's compressed 3DGS PLY (what SuperSplat and ``@playcanvas/splat-transform`` export), decoded into
the standard 3DGS properties that ``gaussians_ply`` reads.

The layout, as PlayCanvas's splat-transform reads and writes it (binary little-endian):
- ``chunk``: one row per 256 splats (``ceil(N / 256)`` rows), float properties ``min_x min_y min_z max_x max_y
  max_z`` (the chunk's position range), ``min_scale_x .. max_scale_z`` (its range of log scales) and, in newer
  files, ``min_r min_g min_b max_r max_g max_b`` (its colour range; older files have none: colours span [0, 1]).
- ``vertex``: one row per splat, four uint32 words, each field an unsigned fraction ``t = q / (2^bits - 1)``:
  ``packed_position`` and ``packed_scale`` 11, 10, 11 bits for x, y, z from the top bit down, each mapped onto
  its chunk's range (``min + t (max - min)``); ``packed_color`` 8 bits each of red, green, blue (onto the
  chunk's colour range; colour = 0.5 + SH_C0 f_dc) and opacity (the opacity itself, not its logit);
  ``packed_rotation`` 2 bits naming the largest of rot_0..3, then the other three in order, 10 bits each,
  ``(t - 0.5) sqrt(2)`` (the largest is positive and follows from the unit norm).
- ``sh`` (optional): one row per splat, 9, 24 or 45 uchar properties ``f_rest_0 ..`` (SH degree 1, 2 or 3):
  byte v is ``8 (n - 0.5)`` with n = 0 for v = 0, 1 for v = 255, else (v + 0.5) / 256.

A file is taken as compressed when its vertex element holds ``packed_position``; it must then follow the layout
above, or ``InputError`` says where it does not. Other elements are ignored.
"""
from __future__ import annotations

import numpy as np

from ..base.errors import InputError
from .gaussians import SH_C0

ELEMENTS = ("chunk", "sh")
"""The elements besides ``vertex`` that a compressed file may hold."""
CHUNK_SIZE = 256
"""Splats per chunk."""
PACKED = ("packed_position", "packed_rotation", "packed_scale", "packed_color")
RANGES = [f"{end}_{axis}" for end in ("min", "max") for axis in "xyz"]
SCALE_RANGES = [f"{end}_scale_{axis}" for end in ("min", "max") for axis in "xyz"]
COLOUR_RANGES = [f"{end}_{channel}" for end in ("min", "max") for channel in "rgb"]
SH_COUNTS = (9, 24, 45)


def is_compressed(vertex: np.ndarray) -> bool:
    """Whether a PLY vertex table (structured array) is PlayCanvas's compressed layout."""
    return "packed_position" in (vertex.dtype.names or ())


def decompress(tables: dict[str, np.ndarray], path) -> np.ndarray:
    """{element name: structured array} of a compressed file -> its splats as a standard 3DGS vertex table
    (float32 ``x y z f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3``; opacity as a logit, infinite for the
    bytes 0 and 255; scales as logs), the values splat-transform decodes."""
    vertex, chunk, sh = tables["vertex"], tables.get("chunk"), tables.get("sh")
    n = len(vertex)
    _check(vertex, chunk, sh, n, path)
    rows = np.arange(n) // CHUNK_SIZE

    def field(word: np.ndarray, shift: int, bits: int) -> np.ndarray:
        return ((word >> np.uint32(shift)) & np.uint32((1 << bits) - 1)) / float((1 << bits) - 1)

    def onto(t: np.ndarray, low: str, high: str) -> np.ndarray:
        return chunk[low].astype(np.float64)[rows] * (1 - t) + chunk[high].astype(np.float64)[rows] * t

    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", *(() if sh is None else sh.dtype.names),
             "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    out = np.empty(n, np.dtype([(name, "<f4") for name in names]))
    position, scale, colour = (vertex[name] for name in ("packed_position", "packed_scale", "packed_color"))
    for i, (axis, (shift, bits)) in enumerate(zip("xyz", ((21, 11), (11, 10), (0, 11)))):
        out[axis] = onto(field(position, shift, bits), f"min_{axis}", f"max_{axis}")
        out[f"scale_{i}"] = onto(field(scale, shift, bits), f"min_scale_{axis}", f"max_scale_{axis}")
    for c, (channel, shift) in enumerate(zip("rgb", (24, 16, 8))):
        t = field(colour, shift, 8)
        value = onto(t, f"min_{channel}", f"max_{channel}") if "min_r" in chunk.dtype.names else t
        out[f"f_dc_{c}"] = (value - 0.5) / SH_C0
    alpha = field(colour, 0, 8)
    with np.errstate(divide="ignore"):
        out["opacity"] = np.log(alpha) - np.log1p(-alpha)
    rotation = vertex["packed_rotation"]
    rest = np.stack([(field(rotation, shift, 10) - 0.5) * np.sqrt(2) for shift in (20, 10, 0)], axis=1)
    largest = (rotation >> np.uint32(30)).astype(np.intp)
    q = np.empty((n, 4))
    others = np.arange(3)[None, :] + (np.arange(3)[None, :] >= largest[:, None])  # the indices but the largest
    q[np.arange(n)[:, None], others] = rest
    q[np.arange(n), largest] = np.sqrt(np.maximum(0.0, 1.0 - (rest ** 2).sum(axis=1)))
    for i in range(4):
        out[f"rot_{i}"] = q[:, i]
    if sh is not None:
        for name in sh.dtype.names:
            v = sh[name].astype(np.float64)
            unit = np.where(v == 0, 0.0, np.where(v == 255, 1.0, (v + 0.5) / 256))
            out[name] = (unit - 0.5) * 8
    return out


def _check(vertex: np.ndarray, chunk: np.ndarray | None, sh: np.ndarray | None, n: int, path) -> None:
    """InputError naming how the tables depart from the layout in the module docstring."""
    def bad(msg):
        return InputError(f"{path}: compressed (PlayCanvas) PLY: {msg}")

    for name in PACKED:
        if name not in vertex.dtype.names or vertex.dtype[name] != np.dtype("<u4"):
            raise bad(f"the vertex element needs the uint properties {' '.join(PACKED)} ({name} is "
                      f"{'missing' if name not in vertex.dtype.names else vertex.dtype[name]})")
    if chunk is None:
        raise bad("no chunk element")
    have = set(chunk.dtype.names)
    missing = [name for name in RANGES + SCALE_RANGES if name not in have]
    if missing:
        raise bad(f"the chunk element lacks {' '.join(missing)}")
    if have & set(COLOUR_RANGES) and not have >= set(COLOUR_RANGES):
        raise bad(f"the chunk element has some of {' '.join(COLOUR_RANGES)} but not all")
    if len(chunk) != -(-n // CHUNK_SIZE):
        raise bad(f"{n} splats need {-(-n // CHUNK_SIZE)} chunk rows (one per {CHUNK_SIZE}), the file has "
                  f"{len(chunk)}")
    if sh is None:
        return
    expected = [f"f_rest_{i}" for i in range(len(sh.dtype.names))]
    if len(expected) not in SH_COUNTS or list(sh.dtype.names) != expected or \
            any(sh.dtype[name] != np.dtype("u1") for name in expected):
        raise bad(f"the sh element must hold 9, 24 or 45 uchar properties f_rest_0, f_rest_1 ... in order, "
                  f"not {' '.join(sh.dtype.names)}")
    if len(sh) != n:
        raise bad(f"the sh element has {len(sh)} rows for {n} splats")
