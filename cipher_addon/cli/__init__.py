"""The `cipher` command line: one sub-command per job."""
from __future__ import annotations

import argparse
import importlib
import sys

from ..core.base.errors import run_cli_command


COMMANDS = (
    # name, help, module (relative to this package), its argument function, its run function
    ("synth", "generate a synthetic culvert dataset with exact ground truth", "...synth.cli", "add_arguments", "run"),
    ("select", "choose the informative pair of frames of an inspection video", ".select", "add_arguments", "run"),
    ("reconstruct", "two frames -> 3D Gaussians, cameras and depth maps", ".reconstruct", "add_arguments", "run"),
    ("evaluate", "measure a reconstruction against a generated dataset's ground truth", ".run",
     "add_evaluate_arguments", "evaluate"),
    ("run", "the whole job: select, reconstruct, evaluate, report.html", ".run", "add_run_arguments", "run"),
    ("map", "the whole culvert: a chain of informative pairs joined into one map", ".map", "add_arguments", "run"),
    ("demo", "the built-in default job on a small generated culvert", "...synth.demo", "add_arguments", "run"),
    ("ablation", "pair selection strategies vs each other and COLMAP (paper Table 2)", ".ablation",
     "add_arguments", "run"),
    ("train-segmenter", "train the frame segmenter on generated culverts; its model card", ".segment",
     "add_arguments", "run"),
    ("segment", "label overlays of a folder of frames (the shipped segmenter or yours)", ".segment",
     "add_segment_arguments", "run_segment"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cipher", description="CIPHER culvert inspection tools")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text, module, add_arguments, run in COMMANDS:
        mod = importlib.import_module(module, __package__)             # torch and bpy load only when run
        p = sub.add_parser(name, help=text)
        getattr(mod, add_arguments)(p)
        p.set_defaults(func=getattr(mod, run))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli_command(f"cipher {args.command}", lambda: args.func(args))

if __name__ == "__main__":
    sys.exit(main())
