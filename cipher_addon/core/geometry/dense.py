"""Dense two-view depth once the relative pose is known: a pipe-shaped prior and a coarse-to-fine sweep of
surfaces along the rays (numpy + OpenCV; no bpy, no torch).

Why a sweep and not optical flow: a culvert camera moves forward, so the walls grow up to twice their size
between the two frames and dark, featureless wall lets a forward-backward flow check pass wrong flow. Here every
pixel of the reference view tries depths ``prior(u) * exp(delta)`` along its own ray; each hypothesis warps the
other view into the reference view, and the warp is scored by zero-mean normalised cross-correlation (ZNCC) over
a window. Because the first hypotheses follow a pipe fitted to the sparse points, the warp already undoes the
zoom and the slant of the wall; later levels only search a few pixels around the depth found one level coarser.
Matches are thus epipolar by construction, validated photometrically (ZNCC, distinctiveness, texture) and by the
two views agreeing on the same point; confidence falls with the parallax angle.

Conventions (``two_view``): OpenCV camera axes, X_b = R X_a + t with |t| = 1, so depths are in units of the
baseline; z-depth, 0 = no depth.
"""
from __future__ import annotations

import functools
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from ..base.conventions import scale_intrinsics


@dataclass
class DenseConfig:
    window: int = 7
    """side of the ZNCC window, pixels (odd)"""
    levels: int = 3
    """pyramid levels (the coarsest searches the whole depth range)"""
    coarse_hypotheses: int = 128
    """depth hypotheses per pixel at the coarsest level"""
    fine_radius_px: float = 3.0
    """finer levels search +-this many pixels of displacement around the coarser depth"""
    fine_step_px: float = 0.5
    """and step this many pixels along the epipolar line"""
    min_ncc: float = 0.5
    """reject pixels whose best ZNCC is below this"""
    min_distinct: float = 0.03
    """reject pixels whose best ZNCC beats the best hypothesis away from it by less than this"""
    min_texture: float = 1.0
    """reject pixels whose window has a standard deviation below this many grey levels (0-255)"""
    min_parallax_deg: float = 0.5
    """reject pixels whose rays meet at a smaller angle (no depth there)"""
    good_parallax_deg: float = 5.0
    """confidence rises linearly from min_parallax_deg to this angle"""
    consistency_px: float = 1.5
    """a point carried to the other view and back by the two depth maps must return within this many pixels"""
    min_region_px: int = 200
    """smaller connected regions of smooth depth are dropped as speckle (isolated wrong matches)"""


@dataclass
class Pipe:
    """A cylinder in a camera's frame: axis through ``point`` (3,) along unit ``direction`` (3,), ``radius``
    (baseline units); ``residual`` the median |distance to axis - radius| / radius of its inliers and
    ``inliers`` the fraction of the points within 10 % of the radius."""
    point: np.ndarray
    direction: np.ndarray
    radius: float
    residual: float
    inliers: float
    shape = "cylinder"

    def moved(self, R: np.ndarray, t: np.ndarray) -> "Pipe":
        """The same cylinder in the frame X' = R X + t."""
        return Pipe(R @ self.point + t, R @ self.direction, self.radius, self.residual, self.inliers)

    def describe(self, to_world: np.ndarray) -> dict:
        """The fit for a report, its vectors turned into the world by the rotation ``to_world`` (3, 3)."""
        return {"shape": self.shape, "radius": self.radius, "residual": self.residual, "inliers": self.inliers,
                "axis_point": to_world @ self.point, "axis_direction": to_world @ self.direction}

    def depth(self, K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """(H, W) z-depth at which each pixel's ray meets the cylinder from inside (0 where it does not)."""
        rays = pixel_rays(K, shape)
        a = self.direction
        w = -self.point - np.dot(-self.point, a) * a                      # camera centre, across the axis
        v = rays - (rays @ a)[..., None] * a
        qa = dot_last(v, v)
        qb = 2 * (v @ w)
        qc = float(w @ w) - self.radius ** 2
        disc = qb * qb - 4 * qa * qc
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (-qb + np.sqrt(disc)) / (2 * qa)
        return np.where((disc > 0) & (qa > 1e-12) & (z > 0), z, 0.0)


@dataclass
class BoxPipe:
    """A box culvert in a camera's frame: axis through ``point`` (3,) along unit ``direction`` (3,), and a
    rectangular cross-section centred on it, ``half_width`` along the unit ``across`` (3,) (perpendicular to the
    axis) and ``half_height`` along ``up`` = direction x across (baseline units). ``residual`` the median
    distance of the inliers to the nearest side over sqrt(half_width * half_height); ``inliers`` the fraction of
    the points within 10 % of that size. ``observed``: which sides (-across, +across, -up, +up) points were
    found on; a side without points is only a bound (a dark floor, a ceiling out of view), and rays that leave
    through it get no depth."""
    point: np.ndarray
    direction: np.ndarray
    across: np.ndarray
    half_width: float
    half_height: float
    residual: float
    inliers: float
    observed: tuple = (True, True, True, True)
    shape = "box"

    @property
    def up(self) -> np.ndarray:
        return np.cross(self.direction, self.across)

    def moved(self, R: np.ndarray, t: np.ndarray) -> "BoxPipe":
        """The same box in the frame X' = R X + t."""
        return BoxPipe(R @ self.point + t, R @ self.direction, R @ self.across, self.half_width, self.half_height,
                       self.residual, self.inliers, self.observed)

    def depth(self, K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """(H, W) z-depth at which each pixel's ray leaves the box through a side (0 where it runs along the axis
        and meets none, or leaves through an unobserved side)."""
        rays = pixel_rays(K, shape)
        exit_z, seen = np.full(shape, np.inf), np.zeros(shape, bool)
        for k, (side, half) in enumerate(((self.across, self.half_width), (self.up, self.half_height))):
            start, speed = float(-self.point @ side), rays @ side             # the camera centre is the origin
            with np.errstate(divide="ignore", invalid="ignore"):
                hit = np.where(speed > 1e-12, (half - start) / speed,
                               np.where(speed < -1e-12, (-half - start) / speed, np.inf))
            through_seen = np.where(speed > 0, self.observed[2 * k + 1], self.observed[2 * k])
            seen = np.where(hit < exit_z, through_seen, seen)
            exit_z = np.minimum(exit_z, hit)
        return np.where(np.isfinite(exit_z) & (exit_z > 0) & seen, exit_z, 0.0)

    def describe(self, to_world: np.ndarray) -> dict:
        """The fit for a report, its vectors turned into the world by the rotation ``to_world`` (3, 3)."""
        return {"shape": self.shape, "half_width": self.half_width, "half_height": self.half_height,
                "observed_sides": [bool(o) for o in self.observed], "residual": self.residual,
                "inliers": self.inliers, "axis_point": to_world @ self.point,
                "axis_direction": to_world @ self.direction, "across": to_world @ self.across}


def pixel_rays(K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) rays K^-1 (u, v, 1) (z = 1), read-only: those of the last four (K, shape) are kept (a
    reconstruction asks for the rays of its three pyramid levels two dozen times; 0.065 s of CPU at 512x288)."""
    K = np.asarray(K, np.float64)
    return _pixel_rays(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(shape[0]), int(shape[1]))


@functools.lru_cache(maxsize=4)
def _pixel_rays(fx: float, fy: float, cx: float, cy: float, h: int, w: int) -> np.ndarray:
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], axis=-1)
    rays.flags.writeable = False
    return rays


def dot_last(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.sum(a * b, axis=-1)`` of (..., K) arrays with a short last axis (K < 8: 3-vectors, pixel offsets), the
    same values (numpy adds up such an axis in order), without numpy's reduction over it, which is slow for short
    axes (the reconstruction's per-pixel normals and parallax took several times longer)."""
    p = a * b
    total = p[..., 0]
    for k in range(1, p.shape[-1]):
        total = total + p[..., k]
    return total


def norm_last(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1)`` of (..., K) arrays with a short last axis, the same values (``dot_last``)."""
    return np.sqrt(dot_last(v, v))


def cross_last(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of (..., 3) arrays (broadcast), the same values (numpy's products and differences in its
    order) without its axis juggling and copies, which took two to three times as long on (H, W, 3) images."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _bases(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(D, 3) unit axes -> two (D, 3) unit vectors completing each to a right-handed orthonormal basis."""
    ref = np.where(np.abs(a[:, :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0])
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(a, e1)


def _basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_bases`` of one (3,) axis."""
    e1, e2 = _bases(np.asarray(a, float)[None])
    return e1[0], e2[0]


def _fit_circles(x: np.ndarray, y: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust circles through D sets of M points at once, coordinates ``x``, ``y`` (D, M): the algebraic fit
    x^2 + y^2 + s0 x + s1 y + s2 = 0 by weighted least squares (each set's 3x3 normal equations), reweighted
    towards an L1 fit -> (centres (D, 2), radii (D,), costs (D,): the median relative residual; radius 0 and
    cost inf where a fit has no real circle)."""
    monomials = np.empty((len(x), 9, x.shape[1]))                      # (D, 9, M), written in place
    xx, xy, x1, yy, y1, n1, xb, yb, b = (monomials[:, k] for k in range(9))
    np.multiply(x, x, out=xx)
    np.multiply(x, y, out=xy)
    x1[:] = x
    np.multiply(y, y, out=yy)
    y1[:] = y
    n1[:] = 1.0
    np.negative(np.add(xx, yy, out=b), out=b)
    np.multiply(x, b, out=xb)
    np.multiply(y, b, out=yb)
    w = np.ones_like(x)
    failed = np.zeros(len(x), bool)
    for _ in range(iterations):
        sums = (monomials @ (w * w)[..., None])[..., 0]                  # (D, 9) weighted sums
        xx, xy, x1, yy, y1, n1, xb, yb, b1 = sums.T
        normal = np.stack([xx, xy, x1, xy, yy, y1, x1, y1, n1], axis=1).reshape(-1, 3, 3)
        rhs = np.stack([xb, yb, b1], axis=1)[..., None]
        try:
            sol = np.linalg.solve(normal, rhs)[..., 0]
        except np.linalg.LinAlgError:                                    # a degenerate set (collinear points)
            sol = (np.linalg.pinv(normal) @ rhs)[..., 0]
        c = -sol[:, :2] / 2
        r2 = np.einsum("dk,dk->d", c, c) - sol[:, 2]
        failed |= ~(r2 > 0)
        r = np.sqrt(np.where(failed, 1.0, r2))[:, None]
        # Distances to the centre as sqrt(dx^2 + dy^2), not np.hypot (a libm call per value, half of this fit's
        # time before): the same to an ulp or so.
        res, dy = x - c[:, :1], y - c[:, 1:]
        res *= res
        dy *= dy
        res += dy
        np.sqrt(res, out=res)
        res -= r
        np.abs(res, out=res)
        res /= r
        w = 1.0 / np.maximum(res, 0.02)
    return c, np.where(failed, 0.0, r[:, 0]), np.where(failed, np.inf, np.median(res, axis=1))


def _cone(axis: np.ndarray, half_deg: float, steps: int) -> np.ndarray:
    """(steps^2, 3) unit directions on a square grid of tilts within ``half_deg`` of the unit ``axis``."""
    e1, e2 = _basis(axis)
    tilt = np.tan(np.radians(np.linspace(-half_deg, half_deg, steps)))
    x, y = (g.reshape(-1, 1) for g in np.meshgrid(tilt, tilt, indexing="ij"))
    d = axis + x * e1 + y * e2
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def fit_pipe(points: np.ndarray, hints: list[np.ndarray]) -> Pipe | None:
    """Fit a cylinder to (M, 3) points in a camera's frame, searching axis directions within 24 degrees of each
    hint (e.g. the direction of travel and the optical axis), then within 4 degrees of the best: per direction a
    robust circle through the points projected along it (``_fit_circles``, the directions in two threads), the lowest
    median residual with the camera inside winning (the first of equals). None if no cylinder surrounds the
    camera."""
    if len(points) < 20:
        return None

    def fits(directions):
        e1, e2 = _bases(directions)
        c, r, cost = _fit_circles(e1 @ points.T, e2 @ points.T)
        cost = np.where((r > 0) & (np.linalg.norm(c, axis=1) < r), cost, np.inf)   # the camera is inside
        return cost, c[:, :1] * e1 + c[:, 1:] * e2, r

    def best_of(directions):
        with ThreadPoolExecutor(2) as pool:                              # numpy releases the GIL
            cost, centre, r = (np.concatenate(x) for x in zip(*pool.map(fits, np.array_split(directions, 2))))
        k = int(np.argmin(cost))
        return cost[k], directions[k], centre[k], r[k]

    best = best_of(np.concatenate([_cone(np.asarray(h, float) / np.linalg.norm(h), 24.0, 9) for h in hints]))
    if not np.isfinite(best[0]):
        return None
    finer = best_of(_cone(best[1], 4.0, 9))
    _, a, p, r = finer if finer[0] < best[0] else best
    rel = np.abs(norm_last(points - p - np.outer(points @ a - p @ a, a)) - r) / r
    inl = rel < 0.1
    return Pipe(p, a, float(r), float(np.median(rel[inl])) if inl.any() else 1.0, float(inl.mean()))


def _side_distances(x: np.ndarray, y: np.ndarray, sides: np.ndarray) -> np.ndarray:
    """(4, M) distances of the points (x, y) to the lines x = x_lo, x = x_hi, y = y_lo, y = y_hi (written in
    place: np.stack's copies were a third of this)."""
    out = np.empty((4, len(x)))
    for k, coord in enumerate((x, x, y, y)):
        np.subtract(coord, sides[k], out=out[k])
    return np.abs(out, out=out)


def percentiles(x: np.ndarray, q) -> np.ndarray:
    """``np.percentile(x, q)`` (linear interpolation) of a non-empty 1-D array for a list of percentiles ``q``, by
    one partial sort and the same arithmetic in Python floats (the same values): np.percentile's overhead, and then
    numpy's on a handful of numbers, was most of ``fit_box``'s time (it runs on ~1500 points 125 times)."""
    last = len(x) - 1
    pos = [float(p) / 100 * last for p in q]
    lo = [math.floor(p) for p in pos]
    hi = [min(k + 1, last) for k in lo]
    part = np.partition(x, sorted({*lo, *hi}))
    values = []
    for p, i, j in zip(pos, lo, hi):
        a, b, t = float(part[i]), float(part[j]), p - i
        values.append(b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t)
    return np.array(values)


def _fit_rectangle(x: np.ndarray, y: np.ndarray, iterations: int = 3, min_points: int = 10,
                   min_span: float = 0.3):
    """Axis-aligned rectangle around (M,) points (x, y) seen from the origin: each point is given to its nearest
    side and each side moved to the median of its points. A side is observed when at least ``min_points`` and
    2 % of the points lie on it spread over ``min_span`` of its length; the others are bounds: beyond every
    point, and as far from the origin as the opposite side when that was observed (robots drive near the
    middle). -> (sides (x_lo, x_hi, y_lo, y_hi), (M,) distances to the nearest observed side, size
    sqrt(half_width * half_height) (0 when fewer than two sides were observed or the origin is outside), (4,)
    observed flags, the worst observed side's median distance of its points: how straight the walls are)."""
    sides = np.concatenate([percentiles(x, [2, 98]), percentiles(y, [2, 98])])
    coord, other = (x, x, y, y), (y, y, x, x)
    for _ in range(iterations):
        nearest = np.argmin(_side_distances(x, y, sides), axis=0)
        for k in range(4):
            mine = nearest == k
            if np.count_nonzero(mine) >= 5:
                sides[k] = percentiles(coord[k][mine], [50])[0]
    dist = _side_distances(x, y, sides)
    nearest = np.argmin(dist, axis=0)
    observed, spread_out = np.zeros(4, bool), 0.0
    for k in range(4):
        nearest_k = nearest == k
        mine = nearest_k & (dist[k] < 0.1 * np.abs(sides[k]) + 1e-9)
        length = abs(sides[3] - sides[2]) if k < 2 else abs(sides[1] - sides[0])
        if np.count_nonzero(mine) >= max(min_points, 0.02 * len(x)):
            low, high = percentiles(other[k][mine], [5, 95])
            spread = high - low
            observed[k] = spread >= min_span * length
            if observed[k]:
                spread_out = max(spread_out, float(percentiles(dist[k][nearest_k], [50])[0]))
    for k, sign in enumerate((-1, 1, -1, 1)):
        if not observed[k]:
            reach = np.max(sign * coord[k])
            opposite = sides[k ^ 1] if observed[k ^ 1] else 0.0
            sides[k] = sign * max(reach, abs(opposite), 0.0)
    near = np.min(np.where(observed[:, None], _side_distances(x, y, sides), np.inf), axis=0)
    inside = sides[0] < 0 < sides[1] and sides[2] < 0 < sides[3]
    size = float(np.sqrt((sides[1] - sides[0]) * (sides[3] - sides[2])) / 2) if inside and observed.sum() >= 2 \
        else 0.0
    return sides, near, size, observed, spread_out


def axis_from_normals(normals: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """The direction (3,) most nearly perpendicular to (M, 3) unit surface normals: every wall of a straight
    culvert (cylinder or box) runs along its axis, so the axis is the eigenvector of sum(n n^T) with the least
    eigenvalue. When the normals all point one way (a single wall seen), any direction in that wall fits, and
    the one nearest ``hint`` is taken."""
    values, vectors = np.linalg.eigh(normals.T @ normals)
    if values[1] < 0.05 * values[2]:                                    # one wall: its plane holds the axis
        n = vectors[:, 2]
        a = hint - (hint @ n) * n
    else:
        a = vectors[:, 0]
    a = a / np.linalg.norm(a)
    return a if a @ hint >= 0 else -a


def _roll_from_normals(normals: np.ndarray, a: np.ndarray, across0: np.ndarray, up0: np.ndarray) -> float:
    """Turn (degrees) of a box's sides about the axis ``a`` from (across0, up0): its wall normals, seen along the
    axis, point four ways 90 degrees apart, so the mean of 4 x their angle gives it."""
    q = normals - np.outer(normals @ a, a)
    theta = np.arctan2(q @ up0, q @ across0)
    weight = norm_last(q)
    return float(np.degrees(np.arctan2((weight * np.sin(4 * theta)).sum(), (weight * np.cos(4 * theta)).sum()) / 4))


def fit_box(points: np.ndarray, normals: np.ndarray, hint: np.ndarray, up_hint=(0.0, -1.0, 0.0),
            max_points: int = 1500, seed: int = 0) -> BoxPipe | None:
    """Fit a box culvert to (M, 3) points in a camera's frame and their (M, 3) unit surface ``normals`` (from
    dense depth): the axis from the normals (``axis_from_normals``, ``hint`` for a single wall), the sides' turn
    about it from the normals too (measured from ``up_hint``, the camera's image up), then a search within 2
    degrees and 4 degrees of both for the rectangle that fits the points best (``_fit_rectangle``: observed
    sides and bounds). None if no box surrounds the camera."""
    pts, normals = np.asarray(points, float), np.asarray(normals, float)
    if len(pts) < 50:
        return None
    if len(pts) > max_points:                                           # a sample fits as well, faster
        keep = np.random.default_rng(seed).choice(len(pts), max_points, replace=False)
        pts, normals = pts[keep], normals[keep]
    hint, up_hint = np.asarray(hint, float) / np.linalg.norm(hint), np.asarray(up_hint, float)
    axis = axis_from_normals(normals, hint)
    if abs(up_hint @ axis) > 0.99:
        return None
    tolerance = 0.05 * float(np.median(norm_last(np.cross(pts, axis))))

    def frame(a, roll_deg):
        up0 = up_hint - (up_hint @ a) * a
        up0 /= np.linalg.norm(up0)
        across0 = np.cross(up0, a)
        c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
        return across0, up0, c * across0 + s * up0, -s * across0 + c * up0

    best = None
    across0, up0, *_ = frame(axis, 0.0)
    roll0 = _roll_from_normals(normals, axis, across0, up0)
    e1, e2 = _basis(axis)
    for x in np.linspace(-2, 2, 5):
        for y in np.linspace(-2, 2, 5):
            a = axis + np.tan(np.radians(x)) * e1 + np.tan(np.radians(y)) * e2
            a /= np.linalg.norm(a)
            for roll in roll0 + np.linspace(-4, 4, 5):
                *_, across, up = frame(a, roll)
                # Every point counts, up to a tolerance, and so does the most crooked wall: a slightly wrong
                # axis smears the walls that do not contain it.
                sides, dist, size, _, crooked = _fit_rectangle(pts @ across, pts @ up)
                if size <= 0:
                    continue
                cost = float(np.mean(np.minimum(dist, tolerance))) / tolerance + crooked / tolerance
                if best is None or cost < best[0]:
                    best = (cost, a, across, up)
    if best is None:
        return None
    _, a, across, up = best
    # The fit over every point; the axis runs through the rectangle's middle.
    sides, dist, size, observed, _ = _fit_rectangle(points @ across, points @ up)
    if size <= 0:
        return None
    point = (sides[0] + sides[1]) / 2 * across + (sides[2] + sides[3]) / 2 * up
    rel = dist / size
    inl = rel < 0.1
    return BoxPipe(point, a, across, float((sides[1] - sides[0]) / 2), float((sides[3] - sides[2]) / 2),
                   float(np.median(rel[inl])) if inl.any() else 1.0, float(inl.mean()), tuple(map(bool, observed)))


def _box(img: np.ndarray, window: int) -> np.ndarray:
    return cv2.boxFilter(img, -1, (window, window), borderType=cv2.BORDER_REFLECT)


@dataclass
class _Sweep:
    depth: np.ndarray
    ncc: np.ndarray
    distinct: np.ndarray


def sweep(ref: np.ndarray, other: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, prior: np.ndarray,
          offsets: np.ndarray, window: int) -> _Sweep:
    """Depth of each reference pixel among the hypotheses ``prior * exp(offsets[k])``.

    ``ref``, ``other`` (H, W) float32 grey images; the other camera sees X_o = R X_ref + t; ``prior`` (H, W) > 0;
    ``offsets`` (S, H, W) or (S, 1, 1) log-depth offsets in increasing order. Returns the depth with a parabolic
    sub-hypothesis fit, its ZNCC, and the margin over the best hypothesis more than two steps away."""
    h, w = ref.shape
    rays = pixel_rays(K, (h, w))
    a = (rays @ (K @ R).T).astype(np.float32)                          # pixel of depth z: (z a + b) / (z a + b)_z
    ax, ay, az = (np.ascontiguousarray(a[..., i]) for i in range(3))
    bx, by, bz = (K @ t).astype(np.float32)
    mu_r = _box(ref, window)
    var_r = np.maximum(_box(ref * ref, window) - mu_r ** 2, 0)
    hypotheses, offsets = offsets, np.broadcast_to(offsets, (len(offsets), h, w))
    scores = np.full((len(offsets), h, w), -1.0, np.float32)
    for k, off in enumerate(offsets):                                   # in place where it can be: same values
        z = (prior * np.exp(off)).astype(np.float32, copy=False)
        pz = z * az
        pz += bz
        outside = pz <= 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            mx, my = z * ax, z * ay
            mx += bx
            my += by
            mx /= pz
            my /= pz
        np.putmask(mx, outside, -1e4)
        np.putmask(my, outside, -1e4)
        inside = mx >= 0                                                 # (False for NaN, as before)
        inside &= mx <= w - 1
        inside &= my >= 0
        inside &= my <= h - 1
        outside |= ~inside
        warped = cv2.remap(other, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mu_w = _box(warped, window)
        var_w = _box(warped * warped, window)
        var_w -= mu_w ** 2
        np.maximum(var_w, 0, out=var_w)
        cov = _box(ref * warped, window)
        mu_w *= mu_r
        cov -= mu_w
        var_w *= var_r
        var_w += 1e-6
        np.divide(cov, np.sqrt(var_w, out=var_w), out=scores[k])       # ZNCC
        np.putmask(scores[k], outside, -1.0)
    off, top, distinct, edge = _best_hypothesis(scores, hypotheses)    # edge: the depth may lie outside the range
    return _Sweep(np.where(edge, 0.0, prior * np.exp(off)).astype(np.float32), top, distinct)


def _best_hypothesis(scores: np.ndarray, hypotheses: np.ndarray):
    """Per pixel, of the (S, H, W) ``scores`` of (S, H, W) or (S, 1, 1) increasing log-depth offsets ``hypotheses``:
    the best's offset refined by a parabola through its neighbours' scores, its score, its margin over the best
    score more than two hypotheses away (-1 at least), and whether it is the first or the last hypothesis ->
    ((H, W) offset, (H, W) score, (H, W) margin, (H, W) bool). The first of equal scores is the best (argmax).
    Two passes down the stack, one (H, W) slice at a time, and flat gathers: numpy's argmax down the first axis was
    ten times slower, and (S, H, W) stacks of running maxima twice this (tests/core/test_dense_kernels.py: the
    same values as the straightforward way)."""
    s = len(scores)
    top = scores.max(axis=0)
    count = np.zeros(top.shape, np.int16 if s < 2 ** 15 else np.intp)  # running maxima short of the top: the
    running, short = scores[0].copy(), np.empty(top.shape, bool)        # first index that reaches it
    for k in range(1, s + 1):
        np.less(running, top, out=short)
        count += short
        if k < s:
            np.maximum(running, scores[k], out=running)
    best = count.astype(np.intp)
    lo, hi = np.clip(best - 1, 0, s - 1), np.clip(best + 1, 0, s - 1)
    f_lo, f_hi = _at(scores, lo), _at(scores, hi)
    denom = f_lo - 2 * top + f_hi
    frac = np.where((best > 0) & (best < s - 1) & (denom < 0), 0.5 * (f_lo - f_hi) / np.where(denom < 0, denom, -1), 0)
    o_lo, o_mid, o_hi = _at(hypotheses, lo), _at(hypotheses, best), _at(hypotheses, hi)
    off = np.where(frac >= 0, o_mid + frac * (o_hi - o_mid), o_mid + frac * (o_mid - o_lo))
    # The best score more than two hypotheses away (-1 when there is none): each slice with the scores near the
    # best pushed 1e30 down by arithmetic (ZNCC lies in [-1, 1]; np.where's per-pixel choice cost five times this).
    away, near, ahead, pushed = (np.full(top.shape, -1, scores.dtype), np.empty(top.shape, bool),
                                 np.empty(top.shape, bool), np.empty(top.shape, scores.dtype))
    below, above, push = count - 2, count + 2, scores.dtype.type(1e30)
    for k in range(s):
        np.less_equal(below, k, out=near)
        np.greater_equal(above, k, out=ahead)
        near &= ahead
        np.multiply(near, push, out=pushed)
        np.subtract(scores[k], pushed, out=pushed)
        np.maximum(away, pushed, out=away)
    return off, top, top - away, (best == 0) | (best == s - 1)


def _at(stack: np.ndarray, index: np.ndarray) -> np.ndarray:
    """(H, W) values of an (S, H, W) stack (or (S, 1, 1): the same for every pixel) at each pixel's (H, W) integer
    ``index`` along the first axis (one flat gather)."""
    if stack.shape[1:] == (1, 1):
        return stack[:, 0, 0][index]
    s, h, w = stack.shape
    return stack.reshape(s * h * w)[index * (h * w) + np.arange(h * w).reshape(h, w)]


def _sensitivity(K, R, t, depth) -> np.ndarray:
    """(H, W) pixels moved in the other view per unit of log depth, at ``depth``. Written per coordinate: the same
    values as on (H, W, 3) stacks, in a fraction of the time."""
    rays = pixel_rays(K, depth.shape)
    a, b = rays @ (K @ R).T, K @ t
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]

    def pix(z):
        pz = z * az + b[2]
        pz = np.where(np.abs(pz) > 1e-9, pz, 1e-9)
        return (z * ax + b[0]) / pz, (z * ay + b[1]) / pz

    (u_far, v_far), (u_near, v_near) = pix(depth * 1.01), pix(depth / 1.01)
    du, dv = u_far - u_near, v_far - v_near
    return np.sqrt(du * du + dv * dv) / 0.0199


def depth_by_sweep(ref: np.ndarray, other: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                   prior: np.ndarray, log_range: tuple[float, float], cfg: DenseConfig):
    """Coarse-to-fine sweep -> ((H, W) depth (0 = rejected by the sweep itself: ZNCC, distinctiveness,
    texture), (H, W) ZNCC). ``ref``/``other`` uint8 or float grey (H, W); ``prior`` (H, W) > 0 the starting depth;
    ``log_range`` the log-depth offsets around it that the coarsest level searches."""
    refs, others, Ks = [np.float32(ref)], [np.float32(other)], [K]
    for _ in range(cfg.levels - 1):
        refs.append(cv2.pyrDown(refs[-1]))
        others.append(cv2.pyrDown(others[-1]))
        Ks.append(scale_intrinsics(Ks[-1], refs[-1].shape[1] / refs[-2].shape[1],
                                   refs[-1].shape[0] / refs[-2].shape[0]))
    depth = None
    for level in reversed(range(cfg.levels)):
        r, o, Kl = refs[level], cv2.GaussianBlur(others[level], (0, 0), 0.6), Ks[level]
        hl, wl = r.shape
        if depth is None:
            base = cv2.resize(prior.astype(np.float32), (wl, hl), interpolation=cv2.INTER_AREA)
            offsets = np.linspace(*log_range, cfg.coarse_hypotheses, dtype=np.float32)[:, None, None]
        else:
            base = cv2.resize(depth, (wl, hl), interpolation=cv2.INTER_LINEAR)
            step = np.clip(cfg.fine_step_px / np.maximum(_sensitivity(Kl, R, t, base), 1e-6), 1e-4, 0.05)
            n = int(round(cfg.fine_radius_px / cfg.fine_step_px))
            offsets = (np.arange(-n, n + 1, dtype=np.float32)[:, None, None] * step[None]).astype(np.float32)
        result = sweep(r, o, Kl, R, t, base, offsets, cfg.window)
        fill = cv2.medianBlur(np.where(result.depth > 0, result.depth, base).astype(np.float32), 5)
        depth = np.where(result.depth > 0, result.depth, fill).astype(np.float32) if level else result.depth
    mu = _box(refs[0], cfg.window)
    texture = np.sqrt(np.maximum(_box(refs[0] ** 2, cfg.window) - mu ** 2, 0)) >= cfg.min_texture
    keep = (result.ncc >= cfg.min_ncc) & (result.distinct >= cfg.min_distinct) & texture
    return np.where(keep, depth, 0.0).astype(np.float32), result.ncc


def project_depth(depth: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray):
    """Each pixel's point (z-depth (H, W)) seen by the camera X' = R X + t -> ((H, W) its z there, (H, W) u,
    (H, W) v pixel coordinates; not finite where z = 0)."""
    X = (pixel_rays(K, depth.shape) * depth[..., None]) @ R.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[..., 2], K[0, 0] * X[..., 0] / X[..., 2] + K[0, 2], K[1, 1] * X[..., 1] / X[..., 2] + K[1, 2]


def parallax_deg(depth: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(H, W) angle between the two cameras' rays to each pixel's point, degrees."""
    X = pixel_rays(K, depth.shape) * depth[..., None]
    centre = -R.T @ t
    d = X - centre
    c = dot_last(X, d) / np.maximum(norm_last(X) * norm_last(d), 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def cross_check(depth_a: np.ndarray, depth_b: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                max_px: float) -> np.ndarray:
    """(H, W) bool: pixels of a whose point, carried into b, meets b's depth there and comes back to within
    ``max_px`` pixels of where it started (the geometric forward-backward check)."""
    h, w = depth_a.shape
    z, u, v = project_depth(depth_a, K, R, t)
    inside = (depth_a > 0) & (z > 0) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u, v = np.where(inside, u, 0).astype(np.float32), np.where(inside, v, 0).astype(np.float32)
    zb = cv2.remap(depth_b.astype(np.float32), u, v, cv2.INTER_LINEAR)  # bilinear, among valid pixels only:
    covered = cv2.remap((depth_b > 0).astype(np.float32), u, v, cv2.INTER_LINEAR)
    zb = np.where(inside & (covered > 0.999), zb, 0.0)
    rays_b = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    back = (rays_b * zb[..., None] - t) @ R                       # b's point in a's frame
    with np.errstate(divide="ignore", invalid="ignore"):
        du = K[0, 0] * back[..., 0] / back[..., 2] + K[0, 2] - np.arange(w)
        dv = K[1, 1] * back[..., 1] / back[..., 2] + K[1, 2] - np.arange(h)[:, None]
    return inside & (zb > 0) & (back[..., 2] > 0) & (np.hypot(du, dv) <= max_px)


def remove_speckles(depth: np.ndarray, min_region_px: int, max_step: float = 0.03) -> np.ndarray:
    """(H, W) depth with connected regions (neighbours within ``max_step`` in log depth) smaller than
    ``min_region_px`` pixels set to 0."""
    logd = np.where(depth > 0, np.log(np.maximum(depth, 1e-9)), 0)
    code = np.where(depth > 0, np.clip((logd - logd[depth > 0].min() if (depth > 0).any() else 0) * 1000 + 1, 1,
                                       32000), 0).astype(np.int16)
    cv2.filterSpeckles(code, 0, min_region_px, int(max_step * 1000))
    return np.where(code > 0, depth, 0.0).astype(np.float32)


def verified_depth(depth: list[np.ndarray], ncc: list[np.ndarray], K: np.ndarray, rel, cfg: DenseConfig
                   ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The swept depths of both views (2 x (H, W), ``depth_by_sweep``, with their ZNCC) kept where they pass the
    geometric check (``cross_check``), have ``min_parallax_deg`` and lie in a region of at least
    ``min_region_px`` -> (2 x (H, W) float32 depth, 0 elsewhere; 2 x (H, W) float32 confidence in [0.05, 1] there,
    0 elsewhere). The confidence is the product of the parallax's rise from ``min_parallax_deg`` to
    ``good_parallax_deg`` and the ZNCC's from ``min_ncc`` to 1. ``rel`` [(R, t) of B seen from A, and of A from B].
    The two views in two threads."""
    def view(i):
        """(depth, confidence) of view i."""
        consistent = cross_check(depth[i], depth[1 - i], K, *rel[i], cfg.consistency_px)
        p = parallax_deg(depth[i], K, *rel[i])
        c = np.clip((p - cfg.min_parallax_deg) / (cfg.good_parallax_deg - cfg.min_parallax_deg), 0, 1)
        c *= np.clip((ncc[i] - cfg.min_ncc) / (1 - cfg.min_ncc), 0, 1)
        valid = consistent & (p >= cfg.min_parallax_deg)
        valid &= remove_speckles(np.where(valid, depth[i], 0), cfg.min_region_px) > 0
        return (np.where(valid, depth[i], 0.0).astype(np.float32),
                np.where(valid, np.maximum(c, 0.05), 0.0).astype(np.float32))

    with ThreadPoolExecutor(2) as pool:                                  # numpy and OpenCV release the GIL
        kept, conf = zip(*pool.map(view, (0, 1)))
    return list(kept), list(conf)


def without_ignored(depth: list[np.ndarray], conf: list[np.ndarray], ignore: np.ndarray, K: np.ndarray, rel,
                    margin_px: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Both views' depth and confidence (2 x (H, W)) with nothing that rests on the (H, W) bool ``ignore`` pixels
    (a burnt-in overlay, the same in both frames): a pixel within ``margin_px`` of one (its ZNCC window touches
    it), or whose point lands within ``margin_px`` of one in the other view, gets depth and confidence 0.
    ``rel`` [(R, t) of B seen from A, and of A from B]."""
    size = 2 * int(margin_px) + 1
    near = cv2.dilate(ignore.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    h, w = near.shape
    kept_depth, kept_conf = [], []
    for i in (0, 1):
        z, u, v = project_depth(depth[i], K, *rel[i])
        ok = (depth[i] > 0) & (z > 0) & np.isfinite(u) & np.isfinite(v)
        ui = np.clip(np.rint(np.where(ok, u, 0)), 0, w - 1).astype(int)
        vi = np.clip(np.rint(np.where(ok, v, 0)), 0, h - 1).astype(int)
        bad = near | (ok & near[vi, ui])
        kept_depth.append(np.where(bad, 0.0, depth[i]).astype(np.float32))
        kept_conf.append(np.where(bad, 0.0, conf[i]).astype(np.float32))
    return kept_depth, kept_conf
