"""The bundle adjustment with frames between the chosen ones: which frames, their interpolated cameras, and the
chosen cameras it gives back recovered from a disturbance (a pipe's wall seen only near each camera, as in a dark
culvert)."""
import cv2
import numpy as np

from cipher.cipher_addon.core.base.conventions import project
from cipher.cipher_addon.core.mapping.bundle import adjust_with_frames_between, cameras_between, frames_between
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
