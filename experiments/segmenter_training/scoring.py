"""The segmenter's 2D scores (the package docstring): predictions, per-class IoU, recall and precision, 2D defect
instance recall, and the per-class logit offsets calibrated on the validation scenes."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...cipher_addon.core.base.labels import CLASS_NAMES, DEFECT_CLASSES, NUM_CLASSES
from .scenes import load_frames

MIN_INSTANCE_PX = 20
DEFORMATION = CLASS_NAMES.index("deformation")


def predict_logits(model, images: np.ndarray, batch: int = 4) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, classes, H, W) float32 logits."""
    import torch

    from ...cipher_addon.core.semantics.segmenter import to_input
    model.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            x, (h, w) = to_input(images[i:i + batch])
            logits, _ = model(x)
            out.append(logits[:, :, :h, :w].numpy())
    return np.concatenate(out)


def predict(model, images: np.ndarray, batch: int = 4) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, H, W) uint8 labels."""
    return predict_logits(model, images, batch).argmax(1).astype(np.uint8)


def _miou_with_offsets(logits: np.ndarray, labels: np.ndarray, offsets: np.ndarray) -> float:
    return scores_2d((logits + offsets[None, :, None, None]).argmax(1).astype(np.uint8), labels)["miou"] or 0.0


def calibrate_offsets(logits: np.ndarray, labels: np.ndarray, steps=np.arange(-3.0, 3.01, 0.25),
                      rounds: int = 3) -> tuple[np.ndarray, float, float]:
    """Per-class logit offsets that maximise the mIoU (as ``scores_2d``) of (N, C, H, W) logits against
    (N, H, W) labels: coordinate ascent, each class in turn over ``steps``, until a round changes nothing
    (at most ``rounds``). A class weight that suits the loss over-predicts rare classes for the IoU; the offsets
    undo that. -> (offsets (C,) float32, mIoU before, mIoU after)."""
    offsets = np.zeros(logits.shape[1], np.float32)
    before = best = _miou_with_offsets(logits, labels, offsets)
    for _ in range(rounds):
        changed = False
        for c in range(logits.shape[1]):
            for step in steps:
                trial = offsets.copy()
                trial[c] = step
                m = _miou_with_offsets(logits, labels, trial)
                if m > best + 1e-4:
                    best, offsets, changed = m, trial, True
        if not changed:
            break
    return offsets, before, best


def scores_2d(pred: np.ndarray, labels: np.ndarray, instances: np.ndarray | None = None) -> dict:
    """Pixel scores of predicted against true label maps (N, H, W) (the package docstring)."""
    from ...cipher_addon.core.semantics.fusion import confusion, iou_from_confusion

    cm = confusion(pred, labels)
    ious = iou_from_confusion(cm)
    present = [c for c in range(NUM_CLASSES) if cm[c].sum() > 0]
    counted = [c for c in present if c != DEFORMATION]
    out = {"per_class_iou": {CLASS_NAMES[c]: ious[c] for c in range(NUM_CLASSES)},
           "per_class_recall": {CLASS_NAMES[c]: float(cm[c, c] / cm[c].sum()) if cm[c].sum() else None
                                for c in range(NUM_CLASSES)},
           "per_class_precision": {CLASS_NAMES[c]: float(cm[c, c] / cm[:, c].sum()) if cm[:, c].sum() else None
                                   for c in range(NUM_CLASSES)},
           "present": [CLASS_NAMES[c] for c in present],
           "miou": float(np.mean([ious[c] or 0.0 for c in counted])) if counted else None,
           "miou_all": float(np.mean([ious[c] or 0.0 for c in present])) if present else None,
           "pixel_accuracy": float(np.trace(cm) / cm.sum()), "pixels": int(cm.sum()), "frames": int(len(pred)),
           "confusion": cm.tolist()}
    if instances is not None:
        found = {k: [0, 0] for k in DEFECT_CLASSES}
        for p, lab, inst in zip(pred, labels, instances):
            for i in np.unique(inst[inst > 0]):
                m = inst == i
                if m.sum() < MIN_INSTANCE_PX:
                    continue
                cls = int(np.bincount(lab[m]).argmax())
                name = CLASS_NAMES[cls]
                if name not in found:
                    continue
                found[name][1] += 1
                found[name][0] += int((p[m] == cls).mean() >= 1 / 3)
        out["instance_recall_2d"] = {k: (v[0] / v[1] if v[1] else None) for k, v in found.items()}
        out["instances_2d"] = {k: v[1] for k, v in found.items()}
    return out


def evaluate_2d(model, paths: list[Path]) -> dict:
    """Pixel scores over every frame of the datasets ``paths``, and per scene."""
    images, labels, instances, scene = load_frames(paths, with_instances=True)
    pred = predict(model, images)
    out = scores_2d(pred, labels, instances)
    out["per_scene"] = [{"scene": str(Path(p).name), "miou": scores_2d(pred[scene == s], labels[scene == s])["miou"]}
                        for s, p in enumerate(paths)]
    return out
