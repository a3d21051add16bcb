"""Benchmark of ``cipher map`` on a generated run, and COLMAP on the same run beside it (prints figures; not a test).

    .venv/bin/python bench/bench_map.py                   # 20 m dolly at 256x144: about 10 min of data, 10 of map
    .venv/bin/python bench/bench_map.py --resolution 512x288 --length 30
    .venv/bin/python bench/bench_map.py --data RUN --colmap   # any generated run (a crawler's from cipher ablation)

Data: ``--data`` (default /tmp/cipher_bench_map_<length>m_<resolution>); an existing dataset there is used as it
is, else ``cipher synth --trajectory dolly --engine workbench --degrade realistic --speed 0.3`` is made there over
``--length`` metres (10 fps: 3 cm a frame), a 1.5 m concrete pipe, seed 3. The nominal size given to the map is
the run's own (``scene.json``: the diameter, or a box's width and height).

Measured in one process: decoding the video once (the baseline), then the whole map: trajectory error of every
chosen camera (% of the path through them, after one Umeyama Sim(3)), drift per 10 m and scale error against the
truth, before and after the bundle adjustment; the defects found against scene.json (recall, median errors along
the axis and around); and the map's time against the video's duration and against the decode. With ``--colmap``,
COLMAP's incremental mapper on every frame of the same run (``experiments/colmap_peer``: the true intrinsics, its
default SIFT with sequential matching) and one row each: frames registered, trajectory error in metres and as a
share of the whole run's true path (the same denominator for both), time. COLMAP takes minutes on a few hundred
frames at 256x144 (``experiments/colmap_peer.ColmapConfig``: its mapping is cut at 300 s).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from cipher.cipher_addon.core.io.dataset import read_dataset
from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.cipher_addon.core.mapping.job import run_map
from cipher.cipher_addon.core.mapping.measure import path_length
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

DIAMETER = 1.5
SPEED = 0.3
FPS = 10.0


def dataset(path: Path, length_m: float, resolution: str) -> Path:
    """The run at ``path``, generated unless it is there."""
    if not (path / "transforms.json").is_file():
        frames = int(length_m / SPEED * FPS) + 1
        generate(with_overrides(SceneConfig(), dict(trajectory="dolly", frames=frames, speed=SPEED, fps=FPS,
                                                    resolution=resolution, engine="workbench", seed=3,
                                                    diameter=DIAMETER, length=length_m + 1.5, start=0.5,
                                                    degrade="realistic", material="concrete")), path)
    return path


def nominal_size(run: Path) -> dict:
    """The run's nominal size as ``MapConfig`` fields, from its ``scene.json``."""
    culvert = json.loads((run / "scene.json").read_text())["config"]["culvert"]
    if culvert["shape"] == "circular":
        return {"diameter": culvert["diameter"]}
    return {"width": culvert["width"], "height": culvert["height"]}


def print_rows(rows: list[tuple]) -> None:
    """The peers' rows: (method, frames registered, of, RMS m, % of the run's path, seconds, video seconds)."""
    print(f"{'method':<34} {'registered':>16} {'trajectory RMS':>15} {'of the path':>12} {'time':>9} {'x video':>8}")
    for method, registered, total, rms, pct, seconds, video in rows:
        fraction = f"{registered}/{total} ({100 * registered / total:.0f} %)"
        rms_text = "n/a" if rms is None else f"{rms:.4f} m"
        pct_text = "n/a" if pct is None else f"{pct:.3f} %"
        print(f"{method:<34} {fraction:>16} {rms_text:>15} {pct_text:>12} {seconds:>7.1f} s {seconds / video:>7.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--length", type=float, default=20.0, help="metres of a generated run")
    parser.add_argument("--resolution", default="256x144", help="size of a generated run")
    parser.add_argument("--refine-steps", type=int, default=0,
                        help=f"refinement steps per kept pair (cipher map runs {ReconstructConfig().refine_steps})")
    parser.add_argument("--data", type=Path, help="the run (a generated dataset; made here when missing)")
    parser.add_argument("--colmap", action="store_true", help="also run COLMAP on every frame of the run")
    args = parser.parse_args()
    data = dataset(args.data or Path(tempfile.gettempdir()) / f"cipher_bench_map_{args.length:g}m_{args.resolution}",
                   args.length, args.resolution)
    size = nominal_size(data)
    clock = time.perf_counter()
    source = open_source(data)
    count = sum(1 for _ in source.frames())
    decode = time.perf_counter() - clock
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as out:
        clock, cpu = time.perf_counter(), time.process_time()
        result = run_map(data, out, MapConfig(**size, reconstruction=ReconstructConfig(refine_steps=args.refine_steps)))
        seconds, cpu = time.perf_counter() - clock, time.process_time() - cpu
    r = result.record
    ev, chain_only = r["evaluation"], r["evaluation_before_bundle_adjustment"]
    duration = count / (source.fps or FPS)
    print(f"run: {data} ({count} frames, {duration:.0f} s of video, nominal {json.dumps(size)})")
    print(f"chain: {len(r['pairs'])} pairs, {len(r['frames'])} frames ({r['frames'][0]}-{r['frames'][-1]}), "
          f"ended early: {r['ended_early']}")
    print(f"trajectory error: {ev['trajectory_error_pct_of_path']:.3f} % of the {ev['path_length_m']:.2f} m path "
          f"({ev['trajectory_rmse_m']:.4f} m RMS; target <= 1 %); chain alone, before the bundle adjustment: "
          f"{chain_only['trajectory_error_pct_of_path']:.3f} %")
    print(f"drift: {ev['drift_m_per_10m']:.4f} m per 10 m (chain alone {chain_only['drift_m_per_10m']:.4f})")
    if "scale_error_pct" in ev:
        print(f"scale error with the nominal size: {ev['scale_error_pct']:.3f} % (target <= 2 %); pipe-fit "
              f"estimates' quartiles {r['scale']['quartiles_pct'][0]:+.2f} % / {r['scale']['quartiles_pct'][1]:+.2f} %")
    else:
        print(f"no metric scale: {r['warnings']}")
    ba = r["bundle_adjustment"]
    if "reprojection_px_after" in ba:
        print(f"bundle adjustment: {ba['tracks_built']} tracks, reprojection median "
              f"{ba['reprojection_px_before']['median']:.3f} -> {ba['reprojection_px_after']['median']:.3f} px")
    inventory = r["defects"]
    truth = inventory.get("against_truth", {})
    if "matched" in truth:
        found = f"{100 * truth['recall']:.0f} %" if truth["recall"] is not None else "n/a"
        print(f"defects: {truth['matched']} of {truth['true']} true found ({found}; target >= 80 %), "
              f"{truth['found']} listed ({inventory['per_pair']} by the pairs before merging); median error along "
              f"the axis {truth['axis_error_m_median']} m (target <= 0.3), clock {truth['clock_error_h_median']} h "
              f"(target <= 1)")
    else:
        print(f"defects: {inventory.get('unavailable') or truth.get('unavailable')}")
    print(f"wall: {r['wall']['wall']['rows']} x {r['wall']['wall']['columns']} px, "
          f"{100 * r['wall']['wall']['covered']:.0f} % covered")
    print(f"Gaussians: {r['fusion']['before']} -> {r['gaussians']} after deduplication")
    steps = {k: v if isinstance(v, dict) else round(v, 1) for k, v in r["timings_s"].items()}
    print(f"time: {seconds:.1f} s = {seconds / duration:.2f} x the video's duration (target <= 1 at 512x288), "
          f"{seconds / decode:.1f} x one decode ({decode:.1f} s), {cpu:.1f} CPU s (all threads), load "
          f"{load:.1f} -> {os.getloadavg()[0]:.1f}, {args.refine_steps} refinement steps a pair; steps "
          f"{json.dumps(steps)}")
    if not args.colmap:
        return
    from cipher.experiments.colmap_peer import run_colmap

    run_path = float(path_length(np.stack([f.camera.c2w[:3, 3] for f in read_dataset(data).frames]))[-1])
    rows = [("cipher map (chosen frames)", len(r["frames"]), count, ev["trajectory_rmse_m"],
             100 * ev["trajectory_rmse_m"] / run_path, seconds, duration)]
    with tempfile.TemporaryDirectory() as out:
        clock = time.perf_counter()
        colmap = run_colmap(data, out)
        colmap_seconds = time.perf_counter() - clock
    rows.append(("COLMAP incremental (all frames)", colmap.registered, count, colmap.ate_m,
                 None if colmap.ate_m is None else 100 * colmap.ate_m / run_path, colmap_seconds, duration))
    print(f"\nthe same run, {run_path:.2f} m of true path over all {count} frames:")
    print_rows(rows)
    print(f"COLMAP: {colmap.models} model(s), the largest measured; steps {json.dumps(colmap.timings_s)}; frames "
          f"{json.dumps(colmap.prepared)}; {'success' if colmap.success else 'no success: ' + str(colmap.reason)}")


if __name__ == "__main__":
    main()
