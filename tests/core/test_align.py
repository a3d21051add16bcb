"""Sim(3) alignment: Umeyama against hand-made transforms and an independent oracle (Horn's quaternion method),
two-camera and trajectory alignment, the absolute trajectory error, and the refusal of degenerate input."""
import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.geometry.align import Sim3, align_cameras, align_two_cameras, ate_rmse, umeyama
from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.geometry.two_view import rotation_error_deg


def rotation(rvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, float))[0]


def random_pose(rng, spread=5.0) -> np.ndarray:
    c2w = np.eye(4)
    c2w[:3, :3] = rotation(rng.normal(size=3))
    c2w[:3, 3] = rng.normal(scale=spread, size=3)
    return c2w


def horn(src: np.ndarray, dst: np.ndarray) -> Sim3:
    """Horn (1987): the rotation is the unit quaternion maximising q^T N q, N the 4x4 symmetric matrix of the
    cross-covariance sums; the scale is Horn's asymmetric one, sum dst_c . R src_c / sum |src_c|^2, which minimises
    the same objective as Umeyama's."""
    xs, xd = src - src.mean(0), dst - dst.mean(0)
    (sxx, sxy, sxz), (syx, syy, syz), (szx, szy, szz) = xs.T @ xd  # S_ab = sum a_src b_dst
    N = np.array([[sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
                  [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
                  [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
                  [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz]])
    w, x, y, z = np.linalg.eigh(N)[1][:, -1]
    R = np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])
    s = np.sum(xd * (xs @ R.T)) / np.sum(xs ** 2)
    return Sim3(s, R, dst.mean(0) - s * R @ src.mean(0))


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(40, 3))
    truth = Sim3(2.5, rotation([0.3, -1.2, 0.7]), np.array([1.0, -2.0, 0.5]))
    est = umeyama(src, truth.apply(src))
    assert abs(est.scale - 2.5) < 1e-9
    assert np.abs(est.R - truth.R).max() < 1e-9
    assert np.abs(est.t - truth.t).max() < 1e-9
    rigid = umeyama(src, Sim3(1.0, truth.R, truth.t).apply(src), with_scale=False)
    assert rigid.scale == 1.0 and np.abs(rigid.R - truth.R).max() < 1e-9


def test_umeyama_error_shrinks_with_noise():
    rng = np.random.default_rng(1)
    src = rng.uniform(-1, 1, size=(200, 3))
    truth = Sim3(0.7, rotation([2.0, 0.1, -0.4]), np.array([3.0, 0.0, -1.0]))
    errors = []
    for sigma in (1e-2, 1e-3, 1e-4):
        dst = truth.apply(src) + rng.normal(scale=sigma, size=src.shape)
        est = umeyama(src, dst)
        errors.append((rotation_error_deg(est.R, truth.R), abs(est.scale - truth.scale),
                       np.linalg.norm(est.t - truth.t)))
        # the point spread is ~0.58 per axis scaled by 0.7: errors ~ sigma / sqrt(N) / spread, with margin
        assert errors[-1][0] < np.degrees(sigma) and errors[-1][1] < sigma and errors[-1][2] < sigma
    assert all(np.all(np.array(a) > np.array(b)) for a, b in zip(errors, errors[1:]))


def test_umeyama_matches_horns_quaternion_method():
    rng = np.random.default_rng(2)
    for _ in range(20):
        src = rng.normal(scale=rng.uniform(0.1, 10), size=(int(rng.integers(3, 60)), 3))
        truth = Sim3(rng.uniform(0.1, 10), rotation(rng.normal(size=3)), rng.normal(scale=5, size=3))
        dst = truth.apply(src) + rng.normal(scale=0.05 * truth.scale, size=src.shape)
        a, b = umeyama(src, dst), horn(src, dst)
        assert np.abs(a.R - b.R).max() < 1e-9
        assert abs(a.scale - b.scale) < 1e-9 * b.scale
        assert np.abs(a.t - b.t).max() < 1e-8 * (1 + np.abs(b.t).max())


def test_a_mirrored_set_still_gives_a_rotation():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 3))
    est = umeyama(src, src * [-1.0, 1.0, 1.0])
    assert np.linalg.det(est.R) == pytest.approx(1.0)
    assert np.abs(est.R.T @ est.R - np.eye(3)).max() < 1e-12
    assert est.R == pytest.approx(horn(src, src * [-1.0, 1.0, 1.0]).R, abs=1e-9)


def test_sim3_inverse_matrix_and_camera_motion():
    rng = np.random.default_rng(4)
    sim = Sim3(3.0, rotation([0.5, 0.2, -0.9]), np.array([1.0, 2.0, 3.0]))
    x = rng.normal(size=(10, 3))
    assert sim.inverse().apply(sim.apply(x)) == pytest.approx(x, abs=1e-12)
    assert (np.c_[x, np.ones(10)] @ sim.matrix().T)[:, :3] == pytest.approx(sim.apply(x), abs=1e-12)
    poses = np.stack([random_pose(rng) for _ in range(5)])
    moved = sim.apply_c2w(poses)
    assert moved.shape == (5, 4, 4) and sim.apply_c2w(poses[0]).shape == (4, 4)
    assert moved[:, :3, 3] == pytest.approx(sim.apply(poses[:, :3, 3]), abs=1e-12)
    for m, p in zip(moved, poses):
        assert m[:3, :3].T @ m[:3, :3] == pytest.approx(np.eye(3), abs=1e-12)  # axes stay orthonormal
        assert m[:3, :3] == pytest.approx(sim.R @ p[:3, :3], abs=1e-12)
        assert m[3] == pytest.approx([0, 0, 0, 1])


def test_two_camera_alignment_puts_camera_a_on_the_truth():
    rng = np.random.default_rng(5)
    est_a, est_b, true_a, true_b = (random_pose(rng) for _ in range(4))
    sim = align_two_cameras(est_a, est_b, true_a, true_b)
    moved = sim.apply_c2w(np.stack([est_a, est_b]))
    assert moved[0] == pytest.approx(true_a, abs=1e-12)
    assert np.linalg.norm(moved[1, :3, 3] - moved[0, :3, 3]) == pytest.approx(
        np.linalg.norm(true_b[:3, 3] - true_a[:3, 3]), rel=1e-12)


def test_align_cameras_and_ate_of_a_perturbed_trajectory():
    rng = np.random.default_rng(6)
    s = np.linspace(0, 4 * np.pi, 30)
    true = np.stack([random_pose(rng) for _ in s])
    true[:, :3, 3] = np.c_[np.cos(s), s, np.sin(s)]  # a helix: centres far from collinear
    world_from_est = Sim3(0.4, rotation([0.1, 2.0, -0.3]), np.array([5.0, -1.0, 2.0]))
    est = world_from_est.inverse().apply_c2w(true)
    assert ate_rmse(est, true, align_cameras(est, true)) < 1e-9
    sigma = 0.01
    est[:, :3, 3] += rng.normal(scale=sigma / 0.4, size=(30, 3))  # sigma metres once mapped to the world
    sim = align_cameras(est, true)
    assert rotation_error_deg(sim.R, world_from_est.R) < 1.0
    assert sim.scale == pytest.approx(0.4, rel=0.01)
    ate = ate_rmse(est, true, sim)
    assert sigma < ate < 2.5 * sigma  # ~ sqrt(3) sigma, less the little the 7 fitted parameters absorb
    assert ate <= ate_rmse(est, true, world_from_est)  # the least-squares fit beats the true transform


def test_straight_trajectories_fall_back_to_the_pose_of_the_first_camera():
    rng = np.random.default_rng(7)
    true = np.stack([random_pose(rng) for _ in range(10)])
    true[:, :3, 3] = np.c_[np.zeros(10), np.linspace(0, 3, 10), np.full(10, 0.75)]
    true[:, 0, 3] += rng.normal(scale=1e-4, size=10)  # a wobble far smaller than the travel
    world_from_est = Sim3(2.0, rotation([0.4, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]))
    est = world_from_est.inverse().apply_c2w(true)
    est[-1, :3, 3] += 0.01
    sim = align_cameras(est, true)
    assert sim.apply_c2w(est[0]) == pytest.approx(true[0], abs=1e-12)
    assert np.abs(sim.R - world_from_est.R).max() < 1e-12
    assert sim.scale == pytest.approx(np.linalg.norm(true[-1, :3, 3] - true[0, :3, 3])
                                      / np.linalg.norm(est[-1, :3, 3] - est[0, :3, 3]), rel=1e-12)


@pytest.mark.parametrize("src, dst, message", [
    (np.zeros((2, 3)), np.zeros((2, 3)), "at least 3"),
    (np.ones((4, 3)), np.ones((5, 3)), "pair up"),
    (np.ones((4, 2)), np.ones((4, 2)), r"\(N, 3\)"),
    (np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 1]]), np.eye(3), "non-finite"),
    (np.outer(np.arange(5.0), [1, 2, 3]), np.random.default_rng(0).normal(size=(5, 3)), "src points are collinear"),
    (np.random.default_rng(0).normal(size=(5, 3)), np.full((5, 3), 7.0), "dst points are coincident"),
])
def test_degenerate_point_sets_are_refused(src, dst, message):
    with pytest.raises(InputError, match=message):
        umeyama(src, dst)


def test_degenerate_camera_input_is_refused():
    rng = np.random.default_rng(8)
    a, b = random_pose(rng), random_pose(rng)
    with pytest.raises(InputError, match="zero baseline"):
        align_two_cameras(a, a, a, b)
    scaled = a.copy()
    scaled[:3, :3] *= 2
    with pytest.raises(InputError, match="not a rotation"):
        align_two_cameras(scaled, b, a, b)
    with pytest.raises(InputError, match="pair up"):
        align_cameras(np.stack([a, b, a]), np.stack([a, b]))
    with pytest.raises(InputError, match="at least 2"):
        align_cameras(a, b)
    with pytest.raises(InputError, match="pair up"):
        ate_rmse(np.stack([a, b]), a, Sim3(1.0, np.eye(3), np.zeros(3)))
