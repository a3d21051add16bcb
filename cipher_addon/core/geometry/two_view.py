"""Two-view geometry: matches, relative pose and triangulation (OpenCV + numpy; no bpy, no torch).

Relative pose convention (OpenCV camera axes, see ``conventions``): a point X_a in camera a's coordinates is
X_b = R @ X_a + t in camera b's, with |t| = 1 (two views fix the translation only up to scale).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from ..base.conventions import FILE_PIXEL_CENTRE, principal_point_to_file
from ..base.errors import CipherError
from .dense import dot_last
from .matching import NORMS, detect_features, mutual_matches


class ReconstructionError(CipherError):
    """Two views that cannot be reconstructed (too few matches, degenerate motion); the message says why."""


@dataclass
class RelativePose:
    """R (3, 3), unit t (3,), the (M, 2) pixel matches in a and b that support it, and (``consensus_pose``'s) the
    refined robust fits (R, t) of random halves of all the matches."""
    R: np.ndarray
    t: np.ndarray
    points_a: np.ndarray
    points_b: np.ndarray
    halves: tuple = ()


MIN_SIFT_MATCHES = 100
"""Below this many SIFT matches ``match_features`` adds the matches of the pair selection's ORB detector (its FAST
threshold lowered until ``max_features`` are found): on dark, low-resolution CCTV frames SIFT finds few
features, FAST corners many (the real 320x240 sewer clips' selected pairs: 62-84 SIFT matches, 35-66 of them
agreeing with one motion, where ORB adds 230-420 and 90-180). Generated 320x180 culverts give 148-811 SIFT
matches and the TUM pair 1259: they are matched by SIFT alone, as before (ORB's matches are coarser: added to
them, the direction of travel came out 0.2-0.5 degrees better on some generated pairs, 0.2-0.4 worse on others)."""


def match_features(grey_a: np.ndarray, grey_b: np.ndarray, max_features: int = 4000, ratio: float = 0.8,
                   ignore: np.ndarray | None = None, min_matches: int = MIN_SIFT_MATCHES):
    """SIFT matches between two uint8 grey images (contrast normalised with CLAHE first; the two frames'
    features found in two threads), ratio test plus cross-check, no feature on the (H, W) bool ``ignore`` pixels;
    fewer than ``min_matches`` of them and ORB's (``MIN_SIFT_MATCHES``) are added, except those within 2 pixels of
    a SIFT match in a -> ((M, 2), (M, 2)) float64 pixel coordinates."""
    clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
    mask = None if ignore is None else np.where(ignore, 0, 255).astype(np.uint8)
    grey = [clahe.apply(grey_a), clahe.apply(grey_b)]
    with ThreadPoolExecutor(2) as pool:                                  # OpenCV releases the GIL
        found = list(pool.map(lambda g: cv2.SIFT_create(nfeatures=max_features, contrastThreshold=0.01)
                              .detectAndCompute(g, mask), grey))
    features = [(np.array([k.pt for k in kps], float).reshape(-1, 2), desc) for kps, desc in found]
    pa, pb = _matched(*features, NORMS["sift"], ratio)
    if len(pa) >= min_matches:
        return pa, pb
    qa, qb = _matched(*[detect_features(g, mask, "orb", max_features, max_features) for g in grey],
                      NORMS["orb"], ratio)
    if len(pa) and len(qa):
        new = np.min(np.linalg.norm(qa[:, None] - pa[None], axis=2), axis=1) > 2.0
        qa, qb = qa[new], qb[new]
    return np.vstack([pa, qa]), np.vstack([pb, qb])


def _matched(features_a, features_b, norm: int, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """((N, 2) positions, descriptors) of two images -> their ``mutual_matches`` as ((M, 2), (M, 2)) float64."""
    (points_a, desc_a), (points_b, desc_b) = features_a, features_b
    if len(points_a) < 8 or len(points_b) < 8:
        return np.zeros((0, 2)), np.zeros((0, 2))
    ia, ib = mutual_matches(desc_a, desc_b, norm, ratio)
    return (np.asarray(points_a, float)[ia].reshape(-1, 2), np.asarray(points_b, float)[ib].reshape(-1, 2))


def relative_pose(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, threshold_px: float = 1.0,
                  min_inliers: int = 30) -> RelativePose:
    """Essential matrix by MAGSAC++ on (M, 2) pixel matches, then the cheirality-checked decomposition.
    Raises ``ReconstructionError`` naming the problem instead of OpenCV's exceptions: too few matches agree with
    the essential matrix, or too few of those triangulate in front of both cameras (a turn without travel puts
    its points at random depths; a wrong focal length bends the rays)."""
    if len(points_a) < max(min_inliers, 5):
        raise ReconstructionError(f"only {len(points_a)} matches between the two frames (need {min_inliers})")
    try:
        E, mask = cv2.findEssentialMat(points_a, points_b, K, cv2.USAC_MAGSAC, 0.9999, threshold_px)
        if E is None or E.shape != (3, 3):
            raise ReconstructionError("no essential matrix fits the matches (degenerate motion or scene)")
        epipolar = int(np.count_nonzero(mask))
        inliers, R, t, mask = cv2.recoverPose(E, points_a, points_b, K, mask=mask)
    except cv2.error as e:
        raise ReconstructionError(f"pose estimation failed: {e.err}") from None
    mask = mask.ravel() > 0
    if epipolar < min_inliers:
        raise ReconstructionError(f"only {epipolar} of {len(points_a)} matches agree with one camera motion "
                                  f"(need {min_inliers})")
    if inliers < min_inliers:
        raise ReconstructionError(
            f"{epipolar} of {len(points_a)} matches agree with one camera motion, but only {inliers} of them lie "
            f"in front of both cameras (need {min_inliers}): the motion is (close to) a turn without travel, or "
            "the focal length is wrong")
    return RelativePose(R, t.ravel() / np.linalg.norm(t), points_a[mask], points_b[mask])


def _random_halves(count: int, resamples: int, seed: int) -> list[np.ndarray]:
    """``resamples`` random halves (index arrays, without repeats) of ``count`` matches, the same for a ``seed``."""
    rng = np.random.default_rng(seed)
    return [rng.choice(count, count // 2, replace=False) for _ in range(resamples)]


CONSENSUS_RESAMPLES = 24
"""Robust fits on random halves of the matches that ``consensus_pose`` chooses its pose among."""
CONSENSUS_VALLEY_DEG = 5.0
"""``consensus_pose`` looks past the single fit only where the halves' directions of travel lie further than this
from its (median angle, degrees): on the informative pairs of the ablation's 32 crawler runs 1.6-4.1 on 14, all
of them within 8 degrees of the truth; 5.5-34 on the other 18, among them the 8 single fits 12-34 degrees off
(7.3-34)."""
CONSENSUS_COST_MARGIN = 1.1
"""``consensus_pose`` chooses among the fits whose capped cost on all matches is within this factor of the best's:
where the matches fix the pose, the halves' worse fits drop out; in a valley nearly all stay."""
CONSENSUS_COST_TIE = 1.01
"""``consensus_pose``'s consensus replaces the single fit where its Huber cost on all matches is at most this
factor of the single fit's: a valley's poses explain the matches within a few % of each other, and within 1 % the
halves' agreement decides. On the ablation's crawler pairs whose single fit was 12-34 degrees off the consensus
cost 16 % less to 0.7 % more; on the one it would have taken from 0.9 to 12.1 degrees off, 2.8 % more."""
CONSENSUS_VALLEY_SHARE = 0.75
"""The share of the fits within ``CONSENSUS_COST_MARGIN`` from which ``consensus_pose`` calls their disagreement a
valley: 0.76-1.0 on the crawler pairs past ``CONSENSUS_VALLEY_DEG``; 0.6 and 0.2 on the real TUM pair at full and
half size, whose fits differ in how well they explain the matches."""


def consensus_pose(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, threshold_px: float = 1.0,
                   min_inliers: int = 30, resamples: int = CONSENSUS_RESAMPLES, seed: int = 0) -> RelativePose:
    """The pose of (M, 2) matches: the single robust fit, or, where the fits of many halves of the matches leave
    a valley of poses about as good as each other, the one they agree on if it explains all the matches about as
    well -> ``RelativePose`` (R, unit t, its matches).

    The single fit: ``relative_pose`` of all matches refined (``refine_pose``) on its inliers. The halves:
    ``resamples`` random halves (deterministic for a ``seed``), each fitted and refined the same way. A valley:
    the halves' directions of travel lie further than ``CONSENSUS_VALLEY_DEG`` from the single fit's (median),
    and ``CONSENSUS_VALLEY_SHARE`` of all the fits lie within ``CONSENSUS_COST_MARGIN`` of the best capped cost on
    all matches (squared Sampson distances over the single fit's noise, capped at 4). There, of those fits, the
    one whose direction lies nearest the others' (least sum of angles: the medoid), refined on the matches within
    ``threshold_px`` of it (Sampson) in front of both cameras, replaces the single fit where it keeps
    ``min_inliers`` matches and its Huber cost on all matches (``refine_pose``'s, at ``threshold_px``) is within
    ``CONSENSUS_COST_TIE`` of the single fit's. Else the single fit and its inliers, bit for bit. Either way the
    halves' fits come with it (``halves``, for ``halves_disagreement``). Raises as ``relative_pose`` does on all
    matches.

    Along a pipe, the matches of two dark, low-resolution frames leave such a valley, in which a turn of a degree
    or two trades for a direction of travel 10-35 degrees off (30 fits on reordered matches of one crawler pair:
    2.5-24 degrees off, costs within 4 %; COLMAP's two-view geometry lands as widely); one robust fit lands
    anywhere in it, the fits of many halves gather nearer the truth. Each test keeps a pose that the medoid alone
    moved for the worse: where the halves agree, crawler poses moved by tenths of a degree that still changed the
    inliers, so the sparse points and the dense depth (AbsRel 0.047 -> 0.116 on one); the real TUM pair, whose
    fits are not about as good as each other, from 8.9 to 10.1 degrees off at full size (its dense depth's spread
    against the Kinect's 0.026 -> 0.043) and at half size to a pose whose dense depth verified 1.8 % of the pixels
    against 10.7 %; a crawler pair from 0.9 to 12.1 degrees off (Huber cost 2.8 % above the single fit's). On the
    ablation's 32 crawler runs (cctv, 256x144, informative pair) it replaced the single fit on 15 pairs: the
    directions 10 or more degrees off 3 against 8, the successes 28 against 22, none lost (the thresholds were
    chosen on these runs)."""
    first = relative_pose(points_a, points_b, K, threshold_px, min_inliers)
    single = refine_pose(first.points_a, first.points_b, K, first.R, first.t)
    picks = _random_halves(len(points_a), resamples, seed)

    def fit(pick):
        try:
            half = relative_pose(points_a[pick], points_b[pick], K, threshold_px, min_inliers=5)
        except ReconstructionError:
            return None
        return refine_pose(half.points_a, half.points_b, K, half.R, half.t)

    with ThreadPoolExecutor(2) as pool:                                  # OpenCV's fits release the GIL
        fits = [single] + [f for f in pool.map(fit, picks) if f is not None]
    kept = RelativePose(*single, first.points_a, first.points_b, tuple(fits[1:]))
    directions = np.array([t for _, t in fits])
    angles = np.degrees(np.arccos(np.clip(directions @ directions.T, -1.0, 1.0)))
    if len(fits) == 1 or np.median(angles[0, 1:]) <= CONSENSUS_VALLEY_DEG:
        return kept
    sampson = _sampson_of(points_a, points_b, K)
    noise = max(1.4826 * float(np.median(sampson_px(first.points_a, first.points_b, K, *single))), 0.05)
    cost = np.array([np.minimum((sampson(*f) / noise) ** 2, 4.0).sum() for f in fits])
    near_best = cost <= CONSENSUS_COST_MARGIN * cost.min()
    if near_best.mean() < CONSENSUS_VALLEY_SHARE:
        return kept
    R, t = fits[int(np.flatnonzero(near_best)[np.argmin(angles[np.ix_(near_best, near_best)].sum(axis=1))])]
    _, _, _, front = triangulate(points_a, points_b, K, R, t)
    near = front & (sampson(R, t) < threshold_px)
    if near.sum() >= min_inliers:
        R, t = refine_pose(points_a[near], points_b[near], K, R, t)
        if _huber(sampson(R, t), threshold_px) <= CONSENSUS_COST_TIE * _huber(sampson(*single), threshold_px):
            return RelativePose(R, t, points_a[near], points_b[near], kept.halves)
    return kept


HALVES_WARNING_DEG = 9.5
"""``halves_disagreement`` from which a pose is flagged. On the informative pairs of the ablation's crawler runs
(cctv, 256x144) it is 11-19 on the 3 of 31 (shares 0 and 1) whose consensus pose is still 10 or more degrees off,
at most 8.2 on the other 28 (chosen between them); on the 16 of share 2, held out, 22.7 on 1 of the 6 still off
(the other 5: 2.2-8.9), at most 7.1 on the 10 right ones."""


def halves_disagreement(halves, t: np.ndarray) -> float:
    """The change of direction of travel (degrees) that three in four of the halves' fits (``RelativePose.halves``:
    (R, t) pairs) make from the unit direction ``t``: their 25th percentile; inf when there are none. In a valley
    of poses one robust fit lands anywhere, and the halves' fits land all around the chosen pose: the pose
    uncertainty (``pose_uncertainty``), which starts each half's refinement from the better of the pose and the
    half's robust fit, stays small there (+-1.9 to 3.8 degrees on crawler pairs 11-32 degrees off)."""
    if not len(halves):
        return float("inf")
    return float(np.percentile([direction_error_deg(th, t) for _, th in halves], 25))


HOMOGRAPHY_MODELS = ("PLANAR", "PANORAMIC", "PLANAR_OR_PANORAMIC")
"""COLMAP's two-view configurations in which a homography explains the matches about as well as an essential
matrix: a planar scene, a turn without travel, or too little parallax to tell."""
WRONG_INTRINSICS_GRIC = 20.0
"""``fundamental_preference`` above which the camera's intrinsics are called likely wrong: after paying for its two
extra parameters, a fundamental matrix explains the matches e^10 times likelier than the camera's motion.
Measured with the true intrinsics: at most 8.4 on 28 informative pairs of the ablation's dark crawler runs (cctv,
256x144) and 4.3 on 12 pairs of generated 320x180 dolly, tilt and box clips. With a wrong focal length, on the
tests' tilt (pairs 0-8, 4-12, 0-15): 75-255 at 0.6 or 1.6 times the true one, 12-224 at 0.8 or 1.25 times; a
real CCTV head turn (sewer_cctv_clips/8_3_right, frames 0-5) at the default 80 degree field of view: 87. In
forward motion the focal length barely changes the fit (no dolly, box or crawler pair passed 20 with a focal
length 0.6-1.6 times the true one): two such frames cannot tell a wrong focal length, and nothing is said."""


def two_view_model(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, width: int, height: int,
                   threshold_px: float = 1.0) -> str | None:
    """COLMAP's model selection (``pycolmap.estimate_calibrated_two_view_geometry``: essential matrix, fundamental
    matrix and homography fitted with inliers within ``threshold_px``, compared by their inliers) on (M, 2)
    matches of a pinhole camera ``K`` -> its configuration's name (CALIBRATED for a general motion, one of
    ``HOMOGRAPHY_MODELS``, DEGENERATE...). The threshold must follow the matches' noise: COLMAP's own 4 px calls
    good pairs of 160x90 to 320x180 culvert frames (pose within 0.4 degrees) PLANAR_OR_PANORAMIC, while below about
    3 times the noise a pure turn passes for a general motion (measured on synthetic matches). None when pycolmap
    is not installed (the Blender extension bundles it for Python 3.11 and 3.13 on three platforms only)."""
    try:
        import pycolmap
    except ImportError:
        return None

    # COLMAP puts pixel centres at +0.5 (conventions: ours are at integers).
    camera = pycolmap.Camera(model="PINHOLE", width=int(width), height=int(height),
                             params=[K[0, 0], K[1, 1], *principal_point_to_file(K[0, 2], K[1, 2])])
    index = np.arange(len(points_a), dtype=np.uint32)
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.max_error = float(threshold_px)
    geometry = pycolmap.estimate_calibrated_two_view_geometry(
        camera, np.asarray(points_a, np.float64) + FILE_PIXEL_CENTRE, camera,
        np.asarray(points_b, np.float64) + FILE_PIXEL_CENTRE,
        np.stack([index, index], 1), options)
    return pycolmap.TwoViewGeometryConfiguration(geometry.config).name


def triangulate(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray):
    """Linear triangulation of (M, 2) matches -> ((M, 3) points in camera a's coordinates, (M,) parallax
    angle in degrees, (M,) largest reprojection error in pixels, (M,) bool in front of both cameras)."""
    P_a = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P_b = K @ np.hstack([R, t.reshape(3, 1)])
    Xh = cv2.triangulatePoints(P_a, P_b, points_a.T.astype(float), points_b.T.astype(float))
    X = (Xh[:3] / Xh[3]).T
    X_b = X @ R.T + t
    ray_a = X / np.linalg.norm(X, axis=1, keepdims=True)
    ray_b = (X - (-R.T @ t)) / np.linalg.norm(X - (-R.T @ t), axis=1, keepdims=True)
    parallax = np.degrees(np.arccos(np.clip(np.sum(ray_a * ray_b, axis=1), -1, 1)))
    proj_a = X @ K.T
    proj_b = X_b @ K.T
    err_a = np.linalg.norm(proj_a[:, :2] / proj_a[:, 2:] - points_a, axis=1)
    err_b = np.linalg.norm(proj_b[:, :2] / proj_b[:, 2:] - points_b, axis=1)
    return X, parallax, np.maximum(err_a, err_b), (X[:, 2] > 0) & (X_b[:, 2] > 0)


def relative_from_poses(w2c_a: np.ndarray, w2c_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) OpenCV world-to-camera matrices -> (R, t) with X_b = R X_a + t (t not normalised)."""
    R = w2c_b[:3, :3] @ w2c_a[:3, :3].T
    return R, w2c_b[:3, 3] - R @ w2c_a[:3, 3]


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    """Angle of R_est^T R_true, degrees."""
    c = (np.trace(R_est.T @ R_true) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def direction_error_deg(t_est: np.ndarray, t_true: np.ndarray) -> float:
    """Angle between two translation directions, degrees."""
    c = np.dot(t_est, t_true) / (np.linalg.norm(t_est) * np.linalg.norm(t_true))
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def sampson_px(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(M,) Sampson distance of each match to the epipolar geometry of (R, t), pixels."""
    return _sampson_of(points_a, points_b, K)(R, t)


def _sampson_of(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray):
    """``sampson_px`` of fixed (M, 2) matches as a function of (R, t), with what does not depend on the pose (K's
    inverse, the matches' coordinates) computed once: the pose fits evaluate it a thousand times per pair."""
    Ki = np.linalg.inv(K)
    xa, xb = _homogeneous(points_a), _homogeneous(points_b)
    return lambda R, t: _sampson(Ki.T @ _skew(t) @ R @ Ki, xa, xb)


def _homogeneous(points: np.ndarray) -> np.ndarray:
    """(M, 2) pixels -> (M, 3) with a 1 appended."""
    return np.column_stack([points, np.ones(len(points))])


def _sampson(F: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """(M,) Sampson distances in pixels of (M, 3) homogeneous pixel matches to the (3, 3) fundamental matrix F."""
    Fa, Fb = xa @ F.T, xb @ F
    num = dot_last(xb, Fa)
    return np.abs(num) / np.sqrt(Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Fb[:, 0] ** 2 + Fb[:, 1] ** 2 + 1e-18)


def fundamental_preference(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, R: np.ndarray,
                           t: np.ndarray) -> float | None:
    """How much better a general two-view geometry explains the (M, 2) matches than the motion (R, t) of the
    camera K: GRIC(E) - GRIC(F), Torr's geometric robust information criterion of each model (squared Sampson
    distances over the noise, each capped at 2, plus log(4 M) per parameter: 5 for an essential matrix, 7 for a
    fundamental matrix, the latter fitted by MAGSAC++ at 1 px; the noise from the F inliers' median). Positive: F
    explains them better than its two extra parameters can by chance; above ``WRONG_INTRINSICS_GRIC`` the
    intrinsics are likely wrong. None when no fundamental matrix fits. (COLMAP's UNCALIBRATED compares inlier
    counts at one threshold instead: on the dark crawler runs' pairs it said so for 15 of 24 with the true focal
    length, 15 and 14 with one 0.6 and 1.6 times it: F's extra freedom gathers more of the outliers.)"""
    try:
        F, mask = cv2.findFundamentalMat(points_a, points_b, cv2.USAC_MAGSAC, 1.0, 0.9999)
    except cv2.error:
        return None
    if F is None or F.shape != (3, 3) or mask is None or mask.sum() < 8:
        return None
    fitted = _sampson(F, _homogeneous(points_a), _homogeneous(points_b))
    sigma = max(1.4826 * float(np.median(fitted[mask.ravel() > 0])), 1e-3)
    cost = np.log(4 * len(points_a))

    def gric(distances: np.ndarray, parameters: int) -> float:
        return float(np.minimum((distances / sigma) ** 2, 2.0).sum() + cost * parameters)
    return gric(sampson_px(points_a, points_b, K, R, t), 5) - gric(fitted, 7)


def _huber(residuals: np.ndarray, huber_px: float) -> float:
    """Huber cost of (M,) residuals in pixels: quadratic up to ``huber_px``, linear beyond."""
    r = residuals
    return float(np.sum(np.where(r < huber_px, r * r, 2 * huber_px * r - huber_px ** 2)))


def refine_pose(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                iterations: int = 10, huber_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on the 5 degrees of freedom of (R, unit t), minimising the Huber-weighted Sampson distances
    of the (M, 2) inlier matches -> refined (R, t)."""
    sampson = _sampson_of(points_a, points_b, K)

    def residual(p, R0, t0, basis):
        Rn = cv2.Rodrigues(p[:3])[0] @ R0
        tn = t0 + basis @ p[3:]
        tn = tn / np.linalg.norm(tn)
        return sampson(Rn, tn), Rn, tn

    for _ in range(iterations):
        basis = np.linalg.svd(t.reshape(1, 3))[2][1:].T                  # (3, 2) tangent of the unit sphere at t
        r0, _, _ = residual(np.zeros(5), R, t, basis)
        J = np.empty((len(r0), 5))
        for k in range(5):
            step = np.zeros(5)
            step[k] = 1e-6
            J[:, k] = (residual(step, R, t, basis)[0] - r0) / 1e-6
        w = np.sqrt(np.minimum(1.0, huber_px / np.maximum(r0, 1e-12)))
        delta = np.linalg.lstsq(J * w[:, None], -r0 * w, rcond=None)[0]
        r1, R1, t1 = residual(delta, R, t, basis)
        if _huber(r1, huber_px) >= _huber(r0, huber_px):
            break
        R, t = R1, t1
    return R, t


def pose_uncertainty(points_a: np.ndarray, points_b: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                     threshold_px: float = 1.0, resamples: int = 24, seed: int = 0, starts=None
                     ) -> tuple[float, float]:
    """How well (M, 2) inlier matches fix the pose (R, unit t) they were fitted to -> RMS change, degrees, of the
    rotation and of the translation direction when the whole fit is redone on ``resamples`` random halves of the
    matches (the delete-half jackknife: its RMS estimates the full set's without rescaling, and no match is
    duplicated to mislead the robust fit; deterministic for a ``seed``). Each half gets the robust fit
    (``relative_pose``, MAGSAC++ with ``threshold_px``), and ``refine_pose`` runs from whichever of that fit and
    (R, t) the half's Huber-weighted Sampson cost prefers: a half that prefers another basin of a degenerate pair
    lands there. Halves the robust fit refuses are left out; (inf, inf) when it refuses all of them. Given
    ``starts``, robust fits (R, t) already made on other halves (``RelativePose.halves``: of all the matches), the
    k-th half tries the k-th of them in place of its own robust fit (one half per start; the 24 robust fits, about
    half of this function's time, are not made twice).

    It sees the matches' noise, how flat the cost is (a near pure rotation) and a second basin that the matches
    support about as well (a near-planar scene), not a wrong camera model. On the real TUM pair in
    ``../shared/data/real/`` (direction of travel 10.5 degrees off) refining alone from (R, t) on bootstrap
    resamples said +-3.2 degrees, this says +-6.8; over 40 draws of a synthetic general motion (0.5 px noise) the
    true scatter was 1.25 and 1.07 times what they said. Measured with refining alone on 520 pairs of generated culverts
    (realistic camera), the true direction error was 1.26 times this value (median); under 2 degrees, 2 % of
    the pairs were more than 10 degrees off; 2 to 5 degrees, 22 %; 5 and more, 76 %."""
    picks = _random_halves(len(points_a), resamples, seed)

    def refit(pick, other=None):
        """(rotation change, direction change) in degrees on one half, or None when the robust fit refuses it."""
        sample = points_a[pick], points_b[pick]
        if other is None:
            try:
                fit = relative_pose(*sample, K, threshold_px, min_inliers=5)
            except ReconstructionError:
                return None
            other = fit.R, fit.t
        sampson = _sampson_of(*sample, K)
        start = min(((R, t), other), key=lambda p: _huber(sampson(*p), threshold_px))
        Rb, tb = refine_pose(*sample, K, *start)
        return rotation_error_deg(Rb, R), direction_error_deg(tb, t)

    with ThreadPoolExecutor(2) as pool:                                  # OpenCV's fits release the GIL
        changes = [c for c in pool.map(refit, *([picks] if starts is None else [picks, starts])) if c is not None]
    rotation, direction = [c[0] for c in changes], [c[1] for c in changes]
    if not rotation:
        return float("inf"), float("inf")
    return float(np.sqrt(np.mean(np.square(rotation)))), float(np.sqrt(np.mean(np.square(direction))))


def estimate_focal(points_a: np.ndarray, points_b: np.ndarray, width: int, height: int,
                   fov_range_deg: tuple[float, float] = (30.0, 130.0), pixel_aspect: float = 1.0
                   ) -> tuple[float, float]:
    """Focal length fx (pixels; fy = fx / ``pixel_aspect``, principal point at the image centre) from two views'
    (M, 2) matches.

    The fundamental matrix is fitted once (MAGSAC++); for each focal length f, E = K^T F K is an essential
    matrix only if its two non-zero singular values are equal, so f minimises (s1 - s2) / (s1 + s2) (Mendonca and
    Cipolla). Returns (f, basin): basin = max / min of the focal lengths whose cost is within twice the best,
    near 1 for a sharp minimum, large when the motion leaves f undetermined (forward translation)."""
    try:
        F, mask = cv2.findFundamentalMat(points_a, points_b, cv2.USAC_MAGSAC, 1.0, 0.9999)
    except cv2.error as e:
        raise ReconstructionError(f"no fundamental matrix fits the matches: {e.err}") from None
    if F is None or F.shape != (3, 3):
        raise ReconstructionError("no fundamental matrix fits the matches (degenerate motion or scene)")
    cx, cy = width / 2 - 0.5, height / 2 - 0.5

    def cost(f):
        Kf = np.array([[f, 0, cx], [0, f / pixel_aspect, cy], [0, 0, 1]])
        s = np.linalg.svd(Kf.T @ F @ Kf, compute_uv=False)
        return (s[0] - s[1]) / (s[0] + s[1])

    lo, hi = (width / 2 / np.tan(np.radians(d) / 2) for d in fov_range_deg[::-1])
    grid = np.geomspace(lo, hi, 200)
    costs = np.array([cost(f) for f in grid])
    k = int(np.argmin(costs))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    for _ in range(40):                                                  # golden-section refinement
        m1, m2 = b - 0.618 * (b - a), a + 0.618 * (b - a)
        a, b = (a, m2) if cost(m1) < cost(m2) else (m1, b)
    f = (a + b) / 2
    within = np.append(grid[costs <= 2 * cost(f) + 1e-9], f)      # f too: a minimum sharper than the grid
    return float(f), float(within.max() / within.min())
