"""PLY files: one header parser and one vertex reader/writer, shared by point files and Gaussian splats.

Reading (``read_header``, ``read_vertices``) accepts ``binary_little_endian``, ``binary_big_endian`` and
``ascii`` files, comments and ``obj_info`` lines, and the scalar types under both their old and new names
(``float``/``float32``, ``uchar``/``uint8`` ...). Only the ``vertex`` element is read, and it may not hold list
properties. Other elements (``face``, ``edge`` ...) are skipped wherever they are, with one limit: in a binary
file an element *before* the vertices must have scalar properties only (its size is unknown otherwise).
Anything malformed raises ``InputError`` naming the file and the problem.

Writing (``write_vertices``) is always binary little-endian, vertices only, atomic (``atomic.write_bytes``).
Gaussian splat PLYs (their property names and value conventions) live in ``gaussians_ply``.
"""
from __future__ import annotations

import os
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
            if len(words) != 3 or not words[2].isdigit():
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


def read_vertices(path: str | os.PathLike) -> tuple[np.ndarray, PlyHeader]:
    """The ``vertex`` element of a PLY file as a little-endian structured array (one field per property, in file
    order, each with the file's type), and the parsed header."""
    try:
        with open(path, "rb") as f:
            header = read_header(f, path)
            vertex = header.element("vertex")
            if vertex is None:
                raise InputError(f"{path}: PLY file has no vertex element")
            lists = [name for name, code in vertex.properties if code is None]
            if lists:
                raise InputError(f"{path}: unsupported list property '{lists[0]}' in the PLY vertex element")
            before = header.elements[:header.elements.index(vertex)]
            if header.format == "ascii":
                return _read_ascii(f, path, vertex, sum(e.count for e in before)), header
            skip = 0
            for e in before:
                if e.has_lists:
                    raise InputError(f"{path}: cannot skip PLY element '{e.name}' with list properties that comes "
                                     f"before the vertex element in a binary file")
                skip += e.count * e.dtype().itemsize
            order = FORMATS[header.format]
            dtype = vertex.dtype(order)
            f.seek(header.size + skip)
            need = vertex.count * dtype.itemsize
            data = f.read(need)
    except OSError as e:
        raise InputError(f"{path}: cannot read PLY ({e.strerror or e})") from None
    if len(data) < need:
        raise InputError(f"{path}: truncated PLY: {vertex.count} vertices need {need} bytes of data, "
                         f"the file holds {len(data)}")
    arr = np.frombuffer(data, dtype=dtype, count=vertex.count)
    return (arr if order == "<" else arr.astype(vertex.dtype("<"))), header


def _read_ascii(f, path, vertex: PlyElement, skip_lines: int) -> np.ndarray:
    try:
        text = f.read().decode("ascii")
    except UnicodeDecodeError:
        raise InputError(f"{path}: ASCII PLY data holds non-ASCII bytes") from None
    lines = [ln for ln in text.splitlines() if ln.strip()][skip_lines:skip_lines + vertex.count]
    if len(lines) < vertex.count:
        raise InputError(f"{path}: truncated PLY: {vertex.count} vertices declared, {len(lines)} data lines found")
    width = len(vertex.properties)
    for i, ln in enumerate(lines):
        if len(ln.split()) != width:
            raise InputError(f"{path}: ASCII PLY vertex {i} has {len(ln.split())} values, expected {width}")
    try:
        values = np.array(" ".join(lines).split(), dtype=np.float64).reshape(vertex.count, width)
    except ValueError:
        raise InputError(f"{path}: ASCII PLY vertex data holds a value that is not a number") from None
    out = np.empty(vertex.count, vertex.dtype("<"))
    for j, (name, _) in enumerate(vertex.properties):
        out[name] = values[:, j]
    return out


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
    header = ["ply", "format binary_little_endian 1.0", *[f"comment {c}" for c in comments], f"element vertex {n}"]
    for name, v in columns:
        record[name] = v
        header.append(f"property {NUMPY_TO_PLY[v.dtype.str[1:]]} {name}")
    header.append("end_header")
    write_bytes(path, ("\n".join(header) + "\n").encode() + record.tobytes())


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
    """A PLY file's vertex element -> {property name: (N,) array}."""
    data, _ = read_vertices(path)
    return {name: data[name].copy() for name in data.dtype.names}
