"""`cipher demo` / `make demo`: the main job on a built-in default: a small culvert dataset, a contact sheet of
what it holds, then `cipher run` on it (pair selection, reconstruction, evaluation, report.html)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..cipher_addon.core.base import atomic
from ..cipher_addon.core.base.labels import CLASS_NAMES
from ..cipher_addon.core.base.progress import ProgressBar
from ..cipher_addon.core.semantics.colours import LABEL_COLOURS
from .config import SceneConfig, with_overrides


DEMO = dict(frames=24, resolution="256x144", seed=7)
"""The built-in default: a few seconds of dolly video of a small circular culvert."""


def contact_sheet(dataset: Path, out: Path, columns: int = 4) -> Path:
    """PNG grid: for ``columns`` evenly spaced frames, the image, its depth and its labels (one row each)."""
    import json

    frames = json.loads((dataset / "transforms.json").read_text())["frames"]
    picks = np.linspace(0, len(frames) - 1, min(columns, len(frames))).round().astype(int)
    rows = [[], [], []]
    for k in picks:
        f = frames[k]
        rgb = cv2.imread(str(dataset / f["file_path"]))[..., ::-1]
        depth = np.load(dataset / f["depth_file_path"])
        labels = cv2.imread(str(dataset / f["mask_path"]), cv2.IMREAD_UNCHANGED)
        valid = depth > 0
        inv = np.where(valid, 1 / np.maximum(depth, 1e-6), 0)
        scale = np.percentile(inv[valid], 99) if valid.any() else 1.0
        depth_vis = cv2.applyColorMap((np.clip(inv / scale, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        depth_vis = np.where(valid[..., None], depth_vis[..., ::-1], 0)
        rows[0].append(rgb), rows[1].append(depth_vis), rows[2].append(LABEL_COLOURS[labels])
    sheet = np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)
    legend = np.zeros((22, sheet.shape[1], 3), np.uint8)
    x = 4
    for i, name in enumerate(CLASS_NAMES):
        cv2.rectangle(legend, (x, 5), (x + 12, 17), LABEL_COLOURS[i].tolist(), -1)
        cv2.putText(legend, name, (x + 15, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
        x += 15 + 7 * len(name) + 10
    atomic.write_png(out, np.concatenate([sheet, legend], axis=0))
    return out


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder")
    parser.add_argument("--overwrite", action="store_true")


def run(args) -> int:
    from .dataset import generate

    out = Path(args.out)
    ds = generate(with_overrides(SceneConfig(), DEMO), out / "dataset", overwrite=args.overwrite,
                  progress=ProgressBar())
    sheet = contact_sheet(ds.path, out / "contact_sheet.png")
    print(f"dataset: {ds.path}\ncontact sheet: {sheet}")
    from ..cipher_addon.core.run.job import run as run_pipeline
    result = run_pipeline(ds.path, out / "run", overwrite=True, progress=ProgressBar())
    print(f"pair {result.pair[0]} {result.pair[1]}: "
          + ", ".join(f"{k} {v:.4g}" for k, v in result.metrics.headline()))
    print(f"report: {result.report}")
    return 0
