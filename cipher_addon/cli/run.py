"""`cipher run` (the whole job) and `cipher evaluate` (a reconstruction against a dataset's truth)."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..core.base import atomic
from ..core.base.progress import ProgressBar
from .options import add_config_arguments, config_from_args


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="video file, image folder, or dataset folder from cipher synth")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    add_config_arguments(parser, ("selection", "reconstruction", "dense", "run"))
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ..core.run.job import run as run_pipeline

    cfg = config_from_args(args)
    result = run_pipeline(args.input, args.out, cfg, overwrite=args.overwrite,
                          progress=None if args.quiet else ProgressBar())
    m = result.metrics
    print(f"pair {result.pair[0]} {result.pair[1]}; {m.gaussians} Gaussians")
    for t in m.tried_first:
        print(f"tried first: frames {t['pair'][0]} and {t['pair'][1]}: {t['reason']}")
    _print_headline(m.headline())
    for warning in m.warnings:
        print(f"warning: {warning}")
    _print_not_measured(m.not_measured())
    print(f"report: {result.report}")
    return 0


def add_evaluate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True, help="dataset folder from cipher synth")
    parser.add_argument("--recon", type=Path, required=True, help="reconstruction folder (cipher reconstruct)")
    parser.add_argument("--json", type=Path, help="where to write the metrics (default RECON/metrics.json)")
    parser.add_argument("--threshold", type=float, default=0.02, help="F-score distance, metres")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def evaluate(args: argparse.Namespace) -> int:
    from ..core.evaluation.evaluate import error_image, evaluate as evaluate_recon, headline

    result = evaluate_recon(args.dataset, args.recon, threshold=args.threshold,
                            progress=None if args.quiet else ProgressBar())
    for index, render, truth in result.views:
        atomic.write_png(args.recon / "evaluation" / f"view_{index:05d}.png", error_image(render, truth))
    target = args.json or args.recon / "metrics.json"
    atomic.write_json(target, result.metrics)
    _print_headline(headline(result.metrics))
    _print_not_measured(result.unavailable)
    print(f"metrics: {target}")
    return 0


def _print_headline(numbers: list[tuple[str, float]]) -> None:
    if numbers:
        print(", ".join(f"{k} {v:.4g}" for k, v in numbers))


def _print_not_measured(unavailable: dict[str, str]) -> None:
    for what, why in unavailable.items():
        print(f"not measured: {what}: {why}")
