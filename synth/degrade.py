"""Camera realism: turns a clean render into what a real inspection camera delivers.

Input is Blender's linear scene-referred RGB (float32 (H, W, 3)) with its z-depth (float32 (H, W), metres,
0 = no surface). Conventions are those of ``cipher_addon.core.base.conventions`` (c2w_gl poses, OpenCV K).
Pure numpy + cv2; never imports bpy.

Per frame, in physical order (``apply_camera``): the sensor's pixels (block means of the render when the
picture is delivered stretched), motion blur from the camera's own motion, the second field of an interlaced
frame (half a frame later), lens distortion, vignetting, lens droplets and floating particles, exposure (auto gain,
with a lag when the gain is fed back from the frames before, and flicker), sensor noise, then clipping, the
sRGB transfer function and 8-bit quantisation. Then ``deliver``: the burnt-in OSD (``synth.osd``), chroma bleed
and the 4:3 picture stretched to 16:9. Every random draw comes from a generator seeded by (stream, seed,
frame_index), so any frame is reproducible on its own; droplets use the seed alone, so they stay put over a
video.

Non-square pixels (``anamorphic``): the delivered frame (``camera.resolution``, 16:9) has fx = 4/3 fy. The scene
is rendered once, at ``render_grid``: 3 columns per delivered pixel and ``SENSOR_ROWS`` rows, with Blender's
pixel aspect (``render_pixel_aspect``) so that render pixel (3 u + 1, SENSOR_ROWS v + (SENSOR_ROWS - 1) / 2) lies
exactly on the ray of delivered pixel (u, v) (the truth is sampled there, ``delivered_truth``), and its blocks of
4 x SENSOR_ROWS pixels are the 4:3 sensor's square pixels (3/4 of the delivered width; ``sensor_pixels``); the
sensor's picture is then stretched to the delivered width (linear, as a capture card).
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from datetime import datetime

import cv2
import numpy as np

from ..cipher_addon.core.base import conventions
from ..cipher_addon.core.base.errors import ConfigError
from . import osd

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
"""Rec. 709 luminance weights of linear RGB."""

_DROPLETS, _PARTICLES, _FLICKER, _NOISE = range(4)
"""RNG stream tags; they come first in the seed so streams never collide (numpy pads seeds with zeros)."""

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)

STRETCH = 4 / 3
"""fx / fy of an anamorphic camera's delivered pixels: a 4:3 picture stretched to 16:9."""
SENSOR_COLUMNS = 4
"""Render columns per sensor pixel of an anamorphic camera: 3 per delivered pixel (the smallest count whose grid
holds every delivered pixel's ray and every sensor pixel's edge)."""
SENSOR_ROWS = 1
"""Render rows per sensor (and delivered) row of an anamorphic camera, odd (a row's middle one is its ray). One
row (with 4 columns a sensor pixel) renders and shades a quarter of the pixels of the 4 x 4 grid it replaced; the
delivered frames' statistics against that grid are measured by ``bench/bench_synth.py --cctv --against``."""


@dataclass(frozen=True)
class DegradeConfig:
    """Camera model parameters; the defaults are the "realistic" preset. Invalid values raise ConfigError."""

    auto_exposure: bool = True
    """Per-frame gain bringing the mean linear luminance of the pixels that see the render to ``ae_target``."""
    ae_target: float = 0.18
    """Auto-exposure target mean linear luminance (0.18 = mid grey), in (0, 1]."""
    ae_min_gain: float = 0.25
    """Lowest auto-exposure gain."""
    ae_max_gain: float = 16.0
    """Highest auto-exposure gain (the sensor's maximum analogue + digital gain)."""
    exposure_gain: float = 1.0
    """Fixed gain used when ``auto_exposure`` is off."""
    flicker: float = 0.03
    """Relative std of a per-frame random exposure multiplier (auto-exposure hunting, lamp flicker), in [0, 1)."""
    full_well_e: float = 4000.0
    """Electrons collected by a linear value of 1.0 before gain; fewer electrons = more shot noise."""
    read_noise_e: float = 3.0
    """Gaussian read noise std, electrons."""
    shot_noise: bool = True
    """Poisson photon noise; off, the electron count is exact (read noise still applies)."""
    vignetting: float = 0.35
    """Fraction of light lost at the image corners, in [0, 1): factor 1 - vignetting * (r / r_corner)^2, r the
    distance to the image centre."""
    motion_blur_shutter: float = 0.5
    """Fraction of the frame interval the shutter is open, in [0, 1]; 0 = no motion blur."""
    motion_blur_samples: int = 8
    """Sub-poses averaged over the exposure (at least 1)."""
    k1: float = -0.08
    """OpenCV radial distortion of the delivered image (negative = barrel)."""
    k2: float = 0.01
    """OpenCV radial distortion, r^4 term."""
    p1: float = 0.0
    """OpenCV tangential distortion."""
    p2: float = 0.0
    """OpenCV tangential distortion."""
    k3: float = 0.0
    """OpenCV radial distortion, r^6 term."""
    droplets: int = 0
    """Water drops stuck on the lens: blurred, refracting blobs at the same place in every frame of a video."""
    particles: int = 3
    """Floating particles lit by the lamp: small bright specks, at new random positions every frame."""
    video_bitrate_kbps: float = 1500.0
    """Bitrate of the delivered video (used by the video writer), > 0."""
    ae_centre_weight: float = 0.0
    """Centre-weighted metering, in [0, 1]: the auto exposure weighs a pixel 1 - w + w exp(-(r / 0.3)^2 / 2), r
    its distance to the image centre over the corners' (0 = the plain mean). Looking down a pipe the centre is
    the dark far end: the near walls clip; turned to a wall, the rest goes black."""
    ae_lag_s: float = 0.0
    """Auto-exposure lag, s: 0 = each frame's gain from its own render; > 0 = a feedback loop as a real AGC: the
    gain moves 1 - exp(-1 / (fps * ae_lag_s)) of the way (in log) toward the gain that would have brought the
    previous frame's metering (off the sensor, before the OSD) to ``ae_target``, so it pumps when the view
    brightens or darkens (the first frame starts settled)."""
    interlace: bool = False
    """Interlaced video: the odd rows (the second field) see the scene half a frame interval later than the even
    rows (the render warped through its depth to the pose half-way to the next frame), so edges comb under
    motion."""
    chroma_blur_px: float = 0.0
    """Chroma bleed: the colour-difference channels (YCrCb of the sRGB frame) blurred horizontally by a Gaussian
    of this std, in sensor pixels (0 = off), as composite video and 4:2:x subsampling smear colour."""
    anamorphic: bool = False
    """4:3 sensor pictures delivered stretched to 16:9: pixels 4/3 as wide as high (fx = 4/3 fy in
    transforms.json). camera.resolution is the delivered 16:9 size (width a multiple of 16; the sensor is 3/4 of
    it wide: 1024x576 for a 768x576 PAL sensor); the scene is rendered at 3 x ``SENSOR_ROWS`` times its pixels."""
    osd: str = "off"
    """Burnt-in on-screen display (synth/osd.py): off, outline (text with a black edge) or box (text on a dark
    box). Its pixels are recorded in osd/ (needs a lens without distortion)."""
    osd_colour: str = "white"
    """OSD text colour: white or yellow."""
    osd_units: str = "ft"
    """OSD distance counter units: ft or m."""
    osd_start: str = "2026-06-24 09:30:00"
    """OSD date and time of the first frame (ISO 8601); the clock runs with the frames."""
    osd_from: str = "1-193"
    """OSD: the manhole the survey starts from (at y = 0)."""
    osd_to: str = "1-194"
    """OSD: the manhole it drives toward."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raises ConfigError naming the first invalid field."""
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ConfigError(f"degrade.{name} must be {rule}, got {getattr(self, name)!r}")

        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type == "bool":
                need(isinstance(v, bool), f.name, "true or false")
            elif f.type == "str":
                need(isinstance(v, str), f.name, "a string")
            elif f.type == "int":
                need(isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= 0, f.name,
                     "a non-negative integer")
            else:
                need(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v), f.name,
                     "a finite number")
        need(0 < self.ae_target <= 1, "ae_target", "in (0, 1]")
        need(self.ae_min_gain > 0, "ae_min_gain", "> 0")
        need(self.ae_max_gain >= self.ae_min_gain, "ae_max_gain", f">= ae_min_gain ({self.ae_min_gain})")
        need(self.exposure_gain > 0, "exposure_gain", "> 0")
        need(0 <= self.flicker < 1, "flicker", "in [0, 1)")
        need(self.full_well_e > 0, "full_well_e", "> 0")
        need(self.read_noise_e >= 0, "read_noise_e", ">= 0")
        need(0 <= self.vignetting < 1, "vignetting", "in [0, 1)")
        need(0 <= self.motion_blur_shutter <= 1, "motion_blur_shutter", "in [0, 1]")
        need(self.motion_blur_samples >= 1, "motion_blur_samples", ">= 1")
        need(self.video_bitrate_kbps > 0, "video_bitrate_kbps", "> 0")
        need(0 <= self.ae_centre_weight <= 1, "ae_centre_weight", "in [0, 1]")
        need(self.ae_lag_s >= 0, "ae_lag_s", ">= 0")
        need(self.chroma_blur_px >= 0, "chroma_blur_px", ">= 0")
        for name, choices in (("osd", ("off", "outline", "box")), ("osd_colour", ("white", "yellow")),
                              ("osd_units", ("ft", "m"))):
            need(getattr(self, name) in choices, name, "one of " + ", ".join(choices))
        try:
            datetime.fromisoformat(self.osd_start)
        except ValueError:
            need(False, "osd_start", "a date and time like 2026-06-24 09:30:00")
        need(self.osd == "off" or not self.dist_coeffs.any(), "osd",
             "off with lens distortion (the video is distorted from images/, whose text the lens would bend)")

    def to_dict(self) -> dict:
        """Field name -> value (JSON-ready)."""
        return dataclasses.asdict(self)

    @property
    def dist_coeffs(self) -> np.ndarray:
        """(5,) OpenCV distortion vector (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], float)

    @property
    def feedback_exposure(self) -> bool:
        """Whether the gain of a frame follows from the frames before it (``next_gain``)."""
        return self.auto_exposure and self.ae_lag_s > 0


PRESETS = {
    # A perfect camera that still auto-exposes (so renders of any light level come out viewable).
    "clean": DegradeConfig(flicker=0.0, read_noise_e=0.0, shot_noise=False, vignetting=0.0,
                           motion_blur_shutter=0.0, k1=0.0, k2=0.0, particles=0, video_bitrate_kbps=8000.0),
    # A consumer inspection camera: small sensor (~4000 e- full well, ~3 e- read noise, so the dark, high-gain
    # frames of a culvert are visibly grainy), mild barrel distortion of a wide lens, lamp hotspot + lens
    # vignetting, half-frame shutter, a few specks in the lamp beam, and ~1.5 Mbit/s at our small resolutions.
    "realistic": DegradeConfig(),
    # An old CCTV sewer crawler: tiny noisy sensor at high gain, hunting AGC (centre-weighted, lagging), strong
    # fisheye-like barrel distortion, dark corners, long shutter (smeared motion), water on the dome and a murky
    # beam, composite video's colour bleed and heavy compression -- what archived sewer survey footage looks like.
    "harsh": DegradeConfig(flicker=0.08, full_well_e=1500.0, read_noise_e=6.0, vignetting=0.55,
                           motion_blur_shutter=0.9, motion_blur_samples=12, k1=-0.22, k2=0.05, droplets=3,
                           particles=12, video_bitrate_kbps=400.0, ae_centre_weight=0.5, ae_lag_s=0.5,
                           chroma_blur_px=1.0),
    # A legacy CCTV sewer camera as archived survey footage shows it: a 4:3 PAL head (interlaced, composite
    # video's colour bleed) delivered stretched to 16:9 at a low bitrate, an AGC metering the centre with a lag
    # (the near wall clips orange-white as the head turns to it, then the far end goes black), the OSD
    # generator's distance, date and manholes burnt in. No lens distortion: the OSD must not bend (see ``osd``).
    "cctv": DegradeConfig(flicker=0.04, full_well_e=2000.0, read_noise_e=5.0, vignetting=0.45,
                          motion_blur_shutter=0.7, k1=0.0, k2=0.0, particles=6, video_bitrate_kbps=600.0,
                          ae_target=0.25, ae_centre_weight=0.8, ae_lag_s=0.8, interlace=True, chroma_blur_px=1.5,
                          anamorphic=True, osd="outline"),
}


def preset(name: str, **overrides) -> DegradeConfig:
    """The named preset with some fields replaced."""
    if name not in PRESETS:
        raise ConfigError(f"degrade preset must be one of {', '.join(PRESETS)}, got {name!r}")
    valid = {f.name for f in dataclasses.fields(DegradeConfig)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise ConfigError(f"degrade has no parameter {', '.join(unknown)} (valid: {', '.join(sorted(valid))})")
    return dataclasses.replace(PRESETS[name], **overrides)


def _rng(stream: int, seed: int, frame_index: int = 0) -> np.random.Generator:
    return np.random.default_rng([stream, seed, frame_index])


# --- geometry ------------------------------------------------------------------------------------------------

def distortion_maps(K: np.ndarray, cfg: DegradeConfig, width: int, height: int,
                    K_video: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """float32 (H, W) maps (map_x, map_y): for each pixel of the distorted (delivered) image, whose camera
    matrix is ``K_video`` (default ``K``), the coordinates to sample in the pinhole render of matrix ``K``.
    None when the lens has no distortion. Pixels whose ray the lens model cannot invert (far off-axis, where
    strong distortion folds over) map to -1, i.e. outside."""
    dist = cfg.dist_coeffs
    if not dist.any():
        return None
    K = np.asarray(K, float)
    K_video = K if K_video is None else np.asarray(K_video, float)
    vv, uu = np.mgrid[0:height, 0:width]
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)[:, None]
    und = cv2.undistortPointsIter(pix, K_video, dist, None, K, _UNDISTORT_CRITERIA)[:, 0]
    # Check the inversion by distorting back.
    rays = np.column_stack([(und - K[:2, 2]) / np.diag(K)[:2], np.ones(len(und))])
    back = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K_video, dist)[0][:, 0]
    und[np.linalg.norm(back - pix[:, 0], axis=1) > 1e-3] = -1.0
    return tuple(und[:, i].reshape(height, width).astype(np.float32) for i in range(2))


def video_intrinsics(K: np.ndarray, cfg: DegradeConfig, width: int, height: int) -> np.ndarray:
    """(3, 3) camera matrix of the delivered video: ``K`` with the focal length enlarged just enough that
    every distorted pixel sees the pinhole render (barrel distortion would otherwise leave black corners)."""
    K = np.asarray(K, float)

    def covered(zoom):
        Kv = K.copy()
        Kv[0, 0] *= zoom
        Kv[1, 1] *= zoom
        maps = distortion_maps(K, cfg, width, height, Kv)
        return maps is None or all((m >= 0).all() and (m <= size - 1).all()
                                   for m, size in zip(maps, (width, height)))

    lo, hi = 1.0, 1.0
    while not covered(hi):
        lo, hi = hi, hi * 1.25
        if hi > 4:
            raise ConfigError("the lens distortion folds over inside the image: lower k1/k2")
    for _ in range(20):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if covered(mid) else (mid, hi)
    Kv = K.copy()
    Kv[0, 0] *= hi
    Kv[1, 1] *= hi
    return Kv


def _pose_toward(c2w: np.ndarray, other: np.ndarray, a: float) -> np.ndarray:
    """(4, 4) pose a fraction ``a`` of the way from c2w to other: translation linear, rotation along the
    geodesic (axis-angle)."""
    rvec = cv2.Rodrigues(c2w[:3, :3].T @ other[:3, :3])[0]
    pose = np.eye(4)
    pose[:3, :3] = c2w[:3, :3] @ cv2.Rodrigues(a * rvec)[0]
    pose[:3, 3] = (1 - a) * c2w[:3, 3] + a * other[:3, 3]
    return pose


def _view_from(linear: np.ndarray, depth: np.ndarray, K: np.ndarray, c2w: np.ndarray,
               pose: np.ndarray) -> np.ndarray:
    """(H, W, 3) the render of camera ``c2w`` (z-depth ``depth``, metres) as seen from the nearby c2w_gl ``pose``
    with the same K: pixel (u, v) of that view samples the render where the point at the render's depth there
    lands (close for small moves); pixels without depth stay put."""
    c2w = np.asarray(c2w, float)
    (fx, fy), (cx, cy) = np.diag(K)[:2], K[:2, 2]
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    # Pixel (u, v) of the view sees about the point at the render's depth there, depth * Kinv (u, v, 1) in the
    # view's camera; in the render camera that is depth * M (u, v, 1) + t with M = R Kinv: three planes in (u, v).
    K_inv = np.linalg.inv(np.asarray(K, float)[:3, :3])
    z_map = np.asarray(depth, float)
    rel = conventions.c2w_gl_to_w2c_cv(c2w) @ pose @ conventions.GL_FROM_CV  # view -> render camera, OpenCV axes
    M, t = rel[:3, :3] @ K_inv, rel[:3, 3]
    x, y, z = (z_map * (m[0] * uu + m[1] * vv + m[2]) + tk for m, tk in zip(M, t))
    ok = (depth > 0) & (z > 0)
    inv_z = np.divide(1.0, z, out=np.zeros_like(z), where=ok)
    map_x = np.where(ok, fx * x * inv_z + cx, uu).astype(np.float32)
    map_y = np.where(ok, fy * y * inv_z + cy, vv).astype(np.float32)
    return cv2.remap(linear, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def motion_blur(linear: np.ndarray, depth: np.ndarray, K: np.ndarray, c2w_prev: np.ndarray | None,
                c2w: np.ndarray, c2w_next: np.ndarray | None, shutter: float, samples: int) -> np.ndarray:
    """(H, W, 3) linear image averaged over the exposure, during which the camera moves from shutter/2 of the way
    toward c2w_prev to shutter/2 toward c2w_next (only the available side at the ends of a video). Each sub-pose's
    view is the render warped through the depth (``_view_from``, sampled at the centres of ``samples`` equal time
    slices); pixels without depth stay unblurred."""
    lo = -shutter / 2 if c2w_prev is not None else 0.0
    hi = shutter / 2 if c2w_next is not None else 0.0
    if hi == lo:
        return linear
    c2w = np.asarray(c2w, float)
    acc = np.zeros_like(linear, dtype=np.float32)
    for a in lo + (np.arange(samples) + 0.5) / samples * (hi - lo):
        pose = _pose_toward(c2w, np.asarray(c2w_prev if a < 0 else c2w_next, float), abs(a))
        acc += _view_from(linear, depth, K, c2w, pose)
    return acc / samples


def second_field_pose(c2w_prev: np.ndarray | None, c2w: np.ndarray, c2w_next: np.ndarray | None) -> np.ndarray:
    """(4, 4) c2w_gl pose of an interlaced frame's second field, half a frame interval after ``c2w``: half-way
    to the next pose, or at the end of a video the motion from the previous one carried on (``c2w`` alone
    without neighbours)."""
    c2w = np.asarray(c2w, float)
    if c2w_next is not None:
        return _pose_toward(c2w, np.asarray(c2w_next, float), 0.5)
    if c2w_prev is not None:
        return _pose_toward(c2w, np.asarray(c2w_prev, float), -0.5)
    return c2w


def render_grid(width: int, height: int, cfg: DegradeConfig) -> tuple[int, int]:
    """(W, H) Blender renders for a delivered frame of ``width`` x ``height``: the same, or for an anamorphic
    camera 3 columns a delivered pixel and ``SENSOR_ROWS`` rows (see the module docstring)."""
    if not cfg.anamorphic:
        return width, height
    return 3 * width, SENSOR_ROWS * height


def render_pixel_aspect(cfg: DegradeConfig) -> tuple[int, int]:
    """Blender's (render.pixel_aspect_x, pixel_aspect_y) for ``render_grid``: (1, 1), or for an anamorphic camera
    its pixels' width to height, 1 / SENSOR_COLUMNS of a sensor pixel by 1 / SENSOR_ROWS: fy / fx of the render."""
    return (SENSOR_ROWS, SENSOR_COLUMNS) if cfg.anamorphic else (1, 1)


def delivered_intrinsics(K_render: np.ndarray, cfg: DegradeConfig) -> np.ndarray:
    """(3, 3) K of the delivered frames from the K of ``render_grid``'s render (OpenCV pixel centres): the same,
    or for an anamorphic camera the pixels (3 u + 1, SENSOR_ROWS v + (SENSOR_ROWS - 1) / 2) renamed (u, v),
    fx = 4/3 fy."""
    K = np.array(K_render, float)
    if cfg.anamorphic:
        K[0] = [K[0, 0] / 3, 0.0, (K[0, 2] - 1) / 3]
        K[1] = [0.0, K[1, 1] / SENSOR_ROWS, (K[1, 2] - (SENSOR_ROWS - 1) / 2) / SENSOR_ROWS]
    return K


def delivered_truth(render: np.ndarray, cfg: DegradeConfig) -> np.ndarray:
    """A truth image (depth, labels, instances: (H_r, W_r, ...)) of ``render_grid``'s render -> the same at the
    delivered pixels: exact samples on their rays, no interpolation."""
    return render[(SENSOR_ROWS - 1) // 2::SENSOR_ROWS, 1::3] if cfg.anamorphic else render


def sensor_intrinsics(K_render: np.ndarray) -> np.ndarray:
    """(3, 3) square-pixel K of an anamorphic camera's 4:3 sensor (``sensor_pixels``) from its render's K: sensor
    pixel (j, v) is centred on render pixel (4 j + 1.5, SENSOR_ROWS v + (SENSOR_ROWS - 1) / 2)."""
    K = np.array(K_render, float)
    K[0] = [K[0, 0] / SENSOR_COLUMNS, 0.0, (K[0, 2] - (SENSOR_COLUMNS - 1) / 2) / SENSOR_COLUMNS]
    K[1] = [0.0, K[1, 1] / SENSOR_ROWS, (K[1, 2] - (SENSOR_ROWS - 1) / 2) / SENSOR_ROWS]
    return K


def sensor_pixels(render: np.ndarray) -> np.ndarray:
    """An anamorphic render (SENSOR_ROWS H, 4 S, C) -> the 4:3 sensor's (H, S, C): each square sensor pixel the
    mean of the render over its area (a block of SENSOR_ROWS x 4 pixels)."""
    h, w = render.shape[0] // SENSOR_ROWS, render.shape[1] // SENSOR_COLUMNS
    return render.reshape(h, SENSOR_ROWS, w, SENSOR_COLUMNS, -1).mean(axis=(1, 3)).astype(np.float32)


# --- optics and sensor ---------------------------------------------------------------------------------------

def vignette(strength: float, width: int, height: int) -> np.ndarray:
    """float32 (H, W) light factor 1 - strength * (r / r_corner)^2 about the image centre."""
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = (uu - (width - 1) / 2) ** 2 + (vv - (height - 1) / 2) ** 2
    return 1 - strength * r2 / r2.max()


def _droplets(linear: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Adds n water drops on the lens: soft discs (radius 4-10 % of the short side) that show a blurred,
    inverted, wider view of their surroundings (a drop is a strong lens) at 80 % transmission."""
    h, w = linear.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    map_x, map_y, alpha = xx.copy(), yy.copy(), np.zeros((h, w), np.float32)
    radii = rng.uniform(0.04, 0.10, n) * min(h, w)
    for (cx, cy), r in zip(rng.uniform((0, 0), (w, h), (n, 2)), radii):
        a = np.clip((1 - np.hypot(xx - cx, yy - cy) / r) / 0.3, 0, 1)  # soft rim, 30 % of the radius
        mine = a > alpha
        map_x[mine], map_y[mine] = cx - 1.5 * (xx[mine] - cx), cy - 1.5 * (yy[mine] - cy)
        alpha = np.maximum(alpha, a)
    blurred = cv2.GaussianBlur(linear, (0, 0), 0.2 * float(radii.mean()))
    view = cv2.remap(blurred, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return linear * (1 - alpha[..., None]) + 0.8 * view * alpha[..., None]


def _particles(linear: np.ndarray, n: int, level: float, rng: np.random.Generator) -> np.ndarray:
    """Adds n lamp-lit floating specks: Gaussian dots (std 0.5-1.5 px) peaking at 2-8 x ``level`` (the frame's
    mean luminance: a particle in the beam near the lens outshines the walls, whatever the scene's light level)."""
    h, w = linear.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    specks = np.zeros((h, w), np.float32)
    for x, y, s, peak in zip(rng.uniform(0, w, n), rng.uniform(0, h, n), rng.uniform(0.5, 1.5, n),
                             rng.uniform(2, 8, n)):
        specks += peak * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * s * s))
    return linear + level * specks[..., None]


def metering_weights(cfg: DegradeConfig, width: int, height: int) -> np.ndarray | None:
    """float32 (H, W) auto-exposure weights of ``cfg.ae_centre_weight`` (None for the plain mean)."""
    w = cfg.ae_centre_weight
    if w == 0:
        return None
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = (uu - (width - 1) / 2) ** 2 + (vv - (height - 1) / 2) ** 2
    return (1 - w + w * np.exp(-r2 / r2.max() / (2 * 0.3 ** 2))).astype(np.float32)


def mean_luminance(linear: np.ndarray, valid: np.ndarray | None = None, weights: np.ndarray | None = None) -> float:
    """Mean linear luminance of (H, W, 3) ``linear`` over the (H, W) bool mask ``valid`` (all when None),
    weighted by (H, W) ``weights`` (equal when None)."""
    lum = linear @ LUMA
    if weights is not None:
        w = weights if valid is None else weights * valid
        return float((lum * w).sum() / w.sum()) if w.sum() > 0 else 0.0
    lum = lum if valid is None else lum[valid]
    return float(lum.mean()) if lum.size else 0.0


def _gain_for(mean: float, cfg: DegradeConfig) -> float:
    gain = cfg.ae_target / mean if mean > 0 else cfg.ae_max_gain
    return float(np.clip(gain, cfg.ae_min_gain, cfg.ae_max_gain))


def auto_gain(linear: np.ndarray, cfg: DegradeConfig, valid: np.ndarray | None = None) -> float:
    """Gain bringing the (centre-weighted) mean luminance of the valid pixels to cfg.ae_target, clipped to the
    gain range."""
    h, w = linear.shape[:2]
    return _gain_for(mean_luminance(linear, valid, metering_weights(cfg, w, h)), cfg)


def srgb8_to_linear(image: np.ndarray) -> np.ndarray:
    """uint8 sRGB -> float32 linear values (inverse of ``to_srgb8`` up to its rounding)."""
    x = np.asarray(image, np.float32) / 255
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def exposure_meter(image: np.ndarray, cfg: DegradeConfig) -> float:
    """What the camera's AGC reads off a uint8 (H, W, 3) sRGB frame off its sensor: its (centre-weighted) mean
    linear luminance. Clipped pixels read low, so a bright wall pulls the gain down only as far as the clip lets
    it see."""
    h, w = image.shape[:2]
    return mean_luminance(srgb8_to_linear(image), None, metering_weights(cfg, w, h))


def next_gain(gain: float, metered: float, cfg: DegradeConfig, fps: float) -> float:
    """The feedback AGC (``cfg.ae_lag_s`` > 0): the gain of the frame after one taken with ``gain`` that metered
    ``metered`` (``exposure_meter``) -> ``gain`` moved 1 - exp(-1 / (fps * ae_lag_s)) of the way, in log, toward
    the gain that would have met ``ae_target``, within the gain range."""
    wanted = _gain_for(metered / gain, cfg)
    step = 1 - math.exp(-1 / (fps * cfg.ae_lag_s))
    return float(np.clip(math.exp((1 - step) * math.log(gain) + step * math.log(wanted)),
                         cfg.ae_min_gain, cfg.ae_max_gain))


def sensor_noise(linear: np.ndarray, gain: float, cfg: DegradeConfig, rng: np.random.Generator) -> np.ndarray:
    """float32 linear value after gain: (Poisson(linear * full_well) + Normal(0, read_noise)) / full_well * gain,
    so its variance is (linear * full_well + read_noise^2) / full_well^2 * gain^2: worst in the dark."""
    electrons = np.clip(linear, 0, None).astype(np.float64) * cfg.full_well_e
    if cfg.shot_noise:
        electrons = rng.poisson(electrons).astype(np.float64)
    if cfg.read_noise_e > 0:
        electrons += rng.normal(0.0, cfg.read_noise_e, electrons.shape)
    return (electrons * (gain / cfg.full_well_e)).astype(np.float32)


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear values -> uint8 sRGB (clipped to [0, 1], IEC 61966-2-1 transfer function, rounded)."""
    x = np.clip(linear, 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.rint(srgb * 255).astype(np.uint8)


def apply_camera(linear_rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, c2w_prev: np.ndarray | None,
                 c2w: np.ndarray, c2w_next: np.ndarray | None, cfg: DegradeConfig, seed: int, frame_index: int,
                 maps: tuple[np.ndarray, np.ndarray] | None = None,
                 gain: float | None = None) -> tuple[np.ndarray, dict]:
    """One frame off the sensor: float32 (H, W, 3) linear render (``render_grid``'s) + (H, W) z-depth (metres,
    0 = none), K of that render, its c2w_gl pose and its neighbours' (None at the ends of a video) -> (uint8
    sRGB image: (H, W, 3), or the 4:3 sensor's (H_r / SENSOR_ROWS, W_r / 4, 3) for an anamorphic camera, before
    ``deliver``; {"gain", "flicker"}: the exposure gain (auto, fixed or the given ``gain`` of a feedback AGC)
    and the flicker multiplier applied). An anamorphic camera takes its sensor's pixels first and works on them
    from there (its depth the mean over each, ``sensor_intrinsics``). ``maps``: ``distortion_maps(K, cfg, W,
    H)`` of the grid the camera works on, computed once per video (None = no distortion)."""
    img = np.clip(np.asarray(linear_rgb, np.float32), 0, None)
    h, w = depth.shape
    if img.shape != (h, w, 3):
        raise ValueError(f"linear_rgb must be (H, W, 3) = ({h}, {w}, 3) like depth, got {img.shape}")
    if cfg.anamorphic:
        seen = sensor_pixels((depth > 0)[..., None].astype(np.float32))[..., 0] == 1
        depth = np.where(seen, sensor_pixels(np.asarray(depth, np.float32)[..., None])[..., 0], 0.0)
        img, K = sensor_pixels(img), sensor_intrinsics(K)
        h, w = depth.shape
    if cfg.motion_blur_shutter > 0:
        img = motion_blur(img, depth, K, c2w_prev, c2w, c2w_next, cfg.motion_blur_shutter, cfg.motion_blur_samples)
    fields = [img]
    if cfg.interlace:
        fields.append(_view_from(img, depth, K, c2w, second_field_pose(c2w_prev, c2w, c2w_next)))
    valid = None
    if maps is not None:
        fields = [cv2.remap(f, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                  for f in fields]
        valid = (maps[0] >= 0) & (maps[0] <= w - 1) & (maps[1] >= 0) & (maps[1] <= h - 1)
    img = fields[0]
    if cfg.interlace:
        img[1::2] = fields[1][1::2]
    if cfg.vignetting > 0:
        img = img * vignette(cfg.vignetting, w, h)[..., None]
    if cfg.droplets:
        img = _droplets(img, cfg.droplets, _rng(_DROPLETS, seed))
    if cfg.particles:
        img = _particles(img, cfg.particles, mean_luminance(img, valid), _rng(_PARTICLES, seed, frame_index))
    if gain is None:
        gain = auto_gain(img, cfg, valid) if cfg.auto_exposure else cfg.exposure_gain
    flicker = max(0.0, 1.0 + cfg.flicker * _rng(_FLICKER, seed, frame_index).standard_normal())
    out = sensor_noise(img, gain * flicker, cfg, _rng(_NOISE, seed, frame_index))
    return to_srgb8(out), {"gain": gain, "flicker": flicker}


# --- delivery ------------------------------------------------------------------------------------------------

def _chroma_bleed(srgb: np.ndarray, sigma: float) -> np.ndarray:
    """float32 (H, W, 3) sRGB in [0, 1] with its chroma (Cr, Cb of YCrCb) blurred horizontally, luma kept."""
    ycc = cv2.cvtColor(srgb, cv2.COLOR_RGB2YCrCb)
    kernel = cv2.getGaussianKernel(2 * math.ceil(3 * sigma) + 1, sigma)
    ycc[..., 1:] = cv2.sepFilter2D(ycc[..., 1:], -1, kernel, np.ones(1), borderType=cv2.BORDER_REFLECT)
    return cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB)


def deliver(image: np.ndarray, cfg: DegradeConfig, osd_lines: list[str] | None = None) -> np.ndarray:
    """What leaves the camera's cable: uint8 (H, W, 3) sRGB off the sensor (``apply_camera``) -> the delivered
    frame: the OSD's ``osd_lines`` burnt in (``synth.osd``; none when None or ``cfg.osd`` is off), chroma bleed,
    and an anamorphic picture stretched to 4/3 of its width (linear, pixel centres kept: delivered u sees sensor
    3 u / 4 - 1/8). Unchanged when none of these apply."""
    burn = osd_lines is not None and cfg.osd != "off"
    if not (burn or cfg.chroma_blur_px > 0 or cfg.anamorphic):
        return image
    img = np.asarray(image, np.float32) / 255
    if burn:
        img = osd.burn(img, osd_lines, cfg)
    if cfg.chroma_blur_px > 0:
        img = _chroma_bleed(img, cfg.chroma_blur_px)
    if cfg.anamorphic:
        h, w = img.shape[:2]
        img = cv2.resize(img, (round(w * STRETCH), h), interpolation=cv2.INTER_LINEAR)
    return np.rint(np.clip(img, 0, 1) * 255).astype(np.uint8)


def deliver_with_osd(image: np.ndarray, cfg: DegradeConfig, osd_lines: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """``deliver`` with the OSD -> (uint8 (H', W', 3) frame, (H', W') bool mask: exactly the pixels where it
    differs from the same frame delivered without the OSD)."""
    frame = deliver(image, cfg, osd_lines)
    return frame, (frame != deliver(image, cfg, None)).any(axis=2)
