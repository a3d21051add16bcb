"""Camera files: ``transforms.json`` (the generator's datasets) and ``cameras.json`` (reconstructions) share the
nerfstudio layout: top-level intrinsics ``fl_x fl_y cx cy w h`` (pixels), which a frame may override, and
``frames``, each with ``file_path`` and ``transform_matrix`` (4 x 4 camera-to-world, Blender/OpenGL camera axes:
``c2w_gl`` of ``conventions``).

The principal point is written in the files' own convention, as nerfstudio, instant-ngp and COLMAP read it
(pixel centres at +0.5: ``conventions.principal_point_to_file``); ``CameraFrame`` and every K in memory use
OpenCV's. The files CIPHER writes say ``format_version`` 2. Before it (format 1, no ``format_version``) they
held K's own cx, cy; such a file is recognised by the keys only CIPHER wrote (a dataset's ``video`` with its
``bitrate_kbps``, a reconstruction's ``scale_note``) and read as it was written, so old datasets and
reconstructions keep their exact cameras. Any other file without ``format_version`` is a third party's, in the
file convention."""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base.conventions import intrinsics, principal_point_from_file, principal_point_to_file
from ..base.errors import InputError

FORMAT_VERSION = 2
"""``format_version`` of the camera files CIPHER writes (see the module docstring)."""
LENS_KEYS = ("k1", "k2", "p1", "p2", "k3")
"""OpenCV distortion coefficients of a ``video`` entry, in OpenCV's order."""


def intrinsics_json(K: np.ndarray, w: int, h: int) -> dict:
    """(3, 3) K (OpenCV convention) and the image size -> ``fl_x fl_y cx cy w h`` as camera files hold them."""
    cx, cy = principal_point_to_file(K[0, 2], K[1, 2])
    return {"fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": cx, "cy": cy, "w": int(w), "h": int(h)}


def read_json_object(path: str | os.PathLike) -> dict:
    """The JSON object in the file ``path``; ``InputError`` naming the file when it cannot be read or is no
    JSON object."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: expected a JSON object, found {type(meta).__name__}")
    return meta


def _written_before_format_2(meta: dict) -> bool:
    """Whether a camera file is CIPHER's own from before ``format_version`` 2 (K's cx, cy; module docstring)."""
    video = meta.get("video")
    return "format_version" not in meta and ("scale_note" in meta or
                                             isinstance(video, dict) and "bitrate_kbps" in video)


def _principal_point(cx: float, cy: float, meta: dict) -> tuple[float, float]:
    """A file's cx, cy -> the OpenCV convention."""
    return (float(cx), float(cy)) if _written_before_format_2(meta) else principal_point_from_file(cx, cy)


def _number(value, where: str) -> float:
    """A finite JSON number -> float; ``InputError`` naming ``where`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where} must be a finite number, found {value!r}")
    return float(value)


@dataclass
class CameraFrame:
    """One frame of ``cameras.json``: (4, 4) camera-to-world in Blender/OpenGL camera axes, pinhole
    intrinsics in pixels (OpenCV pixel-centre convention) and the image size."""
    name: str
    c2w: np.ndarray
    fl_x: float
    fl_y: float
    cx: float
    cy: float
    w: int
    h: int

    @property
    def K(self) -> np.ndarray:
        """(3, 3) pinhole matrix."""
        return intrinsics(self.fl_x, self.fl_y, self.cx, self.cy)


def read_cameras(path: str | os.PathLike) -> list[CameraFrame]:
    """Read a ``cameras.json`` or ``transforms.json`` (see the module docstring); ``InputError`` naming the file
    and the field."""
    path = Path(path)
    meta = read_json_object(path)
    if not isinstance(meta.get("frames"), list):
        raise InputError(f"{path}: expected an object with a 'frames' list")
    cameras = []
    for i, frame in enumerate(meta["frames"]):
        if not isinstance(frame, dict):
            raise InputError(f"{path}: frames[{i}] is not an object")
        values = {}
        for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
            v = frame.get(key, meta.get(key))
            if key == "fl_y" and v is None:
                v = frame.get("fl_x", meta.get("fl_x"))
            if v is None:
                raise InputError(f"{path}: frames[{i}] has no '{key}' (top level or per frame)")
            values[key] = _number(v, f"{path}: frames[{i}] '{key}'")
        if min(values["fl_x"], values["fl_y"], values["w"], values["h"]) <= 0:
            raise InputError(f"{path}: frames[{i}] has a non-positive focal length or image size")
        try:
            c2w = np.array(frame["transform_matrix"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{path}: frames[{i}] has no numeric 'transform_matrix'") from None
        if c2w.shape != (4, 4) or not np.all(np.isfinite(c2w)):
            raise InputError(f"{path}: frames[{i}].transform_matrix must be a finite 4x4 matrix")
        name = Path(str(frame.get("file_path", f"camera_{i:05d}"))).stem or f"camera_{i:05d}"
        cx, cy = _principal_point(values["cx"], values["cy"], meta)
        cameras.append(CameraFrame(name, c2w, values["fl_x"], values["fl_y"], cx, cy,
                                   int(round(values["w"])), int(round(values["h"]))))
    return cameras


def video_lens(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """The ``video`` entry of the dataset's ``transforms.json`` at ``path`` -> (K_video (3, 3), OpenCV distortion
    coefficients (5,) k1 k2 p1 p2 k3), or None when the dataset has no video camera. ``InputError`` naming the
    field when the entry is malformed."""
    meta = read_json_object(path)
    video = meta.get("video")
    if video is None:
        return None
    if not isinstance(video, dict):
        raise InputError(f"{path}: 'video' must be an object")
    where = f"{path}: video"
    for key in ("fl_x", "cx", "cy"):
        if key not in video:
            raise InputError(f"{where} has no '{key}'")
    fl_x = _number(video["fl_x"], f"{where} 'fl_x'")
    fl_y = _number(video.get("fl_y", fl_x), f"{where} 'fl_y'")
    if min(fl_x, fl_y) <= 0:
        raise InputError(f"{where} has a non-positive focal length")
    cx, cy = _principal_point(_number(video["cx"], f"{where} 'cx'"), _number(video["cy"], f"{where} 'cy'"), meta)
    return intrinsics(fl_x, fl_y, cx, cy), np.array([_number(video.get(k, 0.0), f"{where} '{k}'") for k in LENS_KEYS])


def undistort(image: np.ndarray, K_src: np.ndarray, dist: np.ndarray, K_out: np.ndarray) -> np.ndarray:
    """An image from a camera (K_src, OpenCV distortion ``dist``) -> the same size image of the distortion-free
    pinhole camera K_out (same pose), bilinear."""
    import cv2

    h, w = image.shape[:2]
    mx, my = cv2.initUndistortRectifyMap(K_src, dist, None, K_out, (w, h), cv2.CV_32FC1)
    return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
