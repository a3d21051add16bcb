"""Benchmark of ``cipher map`` on a long generated dolly run (prints figures; not a test).

    .venv/bin/python bench/bench_map.py                   # 20 m at 256x144: about 10 min of data, 10 min of map
    .venv/bin/python bench/bench_map.py --resolution 512x288 --length 30

Data (made on first use in ``--data``, default /tmp/cipher_bench_map_<length>m_<resolution>; an existing dataset
there is reused): ``cipher synth --trajectory dolly --engine workbench --degrade realistic --speed 0.3`` over
``--length`` metres (10 fps: 3 cm a frame), a 1.5 m concrete pipe, seed 3.

Measured in one process: decoding the video once (the baseline), then the whole map with ``--diameter 1.5``:
trajectory error of every chosen camera (% of the path, after one Umeyama Sim(3)), drift per 10 m and scale error
against the truth, before and after the bundle adjustment; the defects found against scene.json (recall,
median errors along the axis and around); and the map's time against the video's duration and
against the decode.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.cipher_addon.core.mapping.job import run_map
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--length", type=float, default=20.0, help="metres of the run")
    parser.add_argument("--resolution", default="256x144")
    parser.add_argument("--refine-steps", type=int, default=0, help="refinement steps per pair")
    parser.add_argument("--data", type=Path)
    args = parser.parse_args()
    data = dataset(args.data or Path(tempfile.gettempdir()) / f"cipher_bench_map_{args.length:g}m_{args.resolution}",
                   args.length, args.resolution)
    clock = time.perf_counter()
    count = sum(1 for _ in open_source(data).frames())
    decode = time.perf_counter() - clock
    with tempfile.TemporaryDirectory() as out:
        clock = time.perf_counter()
        result = run_map(data, out, MapConfig(diameter=DIAMETER,
                                              reconstruction=ReconstructConfig(refine_steps=args.refine_steps)))
        seconds = time.perf_counter() - clock
    r = result.record
    ev, chain_only = r["evaluation"], r["evaluation_before_bundle_adjustment"]
    duration = count / FPS
    print(f"run: {data} ({count} frames, {duration:.0f} s of video, {args.resolution})")
    print(f"chain: {len(r['pairs'])} pairs, {len(r['frames'])} frames, ended early: {r['ended_early']}")
    print(f"trajectory error: {ev['trajectory_error_pct_of_path']:.3f} % of the {ev['path_length_m']:.2f} m path "
          f"({ev['trajectory_rmse_m']:.4f} m RMS; target <= 1 %); chain alone, before the bundle adjustment: "
          f"{chain_only['trajectory_error_pct_of_path']:.3f} %")
    print(f"drift: {ev['drift_m_per_10m']:.4f} m per 10 m (chain alone {chain_only['drift_m_per_10m']:.4f})")
    print(f"scale error with the diameter: {ev['scale_error_pct']:.3f} % (target <= 2 %); pipe-fit estimates' "
          f"quartiles {r['scale']['quartiles_pct'][0]:+.2f} % / {r['scale']['quartiles_pct'][1]:+.2f} %")
    ba = r["bundle_adjustment"]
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
    print(f"wall: {r['wall']['rows']} x {r['wall']['columns']} px, {100 * r['wall']['covered']:.0f} % covered")
    print(f"Gaussians: {r['fusion']['before']} -> {r['gaussians']} after deduplication")
    print(f"time: {seconds:.1f} s = {seconds / duration:.2f} x the video's duration (target <= 1 at 512x288), "
          f"{seconds / decode:.1f} x one decode ({decode:.1f} s); steps {json.dumps(r['timings_s'])}")


if __name__ == "__main__":
    main()
