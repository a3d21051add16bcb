"""Camera files: ``transforms.json`` (the generator's datasets) and ``cameras.json`` (reconstructions) share the
nerfstudio layout: top-level intrinsics ``fl_x fl_y cx cy w h`` (pixels, OpenCV pixel-centre convention), which a
frame may override, and ``frames``, each with ``file_path`` and ``transform_matrix`` (4 x 4 camera-to-world,
Blender/OpenGL camera axes: ``c2w_gl`` of ``conventions``)."""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base.conventions import intrinsics
from ..base.errors import InputError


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
    """Read a ``cameras.json`` (see the module docstring); ``InputError`` naming the problem."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list):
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
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"{path}: frames[{i}] has no numeric '{key}' (top level or per frame)")
            values[key] = float(v)
        if min(values["fl_x"], values["fl_y"], values["w"], values["h"]) <= 0:
            raise InputError(f"{path}: frames[{i}] has a non-positive focal length or image size")
        try:
            c2w = np.array(frame["transform_matrix"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{path}: frames[{i}] has no numeric 'transform_matrix'") from None
        if c2w.shape != (4, 4) or not np.all(np.isfinite(c2w)):
            raise InputError(f"{path}: frames[{i}].transform_matrix must be a finite 4x4 matrix")
        name = Path(str(frame.get("file_path", f"camera_{i:05d}"))).stem or f"camera_{i:05d}"
        cameras.append(CameraFrame(name, c2w, values["fl_x"], values["fl_y"], values["cx"], values["cy"],
                                   int(round(values["w"])), int(round(values["h"]))))
    return cameras


def video_lens(transforms: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """The ``video`` entry of a dataset's ``transforms.json`` -> (K_video (3, 3), OpenCV distortion
    coefficients (5,) k1 k2 p1 p2 k3), or None when the dataset has no video camera."""
    video = transforms.get("video")
    if not isinstance(video, dict) or "fl_x" not in video:
        return None
    K = intrinsics(video["fl_x"], video.get("fl_y", video["fl_x"]), video["cx"], video["cy"])
    return K, np.array([float(video.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3")])


def undistort(image: np.ndarray, K_src: np.ndarray, dist: np.ndarray, K_out: np.ndarray) -> np.ndarray:
    """An image from a camera (K_src, OpenCV distortion ``dist``) -> the same size image of the distortion-free
    pinhole camera K_out (same pose), bilinear."""
    import cv2

    h, w = image.shape[:2]
    mx, my = cv2.initUndistortRectifyMap(K_src, dist, None, K_out, (w, h), cv2.CV_32FC1)
    return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
