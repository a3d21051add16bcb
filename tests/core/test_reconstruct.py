"""Two-view reconstruction without the generator: the real TUM pair against its recorded poses, and the pipe and
box fits on shapes known exactly."""
from pathlib import Path

import cv2
import numpy as np

from cipher.cipher_addon.core.geometry import dense
from cipher.cipher_addon.core.geometry.two_view import relative_from_poses, rotation_error_deg
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct

from core_helpers import given

TUM = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "tum_fr1_xyz_pair"


def _tum_pose(name):
    tx, ty, tz, qx, qy, qz, qw = np.loadtxt(TUM / f"pose_{name}.txt")
    q = np.array([qw, qx, qy, qz]) / np.linalg.norm([qw, qx, qy, qz])   # the file rounds to 4 decimals
    w, x, y, z = q
    c2w_cv = np.eye(4)
    c2w_cv[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    c2w_cv[:3, 3] = [tx, ty, tz]
    return np.linalg.inv(c2w_cv)


def test_real_tum_pair_rotation_under_one_degree():
    K = np.loadtxt(TUM / "kinect_params.txt")
    rec = reconstruct(TUM / "img_prev.png", TUM / "img_curr.png",
                      ReconstructConfig(intrinsics=given(K), refine_steps=0))
    R_true, _ = relative_from_poses(_tum_pose("prev"), _tum_pose("curr"))
    R, _ = relative_from_poses(*rec.w2c)
    assert rotation_error_deg(R, R_true) < 1.0


def test_large_frames_are_reconstructed_at_the_working_size():
    """The 640x480 TUM pair with max_size 320: reconstructed at 320x240 with the intrinsics halved (pixel-centre
    convention), its depth against the Kinect's (scaled by the true baseline) and its rotation still right."""
    from cipher.cipher_addon.core.base.conventions import scale_intrinsics

    K = np.loadtxt(TUM / "kinect_params.txt")
    rec = reconstruct(TUM / "img_prev.png", TUM / "img_curr.png",
                      ReconstructConfig(intrinsics=given(K), refine_steps=0, max_size=320))
    assert rec.depth.shape == (2, 240, 320) and rec.info.working_size == (320, 240)
    np.testing.assert_allclose(rec.K, scale_intrinsics(K, 0.5, 0.5), rtol=1e-12)
    w2c = [_tum_pose("prev"), _tum_pose("curr")]
    R_true, t_true = relative_from_poses(*w2c)
    R, _ = relative_from_poses(*rec.w2c)
    assert rotation_error_deg(R, R_true) < 1.0
    import cv2

    full = reconstruct(TUM / "img_prev.png", TUM / "img_curr.png",
                       ReconstructConfig(intrinsics=given(K), refine_steps=0))
    assert full.depth.shape == (2, 480, 640) and full.info.working_size is None
    assert len(rec.gaussians) < 0.4 * len(full.gaussians)
    # The shape of the verified depth against the Kinect's (scale-free: the median spread of log(depth / Kinect)):
    # measured 0.026 at full size and 0.083 at half size (the price of the working size, said in the README).
    import cv2

    kinect = cv2.imread(str(TUM / "dep_prev.png"), cv2.IMREAD_UNCHANGED).astype(float) / 5000

    def spread(r):
        truth = cv2.resize(kinect, r.depth.shape[:0:-1], interpolation=cv2.INTER_NEAREST)
        both = (r.confidence[0] > 0) & (truth > 0)
        ratio = np.log(r.depth[0][both] / truth[both])
        return both.mean(), float(np.median(np.abs(ratio - np.median(ratio))))

    (seen, small), (_, large) = spread(rec), spread(full)
    assert seen > 0.05 and large < 0.04 and small < 0.12, (small, large)


def test_pipe_fit_recovers_a_known_cylinder():
    rng = np.random.default_rng(0)
    axis = np.array([0.1, -0.05, 1.0]) / np.linalg.norm([0.1, -0.05, 1.0])
    e1 = np.cross(axis, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    ang, along = rng.uniform(0, 2 * np.pi, 800), rng.uniform(0.5, 8, 800)
    centre = np.array([0.2, -0.3, 0.0])
    pts = centre + np.outer(along, axis) + 1.3 * (np.outer(np.cos(ang), e1) + np.outer(np.sin(ang), e2))
    pts[:100] = rng.uniform(-1, 1, (100, 3)) + [0, 0, 3]                # outliers (a pole, debris)
    pipe = dense.fit_pipe(pts, [np.array([0, 0, 1.0])])
    assert abs(pipe.radius - 1.3) < 0.01 and abs(abs(pipe.direction @ axis) - 1) < 1e-4
    # Its depth map: every pixel's point lies on the cylinder.
    K = np.array([[200.0, 0, 79.5], [0, 200, 59.5], [0, 0, 1]])
    depth = pipe.depth(K, (120, 160))
    assert np.all(depth > 0)
    X = dense.pixel_rays(K, (120, 160)) * depth[..., None]
    rel = X - pipe.point
    dist = np.linalg.norm(rel - (rel @ pipe.direction)[..., None] * pipe.direction, axis=-1)
    np.testing.assert_allclose(dist, pipe.radius, rtol=1e-9)


def test_box_fit_recovers_a_known_box_and_bounds_its_unseen_side():
    rng = np.random.default_rng(1)
    axis = np.array([0.05, 0.08, 1.0]) / np.linalg.norm([0.05, 0.08, 1.0])
    roll = np.radians(6.0)                                             # the box's up, turned from the image's up
    up0 = np.array([0.0, -1.0, 0.0]) - (np.array([0.0, -1.0, 0.0]) @ axis) * axis
    up0 /= np.linalg.norm(up0)
    across0 = np.cross(up0, axis)
    across = np.cos(roll) * across0 + np.sin(roll) * up0
    up = np.cross(axis, across)
    centre, hw, hh = 0.3 * across - 0.2 * up, 1.4, 0.9                   # the camera is off the middle
    along = rng.uniform(0.5, 9.0, 1500)
    # Points on the wall at -across, the floor and the ceiling; none on the one at +across (too dark).
    side = rng.integers(0, 3, 1500)
    u = rng.uniform(-1, 1, 1500)
    x = np.select([side == 0, side == 1, side == 2], [np.full(1500, -hw), u * hw, u * hw])
    y = np.select([side == 0, side == 1, side == 2], [u * hh, np.full(1500, -hh), np.full(1500, hh)])
    pts = centre + np.outer(along, axis) + np.outer(x, across) + np.outer(y, up)
    pts[:60] = rng.uniform(-0.5, 0.5, (60, 3)) + [0, 0, 4]              # outliers (a pole, debris)
    normals = np.select([(side == k)[:, None] for k in range(3)], [across, up, -up])
    normals = normals + rng.normal(0, 0.05, normals.shape)             # as noisy as depth differences give
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    assert abs(abs(dense.axis_from_normals(normals, np.array([0, 0, 1.0])) @ axis) - 1) < 1e-3
    box = dense.fit_box(pts, normals, np.array([0, 0, 1.0]))
    assert abs(abs(box.direction @ axis) - 1) < 1e-4
    assert abs(box.half_height - hh) < 0.01 and box.observed == (True, False, True, True)
    assert np.linalg.norm(np.cross(box.direction, box.point - centre)) < 0.01 + abs(box.half_width - hw)
    assert box.residual < 0.01 and box.inliers > 0.9
    # Its depth map: a pixel with a depth lies on an observed side; pixels towards the unseen side get none.
    K = np.array([[200.0, 0, 79.5], [0, 200, 59.5], [0, 0, 1]])
    depth = box.depth(K, (120, 160))
    X = dense.pixel_rays(K, (120, 160)) * depth[..., None]
    rel = X - centre
    on = np.minimum.reduce([np.abs(rel @ across + hw), np.abs(np.abs(rel @ up) - hh)])
    seen = (depth > 0) & (depth < 9.0)                                    # as far along as the points reach
    assert np.all(on[seen] < 0.02), np.sort(on[seen])[-5:]
    unseen, seen_col = (-1, 0) if across[0] > 0 else (0, -1)           # image columns towards +across, -across
    assert (depth[:, unseen] == 0).mean() > 0.5 and (depth[:, seen_col] > 0).all()


def test_refinement_adam_matches_torch_adam():
    """The refinement's written-out Adam against torch.optim.Adam: three parameters with their own learning
    rates, gradients that change sign and scale over 6 steps."""
    import torch

    from cipher.cipher_addon.core.splats.reconstruct import _Adam

    rng = np.random.default_rng(4)
    start = [rng.normal(size=s) for s in ((50, 3), (50,), (50, 3))]
    grads = [[torch.tensor(rng.normal(size=p.shape) * 10.0 ** rng.uniform(-3, 1)) for p in start] for _ in range(6)]
    lrs = [0.003, 0.015, 0.00015]
    ours = [torch.tensor(p) for p in start]
    theirs = [torch.tensor(p, requires_grad=True) for p in start]
    adam, reference = _Adam(ours, lrs), torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in zip(theirs, lrs)])
    for step in grads:
        adam.step(step)
        for p, g in zip(theirs, step):
            p.grad = g.clone()
        reference.step()
    for a, b, s, lr in zip(ours, theirs, start, lrs):
        assert np.abs(b.detach().numpy() - s).max() > 3 * lr               # it moved (Adam: about lr a step)
        np.testing.assert_allclose(a.numpy(), b.detach().numpy(), rtol=1e-12, atol=1e-14)


def _fit_pipe_reference(points, hints):
    """``dense.fit_pipe`` as first written: one direction at a time, each circle by ``np.linalg.lstsq``."""
    def circle(q):
        w, A, b = np.ones(len(q)), np.column_stack([q, np.ones(len(q))]), -(q ** 2).sum(1)
        for _ in range(4):
            sol, *_ = np.linalg.lstsq(A * w[:, None], b * w, rcond=None)
            c = -sol[:2] / 2
            if c @ c - sol[2] <= 0:
                return c, 0.0, np.inf
            r = np.sqrt(c @ c - sol[2])
            res = np.abs(np.linalg.norm(q - c, axis=1) - r) / r
            w = 1.0 / np.maximum(res, 0.02)
        return c, r, float(np.median(res))

    def basis(a):
        e1 = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(a, e1)

    best = None
    for centre, half in [(np.asarray(h, float) / np.linalg.norm(h), 24.0) for h in hints] + [(None, 4.0)]:
        if centre is None:
            if best is None:
                return None
            centre = best[1]
        f1, f2 = basis(centre)
        for x in np.linspace(-half, half, 9):
            for y in np.linspace(-half, half, 9):
                a = centre + np.tan(np.radians(x)) * f1 + np.tan(np.radians(y)) * f2
                a /= np.linalg.norm(a)
                e1, e2 = basis(a)
                c, r, cost = circle(np.column_stack([points @ e1, points @ e2]))
                if r > 0 and np.linalg.norm(c) < r and (best is None or cost < best[0]):
                    best = (cost, a, c[0] * e1 + c[1] * e2, r)
    _, a, p, r = best
    rel = np.abs(np.linalg.norm(points - p - np.outer(points @ a - p @ a, a), axis=1) - r) / r
    inl = rel < 0.1
    return dense.Pipe(p, a, float(r), float(np.median(rel[inl])) if inl.any() else 1.0, float(inl.mean()))


def test_pipe_fit_all_directions_at_once_matches_one_at_a_time():
    """The batched cylinder search against the loop it replaced: a noisy pipe seen over part of its walls with
    outliers, points that are no pipe (a box, the real TUM room's Kinect depth) and too few points."""
    rng = np.random.default_rng(3)
    axis = np.array([-0.2, 0.1, 1.0]) / np.linalg.norm([-0.2, 0.1, 1.0])
    e1, e2 = dense._basis(axis)
    ang, along = rng.uniform(0.3, 4.5, 3000), rng.uniform(0.5, 6, 3000)  # the floor out of view
    pipe = np.outer(along, axis) + 0.9 * (np.outer(np.cos(ang), e1) + np.outer(np.sin(ang), e2)) + [0.1, 0.2, 0]
    pipe += rng.normal(0, 0.01, pipe.shape)
    pipe[:300] = rng.uniform(-0.5, 0.5, (300, 3)) + [0, 0, 2]
    box = np.column_stack([rng.choice([-1.0, 1.0], 2000) * 1.2, rng.uniform(-0.8, 0.8, 2000), rng.uniform(1, 8, 2000)])
    kinect = cv2.imread(str(TUM / "dep_prev.png"), cv2.IMREAD_UNCHANGED).astype(float) / 5000
    room = (dense.pixel_rays(np.loadtxt(TUM / "kinect_params.txt"), kinect.shape) * kinect[..., None])[kinect > 0]
    room = room[rng.choice(len(room), 3000, replace=False)]
    hints = [np.array([0.0, 0.0, 1.0]), np.array([0.1, -0.2, 1.0])]
    for points in (pipe, box, room, pipe[:19]):
        fast, slow = dense.fit_pipe(points, hints), _fit_pipe_reference(points, hints) if len(points) >= 20 else None
        assert (fast is None) == (slow is None)
        if fast is not None:
            np.testing.assert_allclose(fast.direction, slow.direction, atol=1e-9)
            np.testing.assert_allclose([fast.radius, fast.residual, fast.inliers],
                                       [slow.radius, slow.residual, slow.inliers], rtol=1e-7)
            np.testing.assert_allclose(fast.point, slow.point, atol=1e-7)
    assert dense.fit_pipe(pipe, hints).inliers > 0.8


def test_percentiles_match_numpy():
    """``dense.percentiles`` (one partial sort) against np.percentile: odd and even lengths, ties, one value."""
    rng = np.random.default_rng(5)
    for n in (1, 2, 5, 6, 1500, 1501):
        for x in (rng.normal(size=n), rng.integers(0, 4, n).astype(float)):
            q = [0, 2, 5, 50, 95, 98, 100]
            np.testing.assert_allclose(dense.percentiles(x, q), np.percentile(x, q), rtol=1e-15, atol=1e-15)
