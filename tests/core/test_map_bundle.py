"""The map's bundle adjustment on constructed tracks with known answers: its screening (observations behind a
camera, off their point, of nearly parallel rays or left alone are dropped and counted by reason; wrong matches
along the epipolar lines of a repetitive wall do not reach the report's figures after the adjustment), and the
adjustment with frames between the chosen ones (which frames, their interpolated cameras, and the chosen cameras
it gives back recovered from a disturbance: a pipe's wall seen only near each camera, as in a dark culvert)."""
import cv2
import numpy as np

from cipher.cipher_addon.core.base.conventions import project
from cipher.cipher_addon.core.mapping.bundle import (Tracks, adjust_with_frames_between, bundle_adjust,
    cameras_between, frames_between, screen)
from cipher.cipher_addon.core.mapping.link import Features
from cipher.cipher_addon.core.mapping.measure import against_truth

K = np.array([[120.0, 0, 79.5], [0, 120.0, 44.5], [0, 0, 1]])
SIZE = (160, 90)


def _camera(y: float, yaw_deg: float = 0.0) -> np.ndarray:
    """c2w_gl of a camera at (0, y, 0.7) looking along +Y (turned by yaw about +Z), image up +Z."""
    look = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = cv2.Rodrigues(np.array([0, 0, np.radians(yaw_deg)]))[0] @ look, [0, y, 0.7]
    return c2w


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1))))


def test_screen_drops_each_kind_of_bad_observation_and_says_why():
    cameras = np.stack([_camera(0.0), _camera(0.2), _camera(0.4)])
    points = np.array([[0.3, 2.0, 0.9],        # 0: good in all three
                       [0.2, 2.5, 0.5],        # 1: one observation 20 px off -> 'off'
                       [0.1, 0.1, 0.7],        # 2: between the cameras: behind the last two -> 'behind' + 'lone'
                       [0.3, 1e5, 0.9],        # 3: at infinity, rays parallel -> 'flat'
                       [-0.3, 1.5, 0.4]])      # 4: good in two
    seen = [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2), (3, 0), (3, 2), (4, 1), (4, 2)]
    features = [Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32)) for _ in cameras]
    track, frame, keypoint = [], [], []
    for t, f in seen:
        uv, _ = project(points[t:t + 1], K, cameras[f])
        if (t, f) == (1, 2):
            uv = uv + [20.0, 0.0]
        keypoint.append(len(features[f].points))
        features[f] = Features(np.vstack([features[f].points, uv]), features[f].descriptors)
        track.append(t)
        frame.append(f)
    tracks = Tracks(np.array(frame), np.array(keypoint), np.array(track))
    kept, kept_points, dropped = screen(tracks, features, points, K, cameras, max_error_px=3.0)
    assert dropped == {"behind": 2, "off": 1, "flat": 2, "lone": 1}
    assert kept.count == 3 and np.allclose(kept_points, points[[0, 1, 4]])
    assert sorted(zip(kept.track, kept.frame)) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (2, 1), (2, 2)]


def test_wrong_matches_along_the_epipolar_lines_are_dropped_and_reported_apart():
    rng = np.random.default_rng(3)
    angle, y = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(1.0, 6.0, 3000)
    points = np.stack([0.7 * np.sin(angle), y, 0.7 + 0.7 * np.cos(angle)], 1)   # a 1.4 m pipe's wall
    descriptors = rng.uniform(0, 100, (len(points), 128)).astype(np.float32)
    truth = np.stack([_camera(0.15 * i) for i in range(8)])
    wrong = rng.choice(len(points), 300, replace=False)
    features = []
    for i, c2w in enumerate(truth):
        uv, z = project(points, K, c2w)
        if i == 5:                      # frame 5 matched to the wall 5 px farther out along the (radial) epipolar line
            radial = uv[wrong] - K[:2, 2]
            uv[wrong] += 5.0 * radial / np.linalg.norm(radial, axis=1, keepdims=True)
        seen = (z > 0.2) & (uv[:, 0] > 0) & (uv[:, 0] < SIZE[0] - 1) & (uv[:, 1] > 0) & (uv[:, 1] < SIZE[1] - 1)
        features.append(Features(uv[seen] + rng.normal(0, 0.3, (seen.sum(), 2)),
                                 descriptors[seen] + rng.normal(0, 1, (seen.sum(), 128)).astype(np.float32)))
    adjusted = bundle_adjust(features, K, SIZE, truth, window=3, max_error_px=3.0)
    report = adjusted.report
    off = sum(r["dropped_after"]["off"] for r in report["rounds"])
    assert off >= 20                                                    # the wrong matches found after adjusting
    after = report["reprojection_px_after"]
    assert after["rms"] < 0.6 and after["p90"] < 0.8                    # the report's figures leave them out
    assert against_truth(adjusted.c2w, truth, metric=False)["trajectory_rmse_m"] < 0.01


def test_frames_between_the_chosen_ones():
    assert frames_between([10, 14, 20], 3) == [13, 16, 19]
    assert frames_between([10, 14, 20], 0) == []
    assert frames_between([], 3) == []


def test_cameras_between_follow_the_line_and_the_turn():
    chosen, c2w = [0, 10, 30], np.stack([_camera(0.0), _camera(1.0, 10.0), _camera(2.0, 10.0)])
    between = cameras_between(chosen, c2w, [5, 10, 20])
    assert np.allclose(between[0][:3, 3], [0, 0.5, 0.7]) and np.allclose(between[2][:3, 3], [0, 1.5, 0.7])
    assert abs(_angle_deg(between[0], c2w[0]) - 5.0) < 1e-6 and abs(_angle_deg(between[0], c2w[1]) - 5.0) < 1e-6
    assert np.allclose(between[1], c2w[1]) and np.allclose(between[2][:3, :3], c2w[1][:3, :3])


def test_the_chosen_cameras_come_back_adjusted_with_the_frames_between():
    rng = np.random.default_rng(4)
    angle, y = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(0.3, 5.0, 6000)
    points = np.stack([0.7 * np.sin(angle), y, 0.7 + 0.7 * np.cos(angle)], 1)
    descriptors = rng.uniform(0, 100, (len(points), 128)).astype(np.float32)
    frames = list(range(25))
    truth = {f: _camera(0.05 * f, 1.5 * np.sin(f / 4)) for f in frames}
    features = {}
    for f, c2w in truth.items():
        uv, z = project(points, K, c2w)
        seen = (z > 0.2) & (z < 1.6) & (uv[:, 0] > 0) & (uv[:, 0] < SIZE[0] - 1) & (uv[:, 1] > 0) & (
            uv[:, 1] < SIZE[1] - 1)                                      # a dark culvert: only the near wall
        features[f] = Features(uv[seen] + rng.normal(0, 0.3, (seen.sum(), 2)),
                               descriptors[seen] + rng.normal(0, 1, (seen.sum(), 128)).astype(np.float32))
    chosen = frames[::6]
    true_chosen = np.stack([truth[f] for f in chosen])
    disturbed = true_chosen.copy()
    for i in range(2, len(chosen)):                                      # the gauge's two cameras stay
        disturbed[i, :3, :3] = cv2.Rodrigues(rng.normal(0, np.radians(1.0), 3))[0] @ disturbed[i, :3, :3]
        disturbed[i, :3, 3] += rng.normal(0, 0.02, 3)
    errors = {}
    for step in (0, 2):
        between = {f: features[f] for f in frames_between(chosen, step)}
        adjusted = adjust_with_frames_between(chosen, [features[f] for f in chosen], disturbed, between, K, SIZE,
                                              window=4, max_error_px=3.0)
        assert adjusted.report.get("frames_between", 0) == len(between) and len(adjusted.c2w) == len(chosen)
        errors[step] = (against_truth(adjusted.c2w, true_chosen, metric=False)["trajectory_rmse_m"],
                        max(_angle_deg(a, t) for a, t in zip(adjusted.c2w, true_chosen)),
                        adjusted.report["mean_track_length"])
    assert errors[0][2] < 2.2 < 4 < errors[2][2]                        # tracks of two frames, of four with them
    assert errors[2][0] < 0.5 * errors[0][0] and errors[2][1] < 0.35    # measured: 9.2 -> 4.2 mm, 0.48 -> 0.27 deg
