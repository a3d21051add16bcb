"""Benchmark of the synthetic culvert generator (prints figures; not a test).

    .venv/bin/python bench/bench_synth.py            # full run, a few minutes on 2 cores
    .venv/bin/python bench/bench_synth.py --quick    # about a minute, rougher figures

What it measures, all in one process so that the ratios are fair on a shared machine:
- seconds per frame of the whole frame loop of ``generate`` (camera pose, truth render, appearance render,
  camera model, every file write), timed from ``generate``'s own progress reports, so the one-off scene build
  is left out; the first frame is shown apart (it builds Cycles' scene data once, with persistent data);
- for the default Cycles settings at 256x144 and 512x288, for Workbench at 256x144, and for "stock" Cycles:
  the Cycles settings of a brand-new Blender scene (4096 samples, adaptive threshold 0.01, 12 bounces, light
  tree, caustics, accurate denoising prefilter, no persistent data), on the same scene, camera and outputs;
- noise, to compare at equal noise: RMSE in 8-bit sRGB levels (after the frame's auto-exposure gain, before
  the camera model) of a render against a high-sample render of the same frame with the same settings (noise
  of each setting against its own converged image; the bias of our bounce limits is printed apart). The stock
  sample count is raised until its noise is no worse than the default's, and stock is timed at that count.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

_TMP = Path(tempfile.mkdtemp(prefix="cipher_bench_"))
os.environ.setdefault("BLENDER_USER_RESOURCES", str(_TMP / "blender-user"))
os.environ.setdefault("MESA_SHADER_CACHE_DIR", str(_TMP / "mesa-cache"))

import numpy as np  # noqa: E402

from cipher.cipher_addon.core.errors import Cancelled  # noqa: E402
from cipher.synth import degrade  # noqa: E402
from cipher.synth.config import RenderConfig, SceneConfig, with_overrides  # noqa: E402
from cipher.synth.dataset import generate, plan  # noqa: E402

LOW, HIGH = "256x144", "512x288"
STOCK_LADDER = (1, 2, 3, 4, 5, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128)


# ------------------------------------------------------------------------------------------ stock settings
def stock_cycles(scene, samples: int | None = None) -> None:
    """Give ``scene`` the Cycles settings of a brand-new scene (and its persistent-data flag); ``samples``
    replaces the 4096 samples when set. Output format, resolution, colour management stay as they are."""
    import bpy

    fresh = bpy.data.scenes.new("CIPHER bench stock")
    try:
        for prop in fresh.cycles.bl_rna.properties:
            key = prop.identifier
            if prop.is_readonly or prop.type in ("POINTER", "COLLECTION") or key in ("rna_type", "name") \
                    or "pause" in key:
                continue
            value = getattr(fresh.cycles, key)
            if getattr(scene.cycles, key) != value:
                setattr(scene.cycles, key, value)
        scene.render.use_persistent_data = fresh.render.use_persistent_data
        scene.cycles.device = "CPU"
        if samples is not None:
            scene.cycles.samples = samples
    finally:
        bpy.data.scenes.remove(fresh)


@contextlib.contextmanager
def stock_appearance(samples: int | None):
    """While active, every ``CulvertScene`` renders its appearance with stock Cycles settings."""
    from cipher.synth.blender_scene import CulvertScene

    original = CulvertScene._setup_appearance

    def patched(self):
        original(self)
        stock_cycles(self.scene, samples)

    CulvertScene._setup_appearance = patched
    try:
        yield
    finally:
        CulvertScene._setup_appearance = original


# --------------------------------------------------------------------------------------------- frame loop
def base_config(resolution: str, frames: int, seed: int, **overrides) -> SceneConfig:
    return with_overrides(SceneConfig(), {"seed": seed, "resolution": resolution, "frames": frames, **overrides})


def time_frames(config: SceneConfig) -> tuple[float, float, int]:
    """Run ``generate``'s frame loop on a fresh folder -> (first frame s, median of the other frames s, frames).
    The run is cancelled once the frames are written (video and gt_points are not part of a frame)."""
    out = _TMP / f"run_{time.monotonic_ns()}"
    stamps: list[float] = []

    def progress(stage, done, total):
        if stage == "rendering":
            stamps.append(time.perf_counter())
        elif stage == "video":
            return False
        return None

    try:
        generate(config, out, progress=progress)
    except Cancelled:
        pass
    finally:
        shutil.rmtree(out, ignore_errors=True)
    per = np.diff(stamps)
    rest = per[1:] if len(per) > 1 else per
    return float(per[0]), float(statistics.median(rest)), len(per)


# -------------------------------------------------------------------------------------------------- noise
class NoiseProbe:
    """One culvert, a few frames; renders them with given Cycles settings and measures noise."""

    def __init__(self, resolution: str, seed: int, frames: list[int], ref_samples: int):
        from cipher.synth.blender_scene import CulvertScene

        config = base_config(resolution, max(frames) + 2, seed)
        resolved, culvert, self.K, self.poses = plan(config)
        self.realism = resolved.camera_realism()
        workdir = _TMP / "noise"
        workdir.mkdir(exist_ok=True)
        self.cs = CulvertScene(resolved, culvert, workdir)
        self.frames, self.ref_samples = frames, ref_samples
        self.ours = self._snapshot()
        stock_cycles(self.cs.scene)
        self.stock = self._snapshot()
        self._apply(self.ours)
        self.refs: dict[tuple[str, int], np.ndarray] = {}
        self.gain: dict[int, float] = {}

    def _snapshot(self) -> dict:
        cy = self.cs.scene.cycles
        keys = [p.identifier for p in cy.bl_rna.properties if not p.is_readonly and "pause" not in p.identifier
                and p.type not in ("POINTER", "COLLECTION") and p.identifier not in ("rna_type", "name")]
        return {"cycles": {k: getattr(cy, k) for k in keys},
                "persistent": self.cs.scene.render.use_persistent_data}

    def _apply(self, settings: dict, **cycles) -> None:
        cy = self.cs.scene.cycles
        for k, v in {**settings["cycles"], **cycles}.items():
            if getattr(cy, k) != v:
                setattr(cy, k, v)
        self.cs.scene.render.use_persistent_data = settings["persistent"]

    def render(self, settings: dict, frame: int, seed: int, **cycles) -> tuple[np.ndarray, float]:
        """-> (linear RGB (H, W, 3), seconds of the appearance render alone)."""
        self._apply(settings, seed=seed, **cycles)
        self.cs.set_pose(self.poses[frame])
        t = time.perf_counter()
        rgb = self.cs._render(self.cs.scene, self.cs.workdir / "probe.exr")["Combined"][..., :3]
        return rgb, time.perf_counter() - t

    def reference(self, name: str, frame: int) -> np.ndarray:
        """A converged render: ``ref_samples`` samples, no adaptive stop, accurately denoised."""
        key = (name, frame)
        if key not in self.refs:
            settings = self.ours if name == "ours" else self.stock
            self.refs[key], _ = self.render(settings, frame, 12345, samples=self.ref_samples,
                                            use_adaptive_sampling=False, use_denoising=True,
                                            denoising_input_passes="RGB_ALBEDO_NORMAL",
                                            denoising_prefilter="ACCURATE")
            if frame not in self.gain:
                self.gain[frame] = degrade.auto_gain(self.refs[key], self.realism)
        return self.refs[key]

    def display(self, rgb: np.ndarray, frame: int) -> np.ndarray:
        return degrade.to_srgb8(rgb * self.gain[frame]).astype(np.float32)

    def rmse(self, a: np.ndarray, b: np.ndarray, frame: int) -> float:
        return float(np.sqrt(np.mean((self.display(a, frame) - self.display(b, frame)) ** 2)))

    def noise(self, name: str, seeds=(1,), **cycles) -> tuple[float, float]:
        """-> (RMSE against the own reference averaged over frames and seeds, mean render seconds)."""
        settings = self.ours if name == "ours" else self.stock
        errs, secs = [], []
        for f in self.frames:
            ref = self.reference(name, f)
            for s in seeds:
                rgb, sec = self.render(settings, f, s, **cycles)
                errs.append(self.rmse(rgb, ref, f))
                secs.append(sec)
        return float(np.mean(errs)), float(np.mean(secs))

    def bias(self) -> float:
        """RMSE between our converged image and stock's: what our bounce limits cost, not noise."""
        return float(np.mean([self.rmse(self.reference("ours", f), self.reference("stock", f), f)
                              for f in self.frames]))

    def save_png(self, path: Path, name: str, frame: int, **cycles) -> None:
        import cv2

        settings = self.ours if name == "ours" else self.stock
        rgb, _ = self.render(settings, frame, 1, **cycles)
        self.reference("ours", frame)
        cv2.imwrite(str(path), self.display(rgb, frame)[..., ::-1].astype(np.uint8))

    def breakdown(self, n: int = 3) -> dict:
        """Seconds per part of a default frame: truth render, appearance render, camera model (x2, as
        ``generate`` does when the video has lens distortion)."""
        self._apply(self.ours)
        cs, parts = self.cs, {"truth": [], "appearance": [], "camera model": []}
        w, h = cs.width, cs.height
        maps = degrade.distortion_maps(self.K, self.realism, w, h)
        for i in range(1, n + 1):
            cs.set_pose(self.poses[i])
            t0 = time.perf_counter()
            truth = cs._render(cs.truth, cs.workdir / "t.exr")
            t1 = time.perf_counter()
            look = cs._render(cs.scene, cs.workdir / "a.exr")
            t2 = time.perf_counter()
            args = (look["Combined"][..., :3], truth["Depth"][..., 0], self.K, self.poses[i - 1], self.poses[i],
                    self.poses[i + 1], self.realism, 1, i)
            degrade.apply_camera(*args, maps)
            degrade.apply_camera(*args)
            t3 = time.perf_counter()
            for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2)):
                parts[k].append(v)
        return {k: statistics.median(v) for k, v in parts.items()}


# --------------------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames, one noise frame, a cheaper reference")
    ap.add_argument("--seed", type=int, default=1, help="culvert seed (default 1)")
    ap.add_argument("--png", type=Path, help="write the default and reference renders of a noise frame here")
    args = ap.parse_args(argv)
    q = args.quick
    n_low, n_high, n_wb, n_stock = (5, 3, 10, 3) if q else (12, 6, 30, 5)
    noise_frames = [4] if q else [3, 8]
    ref_samples = 64 if q else 128
    rc = RenderConfig()
    t_start = time.perf_counter()
    print(f"CIPHER synth benchmark ({'quick' if q else 'full'}), seed {args.seed}, defaults: {rc.samples} spp, "
          f"adaptive threshold {rc.adaptive_threshold}, denoise {rc.denoise}, max bounces {rc.max_bounces}; "
          f"{os.cpu_count()} CPUs", flush=True)

    # Noise first: it picks the stock sample count the timings below use.
    probe = NoiseProbe(LOW, args.seed, noise_frames, ref_samples)
    ours_noise, ours_render = probe.noise("ours")
    stock_n, stock_noise, ladder = None, None, []
    for n in STOCK_LADDER:
        e, sec = probe.noise("stock", samples=n)
        ladder.append((n, e, sec))
        if e <= ours_noise:
            stock_n, stock_noise = n, e
            break
    bias = probe.bias()
    parts = probe.breakdown()
    if args.png:
        args.png.mkdir(parents=True, exist_ok=True)
        probe.save_png(args.png / "default.png", "ours", noise_frames[0])
        probe.save_png(args.png / f"stock_{stock_n}spp.png", "stock", noise_frames[0], samples=stock_n or 4)
        probe.cs.set_pose(probe.poses[noise_frames[0]])
        import cv2
        cv2.imwrite(str(args.png / "reference.png"),
                    probe.display(probe.reference("ours", noise_frames[0]), noise_frames[0])[..., ::-1]
                    .astype(np.uint8))
    print(f"noise (RMSE, 8-bit sRGB levels, {len(noise_frames)} frame(s) at {LOW}, against {ref_samples} spp "
          f"references): default {ours_noise:.2f}; stock " +
          ", ".join(f"{n} spp {e:.2f}" for n, e, _ in ladder), flush=True)
    if stock_n is None:
        stock_n = ladder[-1][0]
        print(f"  stock never reached the default's noise up to {stock_n} spp; timing it at {stock_n} spp")
    print(f"  bias of the default's bounce limits (its converged image against stock's): {bias:.2f}")
    print("  default frame at " + LOW + ": " + ", ".join(f"{k} {v:.3f} s" for k, v in parts.items()) +
          " (plus pose and file writes)", flush=True)
    del probe

    rows = []

    def row(label, res, frames, spp, noise, **overrides):
        patch = overrides.pop("_stock", False)
        cfg = base_config(res, frames, args.seed, **overrides)
        with (stock_appearance(patch if patch is not True else None) if patch else contextlib.nullcontext()):
            first, steady, n = time_frames(cfg)
        rows.append((label, res, spp, noise, first, steady, n))
        print(f"  {label:<34} {res:>8}  {steady:6.3f} s/frame", flush=True)
        return steady

    print("timing the whole frame loop of generate():", flush=True)
    d_low = row("default Cycles", LOW, n_low, rc.samples, ours_noise)
    d_high = row("default Cycles", HIGH, n_high, rc.samples, None)
    s_low = row(f"stock Cycles at equal noise", LOW, n_stock, stock_n, stock_noise, _stock=stock_n)
    s_high = row(f"stock Cycles at equal noise", HIGH, max(2, n_stock - 2), stock_n, None, _stock=stock_n)
    factory = None
    if not q:
        factory = row("stock Cycles as shipped", LOW, 2, 4096, None, _stock=True)
    wb = row("Workbench", LOW, n_wb, None, None, engine="workbench")

    print()
    print(f"{'setting':<34} {'size':>8} {'spp':>5} {'noise':>6} {'first s':>8} {'s/frame':>8} {'fps':>6}  frames")
    for label, res, spp, noise, first, steady, n in rows:
        print(f"{label:<34} {res:>8} {spp if spp else '-':>5} {f'{noise:.2f}' if noise else '-':>6} "
              f"{first:8.3f} {steady:8.3f} {1 / steady:6.2f}  {n}")
    print()
    print(f"stock / default at equal noise: {s_low / d_low:.2f}x at {LOW}, {s_high / d_high:.2f}x at {HIGH}"
          + (f"; stock as shipped / default: {factory / d_low:.1f}x at {LOW}" if factory else ""))
    checks = [(f"default Cycles at {LOW} <= 1.0 s/frame", d_low <= 1.0),
              (f"default at least 2x faster than stock at equal noise ({LOW})", s_low / d_low >= 2.0),
              (f"Workbench at {LOW} >= 10 frames/s", 1 / wb >= 10.0)]
    for text, ok in checks:
        print(f"  [{'met' if ok else 'NOT met'}] {text}")
    print(f"total benchmark time {time.perf_counter() - t_start:.0f} s")
    shutil.rmtree(_TMP, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
