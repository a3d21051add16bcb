"""Evaluation metrics against the generator's ground truth: depth errors, PSNR, SSIM, and point-cloud geometry
(accuracy, completeness, Chamfer distance, precision / recall / F-score) with an exact nearest-neighbour search
(numpy + OpenCV; no bpy, no torch).

Nearest neighbours: a balanced k-d tree over the reference points (median splits along each node's widest axis,
tight bounding boxes, leaves of at most ``LEAF_SIZE`` points; each level's split is one float sort of all points),
searched for all queries at once: a query descends greedily to a leaf, whose points give its first upper bound;
every other point lies in one sibling of that path, and a sibling is searched (level by level, its (query, node)
pairs kept only while the node's box is nearer than the query's current bound) only when its box is nearer than
that bound, the deepest first. The squared box distance is computed with the same floating-point operations, in
the same order, as the squared point distances, so it never exceeds the distance to any point inside the box:
pruning is exact, and the result equals brute force bit for bit. Pairs are processed depth first in blocks of at
most ``BLOCK`` so that memory stays bounded and bounds found in one block prune the next. When most points lie
far outside the queries' bounding box, a tree of those near it is searched first (``NEAR_BOX_MARGIN``), and the
queries it cannot answer for certain again in all. Few queries (``BRUTE_FORCE_QUERIES``) are measured against
every point instead, with the same operations.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..base.checks import points3
from ..base.errors import InputError

LEAF_SIZE = 16
BLOCK = 1 << 18
"""Largest number of (query, node) pairs expanded at once, of (query, point) pairs measured at once, and of
queries a tree searches at once."""
BRUTE_FORCE_QUERIES = 48
"""Up to this many queries, each is measured against every point instead of building a tree (about where the two
cost the same: 22 queries against the 353k true points of the evaluation's run took 0.12 s, their tree 0.34 s,
CPU seconds on the loaded 2-core machine)."""
NEAR_BOX_MARGIN = 0.05
"""``nearest_neighbours`` first searches the points inside the queries' bounding box widened by this fraction of
its diagonal on every side ..."""
NEAR_BOX_SHARE = 0.5
"""... when they are at most this share of all points (the evaluation: 90k of the 353k true points near the 187k
Gaussians of a run)."""


def depth_metrics(pred: np.ndarray, true: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """z-depth maps (H, W), metres, 0 for "no surface" -> {abs_rel: mean |p - t| / t, rmse: metres,
    delta_1_25: fraction with max(p / t, t / p) < 1.25, count: pixels used}. Pixels used: both finite and > 0,
    and inside the (H, W) bool ``mask`` when given; with none, the three values are None and count 0."""
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    if pred.ndim != 2 or pred.shape != true.shape:
        raise InputError(f"depth maps must be (H, W) of one shape, got {pred.shape} and {true.shape}")
    valid = np.isfinite(pred) & np.isfinite(true)
    valid[valid] = (pred[valid] > 0) & (true[valid] > 0)
    if mask is not None:
        valid &= _mask(mask, pred.shape[:2])
    p, t = pred[valid], true[valid]
    if len(p) == 0:
        return dict(abs_rel=None, rmse=None, delta_1_25=None, count=0)
    return dict(abs_rel=float(np.mean(np.abs(p - t) / t)), rmse=float(np.sqrt(np.mean((p - t) ** 2))),
                delta_1_25=float(np.mean(np.maximum(p / t, t / p) < 1.25)), count=int(len(p)))


def psnr(img: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio, dB, of float images (H, W, 3) or (H, W) with values in [0, peak]; the mean
    squared error is taken over the pixels of the (H, W) bool ``mask`` when given (all channels). inf when equal."""
    img, ref = _images(img, ref)
    diff2 = (img - ref) ** 2
    if mask is not None:
        m = _mask(mask, img.shape[:2])
        if not m.any():
            raise InputError("psnr: the mask selects no pixel")
        diff2 = diff2[m]
    mse = float(np.mean(diff2))
    return float("inf") if mse == 0 else float(10.0 * np.log10(peak ** 2 / mse))


def ssim_map(img: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-pixel SSIM (Wang et al. 2004), (H, W) float64, of float images (H, W, 3) or (H, W) in [0, 1]:
    11 x 11 Gaussian window with sigma 1.5, K1 = 0.01, K2 = 0.03, data range 1, averaged over the channels.
    The window statistics are computed for every pixel (no 'valid' crop): ``cv2.GaussianBlur`` with
    ``BORDER_REFLECT`` mirrors the image about its edge, edge pixels repeated (...cba|abc...)."""
    img, ref = _images(img, ref)
    if img.ndim == 2:
        img, ref = img[..., None], ref[..., None]
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    out = np.zeros(img.shape[:2])
    for x, y in zip(np.moveaxis(img, 2, 0), np.moveaxis(ref, 2, 0)):
        x, y = np.ascontiguousarray(x), np.ascontiguousarray(y)
        mx, my = _blur(x), _blur(y)
        vx, vy, cxy = _blur(x * x) - mx * mx, _blur(y * y) - my * my, _blur(x * y) - mx * my
        out += (2 * mx * my + c1) * (2 * cxy + c2) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return out / img.shape[2]


def ssim(img: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean of ``ssim_map`` over all pixels, or over the (H, W) bool ``mask`` when given; 1 for equal images."""
    m = ssim_map(img, ref)
    if mask is None:
        return float(m.mean())
    sel = _mask(mask, m.shape)
    if not sel.any():
        raise InputError("ssim: the mask selects no pixel")
    return float(m[sel].mean())


def nearest_distances(query: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance from each (N, 3) query point to its nearest of the (M, 3) points, M >= 1 ->
    (N,) float64, in the points' unit. See the module docstring for the method."""
    return nearest_neighbours(query, points)[0]


def nearest_neighbours(query: np.ndarray, points: np.ndarray,
                       keys: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``nearest_distances`` and, with (M,) integer ``keys`` (labels, say), the key of each query's nearest
    point, the smallest key where points of several keys lie at exactly the nearest distance -> ((N,) float64,
    (N,) keys or None)."""
    q = points3(query, "query")
    p = points3(points, "points")
    if len(p) == 0:
        raise InputError("nearest_distances: the point set is empty")
    if keys is not None:
        keys = _labels(keys, len(p), "keys")
    if len(q) == 0:
        return np.zeros(0), None if keys is None else keys[:0]
    # Points far outside the queries' box cannot be nearest to a query that has a point closer than half the
    # box's margin: search the points in the box first, and only the other queries among all of them (exact).
    lo, hi = q.min(axis=0), q.max(axis=0)
    margin = NEAR_BOX_MARGIN * float(np.linalg.norm(hi - lo))
    near = np.all((p >= lo - margin) & (p <= hi + margin), axis=1)
    count = int(np.count_nonzero(near))
    if not 0 < count <= NEAR_BOX_SHARE * len(p):
        d2, key = _nearest_d2(q, p, keys)
        return np.sqrt(d2), key
    d2, key = _nearest_d2(q, p[near], None if keys is None else keys[near])
    far = np.flatnonzero(np.sqrt(d2) >= margin / 2)
    if len(far):
        d2[far], far_key = _nearest_d2(q[far], p, keys)
        if key is not None:
            key[far] = far_key
    return np.sqrt(d2), key


def _nearest_d2(q: np.ndarray, p: np.ndarray, keys: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) queries, (M, 3) points -> ((N,) squared distance to the nearest point, (N,) its key (the smallest at
    that distance) or None): every pair for at most ``BRUTE_FORCE_QUERIES`` queries, else a ``_KDTree``. Both
    compute the squared distance with the same operations in the same order."""
    if len(q) > BRUTE_FORCE_QUERIES:
        return _KDTree(p, keys).nearest_d2(q)
    pt = np.ascontiguousarray(p.T)
    best, best_key = np.empty(len(q)), None if keys is None else np.empty(len(q), keys.dtype)
    rows = max(1, BLOCK // len(p))
    for s in range(0, len(q), rows):
        d2 = np.zeros((len(q[s:s + rows]), len(p)))
        for a in range(3):
            g = pt[a] - q[s:s + rows, a, None]
            d2 += g * g
        best[s:s + rows] = d2.min(axis=1)
        if keys is not None:
            best_key[s:s + rows] = np.where(d2 == best[s:s + rows, None], keys, np.iinfo(keys.dtype).max).min(axis=1)
    return best, best_key


def geometry_metrics(pred_points: np.ndarray, true_points: np.ndarray, threshold: float,
                     pred_labels: np.ndarray | None = None, true_labels: np.ndarray | None = None,
                     true_seen: np.ndarray | None = None,
                     pred_nearest: tuple[np.ndarray, np.ndarray | None] | None = None) -> dict:
    """Reconstructed (N, 3) vs true (M, 3) points, metres -> {accuracy: mean distance pred -> nearest true,
    completeness: mean true -> nearest pred, chamfer: their mean, precision: fraction of pred within
    ``threshold`` (distance < threshold) of a true point, recall: the same for true points, fscore: their harmonic
    mean (0 when both are 0), threshold, count_pred, count_true}.

    ``true_seen`` (M,) bool: when only part of the truth could have been reconstructed (the part the cameras
    saw), completeness and recall are taken over those true points only, while accuracy and precision still
    measure against all of them (``count_true`` counts the seen ones).

    With (N,) and (M,) integer ``pred_labels`` and ``true_labels`` the result also holds ``per_label``:
    {label: the same dict for the pred and true points of that label}, for every label on either side. A label
    missing on one side gets None for the distances and the fraction that is undefined, 0 for the other fraction
    and for fscore.

    ``pred_nearest``: ``nearest_neighbours(pred_points, true_points, true_labels)`` when the caller has it
    already (it is not searched again)."""
    pred, true = points3(pred_points, "pred_points"), points3(true_points, "true_points")
    if len(pred) == 0 or len(true) == 0:
        raise InputError(f"geometry_metrics needs points on both sides, got {len(pred)} predicted and "
                         f"{len(true)} true")
    if not (np.isfinite(threshold) and threshold > 0):
        raise InputError(f"threshold must be a positive distance in metres, got {threshold}")
    seen = np.ones(len(true), bool) if true_seen is None else _mask(true_seen, (len(true),))
    if (pred_labels is None) != (true_labels is None):
        raise InputError("give both pred_labels and true_labels, or neither")
    if pred_labels is not None:
        lp, lt = _labels(pred_labels, len(pred), "pred_labels"), _labels(true_labels, len(true), "true_labels")
    else:
        lp = lt = None
    # Each side's nearest point on the other, with its label: a point whose nearest neighbour has its own label
    # has the same nearest distance within its label; only the others are searched again (per_label).
    d_pred, near_pred = pred_nearest if pred_nearest is not None else nearest_neighbours(pred, true, lt)
    d_true, near_true = nearest_neighbours(true[seen], pred, lp)
    out = _pair_metrics(d_pred, d_true, len(pred), len(d_true), threshold)
    if lp is not None:
        true_seen_points, lt_seen = true[seen], lt[seen]
        out["per_label"] = {}
        for k in np.union1d(lp, lt_seen):
            pk, tk = lp == k, lt_seen == k
            dp = _within_label(pred[pk], d_pred[pk], near_pred[pk], true[lt == k], k)
            dt = _within_label(true_seen_points[tk], d_true[tk], near_true[tk], pred[pk], k)
            out["per_label"][int(k)] = _pair_metrics(dp, dt, int(pk.sum()), int(tk.sum()), threshold)
    return out


def _within_label(query: np.ndarray, nearest_d: np.ndarray, nearest_label: np.ndarray, points: np.ndarray,
                  label) -> np.ndarray | None:
    """(K,) distance of the (K, 3) queries of one label to their nearest of that label's (M, 3) ``points``,
    given their (K,) distance and label of the nearest point of any label; None when ``points`` is empty."""
    if len(points) == 0:
        return None
    d = nearest_d.copy()
    other = nearest_label != label
    if other.any():
        d[other] = nearest_distances(query[other], points)
    return d


def _pair_metrics(d_pred: np.ndarray | None, d_true: np.ndarray | None, n_pred: int, n_true: int,
                  threshold: float) -> dict:
    """``geometry_metrics``'s dict for ``n_pred`` predicted and ``n_true`` seen true points from their (n_pred,)
    and (n_true,) distances to the nearest point of the other side (None where that side holds no point)."""
    d_pred = d_pred if n_pred and d_pred is not None else None
    d_true = d_true if n_true and d_true is not None else None
    acc = float(d_pred.mean()) if d_pred is not None else None
    comp = float(d_true.mean()) if d_true is not None else None
    precision = float(np.mean(d_pred < threshold)) if d_pred is not None else (0.0 if n_pred else None)
    recall = float(np.mean(d_true < threshold)) if d_true is not None else (0.0 if n_true else None)
    p, r = precision or 0.0, recall or 0.0
    return dict(accuracy=acc, completeness=comp, chamfer=None if acc is None or comp is None else (acc + comp) / 2,
                precision=precision, recall=recall, fscore=0.0 if p + r == 0 else 2 * p * r / (p + r),
                threshold=float(threshold), count_pred=n_pred, count_true=n_true)


class _KDTree:
    """Balanced k-d tree over (M, 3) points, stored implicitly: node j of level l holds the sorted points
    [b_l[j], b_l[j + 1]) with b_l[j] = j * M >> l, so every node of every level is non-empty. With (M,) integer
    ``keys``, a search also gives the smallest key among the points at the nearest distance."""

    def __init__(self, points: np.ndarray, keys: np.ndarray | None = None):
        m = len(points)
        self.depth = int(np.ceil(np.log2(m / LEAF_SIZE))) if m > LEAF_SIZE else 0
        order = np.arange(m)
        coords = np.ascontiguousarray(points.T)                      # (3, M), kept in the current order
        # Sort key of a point: its node times a stride twice the cloud's extent, plus its coordinate along the
        # node's widest axis: one float sort orders the nodes and each node's points. Rounding can tie points
        # closer than about 2^-52 x nodes x extent: any split is exact, ties only make it less balanced.
        base = coords.min()
        stride = 2 * float(coords.max() - base) or 1.0
        self.lo, self.hi = [], []
        for level in range(self.depth + 1):
            bounds = (np.arange(2 ** level + 1) * m) >> level
            lo = np.array([np.minimum.reduceat(c, bounds[:-1]) for c in coords])
            hi = np.array([np.maximum.reduceat(c, bounds[:-1]) for c in coords])
            self.lo.append(lo)
            self.hi.append(hi)
            if level < self.depth:  # sort each node along its widest axis; halves become the children
                node = np.repeat(np.arange(2 ** level), np.diff(bounds))
                axis = np.argmax(hi - lo, axis=0)[node]
                key = node * stride + (coords.ravel()[axis * m + np.arange(m)] - base)
                step = np.argsort(key, kind="stable")
                order, coords = order[step], np.take(coords, step, axis=1)
        self.start, self.end = bounds[:-1], bounds[1:]
        self.leaf_max = int(np.max(self.end - self.start))
        self.p = coords
        self.keys = None if keys is None else keys[order]

    def nearest_d2(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(N, 3) queries -> ((N,) squared distance to the nearest point, (N,) its key or None), ``BLOCK`` queries
        at a time (the descent keeps a distance per query and level). With keys, nodes at exactly the current
        bound are searched too (a point there may tie with a smaller key)."""
        d2, keys = zip(*[self._nearest_d2(q[s:s + BLOCK]) for s in range(0, max(len(q), 1), BLOCK)])
        return np.concatenate(d2), None if self.keys is None else np.concatenate(keys)

    def _nearest_d2(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``nearest_d2`` of one block of queries."""
        node = np.zeros(len(q), int)
        qt = np.ascontiguousarray(q.T)
        sibling_d2 = []                          # per level: the squared distance to the child not descended to
        for level in range(1, self.depth + 1):  # greedy descent to a leaf
            left = 2 * node
            d2_left, d2_right = self._box_d2(qt, level, left), self._box_d2(qt, level, left + 1)
            right_nearer = d2_right < d2_left
            node = left + right_nearer
            sibling_d2.append(np.where(right_nearer, d2_left, d2_right))
        order = np.argsort(node, kind="stable")  # neighbours in space become neighbours in memory
        qt, leaf = np.take(qt, order, axis=1), node[order]
        best, best_key = self._leaf_d2(qt, leaf)
        prune = np.less if self.keys is None else np.less_equal
        # Every other point lies in one sibling of the descent's path: those nearer than the leaf's bound are
        # searched, the deepest (the nearest, tightening the bounds most) first.
        stack = []
        for level, d2 in enumerate(sibling_d2, start=1):
            qi = np.flatnonzero(prune(d2[order], best))
            sibling = (leaf[qi] >> (self.depth - level)) ^ 1
            for s in reversed(range(0, len(qi), BLOCK)):
                stack.append((level, qi[s:s + BLOCK], sibling[s:s + BLOCK]))
        while stack:
            level, qi, node = stack.pop()
            keep = prune(self._box_d2(np.take(qt, qi, axis=1), level, node), best[qi])
            qi, node = qi[keep], node[keep]
            if len(qi) == 0:
                continue
            if level == self.depth:
                first = np.flatnonzero(np.r_[True, qi[1:] != qi[:-1]])
                d2, key = self._leaf_d2(np.take(qt, qi, axis=1), node)
                owner = qi[first]
                if key is not None:  # each query's smallest (d2, key) over its leaves, then against the best
                    d2_min = np.minimum.reduceat(d2, first)
                    key = np.minimum.reduceat(np.where(d2 == np.repeat(d2_min, np.diff(np.r_[first, len(qi)])),
                                                       key, self._no_key), first)
                    d2 = d2_min
                    tie = d2 == best[owner]
                    best_key[owner] = np.where(d2 < best[owner], key,
                                               np.where(tie, np.minimum(key, best_key[owner]), best_key[owner]))
                    best[owner] = np.minimum(best[owner], d2)
                else:
                    best[owner] = np.minimum(best[owner], np.minimum.reduceat(d2, first))
                continue
            qi, node = np.repeat(qi, 2), np.repeat(2 * node, 2)
            node[1::2] += 1
            for s in reversed(range(0, len(qi), BLOCK)):  # the first block ends on top of the stack
                stack.append((level + 1, qi[s:s + BLOCK], node[s:s + BLOCK]))
        out = np.empty(len(q))
        out[order] = best
        if best_key is None:
            return out, None
        keys = np.empty(len(q), best_key.dtype)
        keys[order] = best_key
        return out, keys

    @property
    def _no_key(self):
        """A key larger than every key of the tree's points."""
        return np.iinfo(self.keys.dtype).max

    def _box_d2(self, qt: np.ndarray, level: int, node: np.ndarray) -> np.ndarray:
        """Squared distance from (3, K) queries to the boxes of K nodes of one level (0 inside)."""
        d2 = np.zeros(qt.shape[1])
        for a in range(3):
            g = np.maximum(np.maximum(self.lo[level][a, node] - qt[a], qt[a] - self.hi[level][a, node]), 0)
            d2 += g * g
        return d2

    def _leaf_d2(self, qt: np.ndarray, leaf: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Squared distance from (3, K) queries to the nearest point of K leaves, and that point's key (the
        smallest at that distance; None without keys)."""
        idx = np.minimum(self.start[leaf, None] + np.arange(self.leaf_max), self.end[leaf, None] - 1)
        d2 = np.zeros(idx.shape)
        for a in range(3):
            g = self.p[a][idx] - qt[a][:, None]
            d2 += g * g
        nearest = d2.min(axis=1)
        if self.keys is None:
            return nearest, None
        return nearest, np.where(d2 == nearest[:, None], self.keys[idx], self._no_key).min(axis=1)


def _blur(a: np.ndarray) -> np.ndarray:
    """SSIM's window: (H, W) float64 -> 11 x 11 Gaussian (sigma 1.5) weighted mean, edges mirrored."""
    return cv2.GaussianBlur(a, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)


def _images(img, ref) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(img), np.asarray(ref)
    if a.shape != b.shape or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3)):
        raise InputError(f"images must be (H, W) or (H, W, 3) of one shape, got {a.shape} and {b.shape}")
    if not (np.issubdtype(a.dtype, np.floating) and np.issubdtype(b.dtype, np.floating)):
        raise InputError(f"images must be float with values in [0, 1], got {a.dtype} and {b.dtype}")
    a, b = a.astype(float), b.astype(float)
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise InputError("images hold non-finite values")
    return a, b


def _mask(mask, shape) -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != tuple(shape) or m.dtype != bool:
        raise InputError(f"mask must be a bool array of shape {tuple(shape)}, got {m.dtype} {m.shape}")
    return m


def _labels(labels, n: int, name: str) -> np.ndarray:
    lab = np.asarray(labels)
    if lab.shape != (n,) or not np.issubdtype(lab.dtype, np.integer):
        raise InputError(f"{name} must be ({n},) integers, got {lab.dtype} {lab.shape}")
    return lab
