"""Depth, image and geometry metrics against hand-made answers and slow obvious oracles (per-pixel SSIM loops,
brute-force nearest neighbours); LPIPS's code path with throw-away weights made here (never a reported metric)."""
import numpy as np
import pytest
import torch

from cipher.cipher_addon.core.evaluation import lpips as lp
from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.evaluation.metrics import (depth_metrics, geometry_metrics, nearest_distances,
    nearest_neighbours, psnr, ssim, ssim_map)


def test_depth_metrics_by_hand():
    pred = np.array([[1.0, 2.0, 3.0], [0.0, np.nan, 5.0]])
    true = np.array([[1.0, 1.0, 4.0], [2.0, 1.0, 0.0]])  # used: (1, 1), (2, 1), (3, 4)
    m = depth_metrics(pred, true)
    assert m["count"] == 3
    assert m["abs_rel"] == pytest.approx((0 + 1 + 0.25) / 3)
    assert m["rmse"] == pytest.approx(np.sqrt(2 / 3))
    assert m["delta_1_25"] == pytest.approx(1 / 3)  # ratios 1, 2, 4/3
    mask = np.array([[False, True, True], [True, True, True]])
    assert depth_metrics(pred, true, mask)["abs_rel"] == pytest.approx((1 + 0.25) / 2)
    assert depth_metrics(pred, true, np.zeros((2, 3), bool)) == dict(abs_rel=None, rmse=None, delta_1_25=None,
                                                                     count=0)
    with pytest.raises(InputError, match="one shape"):
        depth_metrics(pred, true[:, :2])
    with pytest.raises(InputError, match="mask"):
        depth_metrics(pred, true, mask[:, :2])


def test_psnr_of_a_constant_offset():
    ref = np.full((8, 6, 3), 0.5)
    assert psnr(ref + 0.1, ref) == pytest.approx(20.0)  # mse 0.01
    assert psnr(ref[..., 0] + 0.01, ref[..., 0]) == pytest.approx(40.0)
    img = ref.copy()
    img[:4] += 0.1
    img[4:] += 0.3
    mask = np.zeros((8, 6), bool)
    mask[:4] = True
    assert psnr(img, ref, mask) == pytest.approx(20.0)
    assert psnr(ref, ref) == np.inf
    with pytest.raises(InputError, match="float"):
        psnr((ref * 255).astype(np.uint8), ref)


def slow_ssim_map(img: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Wang et al. 2004 per pixel: explicit 11x11 Gaussian window (sigma 1.5), image mirrored about its edge with
    the edge pixel repeated (cv2.BORDER_REFLECT), channels averaged."""
    g = np.exp(-(np.arange(11) - 5.0) ** 2 / (2 * 1.5 ** 2))
    w = np.outer(g, g) / np.sum(g) ** 2
    h, wd = img.shape[:2]
    reflect = lambda i, n: -i - 1 if i < 0 else (2 * n - i - 1 if i >= n else i)  # noqa: E731
    out = np.zeros((h, wd))
    for ch in range(img.shape[2]):
        for r in range(h):
            for c in range(wd):
                rows = [reflect(r + k, h) for k in range(-5, 6)]
                cols = [reflect(c + k, wd) for k in range(-5, 6)]
                x, y = img[np.ix_(rows, cols, [ch])][..., 0], ref[np.ix_(rows, cols, [ch])][..., 0]
                mx, my = np.sum(w * x), np.sum(w * y)
                vx, vy = np.sum(w * (x - mx) ** 2), np.sum(w * (y - my) ** 2)
                cxy = np.sum(w * (x - mx) * (y - my))
                out[r, c] += ((2 * mx * my + 1e-4) * (2 * cxy + 9e-4)
                              / ((mx ** 2 + my ** 2 + 1e-4) * (vx + vy + 9e-4)))
    return out / img.shape[2]


def test_ssim_matches_the_per_pixel_definition():
    rng = np.random.default_rng(0)
    ref = rng.random((24, 20, 3))
    img = np.clip(ref + rng.normal(scale=0.1, size=ref.shape), 0, 1)
    slow = slow_ssim_map(img, ref)
    assert np.abs(ssim_map(img, ref) - slow).max() < 1e-6
    assert ssim(img, ref) == pytest.approx(slow.mean(), abs=1e-6)
    mask = rng.random((24, 20)) > 0.5
    assert ssim(img, ref, mask) == pytest.approx(slow[mask].mean(), abs=1e-6)
    assert ssim_map(img[..., 0], ref[..., 0]) == pytest.approx(slow_ssim_map(img[..., :1], ref[..., :1]),
                                                               abs=1e-6)
    assert ssim(ref, ref) == pytest.approx(1.0, abs=1e-12)
    assert ssim(img, ref) < 0.99


def brute_d2(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N, M) squared distances."""
    d2 = np.zeros((len(q), len(p)))
    for a in range(3):  # the same operations, in the same order, as the k-d tree: the result is bit-equal
        g = p[None, :, a] - q[:, None, a]
        d2 += g * g
    return d2


def brute_nearest(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.sqrt(brute_d2(q, p).min(axis=1))


def brute_nearest_key(q: np.ndarray, p: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """The smallest key among the points at each query's nearest squared distance."""
    d2 = brute_d2(q, p)
    return np.where(d2 == d2.min(axis=1, keepdims=True), keys[None, :], np.iinfo(keys.dtype).max).min(axis=1)


def slow_geometry_metrics(pred, true, threshold, pred_labels, true_labels, seen) -> dict:
    """geometry_metrics written out: brute-force distances of every subset it measures."""
    def pair(p, t, s):
        d_pred = brute_nearest(p, t) if len(p) and len(t) else None
        d_true = brute_nearest(t[s], p) if len(p) and s.any() else None
        acc = float(d_pred.mean()) if d_pred is not None else None
        comp = float(d_true.mean()) if d_true is not None else None
        prec = float(np.mean(d_pred < threshold)) if d_pred is not None else (0.0 if len(p) else None)
        rec = float(np.mean(d_true < threshold)) if d_true is not None else (0.0 if s.any() else None)
        pr, rc = prec or 0.0, rec or 0.0
        return dict(accuracy=acc, completeness=comp, chamfer=None if acc is None or comp is None else (acc + comp) / 2,
                    precision=prec, recall=rec, fscore=0.0 if pr + rc == 0 else 2 * pr * rc / (pr + rc),
                    threshold=float(threshold), count_pred=len(p), count_true=int(s.sum()))
    out = pair(pred, true, seen)
    out["per_label"] = {int(k): pair(pred[pred_labels == k], true[true_labels == k], seen[true_labels == k])
                        for k in np.union1d(pred_labels, true_labels[seen])}
    return out


def point_sets():
    rng = np.random.default_rng(1)
    clusters = lambda n, s: (rng.normal(scale=s, size=(n, 3)) + rng.normal(scale=50, size=(5, 3))[  # noqa: E731
        rng.integers(0, 5, n)])
    base = rng.random((3000, 3))
    yield "uniform", rng.random((2000, 3)), base
    yield "clustered", clusters(2000, 0.01), clusters(3000, 0.01)
    yield "very spread", rng.standard_cauchy((2000, 3)) * 1e3, rng.standard_cauchy((3000, 3)) * 1e3
    yield "tiny scale", rng.random((2000, 3)) * 1e-6, rng.random((3000, 3)) * 1e-6
    yield "duplicates", np.r_[base[:1000], rng.random((1000, 3))], np.repeat(base[:1000], 3, axis=0)
    yield "all one point", rng.random((2000, 3)), np.zeros((3000, 3))
    yield "single point", rng.random((2000, 3)) * 10, rng.random((1, 3))
    yield "far outside", rng.random((2000, 3)) + [100, 0, 0], base
    yield "on a grid", np.round(rng.random((2000, 3)) * 10) / 10, np.round(base * 10) / 10
    # Most points far outside the queries' box: the near ones are searched first, the sparse rest for some queries.
    yield "a cluster in a sparse cloud", rng.random((2000, 3)), np.r_[rng.random((300, 3)) * 40 - 20, base[:200]]


@pytest.mark.parametrize("name, query, points", list(point_sets()), ids=[s[0] for s in point_sets()])
def test_nearest_distances_equal_brute_force(name, query, points):
    assert np.array_equal(nearest_distances(query, points), brute_nearest(query, points))


@pytest.mark.parametrize("name, query, points", list(point_sets()), ids=[s[0] for s in point_sets()])
def test_nearest_neighbours_keys_equal_brute_force(name, query, points):
    keys = np.random.default_rng(2).integers(0, 6, len(points)).astype(np.uint8)
    distances, nearest_keys = nearest_neighbours(query, points, keys)
    assert np.array_equal(distances, brute_nearest(query, points))
    assert np.array_equal(nearest_keys, brute_nearest_key(query, points, keys))
    assert nearest_neighbours(query, points)[1] is None


def test_nearest_neighbours_ties_go_to_the_smallest_key():
    points = np.array([[0.0, 0, 0], [0.0, 0, 0], [2.0, 0, 0]])  # a duplicate point with two labels
    query = np.array([[0.1, 0, 0], [1.0, 0, 0], [1.9, 0, 0]])   # the middle one halfway to both sides
    assert nearest_neighbours(query, points, np.array([5, 3, 4]))[1].tolist() == [3, 3, 4]
    assert nearest_neighbours(query, points, np.array([5, 3, 1]))[1].tolist() == [3, 1, 1]


@pytest.mark.parametrize("name, query, points", list(point_sets())[:5], ids=[s[0] for s in point_sets()][:5])
def test_geometry_metrics_equal_the_slow_reference(name, query, points):
    rng = np.random.default_rng(3)
    true_labels = rng.integers(0, 4, len(points))
    seen = rng.random(len(points)) < 0.7
    for pred_labels in (nearest_neighbours(query, points, true_labels)[1],     # as the evaluation labels them
                        rng.integers(1, 6, len(query))):                       # any labels (5: none true)
        expect = slow_geometry_metrics(query, points, 0.05, pred_labels, true_labels, seen)
        assert geometry_metrics(query, points, 0.05, pred_labels, true_labels, true_seen=seen) == expect
        given = nearest_neighbours(query, points, true_labels)
        assert geometry_metrics(query, points, 0.05, pred_labels, true_labels, seen, pred_nearest=given) == expect


def test_nearest_distances_input():
    assert nearest_distances(np.zeros((0, 3)), np.ones((4, 3))).shape == (0,)
    with pytest.raises(InputError, match="empty"):
        nearest_distances(np.ones((4, 3)), np.zeros((0, 3)))
    with pytest.raises(InputError, match=r"query must be \(N, 3\)"):
        nearest_distances(np.ones((4, 2)), np.ones((4, 3)))
    with pytest.raises(InputError, match="non-finite"):
        nearest_distances(np.ones((4, 3)), np.full((4, 3), np.inf))


def test_geometry_metrics_of_a_shifted_plane():
    u, v = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41))
    true = np.c_[u.ravel(), v.ravel(), np.zeros(u.size)]
    d = 0.01  # below the 0.025 grid spacing: every nearest neighbour is the point straight across
    pred = true + [0, 0, d]
    for threshold, f in ((0.02, 1.0), (0.005, 0.0)):
        m = geometry_metrics(pred, true, threshold)
        assert m["accuracy"] == pytest.approx(d) and m["completeness"] == pytest.approx(d)
        assert m["chamfer"] == pytest.approx(d)
        assert m["precision"] == m["recall"] == m["fscore"] == f
        assert (m["threshold"], m["count_pred"], m["count_true"]) == (threshold, len(pred), len(true))
    labels = (true[:, 0] > 0.5).astype(int)
    extra = np.array([[5.0, 5.0, 5.0]])
    m = geometry_metrics(np.r_[pred, extra], true, 0.02, np.r_[labels, 7], labels)
    assert m["precision"] == pytest.approx(len(pred) / (len(pred) + 1)) and m["recall"] == 1.0
    assert set(m["per_label"]) == {0, 1, 7}
    assert m["per_label"][1]["accuracy"] == pytest.approx(d) and m["per_label"][1]["fscore"] == 1.0
    assert m["per_label"][1]["count_true"] == np.sum(labels == 1)
    assert m["per_label"][7] == dict(accuracy=None, completeness=None, chamfer=None, precision=0.0,
                                     recall=None, fscore=0.0, threshold=0.02, count_pred=1, count_true=0)
    with pytest.raises(InputError, match="both"):
        geometry_metrics(pred, true, 0.02, labels)
    with pytest.raises(InputError, match="threshold"):
        geometry_metrics(pred, true, 0.0)


ALEXNET_SHAPES = {f"features.{i}.weight": s for i, s in
                  ((0, (64, 3, 11, 11)), (3, (192, 64, 5, 5)), (6, (384, 192, 3, 3)), (8, (256, 384, 3, 3)),
                   (10, (256, 256, 3, 3)))}


@pytest.fixture
def fake_lpips_weights(tmp_path, monkeypatch):
    """Seeded random weights in the checkpoint layout: they exercise the code path only, and no number
    computed with them means anything."""
    gen = torch.Generator().manual_seed(0)
    alexnet = {}
    for key, shape in ALEXNET_SHAPES.items():
        alexnet[key] = torch.randn(shape, generator=gen) * np.sqrt(2 / np.prod(shape[1:]))
        alexnet[key.replace("weight", "bias")] = torch.full(shape[:1], 0.01)
    linear = {f"lin{k}.model.1.weight": torch.rand((1, c, 1, 1), generator=gen)
              for k, c in enumerate((64, 192, 384, 256, 256))}
    torch.save(alexnet, tmp_path / lp.ALEXNET_FILE)
    torch.save(linear, tmp_path / lp.LINEAR_FILE)
    monkeypatch.setenv("CIPHER_LPIPS_WEIGHTS", str(tmp_path))
    return tmp_path


def test_lpips_without_weights_says_what_is_missing(tmp_path, monkeypatch):
    monkeypatch.setenv("CIPHER_LPIPS_WEIGHTS", str(tmp_path))
    ok, reason = lp.lpips_available()
    assert not ok and lp.ALEXNET_FILE in reason and lp.LINEAR_FILE in reason and str(tmp_path) in reason
    img = np.zeros((32, 32, 3))
    assert lp.lpips(img, img) is None
    (tmp_path / lp.ALEXNET_FILE).write_bytes(b"")
    ok, reason = lp.lpips_available()
    assert not ok and lp.LINEAR_FILE in reason and lp.ALEXNET_FILE not in reason


def test_lpips_code_path_with_throwaway_weights(fake_lpips_weights):
    assert lp.lpips_available() == (True, "")
    rng = np.random.default_rng(0)
    x, y = rng.random((40, 48, 3)), rng.random((40, 48, 3))
    assert lp.lpips(x, x) == 0.0
    assert lp.lpips(x, y) > 0
    assert lp.lpips(x, y) == pytest.approx(lp.lpips(y, x), rel=1e-6)
    assert lp.lpips(x[:lp.MIN_SIZE, :lp.MIN_SIZE], y[:lp.MIN_SIZE, :lp.MIN_SIZE]) > 0
    with pytest.raises(InputError, match="31"):
        lp.lpips(x[:30], y[:30])


def test_lpips_refuses_a_checkpoint_without_its_keys(fake_lpips_weights):
    path = fake_lpips_weights / lp.LINEAR_FILE
    linear = torch.load(path, weights_only=True)
    del linear["lin3.model.1.weight"]
    torch.save(linear, path)
    x = np.zeros((32, 32, 3))
    with pytest.raises(InputError, match="lin3.model.1.weight missing"):
        lp.lpips(x, x)


def test_a_label_the_cameras_never_saw_has_no_recall_and_no_crash():
    pred = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    true = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    m = geometry_metrics(pred, true, 0.1, np.array([1, 2]), np.array([1, 2]), true_seen=np.array([True, False]))
    assert m["per_label"][1]["fscore"] == 1.0
    assert m["per_label"][2]["recall"] is None and m["per_label"][2]["fscore"] == 0.0
    assert m["recall"] == 1.0 and m["count_true"] == 1 and m["accuracy"] == 0.0
