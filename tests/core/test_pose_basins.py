"""The pose uncertainty sees a second basin: on the real TUM pair (direction of travel about 10 degrees off) the
robust fit redone on resampled matches spreads widely, where refining alone from the estimate did not."""
from pathlib import Path

import cv2
import numpy as np

from cipher.cipher_addon.core.geometry.two_view import (direction_error_deg, match_features, pose_uncertainty,
    refine_pose, relative_from_poses, relative_pose)
from cipher.cipher_addon.core.splats.reconstruct import pose_warning

from core.test_reconstruct import TUM, _tum_pose


def refined_only_spread(pa, pb, K, R, t, resamples=24, seed=0) -> float:
    """The direction RMS, degrees, of ``refine_pose`` alone from (R, t) on bootstrap resamples of the matches (what
    the uncertainty measured before it redid the robust fit): it stays in the basin it starts in."""
    rng = np.random.default_rng(seed)
    errors = []
    for _ in range(resamples):
        pick = rng.integers(0, len(pa), len(pa))
        errors.append(direction_error_deg(refine_pose(pa[pick], pb[pick], K, R, t)[1], t))
    return float(np.sqrt(np.mean(np.square(errors))))


def test_a_real_pair_in_a_wrong_basin_gets_a_large_spread():
    K = np.loadtxt(TUM / "kinect_params.txt")
    grey = [cv2.imread(str(TUM / f"img_{n}.png"), cv2.IMREAD_GRAYSCALE) for n in ("prev", "curr")]
    pose = relative_pose(*match_features(*grey), K)
    R, t = refine_pose(pose.points_a, pose.points_b, K, pose.R, pose.t)
    error = direction_error_deg(t, relative_from_poses(_tum_pose("prev"), _tum_pose("curr"))[1])
    rotation_rms, direction_rms = pose_uncertainty(pose.points_a, pose.points_b, K, R, t)
    refined = refined_only_spread(pose.points_a, pose.points_b, K, R, t)
    # Measured: the direction of travel 10.5 degrees off; refining alone +-3.2, the whole fit +-6.8 (flagged).
    assert error > 5.0, error
    assert refined < 5.0 and pose_warning(refined) is None, refined
    assert direction_rms > 1.5 * refined and direction_rms > 0.5 * error, (direction_rms, refined, error)
    assert pose_warning(direction_rms) is not None
    assert pose_uncertainty(pose.points_a, pose.points_b, K, R, t) == (rotation_rms, direction_rms)  # seeded
