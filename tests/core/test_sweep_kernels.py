"""Rewritten kernels of the sweep, the pipe fit and the Gaussians against the numpy they replaced (kept here as
the reference): the sensitivity of a pixel's position to its log depth and the cross products bit for bit, the
circle fits' distances (sqrt of squares instead of np.hypot) to an ulp or so."""
import numpy as np

from cipher.cipher_addon.core.geometry import dense


def _reference_sensitivity(K, R, t, depth):
    """``dense._sensitivity`` as it was: on (H, W, 3) stacks."""
    rays = dense.pixel_rays(K, depth.shape)
    a, b = rays @ (K @ R).T, K @ t

    def pix(z):
        p = z[..., None] * a + b
        return p[..., :2] / np.where(np.abs(p[..., 2:]) > 1e-9, p[..., 2:], 1e-9)

    return dense.norm_last(pix(depth * 1.01) - pix(depth / 1.01)) / 0.0199


def _turn(deg, axis):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_sensitivity_is_the_stacked_ones_to_the_bit():
    rng = np.random.default_rng(4)
    K = np.array([[260.0, 0, 255.5], [0, 250.0, 143.5], [0, 0, 1]])
    for R, t in ((_turn(3, 1), np.array([0.05, 0.0, -1.0])),          # forward: the epipole inside the frame
                 (_turn(-8, 0) @ _turn(5, 2), np.array([1.0, 0.2, 0.1]) / np.linalg.norm([1, 0.2, 0.1]))):
        depth = rng.uniform(0.2, 9, (288, 512)).astype(np.float32)
        depth[:5] = 1e-7                                               # points that end up near the other camera
        fast, slow = dense._sensitivity(K, R, t, depth), _reference_sensitivity(K, R, t, depth)
        assert fast.dtype == slow.dtype and np.array_equal(fast, slow, equal_nan=True)


def test_circle_fits_are_those_with_hypot():
    """The IRLS circle fits with the distances written out against np.hypot's: centres, radii and costs within
    a few ulps, on noisy arcs, a full circle and points that are no circle."""
    rng = np.random.default_rng(5)
    ang = rng.uniform(0.2, 5.0, (7, 800))
    x = 1.3 * np.cos(ang) + 0.2 + rng.normal(0, 0.01, ang.shape)
    y = 1.3 * np.sin(ang) - 0.1 + rng.normal(0, 0.01, ang.shape)
    x[-1], y[-1] = rng.uniform(-1, 1, (2, 800))                       # no circle
    x[-2] = np.cos(np.linspace(0, 2 * np.pi, 800))                    # a full one
    y[-2] = np.sin(np.linspace(0, 2 * np.pi, 800))
    c, r, cost = dense._fit_circles(x, y)

    def reference(iterations=4):
        w, cs, rs, costs = np.ones_like(x), [], [], []
        for xi, yi, wi in zip(x, y, w):
            A = np.column_stack([xi, yi, np.ones_like(xi)])
            b = -(xi ** 2 + yi ** 2)
            for _ in range(iterations):
                sol = np.linalg.solve((A * (wi * wi)[:, None]).T @ A, (A * (wi * wi)[:, None]).T @ b)
                ci = -sol[:2] / 2
                ri = np.sqrt(ci @ ci - sol[2])
                res = np.abs(np.hypot(xi - ci[0], yi - ci[1]) - ri) / ri
                wi = 1.0 / np.maximum(res, 0.02)
            cs.append(ci), rs.append(ri), costs.append(np.median(res))
        return np.array(cs), np.array(rs), np.array(costs)

    c_ref, r_ref, cost_ref = reference()
    np.testing.assert_allclose(c, c_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(r, r_ref, rtol=1e-9)
    np.testing.assert_allclose(cost, cost_ref, rtol=1e-7, atol=1e-12)
    assert cost[0] < 0.02 and cost[-1] > 0.1 and abs(r[-2] - 1) < 1e-9


def test_cross_products_are_numpys():
    rng = np.random.default_rng(6)
    for shape_a, shape_b in (((40, 50, 3), (40, 50, 3)), ((1000, 3), (3,)), ((7, 3), (7, 3))):
        for dtype in (np.float64, np.float32):
            a = (rng.normal(size=shape_a) * rng.uniform(0, 100, shape_a)).astype(dtype)
            b = rng.normal(size=shape_b).astype(dtype)
            fast, slow = dense.cross_last(a, b), np.cross(a, b)
            assert fast.dtype == slow.dtype and np.array_equal(fast, slow)
