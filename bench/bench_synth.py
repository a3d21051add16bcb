"""Benchmark of the synthetic culvert generator (prints figures; not a test).

    .venv/bin/python bench/bench_synth.py            # full run, a few minutes on 2 cores
    .venv/bin/python bench/bench_synth.py --quick    # about a minute, rougher figures
    .venv/bin/python bench/bench_synth.py --cctv [--against /tmp/old]   # the cctv camera on crawler runs only

What it measures, all in one process so that the ratios are fair on a shared machine:
- seconds per frame of the whole frame loop of ``generate`` (camera pose, truth render, appearance render,
  camera model, every file write), timed from ``generate``'s own progress reports, so the one-off scene build
  is left out; the first frame is shown apart (it builds Cycles' scene data once, with persistent data), and
  so is the video stage that follows the loop (per frame);
- for the default Cycles settings at 256x144 and 512x288, for Workbench at 256x144 (the seed's culvert, and the
  same with a corrugated steel wall, the fast mode's slowest case), and for "stock" Cycles:
  the Cycles settings of a brand-new Blender scene (4096 samples, adaptive threshold 0.01, 12 bounces, light
  tree, caustics, accurate denoising prefilter, no persistent data), on the same scene, camera and outputs;
- noise, to compare at equal noise: RMSE in 8-bit sRGB levels (after the frame's auto-exposure gain, before
  the camera model) of a render against a high-sample render of the same frame with the same settings (noise
  of each setting against its own converged image; the bias of our bounce limits is printed apart). The stock
  sample count is raised until its noise is no worse than the default's, and stock is timed at that count
  (the full run also times stock as shipped, 4096 samples with its adaptive stop);
- where an appearance render's time goes, for both settings: the part that does not grow with the samples, the
  seconds per sample and the denoiser; and what adaptive sampling saves at a few samples.

``--cctv`` measures only the cctv camera (anamorphic: its render grid, ``synth.degrade.render_grid``) in the fast
mode on crawler runs (``--trajectory inspection``, 256x144, a concrete circular and a corrugated steel box culvert),
against the realistic camera on the same runs; with ``--against DIR`` (an older checkout of this repository, e.g.
``git worktree add /tmp/old HEAD``) also that code's cctv camera on the same runs, in the same process, one run
after the other on each scene, and the delivered frames' statistics of both (mean level, sharpness: mean gradient
after a 1.5 px blur, fine detail and noise: std of the frame less a 1 px blur; outside the OSD).
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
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

from cipher.cipher_addon.core.base.errors import Cancelled  # noqa: E402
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
    from cipher.synth import blender_scene

    original = blender_scene.setup_appearance

    def patched(scene, config):
        record = original(scene, config)
        stock_cycles(scene, samples)
        return record

    blender_scene.setup_appearance = patched
    try:
        yield
    finally:
        blender_scene.setup_appearance = original


# --------------------------------------------------------------------------------------------- frame loop
def base_config(resolution: str, frames: int, seed: int, **overrides) -> SceneConfig:
    return with_overrides(SceneConfig(), {"seed": seed, "resolution": resolution, "frames": frames, **overrides})


def time_frames(config: SceneConfig) -> tuple[float, float, int, float]:
    """Run ``generate`` on a fresh folder up to its video -> (first frame s, median of the other frames s,
    frames, video stage s per frame). The run is cancelled before the ground-truth point cloud."""
    out = _TMP / f"run_{time.monotonic_ns()}"
    stamps: list[float] = []
    video: list[float] = []

    def progress(stage, done, total):
        if stage == "rendering":
            stamps.append(time.perf_counter())
        elif stage == "video":
            video.append(time.perf_counter())
        elif stage == "ground truth":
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
    return float(per[0]), float(statistics.median(rest)), len(per), (video[-1] - video[0]) / len(per)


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
        self.cs = CulvertScene(resolved, culvert, self.K, workdir)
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
        rgb = self.cs.render_picture()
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

    def render_cost(self, name: str, samples: int, n: int = 3) -> dict:
        """Median seconds (after a warm-up) of the appearance render split as ``rest + samples x per sample +
        denoiser``, from renders at 1 and ``samples`` samples without denoising and ``samples`` with it."""
        settings = self.ours if name == "ours" else self.stock

        def seconds(spp, **cycles):
            return statistics.median(self.render(settings, 3, 1, samples=spp, **cycles)[1] for _ in range(n + 1))

        one, plain, denoised = seconds(1, use_denoising=False), seconds(samples, use_denoising=False), \
            seconds(samples)
        per_sample = (plain - one) / max(samples - 1, 1)
        return {"rest": one - per_sample, "per sample": per_sample, "denoiser": denoised - plain}

    def adaptive_saving(self, samples: int = 15) -> float:
        """Time of a render with adaptive sampling at its loosest (threshold 1, at least 1 sample) over the same
        render without it, ``samples`` samples at most: 1.0 means no pixel stopped early."""
        loose = dict(use_adaptive_sampling=True, adaptive_threshold=1.0, adaptive_min_samples=1)
        times = [self.render(self.ours, 3, 1, samples=samples, **c)[1]
                 for c in ({}, loose, dict(use_adaptive_sampling=False), loose, dict(use_adaptive_sampling=False))]
        return (times[1] + times[3]) / (times[2] + times[4])

    def breakdown(self, name: str, n: int = 3, **cycles) -> dict:
        """Median seconds of the parts of a frame in steady state (after one warm-up frame): truth render,
        appearance render with the ``name`` settings, camera model."""
        self._apply(self.ours if name == "ours" else self.stock, **cycles)
        cs, parts = self.cs, {"truth": [], "appearance": [], "camera model": []}
        for i in range(n + 1):
            cs.set_pose(self.poses[i + 1])
            t0 = time.perf_counter()
            truth = cs.render_truth()
            t1 = time.perf_counter()
            look = cs.render_picture()
            t2 = time.perf_counter()
            degrade.apply_camera(look, truth["Depth"][..., 0], self.K, self.poses[i],
                                 self.poses[i + 1], self.poses[i + 2], self.realism, 1, i + 1)
            t3 = time.perf_counter()
            if i:
                for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2)):
                    parts[k].append(v)
        return {k: statistics.median(v) for k, v in parts.items()}


# ------------------------------------------------------------------------------------------- cctv camera
CRAWLER_SCENES = {"concrete circular": dict(shape="circular", material="concrete", seed=3),
                  "steel box": dict(shape="box", material="steel", seed=6)}
"""The crawler runs of ``--cctv``: the ablation's two extremes of wall (smooth concrete; corrugated steel, whose
mesh is the largest)."""


def crawler_config(package: str, scene: dict, frames: int, degrade: str):
    """The ``SceneConfig`` (of ``package``'s generator) of a crawler run of ``frames`` frames at 256x144, fast mode."""
    config = importlib.import_module(f"{package}.synth.config")
    return config.with_overrides(config.SceneConfig(), dict(scene, trajectory="inspection", frames=frames,
                                                            resolution=LOW, engine="workbench", degrade=degrade))


def frame_statistics(folder: Path) -> dict:
    """Mean over a dataset's delivered frames of: mean grey level, sharpness (mean gradient magnitude after a 1.5 px
    Gaussian blur) and fine detail with noise (std of the frame less its 1 px Gaussian blur), all in 8-bit levels,
    outside the OSD's pixels (grown by 2 px)."""
    import cv2

    stats = {"mean": [], "sharpness": [], "fine": []}
    for path in sorted((folder / "images").glob("*.png")):
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        keep = np.ones(grey.shape, bool)
        if (folder / "osd" / path.name).exists():
            keep = cv2.dilate(cv2.imread(str(folder / "osd" / path.name), cv2.IMREAD_GRAYSCALE), np.ones((5, 5))) == 0
        smooth = cv2.GaussianBlur(grey, (0, 0), 1.5)
        gradient = np.hypot(cv2.Sobel(smooth, cv2.CV_32F, 1, 0), cv2.Sobel(smooth, cv2.CV_32F, 0, 1))
        stats["mean"].append(grey[keep].mean())
        stats["sharpness"].append(gradient[keep].mean())
        stats["fine"].append((grey - cv2.GaussianBlur(grey, (0, 0), 1.0))[keep].std())
    return {k: float(np.mean(v)) for k, v in stats.items()}


def time_crawler_run(package: str, scene: dict, frames: int, degrade: str) -> tuple[float, dict]:
    """Generate a crawler run with ``package``'s generator -> (median s/frame of the frame loop after the first
    frame, ``frame_statistics`` of its frames)."""
    generate_with = importlib.import_module(f"{package}.synth.dataset").generate
    cancelled = importlib.import_module(f"{package}.cipher_addon.core.base.errors").Cancelled
    out = _TMP / f"crawler_{time.monotonic_ns()}"
    stamps: list[float] = []

    def progress(stage, done, total):
        if stage == "rendering":
            stamps.append(time.perf_counter())
        elif stage == "video":
            return False
        return None

    try:
        generate_with(crawler_config(package, scene, frames, degrade), out, progress=progress)
    except cancelled:
        pass
    stats = frame_statistics(out)
    shutil.rmtree(out, ignore_errors=True)
    return float(statistics.median(np.diff(stamps)[1:])), stats


def older_package(tree: Path) -> str:
    """Make the checkout ``tree`` importable under another name (its modules import each other relatively) ->
    that name."""
    if not (tree / "synth" / "dataset.py").is_file():
        raise SystemExit(f"bench_synth: --against {tree} is not a checkout of this repository (no synth/dataset.py)")
    link = _TMP / "against" / "cipher_against"
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(tree.resolve(), target_is_directory=True)
    sys.path.insert(0, str(link.parent))
    return link.name


def cctv_main(frames: int, against: Path | None) -> int:
    """``--cctv``: s/frame of the cctv and realistic cameras on ``CRAWLER_SCENES`` (and the older checkout's cctv
    camera), one run after the other on each scene, and the frames' statistics."""
    older = older_package(against) if against else None
    print(f"cctv camera on crawler runs, {frames} frames at {LOW}, fast mode; {os.cpu_count()} CPUs; load "
          f"{os.getloadavg()[0]:.1f}", flush=True)
    for name, scene in CRAWLER_SCENES.items():
        runs = {"realistic": ("cipher", "realistic"), "cctv": ("cipher", "cctv")}
        if older:
            runs = {"cctv, older code": (older, "cctv"), **runs}
        results = {label: time_crawler_run(package, scene, frames, preset)
                   for label, (package, preset) in runs.items()}
        for label, (sec, stats) in results.items():
            print(f"  {name:<18} {label:<17} {sec:6.3f} s/frame   " +
                  ", ".join(f"{k} {v:6.2f}" for k, v in stats.items()), flush=True)
        cctv = results["cctv"][0]
        line = f"  {name}: cctv / realistic {cctv / results['realistic'][0]:.2f}x"
        if older:
            old_sec, old_stats = results["cctv, older code"]
            line += f"; older cctv / cctv {old_sec / cctv:.2f}x; frames against the older code's: " + ", ".join(
                f"{k} {100 * (results['cctv'][1][k] / v - 1):+.1f} %" for k, v in old_stats.items())
        print(line, flush=True)
    print(f"load at the end {os.getloadavg()[0]:.1f}")
    return 0


# --------------------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames, one noise frame, a cheaper reference")
    ap.add_argument("--seed", type=int, default=1, help="culvert seed (default 1)")
    ap.add_argument("--png", type=Path, help="write the default and reference renders of a noise frame here")
    ap.add_argument("--cctv", action="store_true", help="only the cctv camera on crawler runs (see above)")
    ap.add_argument("--frames", type=int, default=40, help="--cctv: frames per crawler run (default 40)")
    ap.add_argument("--against", type=Path, help="--cctv: also time this older checkout's cctv camera")
    args = ap.parse_args(argv)
    if args.cctv:
        return cctv_main(args.frames, args.against)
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
    seeds = (1,) if q else (1, 2)
    ours_noise, _ = probe.noise("ours", seeds)
    stock_n, stock_noise, ladder = None, None, []
    for n in STOCK_LADDER:
        e, sec = probe.noise("stock", seeds, samples=n)
        ladder.append((n, e, sec))
        if e <= ours_noise:
            stock_n, stock_noise = n, e
            break
    shipped_noise = None if q else probe.noise("stock", (1,))[0]
    bias = probe.bias()
    if stock_n is None:
        stock_n = ladder[-1][0]
    parts = probe.breakdown("ours")
    stock_parts = probe.breakdown("stock", samples=stock_n)
    costs = {"default": probe.render_cost("ours", rc.samples),
             f"stock {stock_n} spp": probe.render_cost("stock", stock_n)}
    adaptive = probe.adaptive_saving()
    if args.png:
        import cv2

        args.png.mkdir(parents=True, exist_ok=True)
        f = noise_frames[0]
        probe.save_png(args.png / "default.png", "ours", f)
        probe.save_png(args.png / f"stock_{stock_n}spp.png", "stock", f, samples=stock_n)
        cv2.imwrite(str(args.png / "reference.png"), probe.display(probe.reference("ours", f), f)[..., ::-1]
                    .astype(np.uint8))
    print(f"noise (RMSE in 8-bit sRGB levels against a {ref_samples} spp reference of the same settings; "
          f"{len(noise_frames)} frame(s) at {LOW}): default {ours_noise:.2f}; stock " +
          ", ".join(f"{n} spp {e:.2f}" for n, e, _ in ladder), flush=True)
    if shipped_noise is not None:
        print(f"  stock as shipped (4096 spp, adaptive threshold 0.01): {shipped_noise:.2f}")
    if stock_noise is None:
        print(f"  stock never reached the default's noise up to {stock_n} spp; it is timed at {stock_n} spp")
    print(f"  bias of the default's bounce limits (its reference against stock's reference): {bias:.2f}")
    for label, pp in (("default", parts), (f"stock {stock_n} spp", stock_parts)):
        print(f"  {label} frame parts at {LOW}: " + ", ".join(f"{k} {v:.3f} s" for k, v in pp.items()),
              flush=True)
    for label, c in costs.items():
        n = rc.samples if label == "default" else stock_n
        print(f"  {label} appearance render at {LOW}: {c['rest']:.3f} s + {n} x {c['per sample']:.3f} s per sample"
              f" + denoiser {c['denoiser']:.3f} s")
    print(f"  adaptive sampling at its loosest (threshold 1, min 1 sample), 15 samples at most: {adaptive:.2f} of "
          "the time without it (Cycles tests convergence every 16 samples, so below 16 no pixel stops early)",
          flush=True)
    del probe

    rows = []

    def row(label, res, frames, spp, noise, stock=False, **overrides):
        cfg = base_config(res, frames, args.seed, **overrides)
        with stock_appearance(spp) if stock else contextlib.nullcontext():
            first, steady, n, video = time_frames(cfg)
        rows.append((label, res, spp, noise, first, steady, video, n))
        print(f"  {label:<30} {res:>8}  {steady:6.3f} s/frame", flush=True)
        return steady

    print("timing generate() (frame loop: pose, truth render, appearance render, camera model, file writes):",
          flush=True)
    d_low = row("default Cycles", LOW, n_low, rc.samples, ours_noise)
    d_high = row("default Cycles", HIGH, n_high, rc.samples, None)
    s_low = row("stock Cycles, equal noise", LOW, n_stock, stock_n, stock_noise, stock=True)
    s_high = row("stock Cycles, equal noise", HIGH, max(2, n_stock - 2), stock_n, None, stock=True)
    shipped = None if q else row("stock Cycles as shipped", LOW, 2, 4096, shipped_noise, stock=True)
    wb = row("Workbench", LOW, n_wb, None, None, engine="workbench")
    row("Workbench, corrugated steel", LOW, max(4, n_wb // 3), None, None, engine="workbench", material="steel")

    print()
    print(f"{'setting':<30} {'size':>8} {'spp':>5} {'noise':>6} {'first s':>8} {'s/frame':>8} {'frames/s':>8} "
          f"{'video s/f':>9}  frames")
    for label, res, spp, noise, first, steady, video, n in rows:
        print(f"{label:<30} {res:>8} {spp if spp else '-':>5} {f'{noise:.2f}' if noise else '-':>6} "
              f"{first:8.3f} {steady:8.3f} {1 / steady:8.2f} {video:9.3f}  {n}")
    print("(s/frame: median of the frames after the first; first s: the first frame, which builds the render "
          "data; video s/f: the video stage after the loop, per frame)")
    print()
    render_ratio = stock_parts["appearance"] / parts["appearance"]
    print(f"stock / default at equal noise: {s_low / d_low:.2f}x per frame at {LOW}, {s_high / d_high:.2f}x at "
          f"{HIGH}; {render_ratio:.2f}x for the appearance render alone at {LOW}"
          + (f"; stock as shipped / default: {shipped / d_low:.1f}x at {LOW}" if shipped else ""))
    checks = [(f"default Cycles at {LOW} <= 1.0 s/frame", d_low <= 1.0),
              (f"default >= 2x faster than stock at equal noise, per frame at {LOW}", s_low / d_low >= 2.0),
              (f"Workbench at {LOW} >= 10 frames/s", 1 / wb >= 10.0)]
    for text, ok in checks:
        print(f"  [{'met' if ok else 'NOT met'}] {text}")
    print(f"total benchmark time {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    finally:
        shutil.rmtree(_TMP, ignore_errors=True)
