"""Benchmark of the whole job, ``cipher run`` (issue 19: the job in 10 seconds on two CPU cores; prints figures,
not a test).

    .venv/bin/python bench/bench_run.py                    # 2 runs: about 1-2 minutes on 2 quiet cores
    .venv/bin/python bench/bench_run.py --evaluate-only    # the evaluation of the first run's folder, 3 times
    .venv/bin/python bench/bench_run.py --against OLD/metrics.json   # and every figure against an older run's

The data is made on first use and kept in ``--data`` (default /tmp/cipher_bench_run): ``cipher synth --engine
workbench --frames 300 --resolution 512x288 --seed 9 --trajectory dolly`` (3-8 minutes, once). Each repeat
decodes the dataset's ``video.mp4`` with ``cv2.VideoCapture`` in this process (the baseline, 0.48 s on the quiet
machine of the issue), then runs ``run.job.run`` on the dataset with ``--refine-steps 5`` into ``--data``/run
and reads its ``timings_s``. Every step is printed in seconds and as a multiple of the decode of the same repeat,
so that figures from a loaded machine can be compared; the targets are checked both ways (seconds, and the
multiple of the decode that the target is on the issue's quiet machine). The machine's load average is printed
with each repeat.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2

from cipher.cipher_addon.core.evaluation.evaluate import evaluate
from cipher.cipher_addon.core.run.config import RunConfig
from cipher.cipher_addon.core.run.job import run

SYNTH_ARGS = ["--engine", "workbench", "--frames", "300", "--resolution", "512x288", "--seed", "9",
              "--trajectory", "dolly"]
REFINE_STEPS = 5
QUIET_DECODE_S = 0.48
"""Decoding the video on the issue's quiet machine, seconds: converts a target in seconds into a multiple."""
TARGETS_S = {"evaluation": 3.0, "select + reconstruct + semantics": 10.0}
FIGURES = ("psnr", "ssim", "lpips", "psnr_covered", "coverage", "depth_abs_rel", "depth_rmse", "rotation_error_deg",
           "translation_error_deg", "chamfer", "fscore", "defect_precision", "defect_recall", "label_accuracy_3d",
           "miou_2d")
"""The run's figures printed after each repeat (``metrics.json``'s keys)."""


def cipher_cmd() -> list[str]:
    exe = Path(sys.executable).parent / "cipher"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "cipher.cipher_addon.cli"]


def ensure_dataset(data: Path) -> Path:
    """The dataset folder, generated when it is not complete (``transforms.json`` is written last)."""
    out = data / "dolly_512x288_300_seed9"
    if not (out / "transforms.json").exists():
        print(f"generating the dataset in {out} (cipher synth, Workbench; 3-8 minutes) ...", flush=True)
        t = time.perf_counter()
        tmp = Path(tempfile.gettempdir())
        env = {"BLENDER_USER_RESOURCES": str(tmp / "cipher_bench_run_blender-user"),
               "MESA_SHADER_CACHE_DIR": str(tmp / "cipher_bench_run_mesa-cache"), **os.environ}
        subprocess.run(cipher_cmd() + ["synth", "--out", str(out), "--overwrite"] + SYNTH_ARGS, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        print(f"  done in {time.perf_counter() - t:.0f} s", flush=True)
    return out


def time_decode(video: Path) -> float:
    t = time.perf_counter()
    cap = cv2.VideoCapture(str(video))
    while cap.read()[0]:
        pass
    cap.release()
    return time.perf_counter() - t


def load() -> str:
    return "load %.1f %.1f %.1f" % os.getloadavg()


def step_seconds(timings: dict) -> dict[str, float]:
    """``metrics.json``'s ``timings_s`` -> the steps of the issue's table, and the sums it targets."""
    steps = dict(timings.get("reconstruction_steps", {}))
    out = {"selection": timings["selection"], **{f"  {k}": v for k, v in steps.items()},
           "reconstruction": timings["reconstruction"], "semantics": timings.get("semantics", 0.0),
           "evaluation": timings.get("evaluation", 0.0)}
    out["select + reconstruct + semantics"] = out["selection"] + out["reconstruction"] + out["semantics"]
    return out


def flat(value, prefix: str = "") -> dict:
    """Nested dicts and lists -> {"a.b.0": leaf}."""
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in flat(item, f"{prefix}{key}.").items()}
    if isinstance(value, list):
        return {k: v for i, item in enumerate(value) for k, v in flat(item, f"{prefix}{i}.").items()}
    return {prefix[:-1]: value}


def compare(old: dict, new: dict) -> list[str]:
    """Lines on every value of two ``metrics.json`` (timings left out) that differs: equal, the largest relative
    difference of the numbers, and the values that differ otherwise."""
    a = {k: v for k, v in flat(old).items() if not k.startswith("timings_s")}
    b = {k: v for k, v in flat(new).items() if not k.startswith("timings_s")}
    numbers = [(k, a[k], b[k]) for k in a.keys() & b.keys() if isinstance(a[k], float) and isinstance(b[k], float)]
    rel = [(abs(x - y) / max(abs(x), abs(y), 1e-300), k, x, y) for k, x, y in numbers
           if x != y and math.isfinite(x) and math.isfinite(y)]
    compared = {k for k, _, _ in numbers}
    other = sorted(k for k in a.keys() | b.keys() if k not in compared and a.get(k) != b.get(k))
    lines = [f"  {len(a)} values against {len(b)}; {len(rel)} numbers differ, {len(other)} other values differ"]
    for r, k, x, y in sorted(rel, reverse=True)[:5]:
        lines.append(f"    {k}: {x!r} -> {y!r} (relative {r:.1e})")
    for k in other[:10]:
        lines.append(f"    {k}: {a.get(k)!r} -> {b.get(k)!r}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=Path("/tmp/cipher_bench_run"), help="cache of the dataset and runs")
    ap.add_argument("--repeats", type=int, default=2, help="runs of the whole job (2)")
    ap.add_argument("--evaluate-only", action="store_true",
                    help="time only the evaluation of the run already in --data/run (3 repeats)")
    ap.add_argument("--against", type=Path, help="an older run's metrics.json: every figure compared")
    args = ap.parse_args(argv)
    print(f"CIPHER run benchmark; {os.cpu_count()} CPUs, {load()}", flush=True)
    args.data.mkdir(parents=True, exist_ok=True)
    dataset = ensure_dataset(args.data)
    out = args.data / "run"
    video = dataset / "video.mp4"
    rows, metrics = [], None           # metrics: the figures of the last repeat
    if args.evaluate_only:
        if not (out / "reconstruction").is_dir():
            print(f"no run in {out}: run the benchmark without --evaluate-only first", file=sys.stderr)
            return 2
        for k in range(max(1, args.repeats or 3)):
            decode = time_decode(video)
            t, cpu = time.perf_counter(), time.process_time()
            metrics = evaluate(dataset, out / "reconstruction").metrics
            rows.append((decode, {"evaluation": time.perf_counter() - t}))
            print(f"  repeat {k + 1}: decode {decode:.2f} s, evaluation {rows[-1][1]['evaluation']:.2f} s "
                  f"({time.process_time() - cpu:.2f} CPU s, all threads), {load()}", flush=True)
    else:
        cfg = RunConfig()
        cfg = replace(cfg, reconstruction=replace(cfg.reconstruction, refine_steps=REFINE_STEPS))
        for k in range(max(1, args.repeats)):
            decode = time_decode(video)
            t, cpu = time.perf_counter(), time.process_time()
            result = run(dataset, out, cfg, overwrite=True)
            wall = time.perf_counter() - t
            metrics = result.metrics.to_json()
            rows.append((decode, {**step_seconds(metrics["timings_s"]), "whole run() call": wall}))
            print(f"  repeat {k + 1}: decode {decode:.2f} s, run {wall:.2f} s ({time.process_time() - cpu:.1f} CPU s), "
                  f"pair {metrics['pair']}, "
                  f"{metrics['gaussians']} Gaussians, {load()}", flush=True)
            print("    " + ", ".join(f"{key} {metrics.get(key):.4g}" for key in FIGURES
                                     if isinstance(metrics.get(key), float))
                  + f", defects {len(metrics.get('defects', []))}", flush=True)
    print()
    print(f"{'step':<34} {'best s':>8} {'x decode':>9}   (per repeat: s)")
    best_decode = min(d for d, _ in rows)
    for step in rows[0][1]:
        seconds = [r[step] for _, r in rows]
        ratios = [r[step] / d for d, r in rows]
        print(f"{step:<34} {min(seconds):8.2f} {min(ratios):9.2f}   " + " ".join(f"{s:.2f}" for s in seconds))
    print(f"{'decode (baseline)':<34} {best_decode:8.2f} {1:9.2f}   " + " ".join(f"{d:.2f}" for d, _ in rows))
    print()
    for step, target in TARGETS_S.items():
        if step not in rows[0][1]:
            continue
        seconds = min(r[step] for _, r in rows)
        ratio = min(r[step] / d for d, r in rows)
        limit = target / QUIET_DECODE_S
        print(f"  [{'met' if seconds <= target else 'NOT met'}] {step} <= {target:g} s ({seconds:.2f} s); "
              f"[{'met' if ratio <= limit else 'NOT met'}] <= {limit:.1f}x decode, its share on the quiet machine "
              f"({ratio:.2f}x)")
    if args.against is not None:
        old = json.loads(args.against.read_text())
        if args.evaluate_only:                                       # the evaluation's part of metrics.json
            old = {k: old.get(k) for k in metrics}
        print(f"figures against {args.against}:")
        print("\n".join(compare(old, metrics)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
