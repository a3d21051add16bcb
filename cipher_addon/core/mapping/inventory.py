"""One defect list for the whole map (``defects.json``): every chosen frame segmented once, each pair's defects
found as in ``cipher run`` (``semantics.fusion.defects`` on its Gaussians), carried into the map, and those that
two pairs see merged: same type, overlapping along the axis and around the wall within ``MapConfig.merge_gap``.
Each defect is then placed on the map's axis (``wall.CulvertAxis``): distance from the start, clock position,
extents, in the map's unit. On a generated dataset they are scored against ``scene.json`` by the run's own
matching (``semantics.fusion.defect_scores``)."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base import atomic
from ..base.conventions import clock_hours
from ..geometry.align import Sim3
from ..io.dataset import DatasetFolder
from ..run.semantic_step import MIN_VISIBLE_PX, defect_crop, truth_labels
from ..semantics.defect_file import DEFECTS_JSON, write_defects
from ..semantics.fusion import defect_scores, defects, fuse_views
from ..semantics.segmenter import SegmentationError, load_segmenter, segment_all, source_name
from .components import components
from .fuse import confidence
from .wall import CulvertAxis

CONVENTIONS = ("distance along the map's axis (one straight line through the pairs' pipe axes) from the first "
               "camera's foot on it to the defect's centroid; clock position looking along the direction of travel, "
               "12 = the first camera's up, 3 = its right; extents are 2nd-98th percentile spans of the defect's "
               "Gaussians (merged over the pairs that see it); centroid in the map's world")


@dataclass
class PairDefect:
    """One pair's defect in the map: its row of ``fusion.defects``, the pair's index, its Gaussians' means (N, 3)
    in the map, and the chosen frame and (M, 2) pixels its crop comes from."""
    row: dict
    pair: int
    points: np.ndarray
    frame: int
    pixels: np.ndarray


def segment_chosen(images: dict[int, np.ndarray], weights: str | None):
    """Each chosen frame segmented once, by one segmenter loaded once -> ({frame: (H, W, 9) probabilities}, what
    segmented them, seconds) or (None, why not, seconds); two frames at a time (a frame's features, which the map
    does not keep, are dropped with its batch)."""
    clock, frames, probs = time.perf_counter(), sorted(images), {}
    try:
        model = load_segmenter(weights)
        for k in range(0, len(frames), 2):
            batch = frames[k:k + 2]
            probs.update(zip(batch, (p for p, _ in segment_all(model, [images[f] for f in batch]))))
    except SegmentationError as e:
        return None, str(e), time.perf_counter() - clock
    return probs, source_name(weights), time.perf_counter() - clock


def pair_defects(k: int, pair, probs: dict[int, np.ndarray], to_map: Sim3) -> list[PairDefect]:
    """The defects of chain pair ``k`` (``chain.ChainPair``) from its frames' probabilities, in the map."""
    rec = pair.rec
    fused = fuse_views(rec, probs[pair.frames[0]], probs[pair.frames[1]])
    found = defects(rec.gaussians, fused, rec.info, rec.c2w_gl[0], origins=rec.origins, confidence=confidence(rec))
    out = []
    for d in found:
        members = d.pop("members")
        views, pixels = rec.origins[0][members], rec.origins[1][members]
        view = int(np.bincount(views, minlength=2).argmax())
        d["centroid"] = to_map.apply(np.asarray(d["centroid"], float)[None])[0].tolist()
        out.append(PairDefect(d, k, to_map.apply(rec.gaussians.means[members].astype(float)), pair.frames[view],
                              pixels[views == view].astype(float)))
    return out


def _clock_span(clock_deg: np.ndarray, centre_deg: float) -> tuple[float, float]:
    """(2nd, 98th percentile) of the angles (N,) relative to ``centre_deg``, degrees in [-180, 180)."""
    rel = (clock_deg - centre_deg + 180) % 360 - 180
    return float(np.percentile(rel, 2)), float(np.percentile(rel, 98))


def merge(found: list[PairDefect], axis: CulvertAxis, gap: float) -> list[list[PairDefect]]:
    """Groups of ``found`` that are one defect: same type, their spans along the axis within ``gap`` (map units)
    of each other and their spans around the wall within ``gap`` of the wall's length; in order of distance."""
    spans = []
    for f in found:
        along, clock, _ = axis.locate(f.points)
        _, centre, _ = axis.locate(np.asarray(f.row["centroid"])[None])
        lo, hi = _clock_span(clock, centre[0])
        spans.append((np.percentile(along, 2), np.percentile(along, 98), centre[0], lo, hi))
    gap_deg = np.degrees(gap / axis.radius)

    def one_defect(i, j):
        a, b = spans[i], spans[j]
        if found[i].row["type"] != found[j].row["type"]:
            return False
        apart = (b[2] - a[2] + 180) % 360 - 180                              # b's centre from a's, degrees
        around = b[3] + apart <= a[4] + gap_deg and a[3] <= b[4] + apart + gap_deg
        return a[0] <= b[1] + gap and b[0] <= a[1] + gap and around

    pairs = ((i, j) for i in range(len(found)) for j in range(i + 1, len(found)) if one_defect(i, j))
    groups: dict[int, list[PairDefect]] = {}
    for f, group in zip(found, components(len(found), pairs)):
        groups.setdefault(int(group), []).append(f)
    return sorted(groups.values(), key=lambda g: min(spans[found.index(f)][0] for f in g))


def describe(group: list[PairDefect], axis: CulvertAxis, units: str) -> dict:
    """One merged defect's row of ``defects.json``: its parts' Gaussians together, the centroid their
    Gaussian-weighted mean, placed on ``axis``; the confidence the parts' Gaussian-weighted mean."""
    counts = np.array([f.row["gaussians"] for f in group], float)
    centroid = np.average([f.row["centroid"] for f in group], axis=0, weights=counts)
    points = np.concatenate([f.points for f in group])
    along, clock, dist = axis.locate(points)
    c_along, c_clock, _ = axis.locate(centroid[None])
    lo, hi = _clock_span(clock, c_clock[0])
    return {"type": group[0].row["type"], "label": group[0].row["label"],
            "distance_along_axis": float(c_along[0]), "clock_hours": round(clock_hours(float(c_clock[0])), 2),
            "clock_deg": round(float(c_clock[0]), 2),
            "extent_along_axis": float(np.percentile(along, 98) - np.percentile(along, 2)),
            "extent_around": float(np.radians(hi - lo) * np.median(dist)), "extent_around_deg": round(hi - lo, 2),
            "units": units, "confidence": float(np.average([f.row["confidence"] for f in group], weights=counts)),
            "gaussians": int(counts.sum()), "verified_gaussians": int(sum(f.row["verified_gaussians"] for f in group)),
            "centroid": centroid.tolist(), "pairs": sorted({f.pair for f in group}),
            "seen_in_frames": sorted({f.frame for f in group})}


def write_inventory(rows: list[dict], groups: list[list[PairDefect]], images: dict[int, np.ndarray], out: Path,
                    meta: dict) -> None:
    """``defects.json`` and ``defects/defect_NN.png`` (a crop of the frame that holds most of each defect's
    Gaussians; the row gets ``crop`` and ``crop_frame``)."""
    for k, (row, group) in enumerate(zip(rows, groups)):
        best = max(group, key=lambda f: len(f.pixels))
        if len(best.pixels):
            row["crop"], row["crop_frame"] = f"defects/defect_{k:02d}.png", best.frame
            atomic.write_png(out / row["crop"], defect_crop(images[best.frame], best.pixels))
    write_defects(out / DEFECTS_JSON, rows, {**meta, "conventions": CONVENTIONS})


def against_truth(rows: list[dict], data: DatasetFolder, frames: list[int], shape: tuple[int, int],
                  to_truth: Sim3) -> dict:
    """The map's defects against the dataset's true ones (``defect_scores``; the true defects counted are those
    with at least ``MIN_VISIBLE_PX`` pixels in a chosen frame) -> found, true, matched, recall, precision, the
    median errors along the axis (m) and around (hours), per type."""
    if not data.scene:
        return {"unavailable": "the dataset has no scene.json"}
    _, instances = truth_labels(data, tuple(frames), shape)
    visible = None
    if all(m is not None for m in instances):
        ids, counts = np.unique(np.concatenate([m.ravel() for m in instances]), return_counts=True)
        visible = {int(i) for i, c in zip(ids, counts) if i > 0 and c >= MIN_VISIBLE_PX}
    scores = defect_scores(rows, data.scene, to_truth, visible_instances=visible)
    matches = scores["matches"]
    counted = [m for m in matches if visible is None or m["instance"] in visible]
    return {"found": len(rows), "true": sum(v["true"] for v in scores["per_type"].values()),
            "matched": len(counted), "recall": scores["recall"], "precision": scores["precision"],
            "axis_error_m_median": float(np.median([m["axis_error_m"] for m in counted])) if counted else None,
            "clock_error_h_median": float(np.median([m["clock_error_h"] for m in counted])) if counted else None,
            "per_type": scores["per_type"], "tolerances": scores["tolerances"],
            "true_counted": f"true defects with at least {MIN_VISIBLE_PX} pixels in a chosen frame",
            "matched_rows": sorted(m["found"] for m in matches)}
