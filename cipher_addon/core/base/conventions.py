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
- Camera files (``transforms.json``, ``cameras.json``), nerfstudio, instant-ngp and COLMAP put the origin at the
  top-left corner of the image instead: pixel centres at +0.5, so ``cx_file = cx_opencv + 0.5`` (a 256-wide
  centred camera: 128.0 there, 127.5 in K). Only ``principal_point_to_file`` and ``principal_point_from_file``
  convert.
- Depth is z-depth along the optical axis (camera z in OpenCV axes), in metres; 0 marks "no surface".

Two-view reconstructions (``reconstruct``) are defined up to scale. Their world is camera A turned into the
generator's axes: camera A at the origin looking along +Y with its image up along +Z (its image right along +X),
and the unit of length is the baseline, |centre B - centre A| = 1. Relative poses between cameras use OpenCV
axes: X_b = R X_a + t.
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


RECON_C2W_A_GL = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
"""Camera A's c2w_gl in a reconstruction's world (see the module docstring)."""


def recon_w2c_cv(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose (R (3, 3), t (3,)) -> OpenCV w2c (4, 4) of cameras A and B in the reconstruction world."""
    w2c_a = c2w_gl_to_w2c_cv(RECON_C2W_A_GL)
    rel = np.eye(4)
    rel[:3, :3], rel[:3, 3] = R, t
    return w2c_a, rel @ w2c_a


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) pinhole matrix K."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def intrinsics_params(K: np.ndarray) -> tuple[float, float, float, float]:
    """(3, 3) pinhole matrix K -> (fx, fy, cx, cy), the inverse of ``intrinsics``."""
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])


FILE_PIXEL_CENTRE = 0.5
"""Where camera files (and COLMAP) put the centre of pixel 0: ``cx_file = cx_opencv + FILE_PIXEL_CENTRE``."""


def principal_point_to_file(cx: float, cy: float) -> tuple[float, float]:
    """Principal point in pixels, OpenCV convention (K) -> the convention of camera files and COLMAP."""
    return float(cx) + FILE_PIXEL_CENTRE, float(cy) + FILE_PIXEL_CENTRE


def principal_point_from_file(cx: float, cy: float) -> tuple[float, float]:
    """Principal point in pixels as camera files and COLMAP write it -> the OpenCV convention (K)."""
    return float(cx) - FILE_PIXEL_CENTRE, float(cy) - FILE_PIXEL_CENTRE


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K (3, 3) of the same camera with its image resized by (sx, sy) (pixel-centre convention kept)."""
    out = np.array(K, float)
    out[0, 0], out[1, 1] = out[0, 0] * sx, out[1, 1] * sy
    cx, cy = principal_point_to_file(out[0, 2], out[1, 2])           # from the image's corner, resizing scales it
    out[0, 2], out[1, 2] = principal_point_from_file(cx * sx, cy * sy)
    return out


def blender_intrinsics(lens_mm: float, sensor_width_mm: float, width: int, height: int) -> np.ndarray:
    """K of an unshifted Blender camera with sensor fit AUTO and a landscape (width >= height) image."""
    f = lens_mm / sensor_width_mm * width
    return intrinsics(f, f, width / 2 - 0.5, height / 2 - 0.5)


def blender_camera_from_intrinsics(fl_x: float, fl_y: float, cx: float, cy: float, width: int, height: int,
                                   sensor_width_mm: float = 36.0) -> dict:
    """Pinhole intrinsics (pixels, OpenCV pixel-centre convention) -> the Blender camera and render settings
    that project the same way: ``{"lens", "sensor_width", "sensor_fit", "shift_x", "shift_y",
    "resolution_x", "resolution_y", "pixel_aspect_x", "pixel_aspect_y"}`` (lens and sensor width in mm).

    The sensor fit is ``HORIZONTAL`` (any aspect ratio), for which Blender projects with
    ``fl_x = lens / sensor_width * W``, ``fl_y = fl_x * pixel_aspect_x / pixel_aspect_y``,
    ``cx = W / 2 - 0.5 - shift_x * W`` and ``cy = H / 2 - 0.5 + shift_y * W * fl_y / fl_x`` (measured with
    ``Object.calc_matrix_camera`` on Blender 4.5 and 5.0). For an unshifted landscape camera with square pixels
    this is the inverse of ``blender_intrinsics``. Resolution and pixel aspect belong to the scene in Blender."""
    if min(fl_x, fl_y, width, height, sensor_width_mm) <= 0:
        raise ValueError(f"intrinsics must be positive: fl_x={fl_x} fl_y={fl_y} w={width} h={height}")
    ratio = fl_y / fl_x
    return {
        "lens": fl_x * sensor_width_mm / width,
        "sensor_width": sensor_width_mm,
        "sensor_fit": "HORIZONTAL",
        "shift_x": (width / 2 - 0.5 - cx) / width,
        "shift_y": (cy - height / 2 + 0.5) / (width * ratio),
        "resolution_x": int(width),
        "resolution_y": int(height),
        # Blender keeps both aspects >= 1.
        "pixel_aspect_x": max(ratio, 1.0),
        "pixel_aspect_y": max(1.0 / ratio, 1.0),
    }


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
