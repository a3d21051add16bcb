"""Atomic file writes: write next to the target, then rename, so a crash never leaves half a file. Files are
created as any tool creates them (mode 0666 less the process's umask: 0644 under the usual 022)."""
from __future__ import annotations

import io
import json
import os
import secrets
from pathlib import Path

import numpy as np


def write_bytes(path: str | os.PathLike, data: bytes | list) -> Path:
    """Write ``data`` (bytes, or a list of bytes-like parts written in order, so that a large array's buffer is
    not copied into one bytes object first) to ``path`` atomically (temporary file in the same folder, fsync,
    rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "wb") as f:
            for part in data if isinstance(data, list) else [data]:
                f.write(part)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _create_temporary(path: Path) -> tuple[int, Path]:
    """A new file ``.NAME.XXXXXXXX.tmp`` beside ``path``, open for writing -> (descriptor, its path). Created
    with mode 0666, which the kernel reduces by the umask (``tempfile.mkstemp`` would make it 0600)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue


def remove_partial_writes(folder: str | os.PathLike) -> int:
    """Remove the temporary files (``.NAME.XXXX.tmp``) that writes interrupted by a kill left in ``folder`` ->
    how many. Finished files are never touched."""
    removed = 0
    for p in Path(folder).glob(".*.tmp") if Path(folder).is_dir() else ():
        p.unlink(missing_ok=True)
        removed += 1
    return removed


def plain(obj):
    """numpy scalars and arrays, tuples, non-finite floats -> JSON-ready Python values (inf and nan: None)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json(path: str | os.PathLike, obj) -> Path:
    """``obj`` (made JSON-ready with ``plain``) as indented JSON."""
    return write_bytes(path, (json.dumps(plain(obj), indent=2, sort_keys=False) + "\n").encode())


def write_npy(path: str | os.PathLike, array: np.ndarray) -> Path:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return write_bytes(path, buf.getvalue())


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """uint8 or uint16 image, (H, W) or (H, W, 3) in RGB order."""
    import cv2

    img = image[..., ::-1] if image.ndim == 3 else image
    ok, enc = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise OSError(f"could not encode PNG for {path}")
    return write_bytes(path, enc.tobytes())
