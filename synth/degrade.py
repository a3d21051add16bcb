"""Camera realism: turns a clean render into what a real inspection camera delivers.

Input is Blender's linear scene-referred RGB (float32 (H, W, 3)) with its z-depth (float32 (H, W), metres,
0 = no surface). Conventions are those of ``cipher_addon.core.base.conventions`` (c2w_gl poses, OpenCV K).
Pure numpy + cv2; never imports bpy.

Per frame, in physical order (``apply_camera``): motion blur from the camera's own motion, lens distortion,
vignetting, lens droplets and floating particles, exposure (auto gain and flicker), sensor noise, then
clipping, the sRGB transfer function and 8-bit quantisation. Every random draw comes from a generator seeded
by (stream, seed, frame_index), so any frame is reproducible on its own; droplets use the seed alone, so they
stay put over a video.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import cv2
import numpy as np

from ..cipher_addon.core.base import conventions
from ..cipher_addon.core.base.errors import ConfigError

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
"""Rec. 709 luminance weights of linear RGB."""

_DROPLETS, _PARTICLES, _FLICKER, _NOISE = range(4)
"""RNG stream tags; they come first in the seed so streams never collide (numpy pads seeds with zeros)."""

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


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

    def to_dict(self) -> dict:
        """Field name -> value (JSON-ready)."""
        return dataclasses.asdict(self)

    @property
    def dist_coeffs(self) -> np.ndarray:
        """(5,) OpenCV distortion vector (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], float)


PRESETS = {
    # A perfect camera that still auto-exposes (so renders of any light level come out viewable).
    "clean": DegradeConfig(flicker=0.0, read_noise_e=0.0, shot_noise=False, vignetting=0.0,
                           motion_blur_shutter=0.0, k1=0.0, k2=0.0, particles=0, video_bitrate_kbps=8000.0),
    # A consumer inspection camera: small sensor (~4000 e- full well, ~3 e- read noise, so the dark, high-gain
    # frames of a culvert are visibly grainy), mild barrel distortion of a wide lens, lamp hotspot + lens
    # vignetting, half-frame shutter, a few specks in the lamp beam, and ~1.5 Mbit/s at our small resolutions.
    "realistic": DegradeConfig(),
    # An old CCTV sewer crawler: tiny noisy sensor at high gain, hunting AGC, strong fisheye-like barrel
    # distortion, dark corners, long shutter (smeared motion), water on the dome and a murky beam, and heavy
    # compression -- what archived sewer survey footage looks like.
    "harsh": DegradeConfig(flicker=0.08, full_well_e=1500.0, read_noise_e=6.0, vignetting=0.55,
                           motion_blur_shutter=0.9, motion_blur_samples=12, k1=-0.22, k2=0.05, droplets=3,
                           particles=12, video_bitrate_kbps=400.0),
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


def motion_blur(linear: np.ndarray, depth: np.ndarray, K: np.ndarray, c2w_prev: np.ndarray | None,
                c2w: np.ndarray, c2w_next: np.ndarray | None, shutter: float, samples: int) -> np.ndarray:
    """(H, W, 3) linear image averaged over the exposure, during which the camera moves from shutter/2 of the way
    toward c2w_prev to shutter/2 toward c2w_next (only the available side at the ends of a video). Each sub-pose's
    view is the render warped through the depth (sampled at the centres of ``samples`` equal time slices);
    pixels without depth stay unblurred."""
    lo = -shutter / 2 if c2w_prev is not None else 0.0
    hi = shutter / 2 if c2w_next is not None else 0.0
    if hi == lo:
        return linear
    c2w = np.asarray(c2w, float)
    (fx, fy), (cx, cy) = np.diag(K)[:2], K[:2, 2]
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    valid = depth > 0
    # Pixel (u, v) of a sub-pose's view sees about the point at the render's depth there, depth * Kinv (u, v, 1)
    # in the sub-pose's camera; in the render camera that is depth * M (u, v, 1) + t with M = R Kinv: three
    # planes in (u, v).
    K_inv = np.linalg.inv(np.asarray(K, float)[:3, :3])
    z_map = np.asarray(depth, float)
    w2c_cv = conventions.c2w_gl_to_w2c_cv(c2w)
    acc = np.zeros_like(linear, dtype=np.float32)
    for a in lo + (np.arange(samples) + 0.5) / samples * (hi - lo):
        pose = _pose_toward(c2w, np.asarray(c2w_prev if a < 0 else c2w_next, float), abs(a))
        rel = w2c_cv @ pose @ conventions.GL_FROM_CV  # sub-pose camera -> render camera, OpenCV axes
        M, t = rel[:3, :3] @ K_inv, rel[:3, 3]
        x, y, z = (z_map * (m[0] * uu + m[1] * vv + m[2]) + tk for m, tk in zip(M, t))
        ok = valid & (z > 0)
        inv_z = np.divide(1.0, z, out=np.zeros_like(z), where=ok)
        map_x = np.where(ok, fx * x * inv_z + cx, uu).astype(np.float32)
        map_y = np.where(ok, fy * y * inv_z + cy, vv).astype(np.float32)
        acc += cv2.remap(linear, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return acc / samples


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


def mean_luminance(linear: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean linear luminance of (H, W, 3) ``linear`` over the (H, W) bool mask ``valid`` (all when None)."""
    lum = linear @ LUMA if valid is None else (linear @ LUMA)[valid]
    return float(lum.mean()) if lum.size else 0.0


def auto_gain(linear: np.ndarray, cfg: DegradeConfig, valid: np.ndarray | None = None) -> float:
    """Gain bringing the mean luminance of the valid pixels to cfg.ae_target, clipped to the gain range."""
    mean = mean_luminance(linear, valid)
    gain = cfg.ae_target / mean if mean > 0 else cfg.ae_max_gain
    return float(np.clip(gain, cfg.ae_min_gain, cfg.ae_max_gain))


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
                 maps: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, dict]:
    """One delivered frame: float32 (H, W, 3) linear render + (H, W) z-depth (metres, 0 = none), its c2w_gl pose
    and its neighbours' (None at the ends of a video) -> (uint8 (H, W, 3) sRGB image, {"gain", "flicker"}: the
    exposure gain (auto or fixed) and the flicker multiplier applied). ``maps``: ``distortion_maps(K, cfg, W, H)``,
    computed once per video (None = no distortion)."""
    img = np.clip(np.asarray(linear_rgb, np.float32), 0, None)
    h, w = depth.shape
    if img.shape != (h, w, 3):
        raise ValueError(f"linear_rgb must be (H, W, 3) = ({h}, {w}, 3) like depth, got {img.shape}")
    if cfg.motion_blur_shutter > 0:
        img = motion_blur(img, depth, K, c2w_prev, c2w, c2w_next, cfg.motion_blur_shutter, cfg.motion_blur_samples)
    valid = None
    if maps is not None:
        img = cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        valid = (maps[0] >= 0) & (maps[0] <= w - 1) & (maps[1] >= 0) & (maps[1] <= h - 1)
    if cfg.vignetting > 0:
        img = img * vignette(cfg.vignetting, w, h)[..., None]
    if cfg.droplets:
        img = _droplets(img, cfg.droplets, _rng(_DROPLETS, seed))
    if cfg.particles:
        img = _particles(img, cfg.particles, mean_luminance(img, valid), _rng(_PARTICLES, seed, frame_index))
    gain = auto_gain(img, cfg, valid) if cfg.auto_exposure else cfg.exposure_gain
    flicker = max(0.0, 1.0 + cfg.flicker * _rng(_FLICKER, seed, frame_index).standard_normal())
    out = sensor_noise(img, gain * flicker, cfg, _rng(_NOISE, seed, frame_index))
    return to_srgb8(out), {"gain": gain, "flicker": flicker}
