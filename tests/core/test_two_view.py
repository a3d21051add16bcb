"""Two-view pose without the generator: degenerate input, and the pose uncertainty on synthetic matches of known
motion."""
import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.geometry.two_view import (HOMOGRAPHY_MODELS, WRONG_INTRINSICS_GRIC, ReconstructionError,
    direction_error_deg, fundamental_preference, pose_uncertainty, refine_pose, relative_pose, rotation_error_deg,
    two_view_model)
from cipher.cipher_addon.core.splats.reconstruct import pose_warning


def test_degenerate_input_is_a_clear_error():
    K = np.array([[200.0, 0, 160], [0, 200, 90], [0, 0, 1]])
    with pytest.raises(ReconstructionError, match="matches"):
        relative_pose(np.zeros((3, 2)), np.zeros((3, 2)), K)
    pts = np.random.default_rng(0).uniform(0, 300, (60, 2))
    with pytest.raises(ReconstructionError):
        relative_pose(pts, pts.copy(), K)  # no motion at all


def _noisy_matches(rng, K, R, t, noise_px, n=150):
    """Points inside a pipe-like volume seen by camera A (identity) and B (R, t), projected with noise."""
    X = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n), rng.uniform(1.5, 6, n)])
    uv = []
    for Rc, tc in ((np.eye(3), np.zeros(3)), (R, t)):
        x = (X @ Rc.T + tc) @ K.T
        uv.append(x[:, :2] / x[:, 2:] + rng.normal(0, noise_px, (n, 2)))
    return uv


def _estimate(pa, pb, K):
    """The pose as ``reconstruct`` estimates it -> (R, t, (rotation RMS, direction RMS) in degrees)."""
    pose = relative_pose(pa, pb, K, threshold_px=2.0)
    R, t = refine_pose(pose.points_a, pose.points_b, K, pose.R, pose.t)
    return R, t, pose_uncertainty(pose.points_a, pose.points_b, K, R, t, threshold_px=2.0)


def test_pose_uncertainty_predicts_the_scatter_of_repeated_estimates():
    """Monte Carlo: over many noisy draws of the same two views (0.3 baseline units of travel, 0.5 px noise),
    the RMS errors of the estimates match the RMS that each estimate predicts from its own matches."""
    rng = np.random.default_rng(3)
    K = np.array([[300.0, 0, 160], [0, 300, 90], [0, 0, 1]])
    R = cv2.Rodrigues(np.radians([2.0, 5.0, 1.0]))[0]
    t = np.array([0.2, -0.1, 1.0]) * 0.3 / np.linalg.norm([0.2, -0.1, 1.0])
    errors, predicted = [], []
    for _ in range(40):
        Re, te, rms = _estimate(*_noisy_matches(rng, K, R, t, 0.5), K)
        errors.append((rotation_error_deg(Re, R), direction_error_deg(te, t)))
        predicted.append(rms)
    ratio = np.sqrt(np.mean(np.square(errors), axis=0)) / np.mean(predicted, axis=0)
    assert (0.7 < ratio).all() and (ratio < 1.4).all(), ratio


def test_pose_uncertainty_grows_as_the_travel_shrinks_and_flags_a_near_rotation():
    rng = np.random.default_rng(5)
    K = np.array([[300.0, 0, 160], [0, 300, 90], [0, 0, 1]])
    R = cv2.Rodrigues(np.radians([0.0, 8.0, 0.0]))[0]
    direction = []
    for travel in (0.4, 0.1, 0.03):  # baseline units; the points are 1.5 to 6 away
        rms = []
        for _ in range(4):
            rms.append(_estimate(*_noisy_matches(rng, K, R, np.array([0.1, 0.0, 1.0]) * travel, 0.5, n=300), K)[2][1])
        direction.append(np.median(rms))
    assert direction[0] < 1.0 and direction[0] < direction[1] < direction[2], direction
    assert pose_warning(direction[2]) is not None, direction
    assert pose_warning(direction[0]) is None


def test_colmaps_model_selection_tells_a_homography_from_a_motion_with_depth():
    rng = np.random.default_rng(3)
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.02, 0.15, 0.01]))[0]
    general = _noisy_matches(rng, K, R, np.array([0.5, 0.05, 0.2]), 0.5, n=400)
    turn = _noisy_matches(rng, K, R, np.zeros(3), 0.5, n=400)
    X = np.column_stack([rng.uniform(-1, 1, 400), rng.uniform(-0.7, 0.7, 400)])
    X = np.column_stack([X, 3 + 0.5 * X[:, 0]])                          # every point on one plane
    flat = [(P @ K.T)[:, :2] / (P @ K.T)[:, 2:] + rng.normal(0, 0.5, (400, 2))
            for P in (X, X @ R.T + np.array([0.5, 0.05, 0.2]))]
    # Inliers within 2 px: 6 times the median Sampson distance of 0.5 px noise (0.32 px), as reconstruct sets it;
    # at 1 px a pure turn passes for a general motion in 6 seeds of 6, at 1.6 px in none.
    assert two_view_model(*general, K, 320, 240, 2.0) == "CALIBRATED"
    assert two_view_model(*turn, K, 320, 240, 2.0) in HOMOGRAPHY_MODELS
    assert two_view_model(*flat, K, 320, 240, 2.0) in HOMOGRAPHY_MODELS


def test_a_model_check_that_could_not_run_is_said():
    from cipher.cipher_addon.core.splats.reconstruct import ReconstructionInfo

    info = dict(matches=500, inliers=400, sparse_points=300, sampson_median_px=0.3, pose_rms_rotation_deg=0.1,
                pose_rms_direction_deg=1.0, prior="cylinder")
    assert ReconstructionInfo(two_view_model="CALIBRATED", **info).warnings == []
    assert "pycolmap is not installed" in ReconstructionInfo(two_view_model=None, **info).warnings[0]
    assert "homography" in ReconstructionInfo(two_view_model="PLANAR_OR_PANORAMIC", **info).warnings[0]
    wrong = ReconstructionInfo(two_view_model="CALIBRATED", fundamental_preference=WRONG_INTRINSICS_GRIC + 1, **info)
    assert "focal length is likely wrong" in wrong.warnings[0]
    close = ReconstructionInfo(two_view_model="CALIBRATED", fundamental_preference=WRONG_INTRINSICS_GRIC - 1, **info)
    assert close.warnings == []


def _with_outliers(rng, matches, share, width=320, height=240):
    """(M, 2) matches with ``share`` of them replaced by random pixels in b."""
    pa, pb = matches
    pb = pb.copy()
    wrong = rng.random(len(pb)) < share
    pb[wrong] = rng.uniform((0, 0), (width, height), (wrong.sum(), 2))
    return pa, pb


def test_a_wrong_focal_length_is_told_where_the_motion_fixes_it_and_the_true_one_never_is():
    """A camera head turning 15 degrees while it travels (0.5 px noise, 30 % outliers; with 40 % and a 9 degree turn
    1.6 times the focal length gave 12.5-41, not always past the threshold): with the true focal length a
    fundamental matrix gains nothing over the motion on any seed; 0.6 or 1.6 times it and the matches call for the
    fundamental matrix. Forward travel without a turn cannot tell the focal length, and says nothing either way."""
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    turn = cv2.Rodrigues(np.radians([5.0, 15.0, 2.0]))[0]
    for seed in range(4):
        rng = np.random.default_rng(seed)
        turning = _with_outliers(rng, _noisy_matches(rng, K, turn, np.array([0.3, 0.05, 0.4]), 0.5, n=300), 0.3)
        forward = _with_outliers(rng, _noisy_matches(rng, K, np.eye(3), np.array([0.0, 0.0, 0.5]), 0.5, n=300), 0.3)
        for scale in (1.0, 0.6, 1.6):
            Ks = np.diag([scale, scale, 1.0]) @ K
            Ks[:2, 2] = K[:2, 2]
            found = {}
            for name, (pa, pb) in (("turning", turning), ("forward", forward)):
                R, t, _ = _estimate(pa, pb, Ks)
                found[name] = fundamental_preference(pa, pb, Ks, R, t)
            if scale == 1.0:
                assert found["turning"] < WRONG_INTRINSICS_GRIC / 2, (seed, found)
            else:
                assert found["turning"] > WRONG_INTRINSICS_GRIC, (seed, scale, found)
            assert found["forward"] < WRONG_INTRINSICS_GRIC, (seed, scale, found)
