"""Differentiable 3D Gaussian splatting rasteriser in plain torch (3DGS, Kerbl et al. 2023).

Runs on whatever device the input tensors are on (CPU or CUDA); no compiled extensions. This is the only core
module that imports torch.

Camera conventions are those of ``conventions``: ``w2c`` (4, 4) world-to-camera in OpenCV axes (x right, y down,
looking down +z), ``K`` (3, 3) in the pixel-centre convention (pixel (u, v) = (0, 0) is the centre of the top-left
pixel, so pixel column i, row j sits at u = i, v = j), depth is camera z.

Method, per Gaussian i (all differentiable through torch ops):
- 3D covariance ``Sigma = R S S^T R^T``, R from the normalised (w, x, y, z) quaternion (local-to-world), S =
  diag(scales) (standard deviations).
- Camera point ``t = W mu + w`` (``W``, ``w`` the rotation and translation of ``w2c``); Gaussians with
  ``t_z <= near`` are culled.
- EWA projection: ``Sigma2D = J W Sigma W^T J^T + 0.3 I``, with J the Jacobian of the perspective projection
  ``(u, v) = K[:2] (x/z, y/z, 1)`` at t. The 0.3 px^2 added to the diagonal is the low-pass dilation of the
  reference implementation (each splat is at least about one pixel wide, so it cannot fall between pixel
  centres); as there, the opacity is *not* rescaled to compensate. Unlike the reference, the Jacobian's x/z and
  y/z are not clamped to 1.3 times the field of view.
- Per-pixel weight ``alpha_i = min(0.99, o_i exp(-0.5 d^T Sigma2D^-1 d))``, d the offset from the projected mean;
  a Gaussian contributes to a pixel only where ``alpha_i >= 1/255`` and the pixel lies within its 3-sigma
  ellipse (``d^T Sigma2D^-1 d <= 9``). That cut-off is exact and tile-independent (the reference CUDA code cuts at
  the tile-aligned square around its 3-sigma circle instead); Gaussians none of whose such pixels lie in the
  image are culled.
- Front-to-back compositing sorted by camera z (ties by index): ``C = sum_i c_i alpha_i T_i + T_final bg`` with
  ``T_i = prod_{j<i} (1 - alpha_j)``. Early termination as in the reference: the first Gaussian that would bring
  the transmittance below ``t_min`` (1e-4) and all behind it are left out (``t_min=0`` disables it).

Outputs: ``rgb`` (H, W, 3) with the background added with the remaining transmittance; ``alpha`` (H, W) =
``1 - T_final``; ``depth`` (H, W) = ``sum_i w_i z_i / alpha`` (w_i = alpha_i T_i, z_i the camera z of the
Gaussian's mean), i.e. *normalised* by the accumulated alpha where alpha > 0 and 0 ("no surface") elsewhere;
``depth_acc`` (H, W) = ``sum_i w_i z_i`` un-normalised; ``features`` (H, W, F) = ``sum_i w_i f_i`` (no background)
when features are given; ``visible`` (N,) bool, the Gaussians that survived culling.

Implementation: the image is cut into ``tile`` x ``tile`` pixel tiles (4 by default; CPU seconds against 8,
one thread, on the loaded 2-core machine: 300k Gaussians at 512x288 forward 1.4 -> 1.0, a refinement view of the
demo at 128x72 forward and backward 0.35-0.45 -> 0.21, the same at 4x the pixels 0.93-1.05 -> 0.58-0.68); every
(tile, Gaussian) pair whose cut-off bounding box overlaps the tile is listed, sorted by tile then depth. The lists
are consumed ``chunk`` Gaussians at a time for all tiles together (at most ``budget`` pixel-Gaussian entries per
call; 2^20, a few MB a block, was about 10 % faster than 2^22): each call computes a dense (tiles, chunk, pixels)
block of log-alphas as one matrix product of per-Gaussian coefficients (about the tile centre, with log(o) and
the cut-off folded in: one threshold per Gaussian, ``_composite_plain``) with per-pixel monomials, the
transmittance with ``cumprod`` and the composite with a batched matmul, carrying the transmittance to the next
chunk; masks are 0/1 arithmetic, never bool tensors. Tiles drop out when their list is used up or all their
pixels have terminated. The backward is written by hand (``_Composite``, from what the forward kept: 12 bytes a
pixel-Gaussian entry, so memory stays O(pairs) with a small constant); ``fused=False`` runs the same maths
through plain autograd instead (far more memory). Projection, culling and the lists run on whole (N,) vectors:
depths sorted as their bit patterns, tile ids as 16-bit integers (radix sorts, 5-10 times faster than float and
64-bit sorts). Against the code before these changes (one process, 2-core machine at load 9-17, CPU seconds):
300k Gaussians at 512x288 forward 0.85 -> 0.62 (one thread 0.70-0.79 -> 0.50-0.59), a refinement view of the
demo forward and backward 0.51-0.60 -> 0.29-0.37; the same images in float64 to 1e-14, in float32 up to the odd
pixel on a threshold (early termination, the cut-offs: at most 5e-4 there, as float32 against float64 before).

Threads: torch runs single-threaded within ``render`` (``base.optional.torch_single_threaded``), and the tiles
are dealt to ``workers`` Python threads (every other busy tile to each). Tiles are independent, so the result is
the same for any number of workers. torch's own OpenMP threads wait for each other by spinning: on this project's
2-core machine, loaded by other processes, a 128x72 render of 44k Gaussians took 14 s with torch's 2 threads
against 0.7 s with 1.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import torch

from ..base.optional import torch_single_threaded

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
         1.445305721320277, -0.5900435899266435)

LOW_PASS = 0.3
"""px^2 added to the diagonal of every projected covariance (the reference's dilation)."""
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
CUTOFF_SIGMA2 = 9.0
"""Squared Mahalanobis radius (3 sigma) beyond which a Gaussian does not touch a pixel."""


def sh_to_colour(sh: torch.Tensor, dirs: torch.Tensor, degree: int | None = None, clamp: bool = True) -> torch.Tensor:
    """View-dependent colour from spherical harmonics, as in 3DGS (real SH up to degree 3, its sign convention).

    ``sh`` (N, K, 3), K = (d + 1)^2 with d <= 3 (``sh[:, 0]`` the DC term); ``dirs`` (N, 3) viewing directions
    (camera centre to Gaussian, world frame; normalised here). ``degree`` limits the degree used (default: all of
    ``sh``). Returns (N, 3) = 0.5 + sum of the SH terms, clamped at 0 from below (as in 3DGS) when ``clamp``."""
    k = sh.shape[-2]
    deg = int(round(math.sqrt(k))) - 1
    if (deg + 1) ** 2 != k or deg > 3:
        raise ValueError(f"sh must have (d+1)^2 coefficients with d <= 3, got {k}")
    deg = deg if degree is None else min(int(degree), deg)
    res = SH_C0 * sh[..., 0, :]
    if deg > 0:
        d = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        x, y, z = d[..., 0:1], d[..., 1:2], d[..., 2:3]
        res = res - SH_C1 * y * sh[..., 1, :] + SH_C1 * z * sh[..., 2, :] - SH_C1 * x * sh[..., 3, :]
        if deg > 1:
            xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
            res = (res + SH_C2[0] * xy * sh[..., 4, :] + SH_C2[1] * yz * sh[..., 5, :]
                   + SH_C2[2] * (2.0 * zz - xx - yy) * sh[..., 6, :] + SH_C2[3] * xz * sh[..., 7, :]
                   + SH_C2[4] * (xx - yy) * sh[..., 8, :])
            if deg > 2:
                res = (res + SH_C3[0] * y * (3.0 * xx - yy) * sh[..., 9, :] + SH_C3[1] * xy * z * sh[..., 10, :]
                       + SH_C3[2] * y * (4.0 * zz - xx - yy) * sh[..., 11, :]
                       + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[..., 12, :]
                       + SH_C3[4] * x * (4.0 * zz - xx - yy) * sh[..., 13, :]
                       + SH_C3[5] * z * (xx - yy) * sh[..., 14, :] + SH_C3[6] * x * (xx - 3.0 * yy) * sh[..., 15, :])
    res = res + 0.5
    return res.clamp_min(0.0) if clamp else res


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(N, 4) (w, x, y, z) quaternions (normalised here) -> (N, 3, 3) rotation matrices."""
    return torch.stack([e for row in _rotation_entries(q) for e in row], dim=-1).reshape(q.shape[:-1] + (3, 3))


def _rotation_entries(q: torch.Tensor) -> list:
    """(N, 4) (w, x, y, z) quaternions (normalised here) -> their rotation matrices' entries, [row][column], each
    an (N,) tensor."""
    w, x, y, z = (q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)).T.contiguous()
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def project_gaussians(means, scales, rotations, K, w2c):
    """EWA projection. Returns (camera points (N, 3), pixel means (N, 2), 2D covariances (N, 2, 2) with the
    low-pass dilation). Valid only where camera z > 0. Written on (N,) vectors, one per matrix entry: the batched
    2x3 and 3x3 products it replaced took several times as long."""
    W, wt = w2c[:3, :3], w2c[:3, 3]
    t = means @ W.T + wt
    tx, ty, z = t.T.contiguous()
    zs = torch.where(z.abs() > 1e-12, z, torch.ones_like(z))   # keeps culled points finite
    inv_z = 1.0 / zs
    xn, yn = tx * inv_z, ty * inv_z
    uv = torch.stack([K[0, 0] * xn + K[0, 1] * yn + K[0, 2], K[1, 0] * xn + K[1, 1] * yn + K[1, 2]], -1)
    R, s = _rotation_entries(rotations), scales.T.contiguous()
    # Rows r of (1/z) [[1, 0, -x/z], [0, 1, -y/z]] W R S (J = K[:2, :2] times that matrix); c = its row of W R
    B = []
    for r, n in ((0, xn), (1, yn)):
        c = [(W[r, j] - n * W[2, j]) * inv_z for j in range(3)]
        B.append([(c[0] * R[0][k] + c[1] * R[1][k] + c[2] * R[2][k]) * s[k] for k in range(3)])
    A0 = [K[0, 0] * B[0][k] + K[0, 1] * B[1][k] for k in range(3)]
    A1 = [K[1, 0] * B[0][k] + K[1, 1] * B[1][k] for k in range(3)]
    c01 = A0[0] * A1[0] + A0[1] * A1[1] + A0[2] * A1[2]
    cov = torch.stack([A0[0] * A0[0] + A0[1] * A0[1] + A0[2] * A0[2] + LOW_PASS, c01, c01,
                       A1[0] * A1[0] + A1[1] * A1[1] + A1[2] * A1[2] + LOW_PASS], -1).view(-1, 2, 2)
    return t, uv, cov


LOG_ALPHA_MIN = math.log(ALPHA_MIN)
LOG_ALPHA_MAX = math.log(ALPHA_MAX)
PADDING = -1e30
"""The margin given to the padding of a chunk (no Gaussian): far below any threshold, finite in float32."""


def _composite_plain(Psi, thr, attrs, T0, R0, phi6, t_min):
    """One chunk of tiles, plain differentiable torch (the readable form of ``_Composite``; also its check).

    Psi (G, L, 6): per Gaussian the coefficients of its margin ``log(raw alpha) - thr`` as a quadratic in the
    pixel offset from the tile centre, ``phi6`` (P, 6) = (x^2, x y, y^2, x, y, 1) of those offsets: log(raw alpha)
    = log(o) - 0.5 d^T Sigma2D^-1 d; thr (G, L) = max(log(o) - 4.5, log(1/255)) (no gradient), so that the margin
    is >= 0 exactly where alpha >= 1/255 within the 3-sigma ellipse (``PADDING`` where a tile's list has ended);
    attrs (G, L, C) what is composited; T0 (G, P) the transmittance in front; R0 (G, P) the same without early
    termination (the product of every 1 - alpha in front: once below t_min the pixel is done). Returns the
    composite (G, P, C), the transmittance left (G, P) and R (G, P, no gradient)."""
    margin = torch.matmul(Psi, phi6.T)                            # (G, L, P)
    log_raw = margin + thr[..., None]
    alpha = torch.where(margin >= 0, log_raw.clamp(max=LOG_ALPHA_MAX).exp(), torch.zeros_like(margin))
    with torch.no_grad():
        raw = torch.cumprod(1.0 - alpha, dim=1) * R0[:, None]
    if t_min > 0:
        alpha = torch.where(raw >= t_min, alpha, torch.zeros_like(alpha))
    trans = torch.cumprod(1.0 - alpha, dim=1)                     # inclusive
    excl = torch.cat([torch.ones_like(trans[:, :1]), trans[:, :-1]], dim=1)
    w = alpha * excl * T0[:, None]
    return torch.bmm(w.transpose(1, 2), attrs), T0 * trans[:, -1], raw[:, -1]


def _alphas(Psi, thr, R0, phi6, t_min, for_backward=True):
    """Forward of ``_Composite`` up to the weights (no autograd), in the layout (G, L, P) -> (d alpha / d log(raw
    alpha) or None without ``for_backward``, alpha, the transmittance in front of each entry (G, L + 1, P: its
    last row the transmittance behind all), R). Arithmetic only: on the CPU a multiply by a bool tensor or a
    ``torch.where`` took 5-10 times a plain multiply, and ``exp`` 3-6 times as long where it underflows."""
    G, L = thr.shape
    margin = torch.mm(Psi.reshape(G * L, 6), phi6.T.contiguous()).view(G, L, -1)   # (contiguous: 1.7x faster)
    inside = _step(margin)
    log_raw = margin.add_(thr[..., None])
    d_alpha = _step(log_raw, LOG_ALPHA_MAX, strict=True) if for_backward else None   # where the clamp passes
    alpha = log_raw.clamp_(min=LOG_ALPHA_MIN - 1.0, max=LOG_ALPHA_MAX).exp_().mul_(inside)
    trans = _transmittance(alpha)
    R = trans[:, -1] * R0
    if t_min > 0 and bool((R < t_min).any()):
        keep = _step(trans[:, 1:] * R0[:, None], t_min)
        alpha.mul_(keep)
        inside.mul_(keep)
        trans = _transmittance(alpha)
    if d_alpha is not None:
        d_alpha.mul_(alpha).mul_(inside)
    return d_alpha, alpha, trans, R


def _step(x, at=0.0, strict=False):
    """1.0 where ``x >= at`` (or ``x < at`` when ``strict``), else 0.0, in ``x``'s dtype (a new tensor; the
    comparison written straight into it: a third of the time of a bool result converted)."""
    return (torch.lt if strict else torch.ge)(x, at, out=torch.empty_like(x))


def _transmittance(alpha):
    """(G, L, P) alphas -> (G, L + 1, P): row l the product of 1 - alpha over the entries in front of entry l."""
    G, L, P = alpha.shape
    trans = torch.empty(G, L + 1, P, dtype=alpha.dtype, device=alpha.device)
    trans[:, 0] = 1.0
    torch.sub(1.0, alpha, out=trans[:, 1:])
    return trans.cumprod_(1)


class _Composite(torch.autograd.Function):
    """``_composite_plain`` with a hand-written backward. When a gradient is wanted, the forward keeps the alphas,
    their transmittance and their derivatives for it (12 bytes a pixel-Gaussian entry in float32: recomputing
    them took a third of the backward)."""

    @staticmethod
    def forward(ctx, Psi, thr, attrs, T0, R0, phi6, t_min):
        grad = any(ctx.needs_input_grad)
        d_alpha, alpha, trans, R = _alphas(Psi, thr, R0, phi6, t_min, for_backward=grad)
        # alpha_i prod_{j<i} (1 - alpha_j)
        u = alpha * trans[:, :-1] if grad else alpha.mul_(trans[:, :-1])
        out = torch.bmm(u.transpose(1, 2), attrs).mul_(T0[..., None])
        if grad:
            ctx.save_for_backward(d_alpha, alpha, trans, attrs, T0, phi6)
        ctx.mark_non_differentiable(R)
        return out, T0 * trans[:, -1], R

    @staticmethod
    def backward(ctx, gout, gT, _gR):
        d_alpha, alpha, trans, attrs, T0, phi6 = ctx.saved_tensors
        G, L, P = alpha.shape
        last, excl = trans[:, -1], trans[:, :-1]
        om = torch.sub(1.0, alpha)
        u = alpha * excl
        if gout is None:
            gout = torch.zeros((G, P, attrs.shape[-1]), dtype=u.dtype, device=u.device)
        if gT is None:
            gT = torch.zeros_like(T0)
        g_attrs = torch.bmm(u, gout * T0[..., None])              # (G, L, C)
        gw = torch.bmm(attrs, gout.transpose(1, 2))               # (G, L, P): colour_i . gout
        cs = torch.cumsum(u.mul_(gw), dim=1)
        tot = cs[:, -1:].clone()
        gT0 = tot[:, 0] + gT * last
        # d/d alpha_i: T0 [excl_i gw_i - sum_{j>i} u_j gw_j / (1 - alpha_i)] - gT T_out / (1 - alpha_i)
        T0e = T0[:, None]
        behind = cs.neg_().add_(tot).mul_(T0e).add_((gT * T0 * last)[:, None])
        ga = gw.mul_(excl).mul_(T0e).sub_(behind.div_(om)).mul_(d_alpha)          # d/d log(raw alpha)
        g_Psi = torch.mm(ga.view(G * L, P), phi6).view(G, L, 6)
        return g_Psi, None, g_attrs, gT0, None, None, None


def render(means, scales, rotations, opacities, colours, K, w2c, width, height, features=None, background=None,
           near=0.01, t_min=1e-4, tile=4, chunk=32, budget=1 << 20, fused=True, workers=2):
    """Render Gaussians into an image (see the module docstring for the exact method and outputs).

    means (N, 3), scales (N, 3) linear std devs, rotations (N, 4) (w, x, y, z), opacities (N,) in [0, 1], colours
    (N, 3), features (N, F) or None: torch tensors (their dtype and device are used). K (3, 3), w2c (4, 4) OpenCV:
    tensors or arrays. background: (3,) colour or None (black). near: the near plane (camera z, >= 0). Returns a
    dict of tensors: rgb (H, W, 3), depth (H, W) (alpha-normalised), depth_acc (H, W), alpha (H, W), features
    (H, W, F) if given, visible (N,).

    Tuning: ``tile`` px square tiles; each tile's depth-sorted list is taken ``chunk`` Gaussians at a time, all
    tiles together (at most ``budget`` pixel-Gaussian entries per step); tiles whose pixels are all done (early
    termination) or whose list is used up drop out. ``fused=False`` uses plain autograd instead of the
    hand-written backward (same numbers, far more memory). ``workers``: threads the tiles are dealt to (the
    module docstring's Threads; a backward runs in the caller's thread, with the caller's torch threads)."""
    if not near >= 0:
        raise ValueError(f"near must be >= 0, got {near}")
    with torch_single_threaded():
        return _render(means, scales, rotations, opacities, colours, K, w2c, width, height, features, background,
                       near, t_min, tile, chunk, budget, fused, workers)


def _render(means, scales, rotations, opacities, colours, K, w2c, width, height, features, background, near, t_min,
            tile, chunk, budget, fused, workers):
    """``render``'s work, torch single-threaded."""
    dtype, dev = means.dtype, means.device
    K = torch.as_tensor(K, dtype=dtype, device=dev)
    w2c = torch.as_tensor(w2c, dtype=dtype, device=dev)
    H, W = int(height), int(width)
    opacities = opacities.reshape(-1)
    bg = torch.zeros(3, dtype=dtype, device=dev) if background is None else \
        torch.as_tensor(background, dtype=dtype, device=dev).reshape(3)

    t, uv, cov = project_gaussians(means, scales, rotations, K, w2c)
    z = t[:, 2]
    a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    det = a * c - b * b
    # Culled Gaussians (behind or at the camera) can have huge or degenerate covariances: divide by a safe value
    # so that their (unused) conics stay finite and their zero gradients do not turn into 0 * inf = NaN.
    det_safe = torch.where(det > 1e-12, det, torch.ones_like(det))
    conic = torch.stack([c, -b, a], -1) / det_safe[:, None]
    lists = _tile_lists(uv, z, cov, det, opacities, W, H, int(tile), near)
    attrs = torch.cat([colours, z[:, None]] + ([features] if features is not None else []), dim=1)
    log_op = torch.log(opacities.clamp_min(ALPHA_MIN))                # (culled below 1/255)
    thr = torch.clamp(log_op.detach() - 0.5 * CUTOFF_SIGMA2, min=LOG_ALPHA_MIN)
    table = _visible_table(lists, uv, conic, log_op - thr, thr, attrs)

    def composite(tiles):
        return _composite_tiles(lists, tiles, table, W, H, t_min, chunk, budget,
                                _Composite.apply if fused else _composite_plain)

    n = max(1, int(workers))
    groups = [g for g in (lists.busy[k::n] for k in range(n)) if len(g)]
    if len(groups) > 1:
        with ThreadPoolExecutor(len(groups)) as pool:
            parts = list(pool.map(composite, groups))
    else:
        parts = [composite(g) for g in groups]
    done = tuple([x for part in parts for x in part[k]] for k in range(3))
    if not done[0]:  # nothing visible: keep the outputs connected to the inputs (zero gradients)
        anchor = sum((x.sum() * 0 for x in (means, scales, rotations, opacities, colours) + (
            (features,) if features is not None else ())))
    else:
        anchor = None
    img, T = _assemble(lists, done, attrs.shape[1], W, H, anchor)
    alpha = 1.0 - T
    depth_acc = img[..., 3]
    depth = torch.where(alpha > 0, depth_acc / torch.where(alpha > 0, alpha, torch.ones_like(alpha)),
                        torch.zeros_like(alpha))
    out = {"rgb": img[..., :3] + T[..., None] * bg, "depth": depth, "depth_acc": depth_acc, "alpha": alpha,
           "visible": lists.visible}
    if features is not None:
        out["features"] = img[..., 4:4 + features.shape[1]]
    return out


def _rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[index]`` for an integer ``index`` of any shape (rows of ``x``) by ``index_select``: the same values,
    several times faster on the CPU than advanced indexing, which took a third of a render."""
    return x.index_select(0, index.reshape(-1)).reshape(index.shape + x.shape[1:])


@dataclass
class _TileLists:
    """Which Gaussians touch which tiles: ``visible`` (N,) bool, ``vid`` the visible ones front to back, ``gid``
    the (tile, Gaussian) pairs' index into ``vid`` sorted by tile then depth, ``counts``/``offsets`` per tile into
    ``gid``, ``busy`` the tiles with work in raster order; ``px``, ``py`` (P,) a tile's pixel offsets from its
    centre and ``phi6`` (P, 6) their monomials; tiles of ``tile`` px, ``ntx`` x ``nty`` of them."""
    visible: torch.Tensor
    vid: torch.Tensor
    gid: torch.Tensor
    counts: torch.Tensor
    offsets: torch.Tensor
    busy: torch.Tensor
    px: torch.Tensor
    py: torch.Tensor
    phi6: torch.Tensor
    tile: int
    ntx: int
    nty: int


@torch.no_grad()
def _tile_lists(uv, z, cov, det, opacities, W: int, H: int, ts: int, near: float) -> _TileLists:
    """Cull the projected Gaussians and list each tile's, sorted by depth (the module docstring's cut-off)."""
    dtype, dev = uv.dtype, uv.device
    a, c = cov[:, 0, 0], cov[:, 1, 1]
    ntx, nty = (W + ts - 1) // ts, (H + ts - 1) // ts
    # Squared Mahalanobis radius within which alpha >= 1/255 and the 3-sigma cut-off hold; bounding box of it.
    m2 = torch.clamp(2.0 * torch.log(opacities.detach().clamp_min(1e-30) / ALPHA_MIN), max=CUTOFF_SIGMA2)
    r = torch.sqrt(m2.clamp_min(0.0)) * (1 + 1e-4) + 1e-4
    rx, ry = r * torch.sqrt(a.detach()), r * torch.sqrt(c.detach())
    u, v = uv[:, 0].detach(), uv[:, 1].detach()
    x0, x1 = torch.ceil(u - rx).clamp(min=0), torch.floor(u + rx).clamp(max=W - 1)
    y0, y1 = torch.ceil(v - ry).clamp(min=0), torch.floor(v + ry).clamp(max=H - 1)
    vis = (z.detach() > near) & (m2 >= 0) & (x0 <= x1) & (y0 <= y1) & (det.detach() > 0)
    vis &= torch.isfinite(u) & torch.isfinite(v)
    vid = torch.nonzero(vis).squeeze(1)
    # Front to back, ties by index. The visible depths are > near >= 0, and positive floats sort as their bit
    # patterns do: a stable integer sort (radix) of those took a tenth of the time of the floats' (300k: 5 ms).
    zbits = _rows(z.detach(), vid).view({2: torch.int16, 4: torch.int32, 8: torch.int64}[z.element_size()])
    vid = _rows(vid, torch.sort(zbits, stable=True).indices)
    tx0, tx1 = (_rows(x0, vid) // ts).int(), (_rows(x1, vid) // ts).int()
    ty0, ty1 = (_rows(y0, vid) // ts).int(), (_rows(y1, vid) // ts).int()
    nx, ny = tx1 - tx0 + 1, ty1 - ty0 + 1
    cnt = nx * ny
    gid = torch.repeat_interleave(torch.arange(len(vid), dtype=torch.int32, device=dev), cnt)
    start = torch.cumsum(cnt, 0, dtype=torch.int32) - cnt
    k = torch.arange(len(gid), dtype=torch.int32, device=dev) - _rows(start, gid)
    nx_g = _rows(nx, gid)
    ky = torch.div(k, nx_g, rounding_mode="floor")
    tid = (_rows(ty0, gid) + ky) * ntx + _rows(tx0, gid) + (k - ky * nx_g)
    # By tile, then depth (stable); the narrowest integers sort fastest (1M pairs: int64 68 ms, int16 22 ms).
    tid, order = torch.sort(tid.to(torch.int16) if ntx * nty <= 32767 else tid, stable=True)
    gid, tid = _rows(gid, order).long(), tid.long()
    counts = torch.bincount(tid, minlength=ntx * nty)
    offsets = torch.cumsum(counts, 0) - counts
    busy = torch.nonzero(counts).squeeze(1)                   # tiles with work, in raster order
    iy, ix = torch.meshgrid(torch.arange(ts, device=dev), torch.arange(ts, device=dev), indexing="ij")
    px, py = ix.reshape(-1).to(dtype) - (ts - 1) / 2.0, iy.reshape(-1).to(dtype) - (ts - 1) / 2.0
    phi6 = torch.stack([px * px, px * py, py * py, px, py, torch.ones_like(px)], -1)   # (P, 6)
    return _TileLists(visible=vis, vid=vid, gid=gid, counts=counts, offsets=offsets, busy=busy, px=px, py=py,
                      phi6=phi6, tile=ts, ntx=ntx, nty=nty)


def _visible_table(lists: _TileLists, uv, conic, margin0, thr, attrs):
    """The kernel's inputs per visible Gaussian in ``lists.vid``'s order, and a padding row last -> (V + 1, 7 + C):
    the quadratic terms of Psi (-a/2, -b, -c/2 of the conic (a, b, c)), the projected mean (2), log(opacity) -
    thr, thr (``_composite_plain``), attributes. From all N Gaussians' ``uv`` (N, 2), ``conic`` (N, 3), ``margin0``
    (N,), ``thr`` (N,), ``attrs`` (N, C). In one row, so that a chunk takes them with one gather (four took a
    quarter of a render)."""
    a, b, c = conic.unbind(-1)
    rows = _rows(torch.cat([torch.stack([-0.5 * a, -b, -0.5 * c, uv[:, 0], uv[:, 1], margin0, thr], -1), attrs], 1),
                 lists.vid)
    padding = torch.zeros(1, rows.shape[1], dtype=rows.dtype, device=rows.device)
    padding[0, 5] = PADDING
    return torch.cat([rows, padding])


def _psi(rows, centre):
    """Psi (G, L, 6) (``_composite_plain``) of a chunk's ``rows`` (G, L, 7 + C) of ``_visible_table`` about their
    tiles' centres (G, 2): the quadratic terms as they are, the linear ones Q d and the constant one
    log(opacity) - thr - d^T Q d / 2, d the mean's offset from the centre, Q the conic."""
    A, B, C = rows[..., 0], rows[..., 1], rows[..., 2]            # -a/2, -b, -c/2
    dx, dy = rows[..., 3] - centre[:, None, 0], rows[..., 4] - centre[:, None, 1]
    psi = torch.empty(rows.shape[:-1] + (6,), dtype=rows.dtype, device=rows.device)
    psi[..., :3] = rows[..., :3]
    psi[..., 3] = lx = torch.addcmul(B * dy, A, dx, value=2.0).neg_()
    psi[..., 4] = ly = torch.addcmul(B * dx, C, dy, value=2.0).neg_()
    psi[..., 5] = rows[..., 5] - torch.addcmul(dx * lx, dy, ly).mul_(0.5)
    return psi


def _composite_tiles(lists: _TileLists, busy, table, W: int, H: int, t_min: float, chunk: int, budget: int,
                     composite):
    """Composite the lists of the tiles ``busy`` (ids with work) front to back, ``chunk`` Gaussians at a time for
    all of them together (``budget`` pixel-Gaussian entries per call) -> (tile ids, their (tiles, P, channels)
    composites, their (tiles, P) final transmittance), as lists of the tiles that finished at each step.
    ``table``: ``_visible_table``'s."""
    ts, ntx, px, py = lists.tile, lists.ntx, lists.px, lists.py
    dtype, dev = table.dtype, table.device
    P = ts * ts
    gid = torch.cat([lists.gid, torch.full((1,), len(table) - 1, dtype=lists.gid.dtype, device=dev)])
    # Waves: step c takes Gaussians [c chunk, (c + 1) chunk) of every tile still active.
    act = busy                                                   # active tile ids
    cnt_act, off_act = _rows(lists.counts, busy), _rows(lists.offsets, busy)
    centre_act = torch.stack([(busy % ntx) * ts, (busy // ntx) * ts], -1).to(dtype) + (ts - 1) / 2.0
    T_act = torch.ones(len(busy), P, dtype=dtype, device=dev)
    with torch.no_grad():                                         # pixels past the image edge start done
        inside = ((centre_act[:, None, 0] + px) <= W - 1) & ((centre_act[:, None, 1] + py) <= H - 1)
        R_act = inside.to(dtype) if t_min > 0 else T_act.detach()
    acc_act = torch.zeros(len(busy), P, table.shape[1] - 7, dtype=dtype, device=dev)
    done_ids, done_acc, done_T = [], [], []
    l0 = 0
    step = max(1, budget // (P * chunk))                          # tiles per call
    while len(act):
        ar = torch.arange(l0, l0 + chunk, device=dev)
        parts, Ts, Rs = [], [], []
        for s0 in range(0, len(act), step):
            sl = slice(s0, s0 + step)
            pos = torch.where(ar[None, :] < cnt_act[sl, None], off_act[sl, None] + ar[None, :], len(gid) - 1)
            rows = _rows(table, _rows(gid, pos))                  # (G, chunk, 7 + channels)
            part, T1, R1 = composite(_psi(rows, centre_act[sl]), rows[..., 6], rows[..., 7:], T_act[sl], R_act[sl],
                                     lists.phi6, t_min)
            parts.append(part)
            Ts.append(T1)
            Rs.append(R1)
        acc_act = acc_act + (torch.cat(parts) if len(parts) > 1 else parts[0])
        T_act = torch.cat(Ts) if len(Ts) > 1 else Ts[0]
        R_act = torch.cat(Rs) if len(Rs) > 1 else Rs[0]
        l0 += chunk
        with torch.no_grad():
            more = cnt_act > l0
            if t_min > 0:
                more &= (R_act >= t_min).any(dim=1)
        if not bool(more.all()):
            fin, more = torch.nonzero(~more).squeeze(1), torch.nonzero(more).squeeze(1)
            done_ids.append(_rows(act, fin))
            done_acc.append(_rows(acc_act, fin))
            done_T.append(_rows(T_act, fin))
            act, cnt_act, off_act, centre_act = (_rows(x, more) for x in (act, cnt_act, off_act, centre_act))
            acc_act, T_act, R_act = (_rows(x, more) for x in (acc_act, T_act, R_act))
    return done_ids, done_acc, done_T


def _assemble(lists: _TileLists, done, channels: int, W: int, H: int, anchor):
    """The finished tiles put together -> ((H, W, channels) composite, (H, W) final transmittance); ``anchor`` a
    zero that keeps the outputs connected to the inputs when no tile had work (else None)."""
    ts, ntx, nty = lists.tile, lists.ntx, lists.nty
    done_ids, done_acc, done_T = done
    dtype, dev = lists.phi6.dtype, lists.phi6.device
    P = ts * ts
    full = torch.zeros(ntx * nty, P, channels, dtype=dtype, device=dev)
    Tfull = torch.ones(ntx * nty, P, dtype=dtype, device=dev)
    if done_ids:
        tcat = torch.cat(done_ids)
        full = full.index_copy(0, tcat, torch.cat(done_acc))
        Tfull = Tfull.index_copy(0, tcat, torch.cat(done_T))
    else:
        full = full + anchor
    img = full.reshape(nty, ntx, ts, ts, channels).permute(0, 2, 1, 3, 4).reshape(nty * ts, ntx * ts, channels)
    T = Tfull.reshape(nty, ntx, ts, ts).permute(0, 2, 1, 3).reshape(nty * ts, ntx * ts)
    return img[:H, :W], T[:H, :W]


def render_gaussians(g, K, w2c, width, height, device=None, dtype=None, sh_degree=None, background=None,
                     near=0.01, with_features=True, **kwargs):
    """Render a ``gaussians.Gaussians`` (numpy) with ``render``; colours from its SH evaluated for this camera
    (``sh_to_colour``, up to ``sh_degree``). Returns ``render``'s dict of tensors (on ``device``, default CPU;
    ``dtype`` default float32)."""
    dtype = dtype or torch.float32
    dev = torch.device(device) if device is not None else torch.device("cpu")
    f = lambda a: torch.as_tensor(a, dtype=dtype, device=dev)  # noqa: E731
    means = f(g.means)
    w2c_t = f(w2c)
    cam_centre = -w2c_t[:3, :3].T @ w2c_t[:3, 3]
    colours = sh_to_colour(f(g.sh), means - cam_centre, degree=sh_degree)
    feats = f(g.features) if (with_features and g.features is not None) else None
    return render(means, f(g.scales), f(g.rotations), f(g.opacities).reshape(-1), colours, f(K), w2c_t, width,
                  height, features=feats, background=background, near=near, **kwargs)
