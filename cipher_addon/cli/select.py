"""`cipher select`: choose the informative pair of frames of a video, an image folder or a dataset."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..core.base import atomic
from ..core.io.dataset import known_intrinsics, read_dataset
from ..core.io.frames import frame_name, is_dataset, open_source
from ..core.base.progress import ProgressBar
from ..core.selection.pairs import select_pair
from .options import add_config_arguments, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="video file, image folder, or dataset folder from cipher synth")
    add_config_arguments(parser, ("selection",))
    parser.add_argument("--json", type=Path, help="write the selection, its settings (a settings file for --config) "
                                                  "and every candidate pair")
    parser.add_argument("--plot", type=Path, help="write a PNG of the scores over the candidate pairs")
    parser.add_argument("--export", type=Path, help="write the two chosen frames as PNG into this folder, named as a "
                                                    "dataset's images (frame_00012.png, so that cipher evaluate finds "
                                                    "them); from a dataset, its own images/ on the pinhole camera of "
                                                    "its transforms.json")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args).selection
    source = open_source(args.input)
    known = known_intrinsics(None, read_dataset(args.input) if is_dataset(args.input) else None, source.kind)
    selection = select_pair(source, cfg, None if args.quiet else ProgressBar(), known)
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
        atomic.write_json(args.json, selection.to_json())
    if args.plot:
        from ..core.selection.plot import score_map
        atomic.write_png(args.plot, score_map(selection))
    if args.export:
        frames = open_source(args.input, prefer_images=True).read((a, b))
        for index in (a, b):
            atomic.write_png(args.export / frame_name(index), frames[index])
        print(f"wrote {args.export / frame_name(a)} and {frame_name(b)}")
    return 0
