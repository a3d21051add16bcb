"""The segmenter on real footage: the share of labelled boxes it finds on real sewer stills.

Data (read, never copied): ``../shared/data/real/sewer_stills/`` (``REAL_STILLS``), 8 CCTV stills (352x288 PNG)
with YOLO boxes in ``labels/<stem>.txt``: one box a line, ``class cx cy w h`` in fractions of the image's width and
height; class 0 a joint (the box holds the whole ring), 1 an obstacle (rocks, lumps on the invert).

Score: each still is segmented at its own size, as ``cipher segment`` would. A box counts as found when at least
``MIN_SHARE`` of its pixels carry a matching class (``MATCHING``: a joint box needs joint pixels; an obstacle box
pole or debris pixels); per box class, the share of boxes found. These stills are a test set: nothing in the
training is chosen on them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...cipher_addon.core.base.errors import InputError
from ...cipher_addon.core.base.labels import CLASS_NAMES

REAL_STILLS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "sewer_stills"
"""The real stills with boxes (outside the repository)."""
BOX_CLASSES = ("joint", "obstacle")
"""The YOLO class ids of the labels, in order."""
MATCHING = {"joint": ("joint",), "obstacle": ("pole", "debris")}
"""The segmenter's classes that count for each box class."""
MIN_SHARE = 0.05
"""A box is found when at least this share of its pixels carry a matching class."""


@dataclass(frozen=True)
class Box:
    kind: str
    """one of ``BOX_CLASSES``"""
    x0: int
    y0: int
    x1: int
    y1: int
    """pixel bounds, x1 and y1 exclusive, clipped to the image"""


def read_boxes(path: str | Path, width: int, height: int) -> list[Box]:
    """A YOLO label file -> its boxes in pixels of a ``width`` x ``height`` image (each at least one pixel)."""
    boxes = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            cls, cx, cy, bw, bh = line.split()
            k = int(cls)
            cx, cy, bw, bh = float(cx) * width, float(cy) * height, float(bw) * width, float(bh) * height
        except ValueError:
            raise InputError(f"{path}:{n}: a YOLO box is 'class cx cy w h', got {line!r}") from None
        if not 0 <= k < len(BOX_CLASSES):
            raise InputError(f"{path}:{n}: box class {k} is not one of 0..{len(BOX_CLASSES) - 1}")
        x0, x1 = max(0, int(round(cx - bw / 2))), min(width, int(round(cx + bw / 2)))
        y0, y1 = max(0, int(round(cy - bh / 2))), min(height, int(round(cy + bh / 2)))
        boxes.append(Box(BOX_CLASSES[k], x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)))
    return boxes


def box_share(labels: np.ndarray, box: Box) -> float:
    """The share of ``box``'s pixels whose label in (H, W) ``labels`` is one of the box class's matching classes."""
    ids = [CLASS_NAMES.index(c) for c in MATCHING[box.kind]]
    return float(np.isin(labels[box.y0:box.y1, box.x0:box.x1], ids).mean())


def score_boxes(label_maps: list[np.ndarray], boxes: list[list[Box]]) -> dict:
    """Label maps (H, W) uint8 and each one's boxes -> per box class {"found", "boxes", "share" (None without
    boxes)} and "per_box": [{"image", "kind", "share", "found"}] (image = index in the lists)."""
    out: dict = {k: {"found": 0, "boxes": 0, "share": None} for k in BOX_CLASSES}
    out["per_box"] = []
    for i, (labels, image_boxes) in enumerate(zip(label_maps, boxes)):
        for b in image_boxes:
            share = box_share(labels, b)
            found = share >= MIN_SHARE
            out[b.kind]["boxes"] += 1
            out[b.kind]["found"] += int(found)
            out["per_box"].append({"image": i, "kind": b.kind, "share": share, "found": found})
    for k in BOX_CLASSES:
        if out[k]["boxes"]:
            out[k]["share"] = out[k]["found"] / out[k]["boxes"]
    return out


def load_stills(folder: str | Path = REAL_STILLS) -> tuple[list[str], list[np.ndarray], list[list[Box]]]:
    """The stills of ``folder`` that have a label file -> (names, (H, W, 3) uint8 RGB images, boxes)."""
    import cv2

    folder = Path(folder)
    names, images, boxes = [], [], []
    for png in sorted(folder.glob("*.png")):
        label = folder / "labels" / f"{png.stem}.txt"
        if not label.is_file():
            continue
        bgr = cv2.imread(str(png), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"cannot read the image {png}")
        names.append(png.name)
        images.append(np.ascontiguousarray(bgr[..., ::-1]))
        boxes.append(read_boxes(label, bgr.shape[1], bgr.shape[0]))
    if not names:
        raise InputError(f"no labelled stills in {folder} (PNG images with labels/<name>.txt)")
    return names, images, boxes


def evaluate_real_boxes(model, folder: str | Path = REAL_STILLS) -> dict:
    """The segmenter ``model`` on the labelled stills of ``folder`` -> ``score_boxes``'s dict, with "images"
    (names) and, per image, the share of pixels of each class ("class_shares")."""
    from .scoring import predict

    names, images, boxes = load_stills(folder)
    maps = [predict(model, im[None])[0] for im in images]
    out = score_boxes(maps, boxes)
    out["images"] = names
    out["class_shares"] = [{c: float((m == i).mean()) for i, c in enumerate(CLASS_NAMES)} for m in maps]
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m cipher.experiments.segmenter_training.real_boxes [WEIGHTS] [--stills FOLDER]``: print the
    share of boxes found per class, and each box's share of matching pixels."""
    import argparse

    from ...cipher_addon.core.semantics.segmenter import load_segmenter

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("weights", nargs="?", default=None, help="segmenter weights (default: the shipped ones)")
    p.add_argument("--stills", default=str(REAL_STILLS), help="folder of PNG stills with labels/<name>.txt")
    args = p.parse_args(argv)
    r = evaluate_real_boxes(load_segmenter(args.weights), args.stills)
    for k in BOX_CLASSES:
        print(f"{k}: {r[k]['found']} of {r[k]['boxes']} boxes found (>= {MIN_SHARE:.0%} of their pixels "
              f"{' or '.join(MATCHING[k])})")
    for b in r["per_box"]:
        print(f"  {r['images'][b['image']]} {b['kind']}: {b['share']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
