"""Informative pair selection (paper section 2.1): pick two frames of an unposed video with the most viewpoint
diversity that still match reliably. Pure OpenCV + numpy; never imports bpy or torch.

Definitions (all measured on the analysis images: frames scaled to ``analysis_width`` and contrast-normalised
with CLAHE; lengths as fractions of the analysis image diagonal, so thresholds do not depend on resolution):
- matches: descriptor matches (Hamming for ORB, L2 for SIFT) passing Lowe's ratio test and a mutual
  cross-check, without static-overlay matches (those that stay put while the scene moves);
- F: mean optical-flow magnitude of the matched keypoints of frame a tracked into frame b by pyramidal
  Lucas-Kanade (started at their matched positions, forward-backward checked), or the mean dense DIS flow;
- inliers: matches consistent with one rigid motion (fundamental matrix, MAGSAC); forward motion in a pipe
  moves near and far points very differently, so no single 2D transform can judge reliability;
- beta (the baseline): median displacement of the inliers;
- theta: rotation angle of the partial affine transform (``estimateAffinePartial2D``, RANSAC) between the
  inliers, degrees;
- parallax: how far the inliers' motion departs from a homography, relative to their noise. A pure rotation
  moves every point by one homography whatever its depth, so a pair without parallax cannot be triangulated
  and loses.
- travel: the inliers' motion left over by the best pure turn of the camera (its intrinsics when known,
  otherwise the best focal length). A homography can also zoom, which takes up most of the motion of travel
  along a pipe: on noisy crawler footage, pairs that travelled measure hardly more parallax than turns of the
  camera head (0.0037-0.0055 against 0.0036-0.0041), and the turns pass. A turn of the camera cannot zoom.
- score = beta' + (1 - theta / T_angle), over the pairs with F >= T_flow, T_baseline <= beta <=
  alpha * T_baseline, theta <= T_angle, parallax >= T_parallax, travel >= T_travel and enough inliers.
  beta' = beta / (alpha * T_baseline) is the baseline relative to the largest allowed one, so that both terms
  run over [0, 1] and neither swamps the other (the paper leaves beta's scale open).
Choices the paper leaves open are documented at each field of ``SelectionConfig``.
"""
from __future__ import annotations

import dataclasses
import os
import random
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, ClassVar, Iterator, TypeVar

import cv2
import numpy as np

from ..base.conventions import intrinsics as make_K
from ..base.conventions import scale_intrinsics
from ..base.errors import CipherError, ConfigError, InputError
from ..base.optional import blas_single_threaded
from ..io.frames import FrameSource
from ..io.interlace import MODES as interlace_modes
from ..io.interlace import Interlace, checked_frames
from ..geometry.matching import NORMS, detect_features, exact_descriptors, mutual_matches
from ..geometry.two_view import ReconstructionError
from ..base.progress import Progress, notify

METHODS = ("cipher", "random", "first-last", "q1-q3")
T = TypeVar("T")


@dataclass
class SelectionConfig:
    """Parameters of pair selection; every field has a default and is written to the result."""
    method: str = "cipher"
    """cipher (the informative pair), or a baseline: random (seeded), first-last, q1-q3 (the usable frames
    at the first and third quartile)."""
    features: str = "orb"
    """orb (binary, Hamming) or sift (float, L2)."""
    flow: str = "lk"
    """lk: pyramidal Lucas-Kanade on the matched keypoints; dis: dense DIS flow over the image."""
    analysis_width: int = 320
    """Frames are analysed at this width (aspect kept); features at full HD add cost, not information."""
    clahe_clip: float = 2.0
    """CLAHE clip limit for contrast normalisation (0 = off): culvert frames are dark and low-contrast."""
    max_features: int = 600
    """Features kept per frame (the strongest); matching cost grows with its square."""
    min_features: int = 300
    """Detector thresholds are lowered, frame by frame, until this many features are found (or a floor)."""
    ratio: float = 0.8
    """Lowe's ratio test on the two nearest descriptors."""
    min_inliers: int = 25
    """Pairs with fewer RANSAC inliers do not match reliably and are rejected."""
    t_flow: float = 0.01
    """T_flow: smallest mean flow, fraction of the diagonal (below, the camera barely moved)."""
    t_baseline: float = 0.02
    """T_baseline: smallest baseline beta, fraction of the diagonal."""
    alpha: float = 6.0
    """alpha: the largest baseline is alpha * T_baseline = 0.12. Measured on rendered 1.5 m culverts (80 deg
    field of view, 256x144): beta is about 0.03 for a 15 cm forward move and 0.055 for 30 cm, and features stop
    matching beyond about 40 cm; 0.12 lets pans (larger image motion for the same overlap) through while a
    forward move never gets near the 1 m at which the near walls zoom 2x."""
    t_angle: float = 20.0
    """T_angle: largest in-plane rotation theta, degrees."""
    t_parallax: float = 0.0035
    """Smallest parallax (median homography transfer error, fraction of the diagonal), and ..."""
    t_parallax_ratio: float = 2.0
    """... smallest parallax relative to the keypoint noise (``_parallax``): below either the pair is (close
    to) a pure rotation, which cannot be triangulated. Measured on rendered 1.5 m culverts at 256x144: pure
    rotations reach at most 0.0033 and 3.7, forward moves of 10-35 cm have medians of 0.0033 and 2.3 and reach
    0.007 and 10. Auto thresholds never lower them."""
    t_travel: float = 0.006
    """Smallest travel: median distance (fraction of the diagonal) between the inliers in b and where the best
    pure turn of the camera puts them (``_turn_residual``); below, the pair is (close to) a turn without travel.
    Measured at 256x144 (diagonal 294 px): the turns of the camera head during the stops of generated cctv
    crawler runs (9 scenes) and a realistic-camera pan without travel reach at most 0.0042 (1.23 px; 1.14 px with
    the focal length fitted), and pass the parallax test; this is about 1.4 times that. Pairs of those runs that
    travelled 12-36 cm give 0.0095 and more with the true intrinsics, except a few of 6-14 cm (0.005-0.0067)
    whose reconstructions put the direction of travel 12-54 degrees off. With the focal length fitted (no
    intrinsics given) a turn can take up more of the motion: the test is stricter. Auto thresholds never lower
    it."""
    thresholds: str = "auto"
    """fixed: use the thresholds above; auto: use them, and when no pair passes derive them from the video's
    own statistics (reported in the result) instead of failing."""
    window: int = 40
    """Candidate pairs join frames at most this many candidate frames apart, at offsets growing by
    ``offset_growth`` (1, 2, 3, 4, 5, 6, 8, 11, 14, ...): cost linear in video length, fine steps where
    baselines are small."""
    offset_growth: float = 1.3
    """Second frames are tried at offsets growing by this factor (1 = every offset)."""
    patience: int = 2
    """From each frame, pairs with later frames are tried until this many in a row fail to match."""
    max_candidates: int = 100
    """Longer videos are strided: every ceil(usable frames / max_candidates)-th usable frame is a candidate."""
    overlay_std: float = 2.0
    """Pixels on an edge of the video's mean image whose grey level varies less than this over the video (std,
    0-255) are a static overlay."""
    overlay_relative_std: float = 0.5
    """... and so are pixels whose std is below this fraction of the frame's median std, that sit on an edge of
    the mean image and on an edge in at least ``overlay_edge_persistence`` of the frames: burnt-in text that
    compression and interlacing make flicker (on the real CCTV clips its std is 11-19, the scene's 47)."""
    overlay_edge_persistence: float = 0.9
    """Fraction of the frames in which a pixel must lie on an edge (Canny, within 1 px) to count as overlay by
    ``overlay_relative_std``."""
    seed: int = 0
    """Seed of the random baseline."""
    interlace: str = "auto"
    """auto: frames of interlaced video (combing where the first frames move, ``io.interlace``) are rebuilt from
    their top field, for the selection and the reconstruction; on: always; off: frames as decoded."""

    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"method": METHODS, "features": ("orb", "sift"),
                                                     "flow": ("lk", "dis"), "thresholds": ("fixed", "auto"),
                                                     "interlace": interlace_modes}
    """The allowed values of the fields that take a name."""

    def validate(self) -> None:
        for name, allowed in self.CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"select.{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        positive = ("analysis_width", "max_features", "min_features", "min_inliers", "window", "patience", "max_candidates",
                    "t_angle", "alpha", "ratio")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"select.{name} must be positive, got {getattr(self, name)!r}")
        if not 0 < self.ratio <= 1:
            raise ConfigError(f"select.ratio must be in (0, 1], got {self.ratio}")
        if self.alpha < 1:
            raise ConfigError(f"select.alpha must be at least 1, got {self.alpha}")


@dataclass
class Candidate:
    """Measurements of one candidate pair (a < b); ``rejected`` names the first failed condition."""
    a: int
    b: int
    static: int = 0
    """Matches dropped because they stayed put while the scene moved (burnt-in overlays)."""
    matches: int = 0
    inliers: int = 0
    beta: float | None = None
    theta: float | None = None
    flow: float | None = None
    """Measured only for pairs within the baseline and rotation bounds (None: not needed)."""
    parallax: float | None = None
    parallax_ratio: float | None = None
    travel: float | None = None
    score: float | None = None
    rejected: str | None = None
    _pending: tuple | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if not f.name.startswith("_")}


@dataclass
class Selection:
    """The chosen pair (0-based frame indices; None when the pairs that passed could not be reconstructed, see
    ``refused``) and everything that led to it."""
    pair: tuple[int, int] | None
    method: str
    score: float | None
    times: tuple[float | None, float | None]
    frame_count: int
    thresholds: dict
    thresholds_mode: str
    config: dict
    candidates: list[Candidate] = field(default_factory=list)
    skipped: dict[int, str] = field(default_factory=dict)
    stride: int = 1
    tried: list[dict] = field(default_factory=list)
    """pairs ranked above the chosen one that were tried and failed: {"pair", "reason"} each"""
    refused: str | None = None
    """why no pair was chosen after all (every candidate tried failed)"""
    interlace: Interlace | None = None
    """what the input's combing said and whether its frames were rebuilt from one field (the frames of the pair
    are read from ``source_of``)"""
    overlay: np.ndarray | None = field(default=None, repr=False, compare=False)
    """(h, w) bool at the analysis size, True on the burnt-in overlay found (text that stays put while the scene
    moves), or None when there is none; ``overlay_at`` scales it to the frames"""

    def overlay_at(self, width: int, height: int) -> np.ndarray | None:
        """The overlay as an (height, width) bool mask of the frames, or None."""
        return None if self.overlay is None else resized_mask(self.overlay, width, height)

    def source_of(self, source: FrameSource) -> FrameSource:
        """``source`` (opened as the selection's input was) as the selection read it: rebuilt from one field when
        it was found interlaced."""
        field_kept = None if self.interlace is None else self.interlace.field
        return source if field_kept == source.field else dataclasses.replace(source, field=field_kept)

    def ranked(self, limit: int) -> list[Candidate]:
        """At most ``limit`` of the pairs that passed, best first (the first is ``select_pair``'s choice)."""
        scored = [c for c in self.candidates if c.score is not None]
        return sorted(scored, key=lambda c: (c.score, c.inliers), reverse=True)[:limit]

    def to_json(self) -> dict:
        """The selection's JSON (also a settings file: its ``selection`` section holds the settings)."""
        outcome = {**({"tried": self.tried} if self.tried else {}),
                   **({"refused": self.refused} if self.refused else {})}
        return {"pair": None if self.pair is None else list(self.pair), **outcome, "method": self.method, "score": self.score, "times_s": list(self.times),
                "frame_count": self.frame_count, "thresholds": self.thresholds,
                "thresholds_mode": self.thresholds_mode, "selection": self.config,
                **({} if self.interlace is None else {"interlace": self.interlace.to_json()}),
                "skipped_frames": {str(k): v for k, v in self.skipped.items()}, "candidate_stride": self.stride,
                "candidates": [c.to_dict() for c in self.candidates]}


def resized_mask(mask: np.ndarray, width: int, height: int) -> np.ndarray:
    """An (h, w) bool mask as (height, width) bool (nearest pixel)."""
    return cv2.resize(mask.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST) > 0


class NoPairReconstructed(CipherError):
    """None of the pairs tried could be reconstructed; ``tried`` lists them: {"pair", "reason"} each."""

    def __init__(self, message: str, tried: list[dict]):
        super().__init__(message)
        self.tried = tried


def first_reconstructed(pairs, attempt: Callable[[tuple[int, int]], T]) -> tuple[tuple[int, int], T, list[dict]]:
    """The first of ``pairs`` ((a, b) each, best first: ``Selection.ranked``) for which ``attempt(pair)`` does not
    raise ``ReconstructionError`` -> (that pair, what ``attempt`` returned, the pairs tried before it: {"pair",
    "reason"} each). ``NoPairReconstructed`` listing them when none does. ``cipher run`` and the add-on's
    Reconstruct both try the next-best pairs through it."""
    tried = []
    for a, b in pairs:
        try:
            return (a, b), attempt((a, b)), tried
        except ReconstructionError as e:
            tried.append({"pair": [a, b], "reason": str(e)})
    raise NoPairReconstructed("no pair that passed could be reconstructed: " + "; ".join(
        f"frames {t['pair'][0]} and {t['pair'][1]}: {t['reason']}" for t in tried), tried)


# ------------------------------------------------------------------------------------------------ frames
@dataclass
class _Frame:
    index: int
    grey: np.ndarray          # CLAHE analysis image, uint8
    points: np.ndarray        # (N, 2) float32 keypoint positions
    descriptors: np.ndarray   # (N, D)
    exact: tuple | None       # ``matching.exact_descriptors`` (found once: the frame is matched several times)


def _quality(grey_raw: np.ndarray) -> tuple[str | None, float]:
    """(reason to skip or None, sharpness = variance of the Laplacian) of an analysis-size raw grey frame."""
    size = grey_raw.size
    if np.count_nonzero(grey_raw >= 12) < 0.01 * size:
        return "black", 0.0
    if np.count_nonzero(grey_raw >= 250) > 0.6 * size:
        return "over-exposed", 0.0
    if cv2.meanStdDev(grey_raw)[1][0, 0] < 2.0:
        return "textureless", 0.0
    return None, float(cv2.meanStdDev(cv2.Laplacian(grey_raw, cv2.CV_16S))[1][0, 0] ** 2)


class _Detector:
    """ORB or SIFT whose threshold is lowered until enough features are found (``matching.detect_features``)."""

    def __init__(self, cfg: SelectionConfig):
        self.cfg = cfg

    def __call__(self, grey: np.ndarray, mask: np.ndarray | None):
        cfg = self.cfg
        return detect_features(grey, mask, cfg.features, cfg.max_features, cfg.min_features)


TEXT_LINE_JOIN = 0.1
"""Still overlay pixels closer than this fraction of the frame's width along a row are one line of text."""
TEXT_LINE_GROW = 2.2
"""A line of text (a still region at least twice as wide as high) is masked as its bounding box widened by this
many times its height on each side: the characters that change (a distance counter, a clock) are not still,
but sit in the line of those that are. On a generated 130-frame CCTV run (synth's cctv preset) the mask
covers 100 % of the true OSD pixels and 11 % of the others (the still pixels alone, dilated: 91 % and 6 %), and
no Gaussian of a reconstruction comes from the OSD (0 of 33k; 845 of 37k did)."""
_NEAR = np.ones((3, 3), np.uint8)


def _static_mask(raw_greys: list[np.ndarray], cfg: SelectionConfig) -> np.ndarray | None:
    """uint8 detection mask (0 where a static overlay sits: pixels that stay put on an edge while the scene moves,
    by ``overlay_std`` or ``overlay_relative_std``, and each line of text they form as its box, see
    ``TEXT_LINE_GROW``), or None when there is none."""
    if len(raw_greys) < 3:
        return None
    stack = np.stack(raw_greys).astype(np.float32)
    std = stack.std(axis=0)
    edges = cv2.Canny(stack.mean(axis=0).astype(np.uint8), 40, 120)
    persistence = np.mean([cv2.dilate(cv2.Canny(g, 40, 120), _NEAR) > 0 for g in raw_greys], axis=0)
    overlay = (std < cfg.overlay_std) & (cv2.dilate(edges, np.ones((5, 5), np.uint8)) > 0)
    steady = ((std < cfg.overlay_relative_std * np.median(std)) & (cv2.dilate(edges, _NEAR) > 0)
              & (persistence >= cfg.overlay_edge_persistence))    # counts only where it forms lines of text
    inner = overlay | steady        # a still frame border is overlay, but no line of text
    inner[:3], inner[-3:], inner[:, :3], inner[:, -3:] = False, False, False, False
    join = np.ones((3, max(3, int(round(TEXT_LINE_JOIN * overlay.shape[1])) | 1)), np.uint8)
    lines = cv2.morphologyEx(inner.astype(np.uint8), cv2.MORPH_CLOSE, join)
    count, _, stats, _ = cv2.connectedComponentsWithStats(lines, connectivity=8)
    for x, y, w, h, _ in stats[1:count]:
        if w >= 2 * h and h >= 3:
            grow = int(round(TEXT_LINE_GROW * h))
            overlay[max(0, y - 1):y + h + 1, max(0, x - grow):x + w + grow] = True
    if overlay.mean() < 1e-3:
        return None
    overlay = cv2.dilate(overlay.astype(np.uint8), _NEAR).astype(bool)
    return np.where(overlay, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------------ pairs
def _match(fa: _Frame, fb: _Frame, cfg: SelectionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-tested, mutually best matches -> ((M, 2) points in a, (M, 2) points in b)."""
    ia, ib = mutual_matches(fa.descriptors, fb.descriptors, NORMS[cfg.features], cfg.ratio, (fa.exact, fb.exact))
    return fa.points[ia], fb.points[ib]


def _measure(fa: _Frame, fb: _Frame, cfg: SelectionConfig, diag: float, K: np.ndarray | None) -> Candidate:
    """Matches, inliers, beta and theta of a pair; flow, parallax and travel (with the analysis images' (3, 3)
    ``K``, or None: unknown) wait for ``_complete`` (only pairs that pass the cheap tests need them)."""
    c = Candidate(fa.index, fb.index)
    pa, pb = _match(fa, fb, cfg)
    if len(pa):
        # Static-overlay matches: still while the scene moves.
        moved = np.linalg.norm(pb - pa, axis=1)
        if np.median(moved) > 0.01 * diag:
            still = moved < 0.002 * diag
            pa, pb = pa[~still], pb[~still]
            c.static = int(still.sum())
    c.matches = len(pa)
    if c.matches < max(cfg.min_inliers, 8):
        c.rejected = "too few matches"
        return c
    # Reliability: matches consistent with one rigid motion (epipolar geometry), whatever the depths.
    F, inl = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 0.004 * diag, 0.99, 200)
    c.inliers = 0 if inl is None else int(inl.sum())
    if c.inliers < cfg.min_inliers or F is None or F.shape != (3, 3):
        c.inliers = min(c.inliers, cfg.min_inliers - 1)
        c.rejected = "too few inliers"
        return c
    pa, pb = pa[inl.ravel() > 0], pb[inl.ravel() > 0]
    A, _ = cv2.estimateAffinePartial2D(pa, pb, method=cv2.RANSAC, ransacReprojThreshold=0.01 * diag)
    c.theta = 0.0 if A is None else float(abs(np.degrees(np.arctan2(A[1, 0], A[0, 0]))))
    c.beta = float(np.median(np.linalg.norm(pb - pa, axis=1)) / diag)
    c._pending = (fa, fb, pa, pb, F, cfg, diag, K)
    return c


def _complete(c: Candidate) -> None:
    """Measure the flow and parallax of a candidate that ``_measure`` left pending."""
    if c.flow is None and c._pending is not None:
        fa, fb, pa, pb, F, cfg, diag, K = c._pending
        c.flow = _flow(fa, fb, pa, pb, cfg) / diag
        c.parallax, c.parallax_ratio = _parallax(pa, pb, F, diag)


def _travel(c: Candidate) -> float:
    """The travel of a candidate that ``_measure`` left pending (measured once, when first asked)."""
    if c.travel is None:
        fa, fb, pa, pb, F, cfg, diag, K = c._pending
        c.travel = _turn_residual(pa, pb, K, fa.grey.shape) / diag
    return c.travel


def _parallax(pa: np.ndarray, pb: np.ndarray, F: np.ndarray, diag: float) -> tuple[float, float]:
    """How much the inliers' motion departs from a homography -> (median homography transfer error as a
    fraction of the diagonal, that error relative to the median distance to the epipolar lines). A pure
    rotation (or a plane) moves every point by one homography whatever its depth, so both stay at the noise
    level; depth-dependent motion from a real baseline raises them."""
    H, _ = cv2.findHomography(pa, pb, cv2.LMEDS)
    if H is None:
        return float("inf"), float("inf")
    transfer = np.linalg.norm(cv2.perspectiveTransform(pa.reshape(-1, 1, 2).astype(np.float64), H)[:, 0] - pb, axis=1)
    lines = cv2.computeCorrespondEpilines(pa.reshape(-1, 1, 2), 1, F).reshape(-1, 3)
    epipolar = np.abs(np.sum(lines[:, :2] * pb, axis=1) + lines[:, 2]) / np.linalg.norm(lines[:, :2], axis=1)
    return float(np.median(transfer) / diag), float(np.median(transfer) / max(np.median(epipolar), 1e-3))


TURN_SAMPLES = 64
"""Random pairs of inliers from which ``_turn_residual`` fits its turns (a turn is fixed by two rays)."""
TURN_JUDGED = 64
"""At most this many of the inliers (evenly spread over them) judge the sampled turns; all judge the refit."""
TURN_FOCALS = np.geomspace(0.3, 3.0, 15)
"""Focal lengths (times the image width) ``_turn_residual`` tries when the intrinsics are unknown: fields of view
of 19 to 118 degrees."""


def _turn_residual(pa: np.ndarray, pb: np.ndarray, K: np.ndarray | None, shape: tuple[int, int]) -> float:
    """Median distance (pixels) of the (M, 2) inliers ``pb`` from where the best pure turn of the camera moves
    ``pa``: a turn moves every point by the homography K R K^-1 whatever its depth, so what is left is motion by
    travel (or noise). The turn is a least-median fit over the rotations of ``TURN_SAMPLES`` pairs of rays
    (Kabsch, judged on ``TURN_JUDGED`` inliers), refitted on the better half; the camera is the pinhole ``K``
    (3, 3), or when None one with square pixels centred on the (h, w) image with the best of ``TURN_FOCALS``."""
    h, w = shape
    if K is None:                                                       # (C, 1) focal lengths, C cameras
        fx = fy = TURN_FOCALS[:, None] * w
        cx, cy = (w - 1) / 2, (h - 1) / 2
    else:
        fx, fy, cx, cy = K[0, 0] * np.ones((1, 1)), K[1, 1] * np.ones((1, 1)), K[0, 2], K[1, 2]

    def rays(p):                                                        # (C, M, 3) unit rays of each camera
        r = np.stack([(p[:, 0] - cx) / fx, (p[:, 1] - cy) / fy, np.ones_like(fx * p[:, 0])], axis=-1)
        return r / np.linalg.norm(r, axis=-1, keepdims=True)

    def residuals(R, ray, target):              # (C, S, 3, 3), (C, M, 3), (M, 2) -> (C, S, M) pixels
        moved = ray[:, None] @ np.swapaxes(R, -1, -2)                   # (C, S, M, 3): R ray
        u = moved[..., 0] / moved[..., 2] * fx[:, :, None] + cx
        v = moved[..., 1] / moved[..., 2] * fy[:, :, None] + cy
        return np.hypot(u - target[:, 0], v - target[:, 1])

    ray_a, ray_b = rays(pa), rays(pb)
    samples = np.random.default_rng(0).integers(0, len(pa), (TURN_SAMPLES, 2))
    samples = samples[samples[:, 0] != samples[:, 1]]
    judged = np.linspace(0, len(pa) - 1, min(len(pa), TURN_JUDGED)).astype(int)
    res = residuals(_kabsch(ray_a[:, samples], ray_b[:, samples]), ray_a[:, judged], pb[judged])
    medians = np.median(res, axis=2)                                    # (C, S)
    best = samples[np.argmin(medians, axis=1)], np.arange(len(medians))[:, None]              # (C, 2), (C, 1)
    R = _kabsch(ray_a[best[1], best[0]], ray_b[best[1], best[0]])       # (C, 3, 3)
    res = residuals(R[:, None], ray_a, pb)[:, 0]                        # (C, M) of each camera's best sample
    half = res <= np.median(res, axis=1, keepdims=True)
    refit = _kabsch((ray_a * half[..., None])[:, None], ray_b[:, None])   # rows of a zeroed: left out
    return float(np.median(residuals(refit, ray_a, pb)[:, 0], axis=1).min())


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., N, 3) rays a, b -> (..., 3, 3) the rotations R that best map each set of a onto its b (R a ~ b)."""
    U, _, Vt = np.linalg.svd(np.swapaxes(a, -1, -2) @ b)
    V = np.swapaxes(Vt, -1, -2)
    V[..., 2] *= np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))[..., None]     # a rotation, not a reflection
    return V @ np.swapaxes(U, -1, -2)


def _flow(fa: _Frame, fb: _Frame, pa: np.ndarray, pb: np.ndarray, cfg: SelectionConfig) -> float:
    """Mean optical-flow magnitude, pixels of the analysis image: the inlier keypoints of ``fa`` tracked into
    ``fb`` by pyramidal Lucas-Kanade from their matched positions (forward-backward checked), or dense DIS."""
    if cfg.flow == "dis":
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        return float(np.linalg.norm(dis.calc(fa.grey, fb.grey, None), axis=2).mean())
    pts = pa.reshape(-1, 1, 2).astype(np.float32)
    lk = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03),
              flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    fwd, st, _ = cv2.calcOpticalFlowPyrLK(fa.grey, fb.grey, pts, pb.reshape(-1, 1, 2).astype(np.float32), **lk)
    bwd, st2, _ = cv2.calcOpticalFlowPyrLK(fb.grey, fa.grey, fwd, pts.copy(), **lk)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(bwd - pts, axis=2).ravel() < 1.0)
    if not ok.any():
        return 0.0
    return float(np.linalg.norm((fwd - pts)[ok], axis=2).mean())


def _judge(c: Candidate, t: dict) -> None:
    """Apply the thresholds ``t`` to a measured candidate: set ``rejected`` or ``score``."""
    c.score = None
    if c.rejected in ("too few matches", "too few inliers"):
        return
    checks = [(lambda: c.beta >= t["t_baseline"], "baseline below T_baseline"),
              (lambda: c.beta <= t["alpha"] * t["t_baseline"], "baseline above alpha * T_baseline"),
              (lambda: c.theta <= t["t_angle"], "rotation above T_angle"),
              (lambda: _complete(c) or c.flow >= t["t_flow"], "flow below T_flow"),
              (lambda: c.parallax >= t["t_parallax"] and c.parallax_ratio >= t["t_parallax_ratio"],
               "no parallax (close to a pure rotation)"),
              (lambda: _travel(c) >= t["t_travel"], "a turn without travel (a pure turn of the camera explains the "
                                                  "motion)")]
    c.rejected = next((why for ok, why in checks if not ok()), None)
    if c.rejected is None:
        c.score = c.beta / (t["alpha"] * t["t_baseline"]) + (1 - c.theta / t["t_angle"])


def _auto_thresholds(cands: list[Candidate], fixed: dict) -> dict | None:
    """Thresholds from the video's own statistics, over the pairs that match reliably, have parallax and
    travel."""
    reliable = [c for c in cands if c.beta is not None]
    for c in reliable:
        _complete(c)
    ok = [c for c in reliable if c.parallax >= fixed["t_parallax"] and c.parallax_ratio >= fixed["t_parallax_ratio"]
          and _travel(c) >= fixed["t_travel"]]
    if not ok:
        return None
    beta = np.array([c.beta for c in ok])
    flow = np.array([c.flow for c in ok])
    theta = np.array([c.theta for c in ok])
    t_b = float(np.percentile(beta, 25))
    return {"t_flow": float(np.percentile(flow, 10)), "t_baseline": t_b,
            "alpha": float(max(np.percentile(beta, 95) / max(t_b, 1e-9), 1.0)),
            "t_angle": float(max(fixed["t_angle"], np.percentile(theta, 95) + 1e-6)),
            "t_parallax": fixed["t_parallax"], "t_parallax_ratio": fixed["t_parallax_ratio"],
            "t_travel": fixed["t_travel"]}


# --------------------------------------------------------------------------------------------- selection
def select_pair(source: FrameSource, config: SelectionConfig | None = None,
                progress: Progress | None = None,
                intrinsics: tuple[float, float, float, float] | None = None) -> Selection:
    """Choose a pair of frames from ``source`` by ``config.method``; ``intrinsics`` (fx, fy, cx, cy of the
    source's frames, pixels) when the camera is known, for the travel test. Raises ``InputError`` when fewer
    than two frames are usable or no pair can be matched, ``Cancelled`` when ``progress`` returns False."""
    cfg = config or SelectionConfig()
    cfg.validate()
    source, interlace, greys = checked_frames(source, cfg.interlace)
    # OpenCV releases the GIL: one thread per core finds features and measures pairs (``_Pairs``), from the
    # decode on; numpy's BLAS single-threaded beside them.
    pool = ThreadPoolExecutor(max_workers=os.cpu_count() or 1)
    try:
        with blas_single_threaded():
            return _select(source, greys, interlace, cfg, progress, intrinsics, pool)
    finally:
        greys.close()
        pool.shutdown(wait=True, cancel_futures=True)    # what was started ahead and is not needed stops


def _select(source: FrameSource, greys: Iterator[tuple[int, np.ndarray]], interlace: Interlace,
            cfg: SelectionConfig, progress: Progress | None, intrinsics: tuple[float, float, float, float] | None,
            pool: ThreadPoolExecutor) -> Selection:
    pairs = _Pairs(cfg, intrinsics, pool, source.count) if cfg.method == "cipher" else None
    raw, skipped, count = _decode(source, greys, cfg, progress, pairs and pairs.ahead)
    usable = sorted(raw)
    if len(usable) < 2:
        reasons = ", ".join(f"{k}: {v}" for k, v in list(skipped.items())[:5])
        raise InputError(f"{source.path}: fewer than two usable frames ({count} read"
                         f"{'; skipped ' + reasons if reasons else ''})")
    if all(np.array_equal(raw[usable[0]], raw[k]) for k in usable[1:]):
        raise InputError(f"{source.path}: all frames are identical: nothing moved")
    fixed = _fixed_thresholds(cfg)
    base = dict(frame_count=count, config=dataclasses.asdict(cfg), skipped=skipped, thresholds=fixed,
                thresholds_mode="fixed", interlace=interlace)
    mask = _static_mask([raw[k] for k in usable[:: max(1, len(usable) // 30)]], cfg)
    base["overlay"] = None if mask is None else mask == 0
    if cfg.method != "cipher":
        a, b = _baseline(cfg, usable)
        return Selection((a, b), cfg.method, None, (source.frame_time(a), source.frame_time(b)), **base)
    stride = max(1, int(np.ceil(len(usable) / cfg.max_candidates)))
    cands = pairs.candidates(raw, usable[::stride], mask, progress)
    thresholds, mode = fixed, "fixed"
    if not any(c.score is not None for c in cands) and cfg.thresholds == "auto":
        auto = _auto_thresholds(cands, fixed)
        if auto is not None:
            thresholds, mode = auto, "auto"
            for c in cands:
                _judge(c, thresholds)
    scored = [c for c in cands if c.score is not None]
    if not scored:
        reasons = {}
        for c in cands:
            reasons[c.rejected] = reasons.get(c.rejected, 0) + 1
        summary = ", ".join(f"{n} {why}" for why, n in sorted(reasons.items(), key=lambda r: -r[1]))
        raise SelectionRefused(f"{source.path}: no pair of frames is informative and matches reliably "
                               f"({len(cands)} pairs: {summary})")
    for c in cands:
        c._pending = None  # let the frames go
    best = max(scored, key=lambda c: (c.score, c.inliers))
    base.update(thresholds=thresholds, thresholds_mode=mode)
    return Selection((best.a, best.b), "cipher", best.score, (source.frame_time(best.a), source.frame_time(best.b)),
                     candidates=cands, stride=stride, **base)


def _fixed_thresholds(cfg: SelectionConfig) -> dict:
    """The thresholds ``_judge`` applies, as set in ``cfg``."""
    return {k: getattr(cfg, k) for k in ("t_flow", "t_baseline", "alpha", "t_angle", "t_parallax", "t_parallax_ratio",
                                         "t_travel")}


class _Pairs:
    """The candidate frames' features and their pairs' measurements (judged with the fixed thresholds), found on
    a thread pool, each once: kept by frame index (features) and by the frames a first frame's pairs can reach
    (measurements). They start during the decode (``ahead``) on the frames likely to be candidates, those the
    stated frame count's stride picks from the frames usable so far, without an overlay mask; ``candidates``
    takes what it can use of them (all, when no frame was skipped for motion blur, the count was right and the
    video has no overlay) and finds the rest."""

    def __init__(self, cfg: SelectionConfig, intrinsics: tuple[float, float, float, float] | None,
                 pool: ThreadPoolExecutor, stated_count: int | None):
        self.cfg, self.intrinsics, self.pool = cfg, intrinsics, pool
        if cfg.offset_growth > 1:
            self.offsets = sorted({int(round(cfg.offset_growth ** k)) for k in range(256)
                                   if cfg.offset_growth ** k <= cfg.window + 0.5})
        else:
            self.offsets = list(range(1, cfg.window + 1))
        self.stride = max(1, int(np.ceil(stated_count / cfg.max_candidates))) if stated_count else None
        self.features: dict[tuple[int, bool], Future] = {}      # (frame, with a mask) -> _Frame
        self.measured: dict[tuple, Future] = {}          # (frames a first frame's pairs reach, masked) -> [Candidate]
        self.ahead_frames: list[int] = []                       # frames started ahead, in order
        self.usable_so_far = 0
        self.diag = self.K = None

    def _size(self, shape: tuple[int, int], full_width: int) -> None:
        """The analysis images' (h, w) ``shape`` (and the frames' width): their diagonal and camera."""
        self.diag = float(np.hypot(*shape))
        scale = shape[1] / full_width
        self.K = None if self.intrinsics is None else scale_intrinsics(make_K(*self.intrinsics), scale, scale)

    def ahead(self, index: int, grey: np.ndarray, full_width: int) -> None:
        """A usable frame (its analysis-size raw grey image) just decoded: when it is likely a candidate, start its
        features, and the pairs from the frame whose reach it completes."""
        if self.diag is None:
            self._size(grey.shape, full_width)
        position, self.usable_so_far = self.usable_so_far, self.usable_so_far + 1
        if self.stride is None or position % self.stride:
            return
        self._frame(index, grey, None)
        self.ahead_frames.append(index)
        first = len(self.ahead_frames) - 1 - self.offsets[-1]
        if first >= 0:
            self._pairs_from(self.ahead_frames[first:])

    def _frame(self, index: int, raw_grey: np.ndarray, mask: np.ndarray | None) -> Future:
        """Future of the frame's ``_Frame``: CLAHE analysis image and features outside ``mask`` (``_Detector``)."""
        key = (index, mask is not None)
        if key not in self.features:
            self.features[key] = self.pool.submit(self._find, index, raw_grey, mask)
        return self.features[key]

    def _find(self, index: int, raw_grey: np.ndarray, mask: np.ndarray | None) -> _Frame:
        cfg = self.cfg
        # A CLAHE of its own: one object applied on two threads at once mixes their images (it keeps buffers).
        clahe = cv2.createCLAHE(clipLimit=cfg.clahe_clip, tileGridSize=(8, 8)) if cfg.clahe_clip > 0 else None
        grey = clahe.apply(raw_grey) if clahe else raw_grey
        points, descriptors = _Detector(cfg)(grey, mask)
        exact = None if descriptors is None else exact_descriptors(descriptors, NORMS[cfg.features])
        return _Frame(index, grey, points, descriptors, exact)

    def _pairs_from(self, frames: list[int], masked: bool = False) -> Future:
        """Future of the candidates (first, later) of ``frames`` (frame indices, the first frame's and those after
        it) at growing offsets: further apart, matching only gets harder, so they stop after ``patience`` failures
        in a row. Their frames' features were submitted before: found or being found when this waits for them."""
        reach = tuple(frames[:self.offsets[-1] + 1])
        if (reach, masked) not in self.measured:
            features = [self.features[(index, masked)] for index in reach]
            self.measured[(reach, masked)] = self.pool.submit(self._measure_from, features)
        return self.measured[(reach, masked)]

    def _measure_from(self, features: list[Future]) -> list[Candidate]:
        cfg, fixed, out, failures = self.cfg, _fixed_thresholds(self.cfg), [], 0
        for d in (d for d in self.offsets if d < len(features)):
            c = _measure(features[0].result(), features[d].result(), cfg, self.diag, self.K)
            _judge(c, fixed)
            out.append(c)
            failures = failures + 1 if c.inliers < cfg.min_inliers else 0
            if failures >= cfg.patience:
                break
        return out

    def candidates(self, raw: dict, frames: list[int], mask: np.ndarray | None, progress: Progress | None
                   ) -> list[Candidate]:
        """Every candidate pair of the candidate ``frames`` (indices into ``raw``, the analysis-size raw greys),
        features outside the overlay ``mask`` (uint8, 0 on it, or None), measured and judged with the fixed
        thresholds: from each frame, later frames at growing offsets up to ``window`` (``offset_growth``) until
        ``patience`` in a row fail to match. What was started ahead and is not among them is cancelled."""
        masked = mask is not None
        features = [self._frame(index, raw[index], mask) for index in frames]
        firsts = [self._pairs_from(frames[i:], masked) for i in range(len(frames))]
        needed = set(map(id, features + firsts))
        for future in list(self.features.values()) + list(self.measured.values()):
            if id(future) not in needed:
                future.cancel()
        cands = []
        for i, future in enumerate(features):
            future.result()
            notify(progress, "features", i + 1, len(frames))
        for i, future in enumerate(firsts):
            cands.extend(future.result())
            notify(progress, "pairs", i + 1, len(frames))
        return cands


class SelectionRefused(CipherError):
    """No pair meets the conditions; the message says how the pairs failed."""


def _baseline(cfg: SelectionConfig, usable: list[int]) -> tuple[int, int]:
    if cfg.method == "random":
        a, b = sorted(random.Random(cfg.seed).sample(usable, 2))
    elif cfg.method == "first-last":
        a, b = usable[0], usable[-1]
    else:  # q1-q3: the usable frames at the first and third quartile of the list
        n = len(usable)
        a, b = usable[round(0.25 * (n - 1))], usable[round(0.75 * (n - 1))]
        if a == b:
            a, b = usable[0], usable[-1]
    return a, b


def _decode(source: FrameSource, greys: Iterator[tuple[int, np.ndarray]], cfg: SelectionConfig,
            progress: Progress | None, each_usable: Callable[[int, np.ndarray, int], None] | None = None):
    """The (index, (H, W) uint8 grey) frames ``greys`` of ``source`` (its one decode) as analysis-size raw grey
    images of the usable frames, each handed to ``each_usable`` (index, grey, the frames' width) as it comes
    (motion blur is judged at the end, against them all). -> ({index: grey}, {index: why skipped}, frames read)."""
    raw, skipped, sharpness = {}, {}, {}
    count, shape = 0, None
    for index, full in greys:
        count += 1
        if shape is None:
            h, w = full.shape
            width = min(cfg.analysis_width, w)
            shape = (max(1, round(h * width / w)), width)
        grey = cv2.resize(full, shape[::-1], interpolation=cv2.INTER_AREA)
        why, sharp = _quality(grey)
        if why:
            skipped[index] = why
            continue
        raw[index], sharpness[index] = grey, sharp
        if each_usable is not None:
            each_usable(index, grey, w)
        if count % 10 == 0:
            notify(progress, "decoding", count, max(source.count or 0, count + 1))
    if count == 0:
        raise InputError(f"{source.path}: no frames")
    notify(progress, "decoding", count, count)
    # Motion blur: much less sharp than the video's typical frame.
    if sharpness:
        typical = float(np.median(list(sharpness.values())))
        for index, sharp in sharpness.items():
            if sharp < 0.2 * typical:
                skipped[index] = "motion-blurred"
                del raw[index]
    return raw, dict(sorted(skipped.items())), count
