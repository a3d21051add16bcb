"""The map against a generated dataset's truth: trajectory error of every chosen camera after one Sim(3)
(Umeyama over the camera centres), drift over 10 m stretches of the path, and the scale error when the map is
metric."""
from __future__ import annotations

import numpy as np

from ..base.errors import InputError
from ..geometry.align import align_cameras, ate_rmse, umeyama

DRIFT_STRETCH_M = 10.0
"""the path length over which drift is measured (the whole path when shorter)"""


def path_length(centres: np.ndarray) -> np.ndarray:
    """(N, 3) centres in order -> (N,) distance travelled along them from the first, same units."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centres, axis=0), axis=1))])


def drift_per_stretch(est: np.ndarray, true: np.ndarray, sim3, stretch_m: float = DRIFT_STRETCH_M) -> float:
    """Mean, over every camera i, of the error of the displacement to the first camera j at least ``stretch_m``
    farther along the true path (the last camera when the path is shorter), mapped by ``sim3``'s scale and
    rotation, as metres per ``stretch_m`` travelled. (N, 3) estimated and true centres."""
    along = path_length(true)
    reach = min(stretch_m, along[-1])
    errors = []
    for i in range(len(true)):
        j = int(np.searchsorted(along, along[i] + reach - 1e-9))
        if j >= len(true) or along[j] - along[i] <= 0:
            break
        moved = sim3.scale * sim3.R @ (est[j] - est[i])
        errors.append(np.linalg.norm(moved - (true[j] - true[i])) / (along[j] - along[i]) * stretch_m)
    return float(np.mean(errors)) if errors else float("nan")


def align_to_truth(est_c2w: np.ndarray, true_c2w: np.ndarray):
    """-> (the Sim3 taking the map's world onto the truth's, how it was found) from the estimated cameras
    (N, 4, 4) c2w_gl and the true ones (N, 4, 4)."""
    try:
        return umeyama(est_c2w[:, :3, 3], true_c2w[:, :3, 3]), "Sim(3) by Umeyama over all chosen camera centres"
    except InputError:                                                   # centres on one line: the roll is free
        return align_cameras(est_c2w, true_c2w), "Sim(3) from the first and last cameras (centres collinear)"


def against_truth(est_c2w: np.ndarray, true_c2w: np.ndarray, metric: bool) -> dict:
    """Trajectory error, drift and (when ``metric``: the map is in metres) scale error of the estimated cameras
    (N, 4, 4) c2w_gl against the true ones (N, 4, 4); lengths in metres."""
    est, true = est_c2w[:, :3, 3], true_c2w[:, :3, 3]
    sim3, note = align_to_truth(est_c2w, true_c2w)
    ate = ate_rmse(est_c2w, true_c2w, sim3)
    length = float(path_length(true)[-1])
    out = {"cameras": int(len(est)), "path_length_m": length, "trajectory_rmse_m": ate,
           "trajectory_error_pct_of_path": 100 * ate / length,
           "drift_m_per_10m": drift_per_stretch(est, true, sim3), "alignment_scale": sim3.scale,
           "alignment_note": note}
    if metric:
        out["scale_error_pct"] = 100 * abs(1.0 / sim3.scale - 1.0)
    return out


def evaluate_map(dataset, folder, threshold: float | None = None):
    """A map folder (``cameras.json``, ``map.ply``) against a generated dataset -> ``evaluation.Evaluation``:
    ``sim3`` the Sim(3) of ``align_to_truth`` over all chosen cameras, ``frames`` the chosen frames' dataset
    indices, ``point_errors`` (N,) metres from each aligned Gaussian (file order) to the true surface, and in
    ``metrics`` the figures of ``against_truth`` plus the geometry of ``evaluation.metrics.geometry_metrics``
    (F-score at ``threshold`` m, default ``FSCORE_THRESHOLD_M``), with completeness and recall over the true points
    between the first and the last chosen camera along the path. ``InputError`` when a file is missing or a camera
    names no frame of the dataset."""
    from pathlib import Path

    from ..evaluation.evaluate import FSCORE_THRESHOLD_M, Evaluation
    from ..evaluation.metrics import geometry_metrics, nearest_neighbours
    from ..io.cameras import read_cameras, read_json_object
    from ..io.dataset import read_dataset
    from ..io.gaussians_ply import read_gaussians
    from ..io.ply import read_points

    threshold = FSCORE_THRESHOLD_M if threshold is None else threshold
    data, folder = read_dataset(dataset), Path(folder)
    names = [f.camera.name for f in data.frames]
    est = read_cameras(folder / "cameras.json")
    unknown = [c.name for c in est if c.name not in names]
    if unknown:
        raise InputError(f"{folder / 'cameras.json'}: cameras {unknown[:3]} name no frame of {data.path}")
    frames = [names.index(c.name) for c in est]
    est_c2w = np.stack([c.c2w for c in est])
    true_c2w = np.stack([data.frames[i].camera.c2w for i in frames])
    metric = read_json_object(folder / "cameras.json").get("unit") == "metre"
    m = {"frames": frames, **against_truth(est_c2w, true_c2w, metric), "unavailable": {}}
    sim3, _ = align_to_truth(est_c2w, true_c2w)
    m["scale"] = sim3.scale
    g = read_gaussians(folder / "map.ply")
    errors = labels = None
    gt_path = data.path / "gt_points.ply"
    if gt_path.is_file() and len(g):
        gt = read_points(gt_path)
        xyz = np.column_stack([gt["x"], gt["y"], gt["z"]]).astype(float)
        means = sim3.apply(g.means.astype(float))
        errors, labels = nearest_neighbours(means, xyz, gt.get("label"))
        start, end = true_c2w[0, :3, 3], true_c2w[-1, :3, 3]
        direction = (end - start) / max(np.linalg.norm(end - start), 1e-12)
        along = (xyz - start) @ direction
        seen = (along >= 0) & (along <= (end - start) @ direction)
        geo = geometry_metrics(means, xyz, threshold, true_seen=seen, pred_nearest=(errors, None))
        m.update({k: v for k, v in geo.items() if k != "threshold"}, fscore_threshold_m=threshold,
                 geometry_note="completeness and recall over the true points between the first and the last "
                               "chosen camera along the path")
    else:
        m["unavailable"]["geometry"] = ("the dataset has no gt_points.ply" if not gt_path.is_file()
                                        else "the map holds no Gaussians")
    return Evaluation(m, sim3, tuple(frames), errors, labels)
