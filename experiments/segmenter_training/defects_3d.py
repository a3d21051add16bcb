"""The 3D defect scores (the package docstring): on each held-out video, the pair ``cipher run`` would take,
reconstructed, segmented, fused and its defects listed, against the scene's true defects."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ...cipher_addon.core.base.labels import DEFECT_CLASSES
from ...cipher_addon.core.base.progress import Progress, notify
from .scoring import MIN_INSTANCE_PX


def evaluate_3d(model, paths: list[Path], progress: Progress | None = None) -> dict:
    """For each dataset, the pair ``cipher run`` would take (``select_pair`` on its images), reconstructed,
    segmented, fused and its defects listed -> defect precision and recall per type (true defects visible with
    >= MIN_INSTANCE_PX pixels in either frame), 3D label accuracy."""
    totals = {k: {"found": 0, "true": 0, "matched": 0, "matched_visible": 0} for k in DEFECT_CLASSES}
    rows, accs, errors = [], [], []
    for n, path in enumerate(paths):
        notify(progress, "3D defects", n, len(paths))
        row, sc, visible = _scene_scores(model, Path(path))
        rows.append(row)
        if sc is None:
            continue
        accs.append(row["label_accuracy_3d"])
        for k, v in sc["per_type"].items():
            totals[k]["found"] += v["found"]
            totals[k]["true"] += v["true"]
            totals[k]["matched"] += v["matched"]
        for m in sc["matches"]:
            if m["instance"] in visible:
                totals[m["type"]]["matched_visible"] += 1
            errors.append(m)
    notify(progress, "3D defects", len(paths), len(paths))
    per_type = {k: {"found": v["found"], "true_visible": v["true"],
                    "precision": v["matched"] / v["found"] if v["found"] else None,
                    "recall": v["matched_visible"] / v["true"] if v["true"] else None} for k, v in totals.items()}
    failed = [r for r in rows if "error" in r]
    return {"per_type": per_type, "label_accuracy_3d": float(np.mean(accs)) if accs else None,
            "scenes": len(paths), "reconstructed": len(paths) - len(failed), "failed": failed,
            "axis_error_m_median": float(np.median([m["axis_error_m"] for m in errors])) if errors else None,
            "clock_error_h_median": float(np.median([m["clock_error_h"] for m in errors])) if errors else None,
            "per_scene": rows}


def _scene_scores(model, path: Path) -> tuple[dict, dict | None, set[int]]:
    """One held-out dataset -> (its row of ``per_scene``, ``defect_scores`` of its pair or None when no pair was
    selected or reconstructed (the row says why), the ids of its visible true defects)."""
    import cv2

    from ...cipher_addon.core.base.errors import InputError
    from ...cipher_addon.core.geometry.align import align_two_cameras
    from ...cipher_addon.core.geometry.two_view import ReconstructionError
    from ...cipher_addon.core.io.cameras import read_cameras
    from ...cipher_addon.core.io.frames import open_source
    from ...cipher_addon.core.io.ply import read_points
    from ...cipher_addon.core.selection.pairs import select_pair
    from ...cipher_addon.core.semantics.fusion import defect_scores, defects, fuse_views, label_accuracy_3d
    from ...cipher_addon.core.semantics.segmenter import segment
    from ...cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct

    tf = json.loads((path / "transforms.json").read_text())
    scene = json.loads((path / "scene.json").read_text())
    try:
        a, b = select_pair(open_source(path / "images")).pair
    except InputError as e:
        return {"scene": path.name, "error": str(e)}, None, set()
    names = [tf["frames"][i]["file_path"] for i in (a, b)]
    rgb = [cv2.imread(str(path / nm), cv2.IMREAD_COLOR)[..., ::-1].copy() for nm in names]
    clock = time.perf_counter()
    seg = [segment(model, im) for im in rgb]
    try:
        cams = read_cameras(path / "transforms.json")
        rec = reconstruct(rgb[0], rgb[1], ReconstructConfig(intrinsics=(cams[0].fl_x, cams[0].fl_y, cams[0].cx,
                                                                        cams[0].cy), refine_steps=0),
                          features=tuple(np.concatenate(s, -1) for s in seg))
    except ReconstructionError as e:
        return {"scene": path.name, "pair": [a, b], "error": str(e)}, None, set()
    sim = align_two_cameras(rec.c2w_gl[0], rec.c2w_gl[1], cams[a].c2w, cams[b].c2w)
    fused = fuse_views(rec, seg[0][0], seg[1][0])
    origins = rec.origins
    conf = rec.confidence[origins[0], origins[1][:, 1], origins[1][:, 0]] if origins is not None else None
    found = defects(rec.gaussians, fused, rec.info, rec.c2w_gl[0], scale=sim.scale, origins=origins,
                    confidence=conf)
    inst = [cv2.imread(str(path / tf["frames"][i]["instance_path"]), cv2.IMREAD_UNCHANGED) for i in (a, b)]
    ids, counts = np.unique(np.concatenate([m.ravel() for m in inst]), return_counts=True)
    visible = {int(i) for i, c in zip(ids, counts) if i > 0 and c >= MIN_INSTANCE_PX}
    sc = defect_scores(found, scene, sim, visible_instances=visible)
    gt = read_points(path / "gt_points.ply")
    acc = label_accuracy_3d(fused.argmax(1), sim.apply(rec.gaussians.means),
                            np.column_stack([gt["x"], gt["y"], gt["z"]]), gt["label"])
    row = {"scene": path.name, "pair": [a, b], "label_accuracy_3d": acc, "defects_found": len(found),
           "per_type": sc["per_type"], "seconds": time.perf_counter() - clock}
    return row, sc, visible
