"""PLY files: one header parser and one element reader/writer, shared by point files and Gaussian splats.

Reading (``read_header``, ``read_elements``, ``read_vertices``) accepts ``binary_little_endian``,
``binary_big_endian`` and ``ascii`` files, comments and ``obj_info`` lines, and the scalar types under both their
old and new names (``float``/``float32``, ``uchar``/``uint8`` ...). The elements asked for (usually ``vertex``)
are read and may not hold list properties. Other elements (``face``, ``edge`` ...) are skipped wherever they
are, with one limit: in a binary file an element *before* one that is read must have scalar properties only
(its size is unknown otherwise). Anything malformed raises ``InputError`` naming the file and the problem, and
no header, however large its counts, makes a read allocate more than the file holds.

Writing (``write_vertices``) is always binary little-endian, vertices only, atomic (``atomic.write_bytes``).
Gaussian splat PLYs (their property names and value conventions) live in ``gaussians_ply``.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from ..base.atomic import write_bytes
from ..base.errors import InputError

PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
             "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
             "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
"""PLY scalar type name -> numpy type code (without byte order)."""

NUMPY_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
                "f4": "float", "f8": "double"}
"""numpy type code -> the PLY type name written (the classic names, as the reference 3DGS code writes)."""

FORMATS = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "<"}
MAX_HEADER_BYTES = 1 << 20


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list = field(default_factory=list)
    """(name, type code) for scalars; (name, None) for list properties."""

    @property
    def has_lists(self) -> bool:
        return any(code is None for _, code in self.properties)

    def dtype(self, order: str = "<") -> np.dtype:
        return np.dtype([(name, order + code) for name, code in self.properties])


@dataclass
class PlyHeader:
    format: str
    elements: list
    comments: list
    size: int
    """Bytes up to and including the ``end_header`` line: where the data begins."""

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


def read_header(f, path) -> PlyHeader:
    """Parse the header of the open binary file ``f`` (positioned at its start); leaves ``f`` at the data."""
    def bad(msg):
        return InputError(f"{path}: {msg}")

    first = f.readline(64)
    if first.rstrip(b"\r\n") != b"ply":
        raise bad("not a PLY file (it does not begin with the line 'ply')")
    size = len(first)
    fmt, elements, comments = None, [], []
    while True:
        raw = f.readline(MAX_HEADER_BYTES)
        size += len(raw)
        if not raw or size > MAX_HEADER_BYTES:
            raise bad("PLY header has no end_header line")
        line = raw.decode("ascii", "replace").strip()
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key == "end_header":
            break
        if key in ("comment", "obj_info"):
            comments.append(line[len(key):].strip())
        elif key == "format":
            if fmt is not None:
                raise bad("PLY header has two format lines")
            if len(words) != 3 or words[1] not in FORMATS:
                raise bad(f"unsupported PLY format line '{line}' (expected 'format binary_little_endian 1.0', "
                          f"binary_big_endian or ascii)")
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not re.fullmatch(r"[0-9]{1,18}", words[2]):
                raise bad(f"malformed PLY element line '{line}'")
            if any(e.name == words[1] for e in elements):
                raise bad(f"PLY header declares element '{words[1]}' twice")
            elements.append(PlyElement(words[1], int(words[2])))
        elif key == "property":
            if not elements:
                raise bad(f"PLY property before any element: '{line}'")
            el = elements[-1]
            if len(words) == 5 and words[1] == "list":
                if words[2] not in PLY_TYPES or words[3] not in PLY_TYPES:
                    raise bad(f"unsupported PLY list property '{line}'")
                prop = (words[4], None)
            elif len(words) == 3 and words[1] in PLY_TYPES:
                prop = (words[2], PLY_TYPES[words[1]])
            else:
                raise bad(f"unsupported PLY property '{line}'")
            if any(name == prop[0] for name, _ in el.properties):
                raise bad(f"element '{el.name}' declares property '{prop[0]}' twice")
            el.properties.append(prop)
        else:
            raise bad(f"unexpected PLY header line '{line}'")
    if fmt is None:
        raise bad("PLY header has no format line")
    return PlyHeader(fmt, elements, comments, size)


def read_elements(path: str | os.PathLike, required: tuple[str, ...] = ("vertex",),
                  optional: tuple[str, ...] = ()) -> tuple[dict[str, np.ndarray], PlyHeader]:
    """The elements ``required`` and those of ``optional`` that the file holds -> ({name: little-endian
    structured array, one field per property in file order with the file's type}, the parsed header). Reading
    stops after the last of them; the elements before it are skipped. Every count is checked against the file's
    size before anything is read, so no header makes a read allocate more than the file holds."""
    try:
        with open(path, "rb") as f:
            header = read_header(f, path)
            names = [e.name for e in header.elements]
            missing = [name for name in required if name not in names]
            if missing:
                raise InputError(f"{path}: PLY file has no {missing[0]} element")
            wanted = {*required, *optional}
            last = max(i for i, name in enumerate(names) if name in wanted) if wanted & set(names) else -1
            elements = header.elements[:last + 1]
            for e in elements:
                if e.name in wanted:
                    _check_readable(e, path)
            if header.format == "ascii":
                return _read_ascii(f, path, elements, wanted), header
            available = os.fstat(f.fileno()).st_size - header.size
            return _read_binary(f, path, elements, wanted, FORMATS[header.format], available), header
    except OSError as e:
        raise InputError(f"{path}: cannot read PLY ({e.strerror or e})") from None


def read_vertices(path: str | os.PathLike) -> tuple[np.ndarray, PlyHeader]:
    """The ``vertex`` element of a PLY file (as ``read_elements`` reads it) and the parsed header."""
    tables, header = read_elements(path)
    return tables["vertex"], header


def _check_readable(e: PlyElement, path) -> None:
    lists = [name for name, code in e.properties if code is None]
    if lists:
        raise InputError(f"{path}: unsupported list property '{lists[0]}' in the PLY {e.name} element")
    if not e.properties:
        raise InputError(f"{path}: the PLY {e.name} element has no properties")


def _read_binary(f, path, elements: list, wanted: set, order: str, available: int) -> dict[str, np.ndarray]:
    """The ``wanted`` ones of ``elements`` (the header's first elements, in order) from ``f``, positioned at the
    data, of which ``available`` bytes follow."""
    tables, offset = {}, 0
    for e in elements:
        if e.has_lists:
            raise InputError(f"{path}: cannot skip PLY element '{e.name}' with list properties that comes "
                             f"before the {' and '.join(sorted(wanted))} element in a binary file")
        dtype = e.dtype(order)
        need = e.count * dtype.itemsize
        if offset + need > available:
            raise InputError(f"{path}: truncated PLY: {e.count} {e.name} rows need {need} bytes of data, "
                             f"the file holds {max(available - offset, 0)}")
        if e.name in wanted:
            data = f.read(need)
            if len(data) < need:
                raise InputError(f"{path}: truncated PLY: the file ended while its {e.name} element was read")
            arr = np.frombuffer(data, dtype=dtype, count=e.count)
            tables[e.name] = arr if order == "<" else arr.astype(e.dtype("<"))
        else:
            f.seek(need, os.SEEK_CUR)
        offset += need
    return tables


def _read_ascii(f, path, elements: list, wanted: set) -> dict[str, np.ndarray]:
    try:
        text = f.read().decode("ascii")
    except UnicodeDecodeError:
        raise InputError(f"{path}: ASCII PLY data holds non-ASCII bytes") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    tables, start = {}, 0
    for e in elements:
        rows = lines[start:start + e.count]
        if len(rows) < e.count:
            raise InputError(f"{path}: truncated PLY: {e.count} {e.name} rows declared, {len(rows)} data lines "
                             f"found")
        start += e.count
        if e.name in wanted:
            tables[e.name] = _ascii_table(rows, e, path)
    return tables


def _ascii_table(rows: list, e: PlyElement, path) -> np.ndarray:
    """The data lines of element ``e`` -> its structured array; InputError for a value its type cannot hold."""
    width = len(e.properties)
    for i, ln in enumerate(rows):
        if len(ln.split()) != width:
            raise InputError(f"{path}: ASCII PLY {e.name} {i} has {len(ln.split())} values, expected {width}")
    try:
        values = np.array(" ".join(rows).split(), dtype=np.float64).reshape(e.count, width)
    except ValueError:
        raise InputError(f"{path}: ASCII PLY {e.name} data holds a value that is not a number") from None
    out = np.empty(e.count, e.dtype("<"))
    for j, (name, code) in enumerate(e.properties):
        column = values[:, j]
        if code[0] in "iu":
            info = np.iinfo(code)
            bad = ~((column == np.round(column)) & (column >= info.min) & (column <= info.max))
            if bad.any():
                raise InputError(f"{path}: ASCII PLY {e.name} {int(np.argmax(bad))} holds {column[bad][0]!r} "
                                 f"in property {name}, which its type ({code}) cannot hold")
        with np.errstate(over="ignore"):
            out[name] = column
    return out


WRITE_BLOCK_BYTES = 1 << 20
"""Rows are packed into the file's record layout a block of about this many bytes at a time: 1.7x faster than
one column at a time over the whole array (1M Gaussians with SH degree 3, measured in ``make bench-import``)."""


def write_vertices(path: str | os.PathLike, columns: list, comments: tuple = ()) -> None:
    """Binary little-endian PLY with one vertex element, written atomically. ``columns``: (name, (N,) array) in
    property order, each stored with its own dtype (float32, float64, uint8, int32 ...)."""
    columns = [(name, np.asarray(v)) for name, v in columns]
    n = len(columns[0][1]) if columns else 0
    for name, v in columns:
        if v.shape != (n,):
            raise ValueError(f"PLY property {name} must have shape ({n},), got {v.shape}")
        if v.dtype.str[1:] not in NUMPY_TO_PLY:
            raise ValueError(f"PLY property {name} has dtype {v.dtype}, which PLY cannot store")
    record = np.empty(n, np.dtype([(name, "<" + v.dtype.str[1:]) for name, v in columns]))
    rows = max(1, WRITE_BLOCK_BYTES // max(record.itemsize, 1))
    for start in range(0, n, rows):  # row blocks that stay in cache while every column is copied in
        block = record[start:start + rows]
        for name, v in columns:
            block[name] = v[start:start + rows]
    header = ["ply", "format binary_little_endian 1.0", *[f"comment {c}" for c in comments], f"element vertex {n}",
              *[f"property {NUMPY_TO_PLY[v.dtype.str[1:]]} {name}" for name, v in columns], "end_header"]
    write_bytes(path, [("\n".join(header) + "\n").encode(), record.view(np.uint8)])


def write_points(path: str | os.PathLike, points: np.ndarray, normals: np.ndarray | None = None,
                 **scalars: np.ndarray) -> None:
    """(N, 3) points (and (N, 3) normals) plus named (N,) scalar properties, each stored with its own
    dtype (float32, uint8, uint16, int32 ...), written atomically."""
    columns = [("x", points[:, 0]), ("y", points[:, 1]), ("z", points[:, 2])]
    if normals is not None:
        columns += [("nx", normals[:, 0]), ("ny", normals[:, 1]), ("nz", normals[:, 2])]
    columns = [(name, np.asarray(v, np.float32)) for name, v in columns]
    columns += [(name, np.asarray(v)) for name, v in scalars.items()]
    write_vertices(path, columns)


def read_points(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A PLY file's vertex element -> {property name: (N,) array}; InputError naming the first vertex whose
    position (``x y z``, where present) is NaN or infinite."""
    data, _ = read_vertices(path)
    points = {name: data[name].copy() for name in data.dtype.names}
    bad = ~np.all([np.isfinite(points[p]) for p in "xyz" if p in points], axis=0)
    if np.any(bad):
        raise InputError(f"{path}: vertex {int(np.argmax(bad))} of {len(bad)} has a position (x y z) that is no "
                         f"finite number")
    return points
