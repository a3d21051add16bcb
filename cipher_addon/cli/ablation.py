"""`cipher ablation`: the pair-selection ablation of the paper's Table 2 on generated culverts, with a COLMAP peer.

Interrupting (Ctrl-C) keeps every finished run; the same command resumes where it stopped."""
from __future__ import annotations

import argparse
from pathlib import Path

from ...experiments.ablation.config import FULL, QUICK, AblationConfig
from ...experiments.ablation.definitions import SUCCESS_DEFINITION
from ...experiments.colmap_peer import SUCCESS_DEFINITION as COLMAP_SUCCESS_DEFINITION
from ..core.base.progress import ProgressBar


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder (the same arguments resume in it; other arguments are refused)")
    parser.add_argument("--scenes", type=int, help=f"number of scenes (default {QUICK['scenes']} with --quick, "
                                                   f"else {FULL['scenes']})")
    parser.add_argument("--quick", action="store_true",
                        help=f"small and fast: {QUICK['resolution']}, {QUICK['frames']} frames, no refinement, "
                             f"COLMAP on the first scene only (default: {FULL['resolution']}, {FULL['frames']} "
                             "frames, COLMAP on every scene)")
    parser.add_argument("--no-colmap", action="store_true", help="skip the COLMAP peer")
    parser.add_argument("--seed", type=int, default=0, help="scene k uses seed + k")
    parser.add_argument("--resolution", help="WxH of the generated videos")
    parser.add_argument("--frames", type=int, help="frames per scene")
    parser.add_argument("--engine", choices=("workbench", "cycles"), default="workbench")
    parser.add_argument("--degrade", default="realistic", help="camera preset of the scenes (clean, realistic, harsh)")
    parser.add_argument("--refine-steps", type=int, help="Gaussian refinement steps per reconstruction")
    parser.add_argument("--colmap-scenes", type=int, help="run COLMAP on the first N scenes (default: 1 with "
                                                          "--quick, else all)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ...experiments.ablation.runs import run_ablation
    from ...experiments.ablation.tables import main_table, verdict

    cfg = AblationConfig(scenes=args.scenes, quick=args.quick, seed=args.seed, resolution=args.resolution,
                         frames=args.frames, engine=args.engine, degrade=args.degrade,
                         refine_steps=args.refine_steps, colmap=not args.no_colmap,
                         colmap_scenes=args.colmap_scenes)
    print(SUCCESS_DEFINITION)
    if cfg.colmap:
        print(COLMAP_SUCCESS_DEFINITION)
    result = run_ablation(args.out, cfg, progress=None if args.quiet else ProgressBar())
    print()
    print(main_table(result.rows, result.lpips_note).strip())
    print("\nThe paper's claim:")
    for line in result.claim:
        print(f"- {line['part']}: {verdict(line['holds'])} — {line['text']}")
    t = result.timings
    print(f"\n{result.ran} runs done now, {result.reused} reused; {result.time_s:.1f} s in this call "
          f"(generation {t['generation_s_total']:.1f} s, runs {t['runs_s_total']:.1f} s in all)")
    print(f"table: {result.table_md}\ncsv: {result.table_csv}\nplot: {result.plot}")
    return 0
