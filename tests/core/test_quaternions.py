"""quaternions_from_matrices against the quaternion the rotation was made from (every branch of its choice of the
largest component: rotations near the identity and by about 180 degrees about each axis)."""
import numpy as np

from cipher.cipher_addon.core.io.gaussians import quaternions_from_matrices


def matrices(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3, 3) rotation matrices (the textbook formula)."""
    w, x, y, z = q.T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1).reshape(-1, 3, 3)


def test_quaternions_from_matrices_recovers_the_quaternion():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4000, 4))
    q[:1000] = [1, 0, 0, 0] + 0.1 * q[:1000]                          # near the identity: w largest
    for axis in range(3):                                               # ~180 degrees: x, y or z largest
        near = np.eye(4)[axis + 1] + 0.1 * q[1000 * (axis + 1):1000 * (axis + 2)]
        q[1000 * (axis + 1):1000 * (axis + 2)] = near
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1, 1)
    got = quaternions_from_matrices(matrices(q))
    largest = np.argmax(np.abs(q), axis=1)
    assert set(largest.tolist()) == {0, 1, 2, 3}
    assert got.dtype == np.float32 and np.all(got[:, 0] >= 0)
    # w >= 0 fixes the sign except where w is 0; compare up to sign there.
    err = np.minimum(np.abs(got - q).max(axis=1), np.abs(got + q).max(axis=1))
    assert err.max() < 1e-6
