"""The fast mode's shading kernels against slow per-point references (pure numpy, no Blender)."""
import numpy as np

from cipher.synth import lighting


def value_noise_reference(point, cell, seed):
    """One point, written out corner by corner: the lattice hash and the smoothstep trilinear weights."""
    q = np.asarray(point, float) / cell
    base = np.floor(q).astype(np.int64)
    f = q - base
    f = f * f * (3 - 2 * f)
    total = 0.0
    for corner in np.ndindex(2, 2, 2):
        cx, cy, cz = (int(b) + int(c) for b, c in zip(base, corner))
        h = np.int64(cx * 73856093) ^ np.int64(cy * 19349663) ^ np.int64(cz * 83492791) \
            ^ np.int64(seed * 2654435761)
        with np.errstate(over="ignore"):  # int64 wraps around, as in the vectorised kernel
            h = (h ^ (h >> 13)) * np.int64(1274126177)
        value = int((h ^ (h >> 16)) & 0xFFFF) / 65536.0
        weight = 1.0
        for axis in range(3):
            weight *= f[axis] if corner[axis] else 1 - f[axis]
        total += weight * value
    return total


def test_value_noise_matches_the_per_point_reference():
    points = np.random.default_rng(3).uniform(-30, 30, (300, 3))
    for cell, seed in ((0.4, 0), (0.08, 11), (0.02, 12345)):
        fast = lighting._value_noise(points, cell, seed)
        slow = np.array([value_noise_reference(p, cell, seed) for p in points])
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)
        assert fast.min() >= 0 and fast.max() < 1


def test_value_noise_is_continuous_across_lattice_planes():
    # Points straddling a lattice plane x = 2 cells: the noise must not jump there.
    cell = 0.08
    y = np.random.default_rng(4).uniform(-5, 5, (200, 2))
    below = np.column_stack([np.full(200, 2 * cell - 1e-9), y])
    above = np.column_stack([np.full(200, 2 * cell + 1e-9), y])
    assert np.abs(lighting._value_noise(below, cell, 5) - lighting._value_noise(above, cell, 5)).max() < 1e-6
