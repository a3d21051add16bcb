"""PLY point files (binary little-endian). Gaussian splat PLYs come with the reconstruction issue."""
from __future__ import annotations

import os

import numpy as np

from .atomic import write_bytes


def write_points(path: str | os.PathLike, points: np.ndarray, normals: np.ndarray | None = None,
                 **scalars: np.ndarray) -> None:
    """(N, 3) points (and (N, 3) normals) plus named (N,) scalar properties, each stored with its own
    dtype (float32, uint8, uint16, int32 ...), written atomically."""
    columns = [("x", points[:, 0]), ("y", points[:, 1]), ("z", points[:, 2])]
    if normals is not None:
        columns += [("nx", normals[:, 0]), ("ny", normals[:, 1]), ("nz", normals[:, 2])]
    columns = [(name, np.asarray(v, np.float32)) for name, v in columns]
    columns += [(name, np.asarray(v)) for name, v in scalars.items()]
    ply_types = {"f4": "float", "u1": "uchar", "u2": "ushort", "i4": "int", "u4": "uint", "f8": "double"}
    dtype = np.dtype([(name, "<" + v.dtype.str[1:]) for name, v in columns])
    record = np.empty(len(points), dtype)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    for name, v in columns:
        record[name] = v
        header.append(f"property {ply_types[v.dtype.str[1:]]} {name}")
    header.append("end_header")
    write_bytes(path, ("\n".join(header) + "\n").encode() + record.tobytes())


def read_points(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Binary little-endian vertex-only PLY -> {property name: (N,) array}."""
    from .errors import InputError

    ply_types = {"float": "f4", "float32": "f4", "double": "f8", "uchar": "u1", "uint8": "u1", "char": "i1",
                 "ushort": "u2", "uint16": "u2", "short": "i2", "int": "i4", "int32": "i4", "uint": "u4"}
    try:
        with open(path, "rb") as f:
            if f.readline().strip() != b"ply":
                raise InputError(f"{path}: not a PLY file")
            fmt, count, props = None, None, []
            while True:
                line = f.readline()
                if not line:
                    raise InputError(f"{path}: PLY header has no end_header")
                words = line.decode("ascii", "replace").split()
                if not words or words[0] in ("comment", "obj_info"):
                    continue
                if words[0] == "end_header":
                    break
                if words[0] == "format":
                    fmt = words[1]
                elif words[0] == "element":
                    if count is not None or words[1] != "vertex":
                        raise InputError(f"{path}: only a single vertex element is supported")
                    count = int(words[2])
                elif words[0] == "property":
                    if words[1] == "list" or words[1] not in ply_types:
                        raise InputError(f"{path}: unsupported PLY property {' '.join(words[1:])}")
                    props.append((words[2], "<" + ply_types[words[1]]))
            if fmt != "binary_little_endian" or count is None:
                raise InputError(f"{path}: need a binary_little_endian PLY with a vertex element")
            data = np.frombuffer(f.read(), dtype=np.dtype(props), count=count)
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read PLY ({e})") from None
    return {name: data[name].copy() for name, _ in props}
