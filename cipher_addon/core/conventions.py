"""Every coordinate convention of CIPHER, written down once; all conversions live here.

World (the generator's and Blender's): right-handed, metres, +Z up. A culvert runs along +Y from y = 0 to
y = length; its centreline is x = 0 and its invert (lowest interior point) is z = 0.

Clock position: looking along +Y (the direction of travel), 12 o'clock is the crown (+Z), 3 o'clock is +X,
6 o'clock the invert, 9 o'clock -X. As an angle: ``clock_deg`` measured clockwise from the crown, so
12 h = 0 deg, 3 h = 90 deg; hours = clock_deg / 30.

Cameras:
- ``c2w_gl``: 4x4 camera-to-world with Blender/OpenGL camera axes (x right, y up, looking down -z). This is
  what ``transforms.json`` stores (nerfstudio) and what Blender's ``camera.matrix_world`` is (without scale).
- ``w2c_cv``: 4x4 world-to-camera with OpenCV camera axes (x right, y down, looking down +z), for projection.
  ``c2w_cv = c2w_gl @ diag(1, -1, -1, 1)``.
- Intrinsics K (3x3) in the OpenCV pixel-centre convention: pixel (u, v) = (0, 0) is the centre of the
  top-left pixel.
- Depth is z-depth along the optical axis (camera z in OpenCV axes), in metres; 0 marks "no surface".
"""
from __future__ import annotations

import numpy as np

GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Flips camera y and z: maps OpenCV camera axes to OpenGL camera axes (it is its own inverse)."""


def c2w_gl_to_w2c_cv(c2w_gl: np.ndarray) -> np.ndarray:
    """(4, 4) OpenGL camera-to-world -> (4, 4) OpenCV world-to-camera."""
    return np.linalg.inv(np.asarray(c2w_gl, float) @ GL_FROM_CV)


def w2c_cv_to_c2w_gl(w2c_cv: np.ndarray) -> np.ndarray:
    """(4, 4) OpenCV world-to-camera -> (4, 4) OpenGL camera-to-world."""
    return np.linalg.inv(np.asarray(w2c_cv, float)) @ GL_FROM_CV


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) pinhole matrix K."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def blender_intrinsics(lens_mm: float, sensor_width_mm: float, width: int, height: int) -> np.ndarray:
    """K of an unshifted Blender camera with sensor fit AUTO and a landscape (width >= height) image."""
    f = lens_mm / sensor_width_mm * width
    return intrinsics(f, f, width / 2 - 0.5, height / 2 - 0.5)


def project(points_world: np.ndarray, K: np.ndarray, c2w_gl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world points -> ((N, 2) pixel coordinates, (N,) z-depth in metres) for a pinhole camera."""
    w2c = c2w_gl_to_w2c_cv(c2w_gl)
    cam = points_world @ w2c[:3, :3].T + w2c[:3, 3]
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam[:, :2] / z[:, None]) * np.diag(K)[:2] + K[:2, 2]
    return uv, z


def unproject(depth: np.ndarray, K: np.ndarray, c2w_gl: np.ndarray, uv: np.ndarray | None = None) -> np.ndarray:
    """z-depth (H, W) (or (N,) values at pixel coordinates ``uv`` (N, 2)) -> (N, 3) world points.

    With a full depth map, points are returned for every pixel in row-major order (invalid ones included)."""
    if uv is None:
        h, w = depth.shape
        vv, uu = np.mgrid[0:h, 0:w]
        uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float)
        depth = depth.ravel()
    z = np.asarray(depth, float)
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    cam = np.stack([x, y, z], axis=1)
    c2w_cv = np.asarray(c2w_gl, float) @ GL_FROM_CV
    return cam @ c2w_cv[:3, :3].T + c2w_cv[:3, 3]


def clock_deg_from_xz(x: np.ndarray, z_rel: np.ndarray) -> np.ndarray:
    """Clock angle in degrees [0, 360) of a direction (x, z_rel) in the cross-section, z_rel measured from the
    centreline height (see the module docstring)."""
    return np.degrees(np.arctan2(x, z_rel)) % 360.0


def clock_hours(clock_deg: float) -> float:
    """Clock angle in degrees -> hours on the dial, 12 for the crown (0 deg), in (0, 12]."""
    h = (clock_deg / 30.0) % 12.0
    return 12.0 if h == 0 else h
