"""In the valley of poses that forward travel along a pipe leaves (tests/core/test_pose_valley.py), the pose that
the robust fits of many halves of the matches agree on (``consensus_pose``) lands nearer the truth than one fit;
where the matches fix the pose, it keeps it."""
import numpy as np

from cipher.cipher_addon.core.geometry.two_view import (consensus_pose, direction_error_deg, refine_pose,
    relative_pose)

from core.test_pose_valley import K, pipe_matches


def _errors(travel: float, noise_px: float, draws: int) -> tuple[np.ndarray, np.ndarray]:
    """Direction errors, degrees, of the single refined fit and of the consensus over ``draws`` seeded draws."""
    single, consensus = [], []
    for seed in range(draws):
        pa, pb, t_true = pipe_matches(np.random.default_rng(seed), travel, noise_px)
        fit = relative_pose(pa, pb, K)
        single.append(direction_error_deg(refine_pose(fit.points_a, fit.points_b, K, fit.R, fit.t)[1], t_true))
        chosen = consensus_pose(pa, pb, K)
        assert len(chosen.points_a) >= 30
        consensus.append(direction_error_deg(chosen.t, t_true))
    return np.array(single), np.array(consensus)


def test_the_consensus_lands_nearer_the_truth_in_the_valley():
    single, consensus = _errors(0.1, 0.7, 12)
    rms = [float(np.sqrt(np.mean(np.square(e)))) for e in (single, consensus)]
    # Measured: RMS 26.9 degrees for the single fit (4-51), 12.6 for the consensus (at most 26).
    assert rms[1] < 0.7 * rms[0], rms
    pa, pb, _ = pipe_matches(np.random.default_rng(0), 0.1, 0.7)
    assert consensus_pose(pa, pb, K).t.tolist() == consensus_pose(pa, pb, K).t.tolist()   # seeded


def test_a_well_posed_pair_keeps_its_fit():
    """Four times the travel closes the valley: the consensus is about as good as the single fit."""
    single, consensus = _errors(0.4, 0.5, 6)
    # Measured: at most 2.1 degrees for the single fit, 2.5 for the consensus (the medoid of all fits, without the
    # cost margin: 9.8).
    assert consensus.max() < max(1.5 * single.max(), 3.0), (single, consensus)
