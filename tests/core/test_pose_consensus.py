"""Forward travel along a pipe, seen by a narrow, low-resolution camera, leaves a valley of poses about as good as
each other (a turn of a degree trades for a direction of travel tens of degrees off): one robust fit lands
anywhere in it, the pose that the robust fits of many halves of the matches agree on (``consensus_pose``) lands
nearer the truth; where the single fit explains all matches better, it is kept."""
import cv2
import numpy as np

from cipher.cipher_addon.core.geometry.two_view import (CONSENSUS_COST_TIE, _huber, consensus_pose,
    direction_error_deg, refine_pose, relative_pose, sampson_px)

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


def _errors(travel: float, noise_px: float, draws: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Direction errors, degrees, of the single refined fit and of the consensus over ``draws`` seeded draws, and
    how many draws kept the single fit."""
    single, consensus, kept = [], [], 0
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
    return np.array(single), np.array(consensus), kept


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def test_the_consensus_lands_nearer_the_truth_in_the_valley():
    single, consensus, kept = _errors(0.1, 0.7, 12)
    # Measured: RMS 26.9 degrees for the single fit (4-51), 13.3 for the consensus (3-28; the single fit kept on 2).
    assert _rms(consensus) < 0.7 * _rms(single), (single, consensus)
    pa, pb, _ = pipe_matches(np.random.default_rng(0), 0.1, 0.7)
    assert consensus_pose(pa, pb, K).t.tolist() == consensus_pose(pa, pb, K).t.tolist()   # seeded


def test_a_well_posed_pair_keeps_its_fit():
    """Four times the travel closes the valley: the halves agree with the single fit (at most 2.1 degrees off),
    which is kept bit for bit."""
    single, consensus, kept = _errors(0.4, 0.5, 6)
    assert kept == 6 and single.max() < 3.0, (single, consensus)
