"""The reconstruction's fast numeric kernels give the same values, bit for bit, as the straightforward numpy they
replaced (kept here as the reference): the sweep's choice of hypothesis, short-axis dot products and lengths,
the cached pixel rays and the percentiles' Python arithmetic."""
import numpy as np

from cipher.cipher_addon.core.geometry import dense


def _reference_best(scores, hypotheses):
    """What ``sweep`` did before: argmax, fancy gathers, the band masked by np.where."""
    s, h, w = scores.shape
    hypotheses = np.broadcast_to(hypotheses, scores.shape)
    best = np.argmax(scores, axis=0)
    rows, cols = np.mgrid[0:h, 0:w]
    top = scores[best, rows, cols]
    lo, hi = np.clip(best - 1, 0, s - 1), np.clip(best + 1, 0, s - 1)
    f_lo, f_hi = scores[lo, rows, cols], scores[hi, rows, cols]
    denom = f_lo - 2 * top + f_hi
    frac = np.where((best > 0) & (best < s - 1) & (denom < 0), 0.5 * (f_lo - f_hi) / np.where(denom < 0, denom, -1), 0)
    o_lo, o_mid, o_hi = hypotheses[lo, rows, cols], hypotheses[best, rows, cols], hypotheses[hi, rows, cols]
    off = np.where(frac >= 0, o_mid + frac * (o_hi - o_mid), o_mid + frac * (o_mid - o_lo))
    k = np.arange(s)[:, None, None]
    away = np.where(np.abs(k - best) > 2, scores, -1.0).max(axis=0)
    return off, top, top - away, (best == 0) | (best == s - 1)


def test_best_hypothesis_is_the_straightforward_ones():
    rng = np.random.default_rng(0)
    for s, shared in ((128, True), (13, False), (6, False)):
        scores = rng.uniform(-1.05, 1, (s, 30, 40)).astype(np.float32)
        scores[:, :5] = np.round(scores[:, :5], 1)                       # ties for the best, and around it
        scores[:, 5:8] = scores[:1, 5:8]                                 # every hypothesis equal
        scores[0, 8:10] = scores[-1, 10:12] = 2.0                        # the best at either end
        hypotheses = (np.linspace(-1, 1, s, dtype=np.float32)[:, None, None] if shared else
                      np.cumsum(rng.uniform(0.001, 0.05, (s, 30, 40)), axis=0).astype(np.float32))
        fast, slow = dense._best_hypothesis(scores, hypotheses), _reference_best(scores, hypotheses)
        for a, b in zip(fast, slow):
            assert a.dtype == b.dtype and np.array_equal(a, b)


def test_short_axis_sums_are_numpys():
    rng = np.random.default_rng(1)
    for shape in ((1000, 3), (40, 50, 3), (40, 50, 2)):
        for dtype in (np.float64, np.float32):
            a = (rng.normal(size=shape) * rng.uniform(0, 100, shape)).astype(dtype)
            b = rng.normal(size=shape).astype(dtype)
            assert np.array_equal(dense.dot_last(a, b), np.sum(a * b, axis=-1))
            assert np.array_equal(dense.norm_last(a), np.linalg.norm(a, axis=-1))


def test_pixel_rays_are_kept_read_only_and_right():
    K = np.array([[300.0, 0, 159.5], [0, 280.0, 89.5], [0, 0, 1]])
    rays = dense.pixel_rays(K, (180, 320))
    assert dense.pixel_rays(K.copy(), (180, 320)) is rays and not rays.flags.writeable
    u, v = 17, 101
    assert np.array_equal(rays[v, u], [(u - 159.5) / 300.0, (v - 89.5) / 280.0, 1.0])
    assert dense.pixel_rays(K * [[2], [2], [1]], (180, 320)) is not rays


def test_percentiles_are_numpys_to_the_bit():
    rng = np.random.default_rng(2)
    for n in (1, 2, 5, 376, 1501):
        x = rng.normal(size=n)
        for q in ([2, 98], [50], [5, 95], [0, 33.3, 100]):
            assert np.array_equal(dense.percentiles(x, q), np.percentile(x, q))
