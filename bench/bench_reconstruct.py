"""Benchmark of two-view reconstruction and the Gaussian renderer (prints figures; not a test).

    .venv/bin/python bench/bench_reconstruct.py          # about 2 minutes on 2 cores (+ 20 s for the data, once)

Data (made on first use in ``--data``, default /tmp/cipher_bench_reconstruct): ``cipher synth --engine
workbench --frames 21 --resolution 512x288 --seed 3 --diameter 1.5 --degrade clean``; the pair is frames 0 and
20 (a 0.6 m forward move).

Measured in one process, so that the ratios are fair on a shared machine (best of ``--repeat`` runs each):
- ``reconstruct`` without refinement (intrinsics given), with its steps;
- the pose uncertainty (``two_view.pose_uncertainty``) on the pair's inliers, against refining alone on bootstrap
  resamples (what it did before it redid the robust fit);
- the plain baseline the issue names: SIFT matches, essential matrix, then DIS optical flow both ways and
  linear triangulation of every forward-backward consistent pixel (no pipe prior, no sweep);
- the renderer: 300k Gaussians (the reconstruction's, repeated with jitter) at 512x288, forward only, against its
  settings before issue 19 (8-pixel tiles, 2^22-entry blocks, one worker; both now torch single-threaded, so the
  OpenMP spinning that made it slowest on a loaded machine is not in this ratio);
- refinement: ``--refine-steps`` steps on the reconstruction (both views, rendered at half size), best of
  ``--repeat`` runs on copies, with the losses;
- with ``--against OLD`` (another checkout, e.g. ``git worktree add /tmp/old HEAD~3``; ``bench/against.py``): the
  reconstruction without refinement, the 300k render and the refinement of that checkout's code against this
  one's, interleaved in this process, with whether their outputs are equal bit for bit (and the largest
  difference where they are not).
Each row gives wall seconds and the process's CPU seconds (less sensitive to other processes on a shared machine;
on an idle 2-core machine the wall time of work spread over both cores approaches half its CPU time); the first
and the last line give the machine's load.
"""
from __future__ import annotations

import argparse
import copy
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from cipher.cipher_addon.core.geometry import two_view  # noqa: E402
from cipher.cipher_addon.core.io.frames import frame_name  # noqa: E402
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct, refine  # noqa: E402
from cipher.cipher_addon.core.splats.render import render_gaussians  # noqa: E402
from cipher.synth.config import SceneConfig, with_overrides  # noqa: E402
from cipher.synth.dataset import generate  # noqa: E402


def best(fn, repeat):
    """(best wall seconds, the CPU seconds of that run, the last result) of ``repeat`` runs of ``fn``."""
    times = []
    for _ in range(repeat):
        t, cpu = time.perf_counter(), time.process_time()
        out = fn()
        times.append((time.perf_counter() - t, time.process_time() - cpu))
    return (*min(times), out)


def baseline(grey_a, grey_b, K):
    """Sparse pose + DIS flow both ways + triangulation of the consistent pixels -> (points, count)."""
    pa, pb = two_view.match_features(grey_a, grey_b)
    pose = two_view.relative_pose(pa, pb, K)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    fwd = dis.calc(grey_a, grey_b, None)
    bwd = dis.calc(grey_b, grey_a, None)
    h, w = grey_a.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    tx, ty = uu + fwd[..., 0], vv + fwd[..., 1]
    back = cv2.remap(bwd, tx, ty, cv2.INTER_LINEAR)
    ok = np.hypot(fwd[..., 0] + back[..., 0], fwd[..., 1] + back[..., 1]) < 1.0
    src = np.stack([uu[ok], vv[ok]], 1).astype(float)
    dst = np.stack([tx[ok], ty[ok]], 1).astype(float)
    X, *_ = two_view.triangulate(src, dst, K, pose.R, pose.t)
    return X, int(ok.sum())


def refined_only(pa, pb, K, R, t, resamples=24):
    """What the pose uncertainty did before it redid the robust fit: ``refine_pose`` from (R, t) on bootstrap
    resamples of the inliers."""
    rng = np.random.default_rng(0)
    for _ in range(resamples):
        pick = rng.integers(0, len(pa), len(pa))
        two_view.refine_pose(pa[pick], pb[pick], K, R, t)


def interleaved(fns: dict, repeat: int) -> dict:
    """``best`` of each of several functions, their runs interleaved (fair on a machine whose load changes)."""
    runs = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            runs[name].append(best(fn, 1))
    return {name: min(r, key=lambda x: x[0]) for name, r in runs.items()}


def against(old_tree: Path, rgb, rc, big, repeat: int, refine_steps: int) -> None:
    """The ``--against`` rows: old code against this checkout's, same process."""
    from against import import_tree

    old_rec = import_tree(old_tree, "cipher_addon.core.splats.reconstruct")
    old_render = import_tree(old_tree, "cipher_addon.core.splats.render")
    old_rc = old_rec.ReconstructConfig(intrinsics=rc.intrinsics, refine_steps=0)
    old_rec.reconstruct(*rgb, old_rc)                                    # warm-up
    rows = interleaved({"old": lambda: old_rec.reconstruct(*rgb, old_rc), "new": lambda: reconstruct(*rgb, rc)},
                       repeat)
    (t_old, cpu_old, a), (t_new, cpu_new, b) = rows["old"], rows["new"]
    same = all(np.array_equal(getattr(a.gaussians, f), getattr(b.gaussians, f))
               for f in ("means", "scales", "rotations", "opacities", "sh")) and np.array_equal(a.depth, b.depth)
    print(f"against {old_tree}: reconstruct {t_old:.3f} -> {t_new:.3f} s, CPU {cpu_old:.3f} -> {cpu_new:.3f} s "
          f"({t_old / t_new:.2f}x wall, {cpu_old / cpu_new:.2f}x CPU); Gaussians and depth "
          f"{'identical' if same else 'DIFFERENT'}")
    b_rec = b
    view = (big, b.K, b.w2c[0], 512, 288)
    rows = interleaved({"old": lambda: old_render.render_gaussians(*view, with_features=False),
                        "new": lambda: render_gaussians(*view, with_features=False)}, repeat)
    (t_old, cpu_old, a), (t_new, cpu_new, b) = rows["old"], rows["new"]
    diff = max(float((a[k] - b[k]).abs().max()) for k in ("rgb", "alpha"))
    print(f"against {old_tree}: render 300,000 Gaussians {t_old:.3f} -> {t_new:.3f} s, CPU {cpu_old:.3f} -> "
          f"{cpu_new:.3f} s ({t_old / t_new:.2f}x wall, {cpu_old / cpu_new:.2f}x CPU); images "
          f"{'identical' if diff == 0 else f'differ by at most {diff:.1e} (rgb, alpha)'}")
    rc_refine = ReconstructConfig(intrinsics=rc.intrinsics, refine_steps=refine_steps)
    runs = {"old": lambda: old_rec.refine(copy.deepcopy(b_rec.gaussians), rgb, b_rec.K, b_rec.w2c, rc_refine),
            "new": lambda: refine(copy.deepcopy(b_rec.gaussians), rgb, b_rec.K, b_rec.w2c, rc_refine)}
    rows = interleaved(runs, repeat)
    (t_old, cpu_old, a), (t_new, cpu_new, b) = rows["old"], rows["new"]
    print(f"against {old_tree}: refinement ({refine_steps} steps) {t_old:.3f} -> {t_new:.3f} s, CPU {cpu_old:.3f} -> "
          f"{cpu_new:.3f} s ({t_old / t_new:.2f}x wall, {cpu_old / cpu_new:.2f}x CPU); losses "
          + ("identical" if a == b else f"differ by at most {max(abs(x - y) for x, y in zip(a, b)):.1e}")
          + f" (last {b[-1]:.5f})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "cipher_bench_reconstruct")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--refine-steps", type=int, default=5)
    parser.add_argument("--against", type=Path, help="another checkout: its code timed against this one's")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    cfg = with_overrides(SceneConfig(), dict(engine="workbench", frames=21, resolution="512x288", seed=3,
                                             diameter=1.5, degrade="clean"))
    ds = generate(cfg, args.data)
    K = ds.K
    paths = [args.data / "images" / frame_name(i) for i in (0, 20)]
    rgb = [cv2.imread(str(p))[..., ::-1].copy() for p in paths]
    grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in rgb]
    rc = ReconstructConfig(intrinsics=(K[0, 0], K[1, 1], K[0, 2], K[1, 2]), refine_steps=0)

    reconstruct(*rgb, rc)                                                # warm-up (imports, caches)
    t_rec, cpu_rec, rec = best(lambda: reconstruct(*rgb, rc), args.repeat)
    t_base, cpu_base, (_, n_base) = best(lambda: baseline(*grey, K), args.repeat)
    print(f"512x288 pair, no refinement: reconstruct {t_rec:.3f} s, CPU {cpu_rec:.3f} s ({len(rec.gaussians)} "
          "Gaussians; steps " + ", ".join(f"{k} {v:.3f}" for k, v in rec.info.timings_s.items()) + ")")
    print(f"plain sparse + DIS flow baseline: {t_base:.3f} s, CPU {cpu_base:.3f} s ({n_base} consistent pixels); "
          f"ratio {t_rec / t_base:.2f}x")

    pose = two_view.relative_pose(*two_view.match_features(*grey), K)
    R, t = two_view.refine_pose(pose.points_a, pose.points_b, K, pose.R, pose.t)
    inliers = (pose.points_a, pose.points_b, K, R, t)
    t_unc, _, rms = best(lambda: two_view.pose_uncertainty(*inliers), args.repeat)
    t_old, _, _ = best(lambda: refined_only(*inliers), args.repeat)
    print(f"pose uncertainty ({len(pose.points_a)} inliers): {t_unc:.3f} s with the robust fit redone on 24 halves "
          f"(+-{rms[0]:.2f} deg rotation, +-{rms[1]:.2f} deg direction); refining alone on 24 bootstrap resamples, as "
          f"before: {t_old:.3f} s")

    g = rec.gaussians
    reps = int(np.ceil(300_000 / len(g)))
    rng = np.random.default_rng(0)
    from cipher.cipher_addon.core.io.gaussians import Gaussians
    big = Gaussians(means=np.tile(g.means, (reps, 1))[:300_000] + rng.normal(0, 0.002, (300_000, 3)).astype(np.float32),
                    scales=np.tile(g.scales, (reps, 1))[:300_000], rotations=np.tile(g.rotations, (reps, 1))[:300_000],
                    opacities=np.tile(g.opacities, reps)[:300_000], sh=np.tile(g.sh, (reps, 1, 1))[:300_000])
    t_render, cpu_render, new = best(lambda: render_gaussians(big, rec.K, rec.w2c[0], 512, 288, with_features=False),
                                     args.repeat)
    t_before, cpu_before, old = best(lambda: render_gaussians(big, rec.K, rec.w2c[0], 512, 288, with_features=False,
                                                              tile=8, budget=1 << 22, workers=1), args.repeat)
    print(f"render 300,000 Gaussians at 512x288: {t_render:.3f} s, CPU {cpu_render:.3f} s; with the settings before "
          f"issue 19 {t_before:.3f} s, CPU {cpu_before:.3f} s: {t_before / t_render:.2f}x (largest pixel difference "
          f"{float((new['rgb'] - old['rgb']).abs().max()):.1e})")

    if args.against is not None:
        against(args.against, rgb, rc, big, args.repeat, args.refine_steps)

    rc_refine = ReconstructConfig(intrinsics=rc.intrinsics, refine_steps=args.refine_steps)
    t, cpu, losses = best(lambda: refine(copy.deepcopy(rec.gaussians), rgb, rec.K, rec.w2c, rc_refine), args.repeat)
    print(f"refinement: {args.refine_steps} steps in {t:.3f} s, CPU {cpu:.3f} s ({len(rec.gaussians)} Gaussians, both "
          f"views, rendered at {rc_refine.refine_scale:g} x 512x288); loss {losses[0]:.4f} -> {losses[-1]:.4f}")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
