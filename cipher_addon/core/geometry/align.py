"""Similarity alignment of an estimate to the truth: Sim(3) transforms, Umeyama's method on paired points,
pose-based alignment of two cameras, and the absolute trajectory error (numpy only; no bpy, no torch).

A ``Sim3`` maps world points x -> scale * R @ x + t (metres). Cameras are (4, 4) ``c2w_gl`` matrices (see
``conventions``); a camera's centre is its translation column, and moving a camera by a Sim3 rotates its axes by R
and maps its centre, so the axes stay orthonormal.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base.checks import points3
from ..base.errors import InputError

RANK_TOL = 1e-9
"""A centred point set whose second singular value is below this fraction of its first counts as collinear."""
ORTHONORMAL_TOL = 1e-6
"""Largest |Rc^T Rc - I| entry accepted for the rotation block of a camera pose."""


@dataclass
class Sim3:
    """x -> scale * R @ x + t: scale > 0, R (3, 3) a rotation, t (3,) metres."""
    scale: float
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        self.scale = float(self.scale)
        self.R = np.asarray(self.R, float)
        self.t = np.asarray(self.t, float)
        if self.R.shape != (3, 3) or self.t.shape != (3,) or not self.scale > 0:
            raise InputError(f"Sim3 needs scale > 0, R (3, 3), t (3,); got scale {self.scale}, "
                             f"R {self.R.shape}, t {self.t.shape}")

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N, 3) mapped points."""
        return self.scale * np.asarray(points, float) @ self.R.T + self.t

    def apply_c2w(self, c2w_gl: np.ndarray) -> np.ndarray:
        """(4, 4) or (N, 4, 4) camera-to-world poses -> the moved poses, same shape: rotation R @ Rc, centre
        ``apply(centre)``; the scale moves the centre only."""
        c2w = np.asarray(c2w_gl, float)
        if c2w.ndim not in (2, 3) or c2w.shape[-2:] != (4, 4):
            raise InputError(f"c2w_gl must be (4, 4) or (N, 4, 4), got {c2w.shape}")
        out = c2w.copy()
        out[..., :3, :3] = self.R @ c2w[..., :3, :3]
        out[..., :3, 3] = self.apply(c2w[..., :3, 3].reshape(-1, 3)).reshape(c2w.shape[:-2] + (3,))
        return out

    def inverse(self) -> Sim3:
        """The Sim3 that undoes this one."""
        return Sim3(1.0 / self.scale, self.R.T, -(self.R.T @ self.t) / self.scale)

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix [[scale R, t], [0, 1]]."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.R
        m[:3, 3] = self.t
        return m


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Sim3:
    """Least-squares similarity (Umeyama 1991, reflection-corrected) between paired (N, 3) points: the Sim3
    minimising sum |dst - (s R src + t)|^2, with s = 1 when ``with_scale`` is False. Raises ``InputError`` for
    N < 3, unpaired or non-finite points, and point sets that leave the rotation undetermined (coincident or
    collinear, or uncorrelated)."""
    src = points3(src, "src")
    dst = points3(dst, "dst")
    if src.shape != dst.shape:
        raise InputError(f"src has {len(src)} points and dst {len(dst)}: they must pair up one to one")
    n = len(src)
    if n < 3:
        raise InputError(f"umeyama needs at least 3 point pairs, got {n}")
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_src, dst - mu_dst
    for name, raw, centred in (("src", src, xs), ("dst", dst, xd)):
        problem = _degeneracy(raw, centred)
        if problem:
            raise InputError(f"{name} points are {problem}: the rotation is not determined")
    U, d, Vt = np.linalg.svd(xd.T @ xs / n)
    if d[1] <= RANK_TOL * d[0]:
        raise InputError("src and dst are (nearly) uncorrelated: the rotation is not determined")
    S = np.array([1.0, 1.0, -1.0 if np.linalg.det(U) * np.linalg.det(Vt) < 0 else 1.0])
    R = (U * S) @ Vt
    scale = float(d @ S / np.mean(np.sum(xs ** 2, axis=1))) if with_scale else 1.0
    return Sim3(scale, R, mu_dst - scale * R @ mu_src)


def align_two_cameras(est_c2w_a: np.ndarray, est_c2w_b: np.ndarray, true_c2w_a: np.ndarray,
                      true_c2w_b: np.ndarray) -> Sim3:
    """Sim3 from two (4, 4) camera pairs: rotation and position from camera a (the aligned estimated camera a is
    the true camera a exactly), scale = |true baseline| / |estimated baseline|. Raises ``InputError`` on a zero
    baseline."""
    (ea, eb), (ta, tb) = _poses([est_c2w_a, est_c2w_b], "est_c2w"), _poses([true_c2w_a, true_c2w_b], "true_c2w")
    est_base = np.linalg.norm(eb[:3, 3] - ea[:3, 3])
    true_base = np.linalg.norm(tb[:3, 3] - ta[:3, 3])
    if est_base == 0 or true_base == 0:
        raise InputError(f"zero baseline (estimated {est_base:g} m, true {true_base:g} m): the scale is not "
                         "determined")
    R = ta[:3, :3] @ ea[:3, :3].T
    scale = true_base / est_base
    return Sim3(scale, R, ta[:3, 3] - scale * R @ ea[:3, 3])


def align_cameras(est_c2w: np.ndarray, true_c2w: np.ndarray, min_spread_ratio: float = 0.01) -> Sim3:
    """Sim3 taking an estimated trajectory (N, 4, 4) onto the true one (N, 4, 4), N >= 2.

    N >= 3: Umeyama on the camera centres, unless the centres are (nearly) collinear, where the roll about their
    line would be set by noise: when the second singular value of the centred estimated or true centres is below
    ``min_spread_ratio`` times the first (the spread across the best-fit line relative to the spread along it;
    culvert trajectories are often this straight), it falls back to ``align_two_cameras`` with the first and the
    last camera, which takes the rotation from the first camera's orientation. N == 2: ``align_two_cameras``."""
    est, true = _poses(est_c2w, "est_c2w"), _poses(true_c2w, "true_c2w")
    if len(est) != len(true):
        raise InputError(f"{len(est)} estimated and {len(true)} true cameras: they must pair up one to one")
    if len(est) < 2:
        raise InputError(f"aligning cameras needs at least 2 of them, got {len(est)}")
    if len(est) >= 3 and min(_spread_ratio(est[:, :3, 3]), _spread_ratio(true[:, :3, 3])) >= min_spread_ratio:
        return umeyama(est[:, :3, 3], true[:, :3, 3])
    return align_two_cameras(est[0], est[-1], true[0], true[-1])


def ate_rmse(est_c2w: np.ndarray, true_c2w: np.ndarray, sim3: Sim3) -> float:
    """Absolute trajectory error: RMS distance, metres, between the true camera centres and the estimated ones
    mapped by ``sim3``; poses (N, 4, 4) or (4, 4)."""
    est, true = _poses(est_c2w, "est_c2w"), _poses(true_c2w, "true_c2w")
    if len(est) != len(true):
        raise InputError(f"{len(est)} estimated and {len(true)} true cameras: they must pair up one to one")
    diff = sim3.apply(est[:, :3, 3]) - true[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(diff ** 2, axis=1))))


def _poses(c2w, name: str) -> np.ndarray:
    """(4, 4) or (N, 4, 4) -> (N, 4, 4) float, checked finite with orthonormal right-handed rotation blocks."""
    c = np.asarray(c2w, float)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[1:] != (4, 4):
        raise InputError(f"{name} must be (4, 4) or (N, 4, 4) camera-to-world matrices, got {np.shape(c2w)}")
    if not np.isfinite(c).all():
        raise InputError(f"{name} holds non-finite values")
    Rc = c[:, :3, :3]
    off = np.abs(np.swapaxes(Rc, 1, 2) @ Rc - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((off > ORTHONORMAL_TOL) | (np.linalg.det(Rc) < 0))
    if len(bad):
        raise InputError(f"{name}[{bad[0]}]: the rotation block is not a rotation (scaled or mirrored camera?)")
    return c


def _degeneracy(raw: np.ndarray, centred: np.ndarray) -> str:
    """'' when the (N, 3) points span at least a plane, else 'coincident' or 'collinear'."""
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= 1e-12 * np.sqrt(len(raw)) * np.abs(raw).max():
        return "coincident"
    return "collinear" if sv[1] <= RANK_TOL * sv[0] else ""


def _spread_ratio(points: np.ndarray) -> float:
    """Second over first singular value of the centred (N, 3) points (0 for coincident points)."""
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return float(sv[1] / sv[0]) if sv[0] > 0 else 0.0
