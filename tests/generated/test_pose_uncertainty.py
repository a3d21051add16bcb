"""On a well-posed generated pair the pose uncertainty, with the robust fit redone on every resample, stays as
small as refining alone says, and the true error is within it."""
import cv2
import numpy as np

from cipher.cipher_addon.core.base.conventions import c2w_gl_to_w2c_cv
from cipher.cipher_addon.core.geometry.two_view import (direction_error_deg, match_features, pose_uncertainty,
    refine_pose, relative_from_poses, relative_pose)

from dataset_helpers import load, pair_scene
from core.test_pose_basins import refined_only_spread


def test_a_well_posed_pair_keeps_a_small_spread(tmp_path):
    path = pair_scene(tmp_path / "culvert")
    tf, _, _, K = load(path)
    a, b = 0, 16                                                         # 0.48 m forward
    grey = [cv2.imread(str(path / tf["frames"][i]["file_path"]), cv2.IMREAD_GRAYSCALE) for i in (a, b)]
    pose = relative_pose(*match_features(*grey), K)
    R, t = refine_pose(pose.points_a, pose.points_b, K, pose.R, pose.t)
    w2c = [c2w_gl_to_w2c_cv(np.array(tf["frames"][i]["transform_matrix"])) for i in (a, b)]
    error = direction_error_deg(t, relative_from_poses(*w2c)[1])
    _, direction_rms = pose_uncertainty(pose.points_a, pose.points_b, K, R, t)
    refined = refined_only_spread(pose.points_a, pose.points_b, K, R, t)
    assert direction_rms < 2.0 and direction_rms < 1.5 * refined + 0.1, (direction_rms, refined)
    assert error < 3 * direction_rms + 0.5, (error, direction_rms)
