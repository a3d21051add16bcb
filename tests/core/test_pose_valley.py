"""Forward travel along a pipe, seen by a narrow, low-resolution camera, leaves a valley of poses about as good as
each other (a turn of a degree trades for a direction of travel tens of degrees off): one robust fit lands
anywhere in it, and the pose uncertainty must say how wide it is; with more travel the valley closes and the
uncertainty stays small."""
import cv2
import numpy as np

from cipher.cipher_addon.core.geometry.two_view import (direction_error_deg, pose_uncertainty, refine_pose,
    relative_pose)
from cipher.cipher_addon.core.splats.reconstruct import pose_warning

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


def _errors_and_said(travel: float, noise_px: float, draws: int) -> tuple[np.ndarray, np.ndarray]:
    """The direction errors of the pose as ``reconstruct`` fits it, and the uncertainty each says, degrees."""
    errors, said = [], []
    for seed in range(draws):
        pa, pb, t_true = pipe_matches(np.random.default_rng(seed), travel, noise_px)
        fit = relative_pose(pa, pb, K)
        R, t = refine_pose(fit.points_a, fit.points_b, K, fit.R, fit.t)
        errors.append(direction_error_deg(t, t_true))
        said.append(pose_uncertainty(fit.points_a, fit.points_b, K, R, t)[1])
    return np.array(errors), np.array(said)


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def test_the_uncertainty_sees_the_valley():
    errors, said = _errors_and_said(0.1, 0.7, 12)
    # Measured: RMS error 26.9 degrees (9 of 12 more than 10 off); said RMS 27.5, every one of the 9 flagged. Refining
    # each half from the estimate when its cost preferred it (as before) said RMS 3.7 and flagged 1 of the 9.
    assert (errors > 10).sum() >= 6 and _rms(said) > 0.5 * _rms(errors), (errors, said)
    assert all(pose_warning(s) is not None for e, s in zip(errors, said) if e > 10), (errors, said)


def test_a_well_posed_pair_is_not_flagged():
    errors, said = _errors_and_said(0.4, 0.5, 6)
    # Measured: errors up to 2.1 degrees, said RMS 0.9.
    assert errors.max() < 3.0 and said.max() < 2.0 and all(pose_warning(s) is None for s in said), (errors, said)
