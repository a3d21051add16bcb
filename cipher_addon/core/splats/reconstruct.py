"""Two unposed frames -> explicit 3D Gaussians and two cameras (CIPHER's built-in two-view method).

Steps (``reconstruct``):
1. Intrinsics: given, or estimated from the matches (``two_view.estimate_focal``); forward motion leaves the
   focal length undetermined, and then a default field of view is used and the result says so.
2. Relative pose: SIFT matches, essential matrix by MAGSAC++, Gauss-Newton on the Sampson distances.
3. Dense depth for both frames: a cylinder fitted to the sparse points (or, when the scene is no pipe, a
   fronto-parallel plane) starts a coarse-to-fine sweep along the rays (``dense``); pixels must pass ZNCC,
   distinctiveness, texture, parallax and the two-view geometric check.
4. The pipe is fitted again to the verified pixels of both views (many more points than the sparse matches, on
   more of the walls, and with normals): a cylinder or a box culvert, whichever fits closer. In a pipe, pixels
   without a verified depth take its depth corrected by the verified pixels nearby (confidence 0); a box side
   without verified pixels on it is only a bound, and gets none. One Gaussian per pixel with a depth, in both
   views; where both views hold a point, a verified pixel beats an unverified one, then the view that sees it
   closer (the finer footprint) keeps it. Colour from the pixel, opacity from the confidence, scales from the
   pixel's footprint on the local surface (thin along its normal), rotation from the normal.
5. Optional refinement of colours, opacities and positions against the two frames with the renderer.

The world is the reconstruction frame of ``conventions`` (camera A at the origin, baseline 1).
"""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry import dense, two_view
from ..base.conventions import intrinsics as make_K
from ..base.conventions import intrinsics_params, recon_w2c_cv, scale_intrinsics, w2c_cv_to_c2w_gl
from ..base.errors import ConfigError, InputError
from ..base.optional import blas_single_threaded
from ..io.cameras import FORMAT_VERSION as CAMERAS_FORMAT_VERSION
from ..io.cameras import intrinsics_json
from ..io.gaussians import SH_C0, Gaussians, quaternions_from_matrices
from ..base.progress import Progress, notify
from ..geometry.two_view import ReconstructionError

DEFAULT_FOV_DEG = 80.0
"""Horizontal field of view assumed when the focal length can be neither given nor estimated."""
OPACITY_BASE = 0.6
"""Opacity of a Gaussian of confidence 0; confidence 1 gives 0.95."""
POSE_WARNING_DEG = 5.0
"""``two_view.pose_uncertainty``'s direction RMS from which a reconstruction is flagged: on generated culverts
(520 pairs, realistic camera) three in four such pairs were more than 10 degrees off, against 2 % under 2."""
FOCAL_BASIN_MAX = 1.5
"""``estimate_focal``'s basin above which the estimate is not trusted (measured on generated culverts: tilts
1.27-1.35 with errors of 0.1-2 %, a pan 1.01 with 15 %; forward motion 1.58-8 with errors of 27 % and more)."""


@dataclass
class ReconstructConfig:
    intrinsics: tuple[float, float, float, float] | None = None
    """fx, fy, cx, cy in pixels of the frames as given (pixel-centre convention); None: estimated from the
    matches (by cipher run on a dataset: the dataset's own)"""
    pixel_aspect: float = 1.0
    """fx / fy of the frames' pixels, used when the focal length is estimated (given intrinsics carry their own):
    4:3 video delivered stretched to 16:9 has 4/3"""
    max_size: int = 640
    """frames whose longer side is larger are reconstructed at this longer side (the intrinsics scaled to match;
    the paper ran 256x144 and 512x288): a 1080p pair gives about 0.2 M Gaussians instead of 2 M; 0 = as given"""
    max_features: int = 4000
    """SIFT features per frame"""
    pose_threshold_px: float = 1.0
    """MAGSAC++ inlier threshold"""
    min_inliers: int = 30
    """fewer matches agreeing with one motion is a failure"""
    min_median_parallax_deg: float = 0.2
    """the sparse points' median parallax below this means the camera only turned: no depth"""
    refine_steps: int = 5
    """optimisation steps of colours, opacities and positions against the two frames (0: none)"""
    refine_scale: float = 0.5
    """refinement renders the frames at this fraction of their size (the colours and opacities it fits vary
    slowly; a quarter of the pixels makes a step about four times cheaper)"""
    refine_lr: float = 0.003
    """Adam learning rate of the colours (opacities x5, positions x0.05 in baseline units)"""
    splat_sigma: float = 0.6
    """Gaussian standard deviation across the surface, in pixel footprints"""
    thickness: float = 0.1
    """standard deviation along the normal, as a fraction of the one across"""
    complete: bool = True
    """in a pipe, give pixels without a verified depth the pipe's depth (fitted to the verified pixels),
    corrected by the verified pixels nearby (their confidence stays 0); no completion when the scene is no pipe"""
    complete_sigma: float = 0.06
    """reach of that correction, as a fraction of the image size"""
    backend_timeout: float = 7200.0
    """seconds an external --backend command (cipher reconstruct) may run before it is stopped and the
    reconstruction fails (0: no limit)"""
    dense: dense.DenseConfig = field(default_factory=dense.DenseConfig)

    def validate(self) -> None:
        if self.intrinsics is not None and (len(self.intrinsics) != 4 or min(self.intrinsics[:2]) <= 0):
            raise ConfigError(f"intrinsics must be fx,fy,cx,cy with positive focal lengths, got {self.intrinsics}")
        if self.refine_steps < 0:
            raise ConfigError(f"refine_steps must be >= 0, got {self.refine_steps}")
        if not 0.1 <= self.refine_scale <= 1:
            raise ConfigError(f"refine_scale must be in [0.1, 1], got {self.refine_scale}")
        if self.max_features < 100:
            raise ConfigError(f"max_features must be at least 100, got {self.max_features}")
        if not 0.25 <= self.pixel_aspect <= 4:
            raise ConfigError(f"pixel_aspect must be in [0.25, 4], got {self.pixel_aspect}")
        if self.max_size and self.max_size < 64:
            raise ConfigError(f"max_size must be 0 (as given) or at least 64 pixels, got {self.max_size}")
        if not self.backend_timeout >= 0:
            raise ConfigError(f"backend_timeout must be >= 0 seconds (0: no limit), got {self.backend_timeout}")


def pose_warning(direction_rms_deg: float, halves_deg: float = 0.0) -> str | None:
    """The warning for a reconstruction whose direction of travel the matches leave uncertain (its RMS over
    resampled matches, degrees, from ``POSE_WARNING_DEG``; or the change that three in four of the halves' robust
    fits make, ``two_view.halves_disagreement``, from ``two_view.HALVES_WARNING_DEG``), or None."""
    if halves_deg >= two_view.HALVES_WARNING_DEG:
        return (f"the two frames leave the direction of travel uncertain (three in four robust fits of halves of the "
                f"matches turn it by {halves_deg:.1f} degrees or more; the 4 such pairs of 48 generated crawler runs "
                "were all 10 or more degrees off): the depth may be wrong; frames with more travel between them are "
                "safer")
    if direction_rms_deg < POSE_WARNING_DEG:
        return None
    return (f"the two frames leave the direction of travel uncertain (+-{direction_rms_deg:.1f} degrees from the "
            "matches; three in four such pairs of generated culverts were more than 10 degrees off): the depth may "
            "be wrong; frames with more travel between them are safer")


@dataclass
class ReconstructionInfo:
    """The numbers of a reconstruction worth reporting (``to_json``: its part of ``reconstruction.json``)."""
    matches: int
    """feature matches between the two frames"""
    inliers: int
    """matches that agree with the relative pose"""
    sparse_points: int
    """triangulated inliers with enough parallax for a depth"""
    sampson_median_px: float
    """median Sampson distance of the inliers to the refined pose, pixels"""
    pose_rms_rotation_deg: float
    """how well the matches fix the relative rotation: RMS change over resampled matches, degrees"""
    pose_rms_direction_deg: float
    """the same for the direction of travel (``pose_warning`` from ``POSE_WARNING_DEG``)"""
    two_view_model: str | None
    """COLMAP's model selection on the matches (``two_view.two_view_model``, inliers within 6 times the median
    Sampson distance, at least the pose threshold): CALIBRATED for a general motion; one of
    ``two_view.HOMOGRAPHY_MODELS`` is warned about; None when pycolmap is not installed (said in ``warnings``)"""
    prior: str
    """the shape the dense search started from: cylinder, box or plane"""
    verified_fraction: tuple[float, float] = (0.0, 0.0)
    """per view, the fraction of pixels whose depth passed every check"""
    gaussians: int = 0
    """how many Gaussians the two views gave"""
    timings_s: dict[str, float] = field(default_factory=dict)
    """seconds per step (match, pose, dense, gaussians, refine; pose_checks: the pose's uncertainty and model
    checks, run beside dense and gaussians)"""
    focal_estimate: float | None = None
    """the focal length estimated from the matches, pixels (None: intrinsics given)"""
    focal_basin: float | None = None
    """the width of the estimate's cost minimum (above ``FOCAL_BASIN_MAX`` it is not trusted)"""
    pipe: dict | None = None
    """the culvert fitted to the verified pixels (or the sparse points): ``Pipe.describe`` in world coordinates and
    ``fitted_to``; None when no pipe fits"""
    refine_loss: list[float] | None = None
    """the refinement's loss per step (None: no refinement)"""
    ignored_fraction: float | None = None
    """the fraction of the frames' pixels ignored as overlay (None: no mask)"""
    working_size: tuple[int, int] | None = None
    """(width, height) the frames were reconstructed at when larger than ``max_size`` (None: as given)"""
    fundamental_preference: float | None = None
    """``two_view.fundamental_preference`` of the matches and the pose: above ``two_view.WRONG_INTRINSICS_GRIC`` a
    general two-view geometry explains them clearly better, and the intrinsics are warned about (None: no
    fundamental matrix fitted)"""
    pose_halves_direction_deg: float = 0.0
    """the change of the direction of travel, degrees, that three in four robust fits of halves of all matches make
    (``two_view.halves_disagreement``; ``pose_warning`` from ``two_view.HALVES_WARNING_DEG``)"""

    @property
    def direction_warning(self) -> str | None:
        """``pose_warning`` of this pose: why the direction of travel may be wrong, or None."""
        return pose_warning(self.pose_rms_direction_deg, self.pose_halves_direction_deg)

    @property
    def warnings(self) -> list[str]:
        """What may be wrong with this reconstruction, one sentence each."""
        found = [self.direction_warning]
        if self.two_view_model is None:
            found.append("COLMAP's model selection could not check the matches (pycolmap is not installed): a flat "
                         "scene or a turn without travel would go unnoticed")
        elif self.two_view_model in two_view.HOMOGRAPHY_MODELS:
            found.append(f"a homography explains the matches about as well as a camera motion with depth "
                         f"(COLMAP's model selection: {self.two_view_model}): a flat scene, a turn without travel "
                         "or too little parallax, where the pose can land in a wrong solution; the depth may be "
                         "wrong")
        elif (self.fundamental_preference or 0.0) > two_view.WRONG_INTRINSICS_GRIC:
            found.append("the matches fit a general two-view geometry clearly better than a camera motion with these "
                         f"intrinsics (GRIC difference {self.fundamental_preference:.0f}): the focal length is likely "
                         "wrong, and the pose and the depth with it; give the camera's true intrinsics (--intrinsics)")
        return [w for w in found if w]

    def pipe_axis(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(point (3,), unit direction (3,)) of the fitted pipe's axis in world coordinates, or None."""
        if self.pipe is None:
            return None
        d = np.asarray(self.pipe["axis_direction"], float)
        return np.asarray(self.pipe["axis_point"], float), d / np.linalg.norm(d)

    def to_json(self) -> dict:
        focal = {} if self.focal_estimate is None else {"focal_estimate": self.focal_estimate,
                                                        "focal_basin": self.focal_basin}
        return {**focal, "matches": self.matches, "inliers": self.inliers, "sparse_points": self.sparse_points,
                "sampson_median_px": self.sampson_median_px,
                "pose_rms_deg": {"rotation": self.pose_rms_rotation_deg,
                                 "translation_direction": self.pose_rms_direction_deg},
                "pose_halves_direction_deg": self.pose_halves_direction_deg,
                "two_view_model": self.two_view_model, "fundamental_preference": self.fundamental_preference,
                "warnings": self.warnings, "prior": self.prior, **({} if self.pipe is None else {"pipe": self.pipe}),
                "verified_fraction": list(self.verified_fraction), "gaussians": self.gaussians,
                **({} if self.refine_loss is None else {"refine_loss": self.refine_loss}),
                **({} if self.ignored_fraction is None else {"ignored_fraction": self.ignored_fraction}),
                **({} if self.working_size is None else {"working_size": list(self.working_size)}),
                "timings_s": self.timings_s}


@dataclass
class Reconstruction:
    """The result. ``K`` (3, 3); ``w2c`` (2, 4, 4) OpenCV world-to-camera of A and B; ``depth``, ``confidence``
    (2, H, W) z-depth (baseline units, 0 = none) and [0, 1], confidence 0 where the depth was not verified
    (completed from the pipe, see ``ReconstructConfig.complete``); ``intrinsics_source`` 'given' or 'estimated' or
    'default'; ``origins`` the (N,) view (0 = A, 1 = B) and (N, 2) integer pixel (u, v) each Gaussian came from
    (None when not known: another backend made them)."""
    gaussians: Gaussians
    K: np.ndarray
    w2c: np.ndarray
    depth: np.ndarray
    confidence: np.ndarray
    intrinsics_source: str
    info: ReconstructionInfo
    origins: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def c2w_gl(self) -> np.ndarray:
        """(2, 4, 4) camera-to-world, Blender/OpenGL axes."""
        return np.stack([w2c_cv_to_c2w_gl(m) for m in self.w2c])

    def cameras_json(self, names: tuple[str, str]) -> dict:
        """``cameras.json``: the dataset's ``transforms.json`` convention (nerfstudio), frame A then B."""
        h, w = self.depth.shape[1:]
        return {"format_version": CAMERAS_FORMAT_VERSION, "camera_model": "PINHOLE", **intrinsics_json(self.K, w, h),
                "intrinsics_source": self.intrinsics_source,
                "scale_note": "two-view reconstruction: defined up to scale; the unit of length is the distance "
                              "between the two cameras",
                "frames": [{"file_path": n, "transform_matrix": m.tolist()} for n, m in zip(names, self.c2w_gl)]}


def as_rgb(image) -> np.ndarray:
    """A path or an (H, W, 3) uint8 RGB array -> (H, W, 3) uint8 RGB, checked."""
    if not isinstance(image, np.ndarray):
        data = cv2.imread(str(image), cv2.IMREAD_COLOR)
        if data is None:
            raise InputError(f"cannot read image {image} (missing, or not an image)")
        image = data[..., ::-1]
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(f"an image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    if min(image.shape[:2]) < 32:
        raise InputError(f"image of {image.shape[1]}x{image.shape[0]} pixels is too small to reconstruct")
    return np.ascontiguousarray(image)


def working_size(rgb: list[np.ndarray], intrinsics, max_size: int, *maps):
    """Two (H, W, 3) frames at the working size (``ReconstructConfig.max_size``; area-averaged), their
    intrinsics (fx, fy, cx, cy or None) scaled to match, and any further per-frame maps (2 x (H, W, ...) float
    arrays, bilinear; bool masks, nearest) resized alike -> (rgb, intrinsics, *maps); unchanged when they fit."""
    h, w = rgb[0].shape[:2]
    if not max_size or max(h, w) <= max_size:
        return (rgb, intrinsics, *maps)
    s = max_size / max(h, w)
    size = (max(1, round(w * s)), max(1, round(h * s)))

    def fit(image):
        if image is None:
            return None
        if image.dtype == bool:
            return cv2.resize(image.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        return cv2.resize(image, size, interpolation=cv2.INTER_AREA if image.dtype == np.uint8 else cv2.INTER_LINEAR)

    if intrinsics is not None:
        K = scale_intrinsics(make_K(*intrinsics), size[0] / w, size[1] / h)
        intrinsics = intrinsics_params(K)
    resized = [None if m is None else (fit(m) if isinstance(m, np.ndarray) else tuple(fit(x) for x in m))
               for m in maps]
    return ([fit(im) for im in rgb], intrinsics, *resized)


def reconstruct(image_a, image_b, config: ReconstructConfig | None = None, progress: Progress | None = None,
                features: tuple[np.ndarray, np.ndarray] | None = None,
                ignore: np.ndarray | None = None) -> Reconstruction:
    """Reconstruct two frames (paths or (H, W, 3) uint8 RGB arrays of one size) into Gaussians (the module
    docstring's steps).

    ``features``: optional per-pixel (H, W, F) feature maps of both frames, carried into the Gaussians.
    ``ignore``: optional (H, W) bool, True on pixels that show no scene in either frame (a burnt-in overlay): no
    match, no depth (``dense.without_ignored``) and no Gaussian comes from them.
    Raises ``ReconstructionError`` when the frames cannot be reconstructed (the message says why), ``Cancelled``
    when ``progress`` returns False. numpy's BLAS runs single-threaded within (``base.optional.blas_single_threaded``):
    the steps deal their work to two Python threads themselves."""
    with blas_single_threaded():
        return _reconstruct(image_a, image_b, config, progress, features, ignore)


def _reconstruct(image_a, image_b, config, progress, features, ignore) -> Reconstruction:
    cfg = config or ReconstructConfig()
    cfg.validate()
    rgb = [as_rgb(image_a), as_rgb(image_b)]
    if rgb[0].shape != rgb[1].shape:
        raise InputError(f"the two frames differ in size: {rgb[0].shape[:2]} and {rgb[1].shape[:2]}")
    h, w = rgb[0].shape[:2]
    if ignore is not None and ignore.shape != (h, w):
        raise InputError(f"the mask of pixels to ignore is {ignore.shape[1]}x{ignore.shape[0]}, the frames {w}x{h}")
    given = (w, h)
    rgb, intrinsics, features, ignore = working_size(rgb, cfg.intrinsics, cfg.max_size, features, ignore)
    h, w = rgb[0].shape[:2]
    grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in rgb]
    timings = {}
    clock = time.perf_counter()

    notify(progress, "match", 0, 1)
    pa, pb = two_view.match_features(*grey, max_features=cfg.max_features, ignore=ignore)
    if len(pa) < cfg.min_inliers:
        raise ReconstructionError(f"only {len(pa)} feature matches between the frames (need {cfg.min_inliers}); "
                                  "are they too dark, too far apart, or of different places?")
    if np.median(np.linalg.norm(pa - pb, axis=1)) < 0.5:
        raise ReconstructionError("the two frames are (nearly) the same picture: the camera did not move")
    K, source, focal = _intrinsics(pa, pb, intrinsics, w, h, cfg.pixel_aspect)
    timings["match"] = time.perf_counter() - clock
    notify(progress, "match", 1, 1)

    clock = time.perf_counter()
    pose = _pose(pa, pb, K, cfg)
    timings["pose"] = time.perf_counter() - clock
    with ThreadPoolExecutor(1) as beside:                                # see _pose_checks
        checks = beside.submit(_pose_checks, pa, pb, K, pose, cfg, (w, h))
        depth, conf, verified, keep, g, (pipe, prior, refit) = _depth_and_gaussians(rgb, grey, K, pose, cfg, progress,
                                                                                    features, ignore, timings)
        (rms, model, preference), timings["pose_checks"] = checks.result()
    info = ReconstructionInfo(
        matches=len(pa), inliers=len(pose.points_a), sparse_points=len(pose.sparse),
        sampson_median_px=pose.sampson_median_px, pose_rms_rotation_deg=rms[0], pose_rms_direction_deg=rms[1],
        pose_halves_direction_deg=two_view.halves_disagreement(pose.halves, pose.t),
        two_view_model=model, fundamental_preference=preference, prior=prior,
        verified_fraction=tuple(float(v.mean()) for v in verified), gaussians=len(g), timings_s=timings,
        focal_estimate=focal[0], focal_basin=focal[1],
        ignored_fraction=None if ignore is None else float(ignore.mean()),
        working_size=None if (w, h) == given else (w, h),
        pipe=None if pipe is None else {**pipe.describe(np.linalg.inv(pose.w2c[0])[:3, :3]),   # camera A -> world
                                        "fitted_to": "verified pixels" if refit else "sparse matches"})
    if cfg.refine_steps:
        clock = time.perf_counter()
        info.refine_loss = refine(g, rgb, K, pose.w2c, cfg, progress)
        timings["refine"] = time.perf_counter() - clock
    origins = (np.repeat([0, 1], [int(k.sum()) for k in keep]),
               np.concatenate([np.stack(np.nonzero(k)[::-1], 1) for k in keep]))
    return Reconstruction(g, K, pose.w2c, np.stack(depth), np.stack(conf), source, info, origins)


def _depth_and_gaussians(rgb, grey, K, pose: _Pose, cfg: ReconstructConfig, progress, features, ignore, timings):
    """Steps 3 to 5, timed into ``timings`` -> (2 x (H, W) depth, confidence, verified and kept pixels, the
    Gaussians, (the pipe or None, the shape the sweep started from, whether the pipe was fitted to the verified
    pixels))."""
    clock = time.perf_counter()
    notify(progress, "dense", 0, 1)
    depth, conf, priors, pipe = _dense_depth(grey, K, pose, cfg)
    if ignore is not None:
        depth, conf = dense.without_ignored(depth, conf, ignore, K, pose.rel, cfg.dense.window // 2)
    notify(progress, "dense", 1, 1)
    timings["dense"] = time.perf_counter() - clock
    if not any((d > 0).sum() >= 100 for d in depth):
        raise ReconstructionError("no pixel's depth could be verified in both frames (too dark, textureless, or "
                                  "too little parallax)")

    clock = time.perf_counter()
    notify(progress, "gaussians", 0, 1)
    verified = [d > 0 for d in depth]
    prior = pipe.shape if pipe else "plane"
    depth, pipe, refit = _completed(depth, K, pose, pipe, priors, cfg)
    keep = _finer_view(depth, verified, K, pose.rel)
    if ignore is not None:
        keep = [k & ~ignore for k in keep]
    g = gaussians_from_views(rgb, depth, conf, keep, K, pose.w2c, cfg, features)
    timings["gaussians"] = time.perf_counter() - clock
    notify(progress, "gaussians", 1, 1)
    return depth, conf, verified, keep, g, (pipe, prior, refit)


def _intrinsics(pa, pb, intrinsics, w: int, h: int, pixel_aspect: float):
    """Step 1 -> (K (3, 3), 'given' / 'estimated' / 'default', (focal estimate px, its basin) or (None, None));
    an estimated or default K has fy = fx / ``pixel_aspect``."""
    if intrinsics is not None:
        return make_K(*intrinsics), "given", (None, None)
    f, basin = two_view.estimate_focal(pa, pb, w, h, pixel_aspect=pixel_aspect)
    estimate = (f, basin)
    if basin > FOCAL_BASIN_MAX:
        f, source = w / 2 / np.tan(np.radians(DEFAULT_FOV_DEG) / 2), "default"
    else:
        source = "estimated"
    return make_K(f, f / pixel_aspect, w / 2 - 0.5, h / 2 - 0.5), source, estimate


@dataclass
class _Pose:
    """Step 2's result: the refined relative pose of B (``R`` (3, 3), unit ``t`` (3,)), its inlier matches
    ``points_a``/``points_b`` (M, 2), the ``sparse`` points (P, 3, camera A) with a usable depth and their
    ``sparse_pixels`` (P, 2) in A, the inliers' median Sampson distance (px) and the robust fits (R, t) of halves
    of all matches (``two_view.RelativePose.halves``)."""
    R: np.ndarray
    t: np.ndarray
    points_a: np.ndarray
    points_b: np.ndarray
    sparse: np.ndarray
    sparse_pixels: np.ndarray
    sampson_median_px: float
    halves: tuple

    @property
    def rel(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(R, t) of B seen from A, (R, t) of A seen from B]."""
        return [(self.R, self.t), (self.R.T, -self.R.T @ self.t)]

    @property
    def w2c(self) -> np.ndarray:
        """(2, 4, 4) OpenCV world-to-camera matrices of A and B in the reconstruction frame."""
        return np.stack(recon_w2c_cv(self.R, self.t))


def _pose(pa, pb, K, cfg: ReconstructConfig) -> _Pose:
    """Step 2: essential matrix, Gauss-Newton refinement (the robust fits of the matches' halves agree on it where
    they fit all matches better: ``two_view.consensus_pose``), triangulation; ``ReconstructionError`` for a turn
    without travel."""
    pose = two_view.consensus_pose(pa, pb, K, cfg.pose_threshold_px, cfg.min_inliers)
    R, t = pose.R, pose.t
    X, par, reproj, front = two_view.triangulate(pose.points_a, pose.points_b, K, R, t)
    good = front & (reproj < 2 * cfg.pose_threshold_px)
    if good.sum() < cfg.min_inliers or np.median(par[good]) < cfg.min_median_parallax_deg:
        raise ReconstructionError(
            f"the camera barely moved between the frames (median parallax {np.median(par):.2f} deg): a turn "
            "without travel gives no depth; choose frames further apart")
    placed = good & (par > cfg.dense.min_parallax_deg)                   # sparse points with a usable depth
    sampson = float(np.median(two_view.sampson_px(pose.points_a, pose.points_b, K, R, t)))
    return _Pose(R, t, pose.points_a, pose.points_b, X[placed], pose.points_a[placed], sampson, pose.halves)


def _pose_checks(pa, pb, K, pose: _Pose, cfg: ReconstructConfig, size: tuple[int, int]):
    """Step 2's checks of the pose, which nothing after it needs: its RMS uncertainty (rotation, direction of
    travel) in degrees (``two_view.pose_uncertainty``, its halves starting from the consensus pose's robust fits of
    halves too), COLMAP's model selection on the (M, 2) matches ``pa``,
    ``pb`` (``two_view.two_view_model``) and how much better a fundamental matrix fits them
    (``two_view.fundamental_preference``) -> ((rotation, direction), model, preference, seconds). ``reconstruct`` runs them in a
    thread beside the dense depth: their Gauss-Newton steps hold the GIL in small numpy calls where the sweep's
    large ones leave a core free. The same values as run before it."""
    clock = time.perf_counter()
    rms = two_view.pose_uncertainty(pose.points_a, pose.points_b, K, pose.R, pose.t, cfg.pose_threshold_px,
                                    starts=pose.halves)
    model = two_view.two_view_model(pa, pb, K, *size, max(cfg.pose_threshold_px, 6 * pose.sampson_median_px))
    return (rms, model, two_view.fundamental_preference(pa, pb, K, pose.R, pose.t)), time.perf_counter() - clock


def _dense_depth(grey, K, pose: _Pose, cfg: ReconstructConfig):
    """Step 3: both views' verified depth, swept along the rays from a culvert (or plane) fitted to the sparse
    points -> (2 x (H, W) depth, 2 x (H, W) confidence, 2 x (H, W) starting depths, the fitted pipe or None)."""
    shape = grey[0].shape
    rel = pose.rel
    priors, pipe = _priors(pose.sparse, K, pose.R, pose.t, shape)
    log_range = _log_range(pose.sparse, pose.sparse_pixels, priors[0])
    swept = _per_view(lambda i: dense.depth_by_sweep(grey[i], grey[1 - i], K, *rel[i], priors[i], log_range,
                                                     cfg.dense))
    depth, conf = dense.verified_depth([s[0] for s in swept], [s[1] for s in swept], K, rel, cfg.dense)
    return depth, conf, priors, pipe


def _completed(depth, K, pose: _Pose, pipe, priors, cfg: ReconstructConfig):
    """Step 4: the pipe fitted again to the verified pixels and, in a pipe, the pixels without a verified depth
    given its depth corrected by the verified ones nearby -> (2 x (H, W) depth, the pipe or None, whether the
    refit replaced the sparse fit)."""
    h, w = depth[0].shape
    refit = _pipe_from_depth(depth, K, pose.R, pose.t, [pipe.direction] if pipe else [])
    if refit is not None:
        pipe, priors = refit, _pipe_priors(refit, K, pose.R, pose.t, (h, w))
    if cfg.complete and pipe is not None:
        depth = _per_view(lambda i: complete_with_prior(depth[i], priors[i], cfg.complete_sigma * max(h, w)))
    return depth, pipe, refit is not None


def _per_view(view_work) -> list:
    """[view_work(0), view_work(1)], the two views in two threads (OpenCV and numpy release the GIL)."""
    with ThreadPoolExecutor(2) as pool:
        return list(pool.map(view_work, (0, 1)))


def _priors(points, K, R, t, shape):
    """Starting depth maps of both views: a cylinder fitted to the sparse points where one fits, else a plane at
    the median depth (box culverts start from the cylinder too: the sweep searches around its start)."""
    pipe = _fit_culvert(points, [-R.T @ t, np.array([0.0, 0.0, 1.0])])
    if pipe is not None:
        return _pipe_priors(pipe, K, R, t, shape, np.median(points[:, 2])), pipe
    z = float(np.median(points[:, 2]))
    z_b = float(np.median((points @ R.T + t)[:, 2]))
    return [np.full(shape, z, np.float32), np.full(shape, z_b, np.float32)], None


def _fit_culvert(points, hints, normals=None):
    """The cylinder (``dense.fit_pipe``) or, given the points' normals, the box (``dense.fit_box``) that fits
    (M, 3) points closer, if either fits (half of them within 10 % of its size, median residual at most 10 %);
    else None."""
    with ThreadPoolExecutor(1) as pool:                                  # the box beside the cylinder
        box = None if normals is None else pool.submit(dense.fit_box, points, normals, hints[0])
        fits = [dense.fit_pipe(points, hints)] + ([] if box is None else [box.result()])
    fits = [f for f in fits if f is not None and f.inliers >= 0.5 and f.residual <= 0.1]
    return min(fits, key=lambda f: f.residual) if fits else None


def _pipe_priors(pipe, K, R, t, shape, fallback: float = 1.0) -> list[np.ndarray]:
    """The pipe's depth in both views, capped at 4x its 99th percentile (where rays run along the axis)."""
    def prior(view):
        p = (pipe if view == 0 else pipe.moved(R, t)).depth(K, shape)
        far = np.percentile(p[p > 0], 99) if (p > 0).any() else fallback
        return np.where(p > 0, np.minimum(p, 4 * far), 4 * far).astype(np.float32)
    return _per_view(prior)


def _pipe_from_depth(depth, K, R, t, hints, max_points: int = 3000, normal_step: int = 3):
    """The pipe fitted to the verified pixels of both views (depth maps > 0; view B's points carried into camera
    A's frame) with normals from differences ``normal_step`` pixels apart (where they exist), a seeded sample of
    at most ``max_points``; None when too few or none fits."""
    def view_points(i):
        d = depth[i]
        X = dense.pixel_rays(K, d.shape) * d[..., None]
        n, sel = _surface_normals(X, d > 0, normal_step)
        X, n = X[sel], n[sel]
        return (X, n) if i == 0 else ((X - t) @ R, n @ R)                 # X_a = R^T (X_b - t)

    parts = _per_view(view_points)
    pts, nrm = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    if len(pts) < 200:
        return None
    keep = np.random.default_rng(0).choice(len(pts), min(max_points, len(pts)), replace=False)
    return _fit_culvert(pts[keep], [-R.T @ t, *hints, np.array([0.0, 0.0, 1.0])], nrm[keep])


def _log_range(points, pixels, prior) -> tuple[float, float]:
    """Log-depth offsets around the prior that the sparse points need, widened."""
    uv = np.clip(np.rint(pixels).astype(int), 0, [prior.shape[1] - 1, prior.shape[0] - 1])
    ratio = np.log(points[:, 2] / prior[uv[:, 1], uv[:, 0]])
    return float(min(np.percentile(ratio, 1) - 0.3, -0.3)), float(max(np.percentile(ratio, 99) + 0.3, 0.3))


def _finer_view(depth, verified, K, rel) -> list[np.ndarray]:
    """Per view, (H, W) bool: keep this pixel's Gaussian. A pixel (depth > 0) whose point the other view also
    holds (its depth there agrees within 5 %) is dropped when the other view's pixel is verified and this one is
    not, or both are alike and the other view sees the point closer (finer footprint; ties go to A)."""
    def kept(i):
        h, w = depth[i].shape
        z, u, v = dense.project_depth(depth[i], K, *rel[i])
        u, v = np.rint(u), np.rint(v)
        inside = (depth[i] > 0) & (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        ui, vi = np.where(inside, u, 0).astype(int), np.where(inside, v, 0).astype(int)
        other = np.where(inside, depth[1 - i][vi, ui], 0.0)
        same = inside & (other > 0) & (np.abs(other - z) < 0.05 * z)
        other_verified = verified[1 - i][vi, ui]
        closer = (z < depth[i]) if i == 0 else (z <= depth[i])
        better = (other_verified & ~verified[i]) | ((other_verified == verified[i]) & closer)
        return (depth[i] > 0) & ~(same & better)

    return _per_view(kept)


def complete_with_prior(depth: np.ndarray, prior: np.ndarray, sigma_px: float,
                        max_depth_ratio: float = 1.5) -> np.ndarray:
    """(H, W) depth: verified depths (> 0) kept, the others the prior corrected by the verified pixels' log ratio
    to it, smoothly interpolated (normalised Gaussian convolution of ``sigma_px``; the median ratio far from any
    verified pixel), up to ``max_depth_ratio`` times the farthest verified depth (0 beyond: the far end of a
    culvert, where two views say nothing)."""
    valid = depth > 0
    ratio = np.where(valid, np.log(np.maximum(depth, 1e-12) / prior), 0.0).astype(np.float32)
    weight = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), sigma_px)
    spread = cv2.GaussianBlur(ratio, (0, 0), sigma_px)
    median = float(np.median(ratio[valid])) if valid.any() else 0.0
    blend = np.clip(weight / 0.05, 0, 1)                               # trust the interpolation where data is near
    fill = blend * spread / np.maximum(weight, 1e-6) + (1 - blend) * median
    completed = prior * np.exp(fill)
    reach = max_depth_ratio * np.percentile(depth[valid], 99) if valid.any() else 0.0
    return np.where(valid, depth, np.where(completed <= reach, completed, 0.0)).astype(np.float32)


def gaussians_from_views(rgb, depth, conf, keep, K, w2c, cfg: ReconstructConfig, features=None) -> Gaussians:
    """One Gaussian per kept pixel of both views. ``rgb`` 2 x (H, W, 3) uint8; ``depth``, ``conf``, ``keep``
    2 x (H, W); ``w2c`` (2, 4, 4) OpenCV; ``features`` None or 2 x (H, W, F)."""
    def view(i):
        d = depth[i]
        rays = dense.pixel_rays(K, d.shape)
        pts = rays * d[..., None]                                        # camera frame
        normal, ok = _surface_normals(pts, d > 0)
        sel = keep[i]
        points, ray = pts[sel], rays[sel]
        ray = ray / dense.norm_last(ray)[:, None]
        # The surface normal; the viewing ray where a neighbour is missing or lies across a depth edge.
        n = np.where(ok[sel][:, None], normal[sel], -(points / np.maximum(dense.norm_last(points), 1e-12)[:, None]))
        n = np.where(dense.dot_last(n, ray)[:, None] > 0, -n, n)        # facing the camera
        cos = np.clip(-dense.dot_last(n, ray), 0.2, 1.0)
        towards = -ray
        slope = towards - dense.dot_last(towards, n)[:, None] * n       # across the surface, towards the camera
        fallback = dense.cross_last(n, np.array([1.0, 0, 0]))
        slope = np.where(dense.norm_last(slope)[:, None] > 1e-6, slope, fallback)
        slope /= dense.norm_last(slope)[:, None]
        side = dense.cross_last(n, slope)
        footprint = d[sel] / K[0, 0] * cfg.splat_sigma
        c2w = np.linalg.inv(w2c[i])
        basis = np.stack([slope @ c2w[:3, :3].T, side @ c2w[:3, :3].T, n @ c2w[:3, :3].T], axis=2)   # to world
        return dict(
            means=points @ c2w[:3, :3].T + c2w[:3, 3],
            scales=np.column_stack([footprint / cos, footprint, footprint * cfg.thickness]),
            rotations=quaternions_from_matrices(basis),
            opacities=OPACITY_BASE + (0.95 - OPACITY_BASE) * conf[i][sel],
            colour=rgb[i][sel] / 255.0,
            features=None if features is None else features[i][sel])

    parts = _per_view(view)
    cat = lambda k: np.concatenate([p[k] for p in parts]).astype(np.float32)  # noqa: E731
    return Gaussians(means=cat("means"), scales=cat("scales"), rotations=cat("rotations"),
                     opacities=cat("opacities"), sh=((cat("colour") - 0.5) / SH_C0)[:, None, :],
                     features=None if features is None else cat("features"))


def _surface_normals(points: np.ndarray, valid: np.ndarray, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) points -> ((H, W, 3) unit normals from central differences of neighbours ``step`` pixels away,
    (H, W) bool where they exist: both neighbours valid each way, no depth edge in between)."""
    k = step
    du = np.zeros_like(points)
    dv = np.zeros_like(points)
    du[:, k:-k] = points[:, 2 * k:] - points[:, :-2 * k]
    dv[k:-k] = points[2 * k:] - points[:-2 * k]
    ok = np.zeros_like(valid)
    ok[k:-k, k:-k] = valid[k:-k, 2 * k:] & valid[k:-k, :-2 * k] & valid[2 * k:, k:-k] & valid[:-2 * k, k:-k]
    z = points[..., 2]
    span = np.maximum(dense.norm_last(du), dense.norm_last(dv))
    ok &= span < 0.2 * k * np.maximum(z, 1e-9)                           # no depth edge in between
    n = dense.cross_last(du, dv)
    norm = dense.norm_last(n)[..., None]
    ok &= norm[..., 0] > 1e-12
    return n / np.maximum(norm, 1e-12), ok


class _Adam:
    """Adam (Kingma and Ba; torch.optim.Adam's defaults and arithmetic: betas 0.9, 0.999, eps 1e-8, bias
    corrected) on a list of tensors, each with its own learning rate. Written out because constructing
    torch.optim.Adam imports torch._dynamo and sympy: 1.75 s of CPU time (5 s wall on the loaded 2-core machine),
as much as the refinement's budget."""

    def __init__(self, params, lrs, betas=(0.9, 0.999), eps=1e-8):
        import torch

        self.params, self.lrs, self.betas, self.eps, self.steps = params, lrs, betas, eps, 0
        self.moments = [(torch.zeros_like(p), torch.zeros_like(p)) for p in params]

    def step(self, grads) -> None:
        """One update from ``grads`` (one tensor per parameter), in place."""
        import torch

        (b1, b2), self.steps = self.betas, self.steps + 1
        correction1, correction2_sqrt = 1 - b1 ** self.steps, math.sqrt(1 - b2 ** self.steps)
        with torch.no_grad():
            for p, g, lr, (m, v) in zip(self.params, grads, self.lrs, self.moments):
                m.lerp_(g, 1 - b1)
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
                p.addcdiv_(m, (v.sqrt() / correction2_sqrt).add_(self.eps), value=-lr / correction1)


def refine(g: Gaussians, rgb, K, w2c, cfg: ReconstructConfig, progress: Progress | None = None) -> list[float]:
    """Adam on colours, opacities and positions against both frames (rendered at ``cfg.refine_scale`` of their
    size), in place -> loss per step (mean L1 on RGB over the pixels the Gaussians cover, summed over the views).
    The two views are rendered and differentiated in two threads, torch single-threaded
    (``base.optional.torch_single_threaded``)."""
    import torch

    from ..base.optional import torch_single_threaded
    from .render import render

    f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    means = f(g.means).requires_grad_()
    colour = f(g.colours).requires_grad_()
    logit = torch.logit(f(g.opacities).clamp(1e-4, 1 - 1e-4)).requires_grad_()
    scales, rots = f(g.scales), f(g.rotations)
    h, w = (int(round(n * cfg.refine_scale)) for n in rgb[0].shape[:2])
    targets = [f(cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) / 255.0) for im in rgb]
    K = scale_intrinsics(K, w / rgb[0].shape[1], h / rgb[0].shape[0])
    params = [colour, logit, means]
    adam = _Adam(params, [cfg.refine_lr, 5 * cfg.refine_lr, 0.05 * cfg.refine_lr])

    def view_loss(view):
        """(this view's loss, its gradients of ``params``)."""
        out = render(means, scales, rots, torch.sigmoid(logit), colour.clamp(0, 1), K, w2c[view], w, h, workers=1)
        covered = (out["alpha"].detach() > 0.5).float()[..., None]       # holes cannot be fixed by colour
        loss = ((out["rgb"] - targets[view]).abs() * covered).sum() / (2 * 3 * covered.sum().clamp_min(1))
        return loss.detach(), torch.autograd.grad(loss, params)

    losses = []
    with torch_single_threaded(), ThreadPoolExecutor(2) as pool:
        for step in range(cfg.refine_steps):
            notify(progress, "refine", step, cfg.refine_steps)
            (loss_a, grads_a), (loss_b, grads_b) = pool.map(view_loss, (0, 1))
            adam.step([a + b for a, b in zip(grads_a, grads_b)])
            losses.append(float(loss_a + loss_b))
    notify(progress, "refine", cfg.refine_steps, cfg.refine_steps)
    with torch.no_grad():
        g.means = means.numpy().astype(np.float32)
        g.sh = ((colour.clamp(0, 1).numpy() - 0.5) / SH_C0)[:, None, :].astype(np.float32)
        g.opacities = torch.sigmoid(logit).numpy().astype(np.float32)
    return losses
