"""The semantic step of ``cipher run`` (``run.job.run`` with ``RunConfig.semantics``): segment the two chosen
frames, and after the reconstruction fuse the probabilities into the Gaussians, list the defects and score them.

Writes into the run folder:
- ``semantics/labels_a.png``, ``semantics/labels_b.png``: the frames with their most likely class overlaid;
- ``defects.json`` (``semantics.defect_file.write_defects``): the defect list, metric when the run has ground truth (the
  scale of the alignment to the true cameras), else in baselines;
- ``defects/defect_NN.png``: a crop of the frame that holds most of each defect, its box drawn.
Its result (``SemanticsResult``, part of the run's metrics): the defect list, how the frames were segmented and,
with ground truth, the defects' precision and recall, the 3D label accuracy and the frames' mIoU; when the
segmenter cannot run, why.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..base import atomic
from ..base.labels import CLASS_NAMES, NUM_CLASSES
from ..io.dataset import DatasetFolder, read_dataset
from ..semantics.segmenter import SegmentationError

MIN_VISIBLE_PX = 20
"""A true defect counts as visible in the pair when it covers at least this many pixels of either frame."""


@dataclass
class FrameSemantics:
    """Both frames' probabilities ((H, W, 9) each) and features ((H, W, F) or None each), or why there are none."""
    probs: list = field(default_factory=list)
    features: list = field(default_factory=list)
    source: str = ""
    reason: str | None = None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.reason is None

    def gaussian_features(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Per frame (H, W, 9 + F): the probabilities then the features, for ``reconstruct(features=...)``."""
        if not self.ok:
            return None
        return tuple(np.concatenate([p] + ([f] if f is not None else []), -1).astype(np.float32)
                     for p, f in zip(self.probs, self.features))


def segment_frames(rgb: list[np.ndarray], command: str | None, paths: list[Path],
                   weights: str | Path | None = None) -> FrameSemantics:
    """Segment the two frames (RGB arrays, also on disk at ``paths`` for an external ``command``)."""
    clock = time.perf_counter()
    try:
        if command:
            from ..semantics.segmenter import segment_with_command
            probs = [segment_with_command(command, p) for p in paths]
            result = FrameSemantics(probs, [None, None], f"command: {command}")
        else:
            from ..semantics.segmenter import load_segmenter, segment_all, source_name
            out = segment_all(load_segmenter(weights), rgb)
            result = FrameSemantics([o[0] for o in out], [o[1] for o in out], source_name(weights))
    except SegmentationError as e:
        if command:
            raise                                                          # the user's own segmenter: say so
        result = FrameSemantics(reason=str(e))
    result.seconds = time.perf_counter() - clock
    return result


def defect_crop(rgb: np.ndarray, uv: np.ndarray, pad: int = 6, min_size: int = 40, zoom: int = 3) -> np.ndarray:
    """The part of ``rgb`` around the (N, 2) pixels, with their box drawn, enlarged ``zoom`` times."""
    import cv2

    h, w = rgb.shape[:2]
    u0, v0 = np.floor(uv.min(0)).astype(int)
    u1, v1 = np.ceil(uv.max(0)).astype(int)
    cu, cv_ = (u0 + u1) // 2, (v0 + v1) // 2
    half_u = max((u1 - u0) // 2 + pad, min_size // 2)
    half_v = max((v1 - v0) // 2 + pad, min_size // 2)
    x0, x1 = max(cu - half_u, 0), min(cu + half_u, w)
    y0, y1 = max(cv_ - half_v, 0), min(cv_ + half_v, h)
    crop = np.ascontiguousarray(rgb[y0:y1, x0:x1])
    crop = cv2.resize(crop, (crop.shape[1] * zoom, crop.shape[0] * zoom), interpolation=cv2.INTER_NEAREST)
    cv2.rectangle(crop, (int((u0 - x0) * zoom), int((v0 - y0) * zoom)),
                  (int((u1 - x0 + 1) * zoom), int((v1 - y0 + 1) * zoom)), (255, 255, 0), 1)
    return crop


def truth_labels(data: DatasetFolder, frames: tuple[int, int], shape: tuple[int, int]):
    """(labels, instances) of the dataset's frames a and b at (H, W) ``shape`` (the reconstruction's working size;
    nearest), or None where missing."""
    import cv2

    files = data.frames
    out = []
    for kind in ("mask", "instances"):
        maps = []
        for i in frames:
            path = getattr(files[i], kind)
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path is not None and path.is_file() else None
            if image is not None and image.shape[:2] != tuple(shape):
                image = cv2.resize(image, tuple(shape)[::-1], interpolation=cv2.INTER_NEAREST)
            maps.append(image)
        out.append(maps)
    return out


@dataclass
class SemanticsResult:
    """What the semantic step of a run found and measured (``to_json``: its part of ``metrics.json``)."""
    source: str | None = None
    """what segmented the frames (None: nothing could, see ``unavailable``)"""
    unavailable: str | None = None
    """why there are no semantics"""
    defects: list[dict] = field(default_factory=list)
    """the defect list (``semantics.fusion.defects``' records, with ``crop`` paths relative to the run folder and,
    with ground truth, ``matches_truth``)"""
    miou_2d: float | None = None
    """mean IoU of the frames' labels over the classes present in their truth, except deformation"""
    iou_2d_per_class: dict[str, float | None] | None = None
    defect_precision: float | None = None
    defect_recall: float | None = None
    defect_scores: dict | None = None
    """per type, the tolerances and what recall counts (``semantics.fusion.defect_scores``)"""
    label_accuracy_3d: float | None = None
    """the Gaussians' labels against the nearest true surface labels (``semantics.fusion.label_accuracy``)"""

    def to_json(self) -> dict:
        if self.source is None:
            return {"unavailable": {"semantics": self.unavailable}}
        out = {"semantics": self.source, "defects": self.defects}
        if self.iou_2d_per_class is not None:
            out.update(miou_2d=self.miou_2d, iou_2d_per_class=self.iou_2d_per_class,
                       miou_2d_classes="classes present in the two frames' truth, except deformation")
        if self.defect_scores is not None:
            out.update(defect_precision=self.defect_precision, defect_recall=self.defect_recall,
                       defect_scores=self.defect_scores)
        if self.label_accuracy_3d is not None:
            out["label_accuracy_3d"] = self.label_accuracy_3d
        return out


def add_semantics(sem: FrameSemantics, rec, rgb: list[np.ndarray], out: Path, dataset: Path | None, evaluation,
                  pair: tuple[int, int]) -> SemanticsResult:
    """Fuse, list and (with ground truth: ``evaluation``) score the defects of a run's reconstruction ``rec`` of
    the frames ``pair``; writes the files of the module docstring."""
    from ..semantics.segmenter import labels_from_probs, overlay
    from ..semantics.defect_file import DEFECTS_JSON, write_defects
    from ..semantics.fusion import (confusion, defect_scores, defects, fuse_views, iou_from_confusion,
                                    label_accuracy)

    if not sem.ok:
        return SemanticsResult(unavailable=sem.reason)
    result = SemanticsResult(sem.source)
    labels2d = [labels_from_probs(p) for p in sem.probs]
    for tag, im, lab in zip("ab", rgb, labels2d):
        atomic.write_png(out / "semantics" / f"labels_{tag}.png", overlay(im, lab))
    fused = fuse_views(rec, sem.probs[0], sem.probs[1])
    origins = rec.origins
    conf = rec.confidence[origins[0], origins[1][:, 1], origins[1][:, 0]] if origins is not None else None
    scale = evaluation.sim3.scale if evaluation is not None else None
    found = defects(rec.gaussians, fused, rec.info, rec.c2w_gl[0], scale=scale, origins=origins, confidence=conf)
    for k, d in enumerate(found):
        members = d["members"]
        if origins is not None:
            views = origins[0][members]
            v = int(np.bincount(views, minlength=2).argmax())
            uv = origins[1][members][views == v].astype(float)
        else:
            from ..base.conventions import project
            v = 0
            uv, z = project(rec.gaussians.means[members], rec.K, rec.c2w_gl[0])
            uv = uv[(z > 0) & np.isfinite(uv).all(1)]
        if len(uv):
            name = f"defects/defect_{k:02d}.png"
            atomic.write_png(out / name, defect_crop(rgb[v], uv))
            d["crop"], d["crop_frame"] = name, "ab"[v]
    meta = {"units": "m" if scale else "baseline",
            "scale_source": "alignment to the dataset's true cameras" if scale else None,
            "scale_m_per_unit": scale, "segmenter": sem.source, "frames": list(pair)}
    write_defects(out / DEFECTS_JSON, found, meta)
    result.defects = [{k: v for k, v in d.items() if k != "members"} for d in found]

    if evaluation is None or dataset is None:
        return result
    data = evaluation.dataset if evaluation.dataset is not None else read_dataset(dataset)
    masks, instances = truth_labels(data, tuple(evaluation.frames), labels2d[0].shape)
    if all(m is not None for m in masks):
        cm = sum(confusion(p, t) for p, t in zip(labels2d, masks))
        ious = iou_from_confusion(cm)
        present = [c for c in range(NUM_CLASSES) if cm[c].sum() > 0 and CLASS_NAMES[c] != "deformation"]
        result.miou_2d = float(np.mean([ious[c] or 0.0 for c in present])) if present else None
        result.iou_2d_per_class = {CLASS_NAMES[c]: ious[c] for c in range(NUM_CLASSES) if cm[c].sum() > 0}
    if data.scene:
        scene = data.scene
        visible = None
        if all(m is not None for m in instances):
            ids, counts = np.unique(np.concatenate([m.ravel() for m in instances]), return_counts=True)
            visible = {int(i) for i, c in zip(ids, counts) if i > 0 and c >= MIN_VISIBLE_PX}
        scores = defect_scores(found, scene, evaluation.sim3, visible_instances=visible)
        result.defect_precision, result.defect_recall = scores["precision"], scores["recall"]
        result.defect_scores = {**scores["per_type"], "tolerances": scores["tolerances"],
                                "recall_counts": f"true defects with at least {MIN_VISIBLE_PX} pixels in either frame"}
        matched = {m["found"] for m in scores["matches"]}
        for k, d in enumerate(result.defects):
            d["matches_truth"] = k in matched
    if evaluation.point_labels is not None and len(rec.gaussians):
        result.label_accuracy_3d = label_accuracy(fused.argmax(1), evaluation.point_labels)
    return result
