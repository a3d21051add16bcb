"""`cipher select`: choose the informative pair of frames of a video, an image folder or a dataset."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from ..core.base import atomic
from ..core.io.frames import open_source
from ..core.base.progress import ProgressBar
from ..core.selection.pairs import METHODS, SelectionConfig, select_pair

FLAGS = ("t_flow", "t_baseline", "alpha", "t_angle", "t_parallax", "t_parallax_ratio", "analysis_width", "min_inliers", "window",
         "max_candidates", "seed")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="video file, image folder, or dataset folder from cipher synth")
    parser.add_argument("--method", choices=METHODS, default="cipher")
    parser.add_argument("--features", choices=("orb", "sift"), default="orb")
    parser.add_argument("--flow", choices=("lk", "dis"), default="lk")
    parser.add_argument("--thresholds", choices=("fixed", "auto"), default="auto",
                        help="auto: derive thresholds from the video when no pair passes the fixed ones")
    docs = {f.name: f for f in dataclasses.fields(SelectionConfig)}
    for name in FLAGS:
        kind = type(docs[name].default)
        parser.add_argument("--" + name.replace("_", "-"), type=kind, default=None,
                            help=f"(default {docs[name].default})")
    parser.add_argument("--json", type=Path, help="write the selection, parameters and every candidate pair")
    parser.add_argument("--plot", type=Path, help="write a PNG of the scores over the candidate pairs")
    parser.add_argument("--export", type=Path, help="write the two chosen frames as PNG into this folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    overrides = {name: getattr(args, name) for name in FLAGS if getattr(args, name) is not None}
    cfg = SelectionConfig(method=args.method, features=args.features, flow=args.flow, thresholds=args.thresholds,
                          **overrides)
    cfg.validate()
    source = open_source(args.input)
    selection = select_pair(source, cfg, progress=None if args.quiet else ProgressBar())
    a, b = selection.pair
    times = "" if selection.times[0] is None else f" at {selection.times[0]:.2f} s and {selection.times[1]:.2f} s"
    score = "" if selection.score is None else f", score {selection.score:.3f}"
    print(f"pair: {a} {b}{times} ({selection.method}{score}; thresholds {selection.thresholds_mode})")
    if selection.thresholds_mode == "auto":
        print("no pair passed the fixed thresholds; derived from this video: "
              + ", ".join(f"{k} {v:.4g}" for k, v in selection.thresholds.items()))
    for index, why in list(selection.skipped.items())[:10]:
        print(f"skipped frame {index}: {why}")
    if len(selection.skipped) > 10:
        print(f"... {len(selection.skipped)} frames skipped in all")
    if args.json:
        atomic.write_json(args.json, selection.to_dict())
    if args.plot:
        from ..core.selection.plot import score_map
        atomic.write_png(args.plot, score_map(selection))
    if args.export:
        wanted = {a: "a", b: "b"}
        for index, rgb in source.frames():
            if index in wanted:
                atomic.write_png(args.export / f"frame_{wanted[index]}_{index:05d}.png", rgb)
            if index >= b:
                break
    return 0
