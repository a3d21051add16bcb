"""`cipher train-segmenter` (train the segmenter on generated culverts and write its model card) and
`cipher segment` (label overlays of a folder of frames, with a page saying what they are and are not)."""
from __future__ import annotations

import argparse
import base64
import dataclasses
import html
from pathlib import Path

import numpy as np

from ..core.base.fields import field_docs, field_types
from ..core.base.progress import ProgressBar
from .options import METAVARS

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


FLAGS = {"heldout_scenes": "--heldout", "cycles_scenes": "--cycles", "val_scenes": "--val"}
"""`cipher train-segmenter`'s flags that are not the field's name (``--`` and dashes)."""


def _train_flags() -> dict[str, str]:
    """{TrainConfig field: its flag} (``quick`` has a flag of its own)."""
    from ...experiments.segmenter_training.config import TrainConfig

    return {f.name: FLAGS.get(f.name, "--" + f.name.replace("_", "-"))
            for f in dataclasses.fields(TrainConfig) if f.name != "quick"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`cipher train-segmenter`: a flag for each ``TrainConfig`` field, its docstring its help."""
    from ...experiments.segmenter_training.config import QUICK, TrainConfig

    parser.add_argument("--out", type=Path, required=True,
                        help="output folder: segmenter.pt, model_card.md, training.json, checkpoint.pt, data/ (the "
                             "generated scenes); the same command resumes in it")
    docs, types, d = field_docs(TrainConfig), field_types(TrainConfig), TrainConfig()
    group = parser.add_argument_group("training settings")
    for name, flag in _train_flags().items():
        quick = f"; {QUICK[name]} with --quick" if name in QUICK else ""
        group.add_argument(flag, dest=f"train.{name}", type=types[name], default=None,
                           metavar=METAVARS.get(types[name], "TEXT"),
                           help=f"{docs[name]} (default {getattr(d, name)}{quick})".replace("%", "%%"))
    parser.add_argument("--quick", action="store_true",
                        help=f"a smoke test: {QUICK['scenes']} scenes x {QUICK['frames']} frames at "
                             f"{QUICK['resolution']}, {QUICK['epochs']} epochs, one held-out scene")
    parser.add_argument("--overwrite", action="store_true", help="start again when the checkpoint's settings differ")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ...experiments.segmenter_training.config import TrainConfig, quick_config
    from ...experiments.segmenter_training.training import train

    given = {name: getattr(args, f"train.{name}") for name in _train_flags()
             if getattr(args, f"train.{name}") is not None}
    cfg = quick_config(**given) if args.quick else TrainConfig(**given)
    result = train(args.out, cfg, progress=None if args.quiet else ProgressBar(), overwrite=args.overwrite)
    m = result.metrics["metrics"]
    for key, title in (("heldout_workbench", "held-out (Workbench)"), ("heldout_cycles", "held-out (Cycles)")):
        s = m.get(key)
        if s:
            print(f"{title}: mIoU {s['miou']:.3f} (all classes {s['miou_all']:.3f}); " + ", ".join(
                f"{k} {v:.2f}" for k, v in s["per_class_iou"].items() if v is not None and k in s["present"]))
    d3 = m.get("defects_3d")
    if d3:
        print("3D defects: " + ", ".join(
            f"{k} P {v['precision'] if v['precision'] is not None else float('nan'):.2f} "
            f"R {v['recall'] if v['recall'] is not None else float('nan'):.2f}" for k, v in d3["per_type"].items()))
    if result.metrics.get("stopped_early"):
        print(f"note: training {result.metrics['stopped_early']}")
    print(f"weights: {result.weights}\nmodel card: {result.card}")
    return 0


# ------------------------------------------------------------------------------------------------- segment
def add_segment_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", type=Path, help="folder of frames (PNG or JPEG)")
    parser.add_argument("--out", type=Path, required=True, help="output folder: overlays/, labels/, index.html")
    parser.add_argument("--weights", type=Path, help="segmenter weights (default: the shipped assets/segmenter.pt)")
    parser.add_argument("--segmenter", help='your own segmenter instead: "command {image} {out}" writing {out} as '
                                            "an .npy (H, W, 9) float32 probability map")
    parser.add_argument("--attribution", help="source and licence of the frames, shown on the page (default: from "
                                              "a LICENSE next to them or the README.md above them)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _attribution(folder: Path) -> str:
    """What the folder's own LICENSE and its parent's README.md say about it (escaped HTML), or ''."""
    parts = []
    readme = folder.parent / "README.md"
    if readme.is_file():
        rows = [ln for ln in readme.read_text(errors="replace").splitlines() if f"`{folder.name}/`" in ln]
        for row in rows:
            cells = [c.strip() for c in row.strip().strip("|").split("|")]
            parts.append("<p>" + " &mdash; ".join(html.escape(c) for c in cells if c) + "</p>")
    for name in ("LICENSE", "LICENSE.md", "LICENSE.txt"):
        lic = folder / name
        if lic.is_file():
            parts.append(f"<details><summary>{html.escape(name)}</summary><pre>"
                         f"{html.escape(lic.read_text(errors='replace'))}</pre></details>")
    return "".join(parts)


def _png_uri(image: np.ndarray) -> str:
    import cv2

    ok, enc = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    return "data:image/png;base64," + base64.b64encode(enc.tobytes()).decode()


def run_segment(args: argparse.Namespace) -> int:
    import cv2

    from ..core.base import atomic
    from ..core.base.errors import InputError
    from ..core.base.progress import notify
    from ..core.base.labels import CLASS_NAMES
    from ..core.semantics.segmenter import (PALETTE, WEIGHTS_PATH, labels_from_probs, load_segmenter,
        overlay, segment, segment_with_command)

    folder = args.images
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder of images")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not paths:
        raise InputError(f"{folder} holds no PNG or JPEG images")
    model = None if args.segmenter else load_segmenter(args.weights)
    source = f"command <code>{html.escape(args.segmenter)}</code>" if args.segmenter else \
        f"weights <code>{html.escape(str(args.weights or WEIGHTS_PATH))}</code>"
    progress = None if args.quiet else ProgressBar()
    rows = []
    for k, path in enumerate(paths):
        notify(progress, "segment", k, len(paths))
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"cannot read image {path}")
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        probs = segment_with_command(args.segmenter, path) if args.segmenter else segment(model, rgb)[0]
        labels = labels_from_probs(probs)
        atomic.write_png(args.out / "labels" / f"{path.stem}.png", labels)
        picture = np.hstack([rgb, overlay(rgb, labels)])
        atomic.write_png(args.out / "overlays" / f"{path.stem}.png", picture)
        share = np.bincount(labels.ravel(), minlength=len(CLASS_NAMES)) / labels.size
        rows.append((path.name, picture, share, float(probs.max(-1).mean())))
    notify(progress, "segment", len(paths), len(paths))

    legend = " ".join(f'<span style="background:rgb{tuple(int(v) for v in PALETTE[i])};padding:0 .6em">&nbsp;</span> '
                      f"{html.escape(n)}" for i, n in enumerate(CLASS_NAMES) if n != "wall") + \
        " (wall: uncoloured)"
    body = [f"<h1>Segmentation of {html.escape(str(folder))}</h1>",
            "<p class=warn><b>Unverified on these frames.</b> The shipped segmenter was trained on generated "
            "culverts only; on 8 real sewer stills with marked joints and obstacles it finds 0 of 7 joints and 0 of "
            "14 obstacles (its model card, assets/segmenter.md), and a segmenter of your own is not measured here "
            "either. These frames have no ground-truth labels: nothing on this page measures how right or wrong "
            "it is on them. It shows what the network does, for a person to judge.</p>",
            f"<p>{len(paths)} frames; {source}. Left: the frame; right: the most likely class of each pixel. "
            f"Mean top probability is the network's own confidence, not an accuracy.</p><p>{legend}</p>"]
    attribution = html.escape(args.attribution) if args.attribution else _attribution(folder)
    if attribution:
        body.append(f"<h2>Source of the frames</h2>{attribution}")
    for name, picture, share, conf in rows:
        top = ", ".join(f"{CLASS_NAMES[i]} {share[i]:.1%}" for i in np.argsort(-share) if share[i] >= 0.005)
        body.append(f"<h3>{html.escape(name)}</h3><img src=\"{_png_uri(picture)}\" alt=\"{html.escape(name)}\">"
                    f"<p class=note>{html.escape(top)}; mean top probability {conf:.2f}</p>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}img{max-width:100%;"
             "image-rendering:pixelated}.note{color:#666}.warn{background:#fff3cd;padding:.6em}pre{white-space:"
             "pre-wrap;font-size:85%}")
    page = f"<!doctype html><html><head><meta charset=utf-8><title>CIPHER segment</title><style>{style}</style>" \
           f"</head><body>{''.join(body)}</body></html>\n"
    index = atomic.write_bytes(args.out / "index.html", page.encode())
    print(f"{len(paths)} frames segmented; page: {index}")
    return 0
