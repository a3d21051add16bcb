"""The parts of cipher map on constructed inputs with known answers: the bundle adjustment (pycolmap) on a scene
whose cameras were disturbed, the fusion's deduplication, Gaussians carried by a similarity, the truth's figures,
and bad settings refused in one line."""
import cv2
import numpy as np
import pytest

from cipher.cipher_addon.cli import main
from cipher.cipher_addon.core.base.conventions import c2w_gl_to_w2c_cv, project
from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.cipher_addon.core.geometry.align import Sim3, umeyama
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.mapping.bundle import bundle_adjust
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.cipher_addon.core.mapping.fuse import fuse, moved
from cipher.cipher_addon.core.mapping.link import Features
from cipher.cipher_addon.core.mapping.measure import against_truth, drift_per_stretch

K = np.array([[120.0, 0, 79.5], [0, 120.0, 44.5], [0, 0, 1]])
SIZE = (160, 90)


def _camera(y: float, yaw_deg: float = 0.0) -> np.ndarray:
    """c2w_gl of a camera at (0, y, 0.7) looking along +Y (turned by yaw about +Z), image up +Z."""
    look = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])                 # columns: right, up, back
    turn = cv2.Rodrigues(np.array([0, 0, np.radians(yaw_deg)]))[0]
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = turn @ look, [0, y, 0.7]
    return c2w


def _tube(n: int, rng) -> np.ndarray:
    """(n, 3) points on the wall of a 1.4 m pipe along +Y between y = 1 and 6."""
    angle, y = rng.uniform(0, 2 * np.pi, n), rng.uniform(1.0, 6.0, n)
    return np.stack([0.7 * np.sin(angle), y, 0.7 + 0.7 * np.cos(angle)], 1)


def test_bundle_adjustment_recovers_disturbed_cameras():
    rng = np.random.default_rng(1)
    points = _tube(3000, rng)
    descriptors = rng.uniform(0, 100, (len(points), 128)).astype(np.float32)   # one per point, seen alike
    truth = np.stack([_camera(0.15 * i, 2.0 * np.sin(i)) for i in range(8)])
    truth[:, 0, 3] = 0.02 * np.cos(np.arange(8))                         # a vehicle's sway
    features = []
    for c2w in truth:
        uv, z = project(points, K, c2w)
        seen = (z > 0.2) & (uv[:, 0] > 0) & (uv[:, 0] < SIZE[0] - 1) & (uv[:, 1] > 0) & (uv[:, 1] < SIZE[1] - 1)
        features.append(Features(uv[seen] + rng.normal(0, 0.3, (seen.sum(), 2)),
                                 descriptors[seen] + rng.normal(0, 1, (seen.sum(), 128)).astype(np.float32)))
    disturbed = truth.copy()
    for i in range(2, len(truth)):                                       # the gauge's two cameras stay
        turn = cv2.Rodrigues(rng.normal(0, np.radians(1.0), 3))[0]
        disturbed[i, :3, :3] = turn @ truth[i, :3, :3]
        disturbed[i, :3, 3] += rng.normal(0, 0.03, 3)
    before = against_truth(disturbed, truth, metric=False)["trajectory_rmse_m"]
    adjusted = bundle_adjust(features, K, SIZE, disturbed, window=3, max_error_px=3.0)
    after = against_truth(adjusted.c2w, truth, metric=False)["trajectory_rmse_m"]
    assert adjusted.report["reprojection_px_after"]["median"] < 0.5 < adjusted.report["reprojection_px_before"][
        "median"]
    assert after < 0.1 * before and after < 0.003
    rotation = [np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ t[:3, :3]) - 1) / 2, -1, 1)))
                for a, t in zip(adjusted.c2w, truth)]
    assert max(rotation) < 0.1


def _gaussians(means, colour):
    n = len(means)
    return Gaussians(means=np.asarray(means, np.float32), scales=np.full((n, 3), 0.001, np.float32),
                     rotations=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
                     opacities=np.full(n, 0.8, np.float32),
                     sh=np.full((n, 1, 3), (colour - 0.5) / SH_C0, np.float32))


def test_fusion_keeps_the_better_verified_pair_where_they_overlap():
    rng = np.random.default_rng(2)
    a = rng.uniform([0, 0, 0], [1.0, 0.1, 0.1], (4000, 3))               # pair 0: x in [0, 1]
    b = rng.uniform([0.5, 0, 0], [1.5, 0.1, 0.1], (4000, 3))             # pair 1: x in [0.5, 1.5]
    conf_a = np.where(a[:, 0] > 0.5, 0.2, 0.9)                           # pair 0 is weak in the overlap
    conf_b = np.full(len(b), 0.7)
    fused, record = fuse([(_gaussians(a, 0.2), conf_a), (_gaussians(b, 0.8), conf_b)], voxel=0.05)
    x, from_b = fused.means[:, 0], fused.colours[:, 0] > 0.5
    inner = (x > 0.55) & (x < 0.95)                                      # cubes wholly inside the overlap
    assert from_b[inner].all()
    assert (~from_b[x < 0.5]).all() and from_b[x > 1.0].all()
    assert (~from_b[x < 0.5]).sum() == (a[:, 0] < 0.5).sum()              # a pair's own are never thinned
    assert record["before"] == 8000 and record["after"] == len(fused)


def test_moved_gaussians_carry_their_shape():
    rng = np.random.default_rng(3)
    g = _gaussians(rng.normal(size=(5, 3)), 0.5)
    q = rng.normal(size=(5, 4))
    g.rotations = (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)
    g.scales = rng.uniform(0.01, 0.1, (5, 3)).astype(np.float32)
    R = cv2.Rodrigues(np.array([0.3, -0.5, 1.1]))[0]
    sim3 = Sim3(2.5, R, np.array([1.0, 2.0, 3.0]))
    out = moved(g, sim3)

    def covariance(gs):
        w, x, y, z = gs.rotations.astype(float).T
        rot = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1).reshape(-1, 3, 3)
        return rot @ np.apply_along_axis(np.diag, 1, gs.scales.astype(float) ** 2) @ rot.transpose(0, 2, 1)

    assert np.allclose(out.means, sim3.apply(g.means), atol=1e-5)
    assert np.allclose(covariance(out), 2.5 ** 2 * R @ covariance(g) @ R.T, atol=1e-6)


def test_figures_against_the_truth():
    truth = np.stack([_camera(0.5 * i) for i in range(41)])              # 20 m straight
    truth[:, 0, 3] = 0.05 * np.sin(np.arange(41))                        # not collinear
    sim3 = Sim3(0.37, cv2.Rodrigues(np.array([0.2, 0.1, -0.4]))[0], np.array([3.0, -1.0, 2.0]))
    est = sim3.inverse().apply_c2w(truth)
    exact = against_truth(est, truth, metric=False)
    assert exact["trajectory_rmse_m"] < 1e-9 and abs(exact["alignment_scale"] - 0.37) < 1e-9
    assert abs(exact["path_length_m"] - np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1))) < 1e-9
    assert "scale_error_pct" not in exact
    metric = against_truth(Sim3(1.02, np.eye(3), np.zeros(3)).apply_c2w(truth), truth, metric=True)
    assert abs(metric["scale_error_pct"] - 2.0) < 1e-6
    centres = truth[:, :3, 3]
    bent = centres + np.outer(np.linspace(0, 1, 41), [0.0, 0.0, 0.4])    # 0.4 m up over 20 m: 0.2 m per 10 m
    identity = Sim3(1.0, np.eye(3), np.zeros(3))
    assert abs(drift_per_stretch(bent, centres, identity) - 0.2) < 0.01


@pytest.mark.parametrize("settings, named", [(dict(diameter=1.5, width=2.0, height=1.0), "either"),
                                             (dict(width=2.0), "go together"), (dict(diameter=50.0), "diameter"),
                                             (dict(stretch_frames=48, max_stretch_frames=24), "max_stretch")])
def test_bad_map_settings_are_refused(settings, named):
    with pytest.raises(ConfigError, match=named):
        MapConfig(**settings).validate()


def test_cli_refuses_a_width_without_a_height(tmp_path, capsys):
    assert main(["map", str(tmp_path), "--out", str(tmp_path / "m"), "--width", "2"]) == 2
    err = capsys.readouterr().err
    assert "width and map.height go together" in err and "Traceback" not in err


def test_components_are_the_graphs_connected_parts():
    # Against a breadth-first search on the same random graph: each item named by its component's smallest member.
    from cipher.cipher_addon.core.mapping.components import components

    rng = np.random.default_rng(3)
    count = 200
    edges = [tuple(int(v) for v in e) for e in rng.integers(0, count, (150, 2))]
    near = {i: set() for i in range(count)}
    for a, b in edges:
        near[a].add(b)
        near[b].add(a)
    expected = np.full(count, -1)
    for start in range(count):
        if expected[start] < 0:
            expected[start], todo = start, [start]
            while todo:
                for n in near[todo.pop()]:
                    if expected[n] < 0:
                        expected[n] = start
                        todo.append(n)
    assert np.array_equal(components(count, iter(edges)), expected)
    assert np.array_equal(components(3, []), [0, 1, 2])


def _features_seen(points, descriptors, c2w, rng) -> Features:
    """The tube's points a camera sees, as features with 0.3 px noise and their points' descriptors, disturbed."""
    uv, z = project(points, K, c2w)
    seen = (z > 0.2) & (uv[:, 0] > 0) & (uv[:, 0] < SIZE[0] - 1) & (uv[:, 1] > 0) & (uv[:, 1] < SIZE[1] - 1)
    return Features(uv[seen] + rng.normal(0, 0.3, (seen.sum(), 2)),
                    descriptors[seen] + rng.normal(0, 1, (seen.sum(), 128)).astype(np.float32))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_turn_of_the_head_is_told_from_travel_forward_and_back(seed):
    # A camera in a pipe: turned 6-10 degrees on the spot (a head turn: no travel), against 10 cm forward and 10 cm
    # back (a reverse) with a slight turn; only the turn is passed over.
    from cipher.cipher_addon.core.mapping.link import turn_without_travel

    rng = np.random.default_rng(seed)
    points = _tube(4000, rng)
    descriptors = rng.uniform(0, 100, (len(points), 128)).astype(np.float32)
    here = _features_seen(points, descriptors, _camera(2.0), rng)
    turned = _features_seen(points, descriptors, _camera(2.0, rng.uniform(6, 10)), rng)
    forward = _features_seen(points, descriptors, _camera(2.1, 1.0), rng)
    back = _features_seen(points, descriptors, _camera(1.9, -1.0), rng)
    assert "turn without travel" in turn_without_travel(here, turned, K)
    assert turn_without_travel(here, forward, K) is None
    assert turn_without_travel(here, back, K) is None
    assert turn_without_travel(back, here, K) is None
    few = Features(here.points[:12], here.descriptors[:12])              # too few matches to tell: not refused
    assert turn_without_travel(few, turned, K) is None


def test_a_box_side_the_fit_did_not_see_gives_no_scale():
    # Box fits in their pairs' units (each pair's unit 1/scale map units): a side without points is only a bound,
    # so that half extent says nothing about the size; the width and height seen on both sides give the scale.
    from types import SimpleNamespace

    from cipher.cipher_addon.core.mapping.job import _nominal_scale

    def pair(half_width, half_height, observed):
        pipe = {"shape": "box", "half_width": half_width, "half_height": half_height, "observed_sides": observed,
                "across": [1.0, 0.0, 0.0]}
        return SimpleNamespace(rec=SimpleNamespace(info=SimpleNamespace(pipe=pipe, verified_fraction=(0.2, 0.2))))

    # The true box: 2.4 m wide, 1.6 m high; the map's unit is 0.2 m (half width 6, half height 4 map units).
    chain = SimpleNamespace(pairs=[pair(3.0, 9.0, [True, True, False, True]),     # floor unseen: height a bound
                                   pair(6.0, 4.0, [True, True, True, True]),
                                   pair(1.5, 1.0, [True, True, True, True]),
                                   pair(20.0, 2.0, [False, True, True, True])])   # one wall unseen
    to_map = [Sim3(s, np.eye(3), np.zeros(3)) for s in (2.0, 1.0, 4.0, 2.0)]
    metres, measured = _nominal_scale(MapConfig(width=2.4, height=1.6), chain, to_map)
    assert measured["estimates"] == 6
    assert abs(metres - 0.2) < 1e-12 and np.allclose(measured["quartiles_pct"], 0.0, atol=1e-9)


def test_a_shared_frame_joins_two_pairs_by_its_camera_and_depth_ratio():
    # Two pairs' reconstructions of frames (3, 7) and (7, 12), the later one in a world moved by a known similarity;
    # frame 7's depths in the later pair are the earlier's over its scale, a few off (outliers): the link found
    # through the shared frame is that similarity.
    from types import SimpleNamespace

    from cipher.cipher_addon.core.mapping.link import through_shared_frame

    rng = np.random.default_rng(4)
    truth = Sim3(0.6, cv2.Rodrigues(np.array([0.1, -0.3, 0.2]))[0], np.array([0.5, 2.0, -1.0]))   # later -> earlier
    cameras = {f: _camera(0.1 * f, 3.0 * np.sin(f)) for f in (3, 7, 12)}
    depth = rng.uniform(0.5, 3.0, (90, 160))
    depth[rng.uniform(size=depth.shape) < 0.8] = 0                       # few pixels verified
    later_depth = depth / truth.scale
    later_depth[rng.uniform(size=depth.shape) < 0.1] *= 1.5              # outliers
    earlier = ((3, 7), SimpleNamespace(depth=np.stack([depth, depth]), c2w_gl=np.stack([cameras[3], cameras[7]])))
    moved_back = truth.inverse().apply_c2w(np.stack([cameras[7], cameras[12]]))
    later = ((7, 12), SimpleNamespace(depth=np.stack([later_depth, later_depth]), c2w_gl=moved_back))
    link = through_shared_frame(earlier, later, 7, min_points=30, tolerance=0.03)
    assert link.method == "shared frame" and link.shared_frame == 7
    assert abs(link.sim3.scale / truth.scale - 1) < 1e-9 and np.allclose(link.sim3.R, truth.R, atol=1e-9)
    assert np.allclose(link.sim3.t, truth.t, atol=1e-9)
    assert 0.85 * (depth > 0).sum() < link.inliers < (depth > 0).sum()
    assert through_shared_frame(earlier, later, 7, min_points=int((depth > 0).sum()) + 1, tolerance=0.03) is None
