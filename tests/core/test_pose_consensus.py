"""Forward travel along a pipe, seen by a narrow, low-resolution camera, leaves a valley of poses about as good as
each other (a turn of a degree trades for a direction of travel tens of degrees off): one robust fit lands
anywhere in it, the pose that the robust fits of many halves of the matches agree on (``consensus_pose``) lands
nearer the truth; where the single fit explains all matches better, it is kept. The halves' fits disagree in the
valley (``halves_disagreement``), and the pose uncertainty can start from them instead of fitting the halves again."""
import cv2
import numpy as np

from cipher.cipher_addon.core.geometry.two_view import (CONSENSUS_COST_TIE, CONSENSUS_RESAMPLES, HALVES_WARNING_DEG,
    _huber, consensus_pose, direction_error_deg, halves_disagreement, pose_uncertainty, refine_pose, relative_pose,
    sampson_px)
from cipher.cipher_addon.core.splats.reconstruct import pose_warning

K = np.array([[152.5, 0, 127.5], [0, 114.4, 71.5], [0, 0, 1]])       # the ablation's 256x144 cctv camera
SIZE = (256, 144)


def pipe_matches(rng, travel: float, noise_px: float, n: int = 240, wrong: float = 0.5):
    """(n, 2) matches of points on a pipe's wall (radius 0.7, 0.5 to 6 ahead; the camera on its axis, looking along
    it) before and after ``travel`` forward with a turn of 0.15 degrees, with ``noise_px`` noise and a share
    ``wrong`` of them wrong -> (points a, points b, true unit direction of travel)."""
    angle, ahead = rng.uniform(0, 2 * np.pi, 4 * n), rng.uniform(0.5, 6, 4 * n)
    X = np.column_stack([0.7 * np.cos(angle), 0.7 * np.sin(angle), ahead])
    R = cv2.Rodrigues(np.radians([0.1, 0.1, 0.05]))[0]
    t = -R @ np.array([0.0, 0.0, travel])
    seen = []
    for Rc, tc in ((np.eye(3), np.zeros(3)), (R, t)):
        x = (X @ Rc.T + tc) @ K.T
        seen.append(x[:, :2] / x[:, 2:])
    inside = np.all([(p >= 0).all(axis=1) & (p < SIZE).all(axis=1) for p in seen], axis=0)
    pa, pb = (p[inside][:n] + rng.normal(0, noise_px, (n, 2)) for p in seen)
    bad = rng.random(n) < wrong
    pb[bad] = pa[bad] + rng.normal(0, 8, (bad.sum(), 2))
    return pa, pb, t / np.linalg.norm(t)


def _errors(travel: float, noise_px: float, draws: int) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """Direction errors, degrees, of the single refined fit and of the consensus over ``draws`` seeded draws, how
    many draws kept the single fit, and the halves' disagreement about the consensus (degrees)."""
    single, consensus, kept, disagreement = [], [], 0, []
    for seed in range(draws):
        pa, pb, t_true = pipe_matches(np.random.default_rng(seed), travel, noise_px)
        fit = relative_pose(pa, pb, K)
        R, t = refine_pose(fit.points_a, fit.points_b, K, fit.R, fit.t)
        chosen = consensus_pose(pa, pb, K)
        assert len(chosen.points_a) >= 30
        cost = [_huber(sampson_px(pa, pb, K, *pose), 1.0) for pose in ((chosen.R, chosen.t), (R, t))]
        assert cost[0] <= CONSENSUS_COST_TIE * cost[1], cost
        kept += chosen.t.tolist() == t.tolist() and len(chosen.points_a) == len(fit.points_a)
        single.append(direction_error_deg(t, t_true))
        consensus.append(direction_error_deg(chosen.t, t_true))
        assert 0 < len(chosen.halves) <= CONSENSUS_RESAMPLES
        disagreement.append(halves_disagreement(chosen.halves, chosen.t))
    return np.array(single), np.array(consensus), kept, np.array(disagreement)


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def test_the_consensus_lands_nearer_the_truth_in_the_valley():
    single, consensus, kept, disagreement = _errors(0.1, 0.7, 12)
    # Measured: RMS 26.9 degrees for the single fit (4-51), 13.3 for the consensus (3-28; the single fit kept on 2).
    assert _rms(consensus) < 0.7 * _rms(single), (single, consensus)
    # Measured: the halves' disagreement 3.7-19.1 degrees, 5 of the 12 draws flagged.
    assert (disagreement >= HALVES_WARNING_DEG).sum() >= 3, disagreement
    pa, pb, _ = pipe_matches(np.random.default_rng(0), 0.1, 0.7)
    assert consensus_pose(pa, pb, K).t.tolist() == consensus_pose(pa, pb, K).t.tolist()   # seeded


def test_a_well_posed_pair_keeps_its_fit():
    """Four times the travel closes the valley: the halves agree with the single fit (at most 2.1 degrees off),
    which is kept bit for bit."""
    single, consensus, kept, disagreement = _errors(0.4, 0.5, 6)
    assert kept == 6 and single.max() < 3.0, (single, consensus)
    assert disagreement.max() < HALVES_WARNING_DEG / 2, disagreement              # measured: 0.5-2.8 degrees


def test_the_pose_uncertainty_starts_from_the_halves_fits():
    """Given the consensus pose's robust fits of halves as starts, the pose uncertainty skips its own robust fits
    and still sees a well-posed pair's small uncertainty and a valley's larger one; no start, no estimate."""
    said = {}
    for travel, noise_px in ((0.4, 0.5), (0.1, 0.7)):
        pa, pb, _ = pipe_matches(np.random.default_rng(2), travel, noise_px)
        chosen = consensus_pose(pa, pb, K)
        inliers = chosen.points_a, chosen.points_b, K, chosen.R, chosen.t
        said[travel] = pose_uncertainty(*inliers, starts=chosen.halves)[1], pose_uncertainty(*inliers)[1]
        assert pose_uncertainty(*inliers, starts=()) == (float("inf"), float("inf"))
    # Measured: +-0.71 degrees on the well-posed pair, +-3.76 in the valley, with and without the starts alike.
    assert max(said[0.4]) < 3.0 and min(said[0.1]) > 2 * max(said[0.4]), said


def test_disagreeing_halves_are_warned_about():
    assert pose_warning(1.0, 0.0) is None
    assert "halves of the matches" in pose_warning(1.0, HALVES_WARNING_DEG)
    assert "+-6.0" in pose_warning(6.0, 1.0)
