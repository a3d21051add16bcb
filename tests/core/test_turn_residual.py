"""The selection's travel test (``pairs._turn_residual``): a turn of the camera, whatever the depths, is explained
by a pure turn; travel through a pipe is not. Matches are projected from points on a pipe's wall."""
import numpy as np
import pytest

from cipher.cipher_addon.core.selection.pairs import TURN_FOCALS, SelectionConfig, _turn_residual

W, H = 256, 144
DIAGONAL = float(np.hypot(W, H))


def _wall(count: int = 400, seed: int = 0) -> np.ndarray:
    """(N, 3) points on a 1.4 m pipe's wall, 0.6-4 m ahead of a camera on its axis (OpenCV axes: z ahead), spread
    evenly over the image (uniform in inverse depth)."""
    rng = np.random.default_rng(seed)
    angle, z = rng.uniform(0, 2 * np.pi, count), 1 / rng.uniform(1 / 4, 1 / 0.6, count)
    return np.stack([0.7 * np.cos(angle), 0.7 * np.sin(angle), z], 1)


def _turn(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    y, p = np.radians([yaw_deg, pitch_deg])
    yaw = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    pitch = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    return pitch @ yaw


def _matches(K, R, t, noise_px=0.0, seed=1):
    """Pixels of the wall points in camera a (identity) and b (X_b = R X + t), both in view."""
    X = _wall()
    Xb = X @ R.T + t
    pa, pb = (K @ (P / P[:, 2:]).T for P in (X, Xb))
    pa, pb = pa[:2].T, pb[:2].T
    inside = (Xb[:, 2] > 0.1) & np.all((pa >= 0) & (pa < [W, H]) & (pb >= 0) & (pb < [W, H]), axis=1)
    rng = np.random.default_rng(seed)
    pa, pb = pa[inside], pb[inside]
    return pa + rng.normal(0, noise_px, pa.shape), pb + rng.normal(0, noise_px, pb.shape)


ANAMORPHIC = np.array([[152.5, 0, 127.5], [0, 114.4, 71.5], [0, 0, 1]])
"""a 4:3 sensor delivered at 16:9 (fx = 4/3 fy), as the cctv preset"""


def test_a_turn_is_explained_exactly_with_the_camera_known_or_its_focal_length_on_the_grid():
    R = _turn(12, -7)
    pa, pb = _matches(ANAMORPHIC, R, np.zeros(3))
    assert len(pa) > 50 and np.median(np.linalg.norm(pb - pa, axis=1)) > 15       # the image moved a lot
    assert _turn_residual(pa, pb, ANAMORPHIC, (H, W)) < 1e-6
    focal = TURN_FOCALS[6] * W
    square = np.array([[focal, 0, (W - 1) / 2], [0, focal, (H - 1) / 2], [0, 0, 1]])
    pa, pb = _matches(square, R, np.zeros(3))
    assert _turn_residual(pa, pb, None, (H, W)) < 1e-6


@pytest.mark.parametrize("K", [ANAMORPHIC, None])
def test_a_noisy_turn_stays_below_the_threshold_and_travel_through_the_pipe_above_it(K):
    camera = ANAMORPHIC
    threshold = SelectionConfig().t_travel * DIAGONAL
    for seed, (yaw, pitch) in enumerate([(8, 0), (0, 10), (-15, 6)]):
        pa, pb = _matches(camera, _turn(yaw, pitch), np.zeros(3), noise_px=0.4, seed=seed)
        r = _turn_residual(pa, pb, K, (H, W))
        assert r < threshold, (r, threshold)
    for seed, centre in enumerate([(0, 0, 0.15), (0, 0, 0.3), (0.05, 0, 0.2)]):       # b's centre, metres
        R = _turn(2, 1)                                              # a crawler's heading wanders as it drives
        pa, pb = _matches(camera, R, -R @ np.array(centre), noise_px=0.4, seed=seed)
        r = _turn_residual(pa, pb, K, (H, W))
        assert r > 2 * threshold, (r, threshold)


def test_the_residual_is_the_motion_a_turn_cannot_explain():
    """Against the residual of the true turn (a turn, so at least the best one's): the fitted turn (a least-median
    fit from samples) leaves about as much, and not much less: the travel is not explained away."""
    R = _turn(3, -2)
    pa, pb = _matches(ANAMORPHIC, R, -R @ np.array([0.0, 0.0, 0.2]), noise_px=0.0)
    rays = np.column_stack([pa, np.ones(len(pa))]) @ np.linalg.inv(ANAMORPHIC).T
    turned = rays @ R.T @ ANAMORPHIC.T
    of_true_turn = np.median(np.linalg.norm(turned[:, :2] / turned[:, 2:] - pb, axis=1))
    fitted = _turn_residual(pa, pb, ANAMORPHIC, (H, W))
    assert fitted <= 1.05 * of_true_turn and fitted > 0.3 * of_true_turn, (fitted, of_true_turn)
