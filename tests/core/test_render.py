"""Differentiable Gaussian splatting (cipher_addon.core.render) against a brute-force float64 reference written
from the formulas, finite-difference gradients, and known-answer scenes."""
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cipher.cipher_addon.core.base.conventions import c2w_gl_to_w2c_cv, intrinsics, project
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.splats.render import render, render_gaussians, sh_to_colour


# ---------------------------------------------------------------------------------------------------------------
# Brute-force reference: per pixel, every Gaussian front to back, plain numpy float64.

def _rotation(q):
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _splats(s, K, w2c, near):
    """Per Gaussian: (camera z, pixel mean, inverse 2D covariance) or None when behind the near plane."""
    out = []
    Wr, wt = w2c[:3, :3], w2c[:3, 3]
    for i in range(len(s["means"])):
        x, y, z = Wr @ s["means"][i] + wt
        if z <= near:
            out.append(None)
            continue
        R = _rotation(s["rotations"][i])
        S = np.diag(s["scales"][i])
        cov3 = R @ S @ S.T @ R.T
        J = K[:2, :2] @ np.array([[1 / z, 0, -x / z ** 2], [0, 1 / z, -y / z ** 2]])
        cov2 = J @ Wr @ cov3 @ Wr.T @ J.T + 0.3 * np.eye(2)
        mean = K[:2, :2] @ np.array([x / z, y / z]) + K[:2, 2]
        out.append((z, mean, np.linalg.inv(cov2)))
    return out


def reference(s, K, w2c, width, height, background=(0, 0, 0), near=0.01, t_min=1e-4):
    sp = _splats(s, K, w2c, near)
    zs = np.array([p[0] if p is not None else np.inf for p in sp])
    order = [i for i in np.argsort(zs, kind="stable") if sp[i] is not None]
    nf = 0 if s.get("features") is None else s["features"].shape[1]
    rgb, depth, alpha = np.zeros((height, width, 3)), np.zeros((height, width)), np.zeros((height, width))
    feat = np.zeros((height, width, nf))
    for v in range(height):
        for u in range(width):
            T, c, d, f = 1.0, np.zeros(3), 0.0, np.zeros(nf)
            for i in order:
                z, mean, inv = sp[i]
                delta = np.array([u, v], float) - mean
                m = delta @ inv @ delta
                if m > 9.0:
                    continue
                a = min(0.99, s["opacities"][i] * math.exp(-0.5 * m))
                if a < 1 / 255:
                    continue
                if T * (1 - a) < t_min:
                    break
                c += a * T * s["colours"][i]
                d += a * T * z
                if nf:
                    f += a * T * s["features"][i]
                T *= 1 - a
            rgb[v, u] = c + T * np.asarray(background, float)
            alpha[v, u] = 1 - T
            depth[v, u] = d / (1 - T) if T < 1 else 0.0
            feat[v, u] = f
    return {"rgb": rgb, "depth": depth, "alpha": alpha, "features": feat}


# ---------------------------------------------------------------------------------------------------------------
# Scenes

def _look(rng, dist=0.0):
    """A random OpenCV w2c."""
    q = rng.normal(size=4)
    R = _rotation(q)
    w2c = np.eye(4)
    w2c[:3, :3] = R
    w2c[:3, 3] = rng.normal(size=3)
    return w2c


def random_scene(seed, n=30, width=24, height=16, nf=2):
    """Gaussians spread in front of (and a few behind / beside) a random camera; some opaque stacks so that the
    0.99 clamp and early termination occur."""
    rng = np.random.default_rng(seed)
    K = intrinsics(22.0, 20.0, width / 2 - 0.5 + 0.3, height / 2 - 0.5 - 0.2)
    w2c = _look(rng)
    z = rng.uniform(1.0, 6.0, n)
    u = rng.uniform(-4, width + 4, n)
    v = rng.uniform(-4, height + 4, n)
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    cam[:3, 2] *= -1                      # behind the camera
    cam[3, 2] = 0.005                     # inside the near plane
    cam[4, :2] = [50.0, 0.0]              # far outside the image
    c2w = np.linalg.inv(w2c)
    s = {"means": cam @ c2w[:3, :3].T + c2w[:3, 3],
         "scales": rng.uniform(0.02, 0.4, (n, 3)) * z[:, None] / 4,
         "rotations": rng.normal(size=(n, 4)),
         "opacities": rng.uniform(0.02, 1.0, n),
         "colours": rng.uniform(0, 1, (n, 3)),
         "features": rng.normal(size=(n, nf))}
    s["opacities"][5:12] = 1.0            # opaque: clamp at 0.99 and terminate early
    s["means"][5:12] = (np.array([[0.0, 0.0, 2.0]]) + 0.01 * np.arange(7)[:, None]) @ c2w[:3, :3].T + c2w[:3, 3]
    s["scales"][5:12] = 0.3
    return s, K, w2c


def _torch(s, dtype=torch.float64, requires_grad=False):
    return {k: torch.tensor(v, dtype=dtype, requires_grad=requires_grad) for k, v in s.items()}


def _render(t, K, w2c, width, height, **kw):
    return render(t["means"], t["scales"], t["rotations"], t["opacities"], t["colours"], K, w2c, width, height,
                  features=t.get("features"), **kw)


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12)


# ---------------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_reference(seed):
    s, K, w2c = random_scene(seed)
    bg = (0.2, 0.4, 0.1)
    ref = reference(s, K, w2c, 24, 16, background=bg)
    assert ref["alpha"].max() > 0.999 and (ref["alpha"] == 0).any()   # opaque and empty pixels both occur
    t = _torch(s)
    for kw in ({}, {"tile": 16, "chunk": 3, "budget": 256 * 3 * 2}, {"fused": False},  # + other tiles, chunks
               {"workers": 1}, {"workers": 3, "tile": 4}):                            # + tiles dealt to threads
        out = _render(t, K, w2c, 24, 16, background=bg, **kw)
        for key in ("rgb", "depth", "alpha", "features"):
            assert out[key].shape == ref[key].shape
            assert _rel(out[key].detach().numpy(), ref[key]) < 1e-4, (key, kw)
            assert np.abs(out[key].detach().numpy() - ref[key]).max() < 1e-6, (key, kw)
    vis = out["visible"].numpy()
    assert not vis[:5].any() and vis[5:12].all()
    # float32 on the same scene: close, apart from the odd pixel on a threshold
    out32 = _render(_torch(s, torch.float32), K, w2c, 24, 16, background=bg)
    for key in ("rgb", "alpha", "features"):
        err = np.abs(out32[key].numpy() - ref[key])
        assert np.mean(err < 1e-4) > 0.98, key


def test_fused_backward_matches_autograd():
    """The hand-written backward against autograd through the plain kernel, on a scene with clamped alphas,
    early termination, culled Gaussians and several chunks per tile."""
    s, K, w2c = random_scene(5)
    rng = np.random.default_rng(2)
    wts = {"rgb": rng.normal(size=(16, 24, 3)), "depth": rng.normal(size=(16, 24)),
           "alpha": rng.normal(size=(16, 24)), "features": rng.normal(size=(16, 24, 2))}
    grads = []
    for kw in ({"fused": False}, {"chunk": 4, "budget": 256 * 4 * 2}, {"chunk": 4, "workers": 3, "tile": 4}):
        t = _torch(s, requires_grad=True)
        out = _render(t, K, w2c, 24, 16, background=(0.5, 0.2, 0.1), **kw)
        sum((out[k] * torch.tensor(w)).sum() for k, w in wts.items()).backward()
        grads.append({k: v.grad.numpy() for k, v in t.items()})
    for k in s:
        assert np.abs(grads[0][k]).max() > 0, k
        for fused in grads[1:]:
            np.testing.assert_allclose(fused[k], grads[0][k], rtol=1e-9, atol=1e-11, err_msg=k)


def test_without_early_termination():
    s, K, w2c = random_scene(3)
    ref = reference(s, K, w2c, 24, 16, t_min=0.0)
    out = _render(_torch(s), K, w2c, 24, 16, t_min=0.0)
    for key in ("rgb", "depth", "alpha", "features"):
        assert _rel(out[key].numpy(), ref[key]) < 1e-4, key


def _smooth_scene(seed):
    """Tiny scene far from every threshold: each Gaussian covers the whole image with alpha in (2/255, 0.95)
    and well inside its 3-sigma ellipse; distinct depths; early termination never reached."""
    rng = np.random.default_rng(seed)
    width, height, n = 8, 6, 4
    K = intrinsics(10.0, 11.0, 3.6, 2.4)
    w2c = _look(rng)
    z = 2.0 + 0.4 * np.arange(n) + rng.uniform(0, 0.1, n)
    u, v = rng.uniform(2, 6, n), rng.uniform(1.5, 4.5, n)
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    c2w = np.linalg.inv(w2c)
    s = {"means": cam @ c2w[:3, :3].T + c2w[:3, 3], "scales": rng.uniform(1.6, 2.4, (n, 3)),
         "rotations": rng.normal(size=(n, 4)), "opacities": rng.uniform(0.3, 0.8, n),
         "colours": rng.uniform(0, 1, (n, 3)), "features": rng.normal(size=(n, 2))}
    # the construction holds: alpha well within (1/255, 0.99), Mahalanobis distance well within 3 sigma
    for (zc, mean, inv), o in zip(_splats(s, K, w2c, 0.01), s["opacities"]):
        for vv in range(height):
            for uu in range(width):
                d = np.array([uu, vv]) - mean
                m = d @ inv @ d
                assert m < 8.0 and o * math.exp(-0.5 * m) > 2 / 255
    return s, K, w2c, width, height


def test_gradients_match_finite_differences():
    s, K, w2c, width, height = _smooth_scene(7)
    rng = np.random.default_rng(1)
    wts = {"rgb": rng.normal(size=(height, width, 3)), "depth": rng.normal(size=(height, width)),
           "alpha": rng.normal(size=(height, width)), "features": rng.normal(size=(height, width, 2))}
    bg = (0.3, 0.1, 0.5)

    def loss(t, **kw):
        out = _render(t, K, w2c, width, height, background=bg, **kw)
        return sum((out[k] * torch.tensor(w)).sum() for k, w in wts.items())

    t = _torch(s, requires_grad=True)
    loss(t).backward()
    t2 = _torch(s, requires_grad=True)
    loss(t2, fused=False).backward()
    eps = 1e-6
    for key in s:
        analytic = t[key].grad.numpy()
        np.testing.assert_allclose(t2[key].grad.numpy(), analytic, rtol=1e-10, atol=1e-12)
        numeric = np.zeros_like(analytic)
        for idx in np.ndindex(analytic.shape):
            vals = []
            for sign in (1, -1):
                p = {k: v.copy() for k, v in s.items()}
                p[key][idx] += sign * eps
                with torch.no_grad():
                    vals.append(loss(_torch(p)).item())
            numeric[idx] = (vals[0] - vals[1]) / (2 * eps)
        assert np.abs(analytic).max() > 1e-3, key
        assert _rel(analytic, numeric) < 1e-5, (key, analytic, numeric)


# ---------------------------------------------------------------------------------------------------------------
# Known answers

def _fit_gaussian(alpha):
    """Least-squares fit of log(alpha) = c + quadratic over pixels with alpha > 0 -> (centre (2,), cov (2, 2))."""
    vv, uu = np.nonzero(alpha > 0.02)
    la = np.log(alpha[vv, uu])
    A = np.stack([uu * uu, uu * vv, vv * vv, uu, vv, np.ones_like(uu)], 1).astype(float)
    c = np.linalg.lstsq(A, la, rcond=None)[0]
    Q = -2 * np.array([[c[0], c[1] / 2], [c[1] / 2, c[2]]])   # inverse covariance
    centre = np.linalg.solve(Q, c[3:5])
    return centre, np.linalg.inv(Q)


@pytest.mark.parametrize("target", [(31.5, 23.5), (40.3, 20.7)])
def test_single_isotropic_gaussian_projects_as_expected(target):
    width, height, f, zc, sigma = 64, 48, 100.0, 4.0, 0.12
    K = intrinsics(f, f, width / 2 - 0.5, height / 2 - 0.5)
    c2w_gl = np.eye(4)
    c2w_gl[:3, :3] = _rotation([0.9, 0.2, -0.3, 0.1])
    c2w_gl[:3, 3] = [0.5, -1.0, 2.0]
    w2c = c2w_gl_to_w2c_cv(c2w_gl)
    target = np.array(target)                                     # pixel coordinates of the mean
    cam = np.array([(target[0] - K[0, 2]) / f * zc, (target[1] - K[1, 2]) / f * zc, zc])
    c2w = np.linalg.inv(w2c)
    mean = c2w[:3, :3] @ cam + c2w[:3, 3]
    uv, z = project(mean[None], K, c2w_gl)                        # the conventions module agrees
    np.testing.assert_allclose(uv[0], target, atol=1e-9)
    np.testing.assert_allclose(z[0], zc)
    g = {"means": mean[None], "scales": np.full((1, 3), sigma), "rotations": np.array([[0.3, 0.5, -0.2, 0.7]]),
         "opacities": np.array([0.6]), "colours": np.array([[1.0, 0.5, 0.25]])}
    out = _render(_torch(g), K, w2c, width, height)
    alpha = out["alpha"].numpy()
    centre, cov = _fit_gaussian(alpha)
    np.testing.assert_allclose(centre, target, atol=1e-6)
    std = f * sigma / zc                                          # 3 px on the optical axis
    ray = cam[:2] / zc                                            # off axis the EWA Jacobian stretches it radially
    np.testing.assert_allclose(cov, std ** 2 * (np.eye(2) + np.outer(ray, ray)) + 0.3 * np.eye(2), atol=1e-6)
    if not ray.any():
        np.testing.assert_allclose(cov, (std ** 2 + 0.3) * np.eye(2), atol=1e-6)
        assert alpha.max() == pytest.approx(0.6 * math.exp(-0.25 / (std ** 2 + 0.3)), rel=1e-9)
    # depth is the Gaussian's z wherever it is seen; colour is alpha times its colour
    seen = alpha > 1e-3
    np.testing.assert_allclose(out["depth"].numpy()[seen], zc, rtol=1e-12)
    assert (out["depth"].numpy()[~seen] == 0).all()
    np.testing.assert_allclose(out["rgb"].numpy(), alpha[..., None] * g["colours"][0], atol=1e-12)
    # the footprint stops at 3 sigma
    vv, uu = np.nonzero(alpha > 0)
    d = np.stack([uu - target[0], vv - target[1]], 1)
    r2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    assert r2.max() <= 9.0 + 1e-6 and r2.max() > 8.0


def test_nearer_gaussian_occludes():
    width, height = 32, 24
    K = intrinsics(30.0, 30.0, 15.5, 11.5)
    w2c = np.eye(4)
    g = {"means": np.array([[0.0, 0.0, 6.0], [0.0, 0.0, 2.0]]),   # far blue first in the input, near red second
         "scales": np.array([[0.6, 0.6, 0.6], [0.2, 0.2, 0.2]]), "rotations": np.array([[1.0, 0, 0, 0]] * 2),
         "opacities": np.array([0.95, 0.95]), "colours": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])}
    out = _render(_torch(g), K, w2c, width, height)
    rgb = out["rgb"].numpy()[11:13, 15:17].mean((0, 1))
    assert rgb[0] > 0.9 and rgb[2] < 0.1
    assert out["depth"].numpy()[11:13, 15:17].mean() < 2.5
    # swapping the depths swaps the winner
    g["means"] = g["means"][::-1].copy()
    g["scales"] = g["scales"][::-1].copy()
    rgb = _render(_torch(g), K, w2c, width, height)["rgb"].numpy()[11:13, 15:17].mean((0, 1))
    assert rgb[2] > 0.9 and rgb[0] < 0.1


def test_gaussian_behind_camera_or_off_image_is_invisible():
    K = intrinsics(30.0, 30.0, 15.5, 11.5)
    w2c = np.eye(4)
    g = {"means": np.array([[0.0, 0.0, -3.0], [0.0, 0.0, 0.005], [40.0, 0.0, 3.0]]),
         "scales": np.full((3, 3), 0.3), "rotations": np.array([[1.0, 0, 0, 0]] * 3),
         "opacities": np.full(3, 0.9), "colours": np.ones((3, 3))}
    t = _torch(g, requires_grad=True)
    out = _render(t, K, w2c, 32, 24, background=(0.1, 0.2, 0.3))
    assert (out["alpha"] == 0).all() and (out["depth"] == 0).all() and not out["visible"].any()
    np.testing.assert_allclose(out["rgb"].detach().numpy(), np.broadcast_to([0.1, 0.2, 0.3], (24, 32, 3)))
    out["rgb"].sum().backward()                                   # still differentiable: zero gradients
    assert (t["means"].grad == 0).all()


def test_sh_basis_is_orthonormal_and_degree0_matches_gaussians():
    rng = np.random.default_rng(0)
    dirs = torch.tensor(rng.normal(size=(100_000, 3)))
    # the 16 basis functions of degrees 0-3 (coefficient i one-hot), 3 at a time in the colour channels
    Y = []
    for i in range(0, 16, 3):
        sh = torch.zeros(1, 16, 3, dtype=torch.float64)
        for ch in range(min(3, 16 - i)):
            sh[0, i + ch, ch] = 1.0
        Y.append(sh_to_colour(sh.expand(len(dirs), 16, 3), dirs, clamp=False) - 0.5)
    Y = torch.cat(Y, 1)[:, :16]
    gram = (Y.T @ Y / len(dirs) * 4 * math.pi).numpy()
    np.testing.assert_allclose(gram, np.eye(16), atol=0.04)
    for deg in range(3):                                          # a lower degree drops the higher terms
        k = (deg + 1) ** 2
        sh = torch.ones(len(dirs[:10]), 16, 3, dtype=torch.float64)
        np.testing.assert_allclose(sh_to_colour(sh, dirs[:10], degree=deg, clamp=False).numpy(),
                                   sh_to_colour(sh[:, :k], dirs[:10], clamp=False).numpy())
    sh = rng.normal(size=(5, 16, 3))
    g = Gaussians(means=np.zeros((5, 3)), scales=np.ones((5, 3)), rotations=np.tile([1.0, 0, 0, 0], (5, 1)),
                  opacities=np.ones(5), sh=sh)
    c0 = sh_to_colour(torch.tensor(sh), dirs[:5], degree=0, clamp=False).numpy()
    np.testing.assert_allclose(c0, 0.5 + SH_C0 * sh[:, 0])
    np.testing.assert_allclose(np.clip(c0, 0, 1), g.colours)


def test_render_gaussians_dataclass():
    s, K, w2c = random_scene(4)
    n = len(s["means"])
    dc = (s["colours"] - 0.5) / SH_C0
    sh = np.zeros((n, 4, 3))
    sh[:, 0] = dc
    g = Gaussians(means=s["means"].astype(np.float32), scales=s["scales"].astype(np.float32),
                  rotations=s["rotations"].astype(np.float32), opacities=s["opacities"].astype(np.float32),
                  sh=sh.astype(np.float32), features=s["features"].astype(np.float32))
    out = render_gaussians(g, K, w2c, 24, 16)
    ref = _render(_torch(s, torch.float32), K, w2c, 24, 16)
    assert out["rgb"].dtype == torch.float32 and out["features"].shape == (16, 24, 2)
    for key in ("rgb", "depth", "alpha", "features"):
        np.testing.assert_allclose(out[key].numpy(), ref[key].numpy(), atol=1e-5)


def test_gaussians_at_the_camera_plane_leave_the_gradients_finite():
    """Culled Gaussians whose projection blows up (z about 0, flat) must not poison the others' gradients."""
    rng = np.random.default_rng(3)
    K = intrinsics(150.0, 150.0, 63.5, 35.5)
    w2c = np.eye(4)
    visible = {"means": np.column_stack([rng.uniform(-1, 1, (20, 2)), rng.uniform(2, 4, 20)]),
               "scales": rng.uniform(0.02, 0.1, (20, 3)), "rotations": rng.normal(size=(20, 4)),
               "opacities": np.full(20, 0.8), "colours": rng.uniform(0, 1, (20, 3))}
    at_plane = {"means": np.column_stack([rng.uniform(-1, 1, (5, 2)), rng.uniform(-3e-4, 3e-4, 5)]),
                "scales": np.tile([0.01, 0.004, 0.0004], (5, 1)), "rotations": rng.normal(size=(5, 4)),
                "opacities": np.full(5, 0.8), "colours": rng.uniform(0, 1, (5, 3))}
    g = {k: np.concatenate([visible[k], at_plane[k]]) for k in visible}
    t = _torch(g, dtype=torch.float32, requires_grad=True)              # as refinement runs it
    out = _render(t, K, w2c, 128, 72)
    out["rgb"].sum().backward()
    for name in ("means", "scales", "rotations", "opacities", "colours"):
        assert torch.isfinite(t[name].grad).all(), name
    assert (t["means"].grad[20:] == 0).all() and (t["means"].grad[:20] != 0).any()
