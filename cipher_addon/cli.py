"""The `cipher` command line: one sub-command per job."""
from __future__ import annotations

import argparse
import sys

from .core.errors import CipherError


def _synth(args) -> int:
    from ..synth.cli import run
    return run(args)


def _select(args) -> int:
    from .select_cli import run
    return run(args)


def _reconstruct(args) -> int:
    from .reconstruct_cli import run
    return run(args)


def _run(args) -> int:
    from .run_cli import run
    return run(args)


def _evaluate(args) -> int:
    from .run_cli import evaluate
    return evaluate(args)


def _demo(args) -> int:
    from ..synth.demo import run
    return run(args)


def _ablation(args) -> int:
    from .ablation_cli import run
    return run(args)


def _train_segmenter(args) -> int:
    from .segment_cli import run
    return run(args)


def _segment(args) -> int:
    from .segment_cli import run_segment
    return run_segment(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cipher", description="CIPHER culvert inspection tools")
    sub = parser.add_subparsers(dest="command", required=True)
    from ..synth.cli import add_arguments
    p = sub.add_parser("synth", help="generate a synthetic culvert dataset with exact ground truth")
    add_arguments(p)
    p.set_defaults(func=_synth)
    from .select_cli import add_arguments as select_arguments
    p = sub.add_parser("select", help="choose the informative pair of frames of an inspection video")
    select_arguments(p)
    p.set_defaults(func=_select)
    from .reconstruct_cli import add_arguments as reconstruct_arguments
    p = sub.add_parser("reconstruct", help="two frames -> 3D Gaussians, cameras and depth maps")
    reconstruct_arguments(p)
    p.set_defaults(func=_reconstruct)
    from .run_cli import add_evaluate_arguments, add_run_arguments
    p = sub.add_parser("evaluate", help="measure a reconstruction against a generated dataset's ground truth")
    add_evaluate_arguments(p)
    p.set_defaults(func=_evaluate)
    p = sub.add_parser("run", help="the whole job: select, reconstruct, evaluate, report.html")
    add_run_arguments(p)
    p.set_defaults(func=_run)
    p = sub.add_parser("demo", help="the built-in default job: a small culvert dataset and its contact sheet")
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_demo)
    from .ablation_cli import add_arguments as ablation_arguments
    p = sub.add_parser("ablation", help="pair selection strategies vs each other and COLMAP (paper Table 2)")
    ablation_arguments(p)
    p.set_defaults(func=_ablation)
    from .segment_cli import add_arguments as train_segmenter_arguments, add_segment_arguments
    p = sub.add_parser("train-segmenter", help="train the frame segmenter on generated culverts; its model card")
    train_segmenter_arguments(p)
    p.set_defaults(func=_train_segmenter)
    p = sub.add_parser("segment", help="label overlays of a folder of frames (the shipped segmenter or yours)")
    add_segment_arguments(p)
    p.set_defaults(func=_segment)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CipherError as e:
        print(f"cipher {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ncipher {args.command}: interrupted; run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
