"""Two-view pose and triangulation against the generator's true poses and surface."""
import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.conventions import c2w_gl_to_w2c_cv
from cipher.cipher_addon.core.geometry.two_view import (direction_error_deg, match_features, relative_from_poses,
    relative_pose, rotation_error_deg, triangulate)
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

from dataset_helpers import load


@pytest.fixture(scope="module")
def culvert(tmp_path_factory):
    out = tmp_path_factory.mktemp("two_view")
    generate(with_overrides(SceneConfig(), dict(engine="workbench", frames=12, diameter=1.5, seed=4,
                                                degrade="clean", resolution="320x180")), out)
    return out


def test_pose_and_points_match_the_truth(culvert):
    tf, _, truth, K = load(culvert)
    a, b = 0, 8  # 0.24 m forward
    grey = [cv2.imread(str(culvert / tf["frames"][i]["file_path"]), cv2.IMREAD_GRAYSCALE) for i in (a, b)]
    pa, pb = match_features(*grey)
    pose = relative_pose(pa, pb, K)
    w2c = [c2w_gl_to_w2c_cv(np.array(tf["frames"][i]["transform_matrix"])) for i in (a, b)]
    R_true, t_true = relative_from_poses(*w2c)
    assert rotation_error_deg(pose.R, R_true) < 1.0
    assert direction_error_deg(pose.t, t_true) < 5.0
    X, parallax, reproj, front = triangulate(pose.points_a, pose.points_b, K, pose.R, pose.t)
    good = front & (reproj < 1.5) & (parallax > 1.0)
    assert good.sum() > 50
    # Scale from the true baseline, then into the world: the points lie on the culvert's surface.
    scale = np.linalg.norm(t_true)
    c2w_a = np.linalg.inv(w2c[0])
    world = (X[good] * scale) @ c2w_a[:3, :3].T + c2w_a[:3, 3]
    s, signed = truth.profile.closest(world[:, [0, 2]])
    err = np.abs(signed - truth.wall_offset(s, world[:, 1]))
    on_floor = world[:, 2] < (truth.floor_height or -1) + 0.05
    err[on_floor] = np.abs(world[on_floor, 2] - truth.floor_height)
    assert np.median(err) < 0.02
