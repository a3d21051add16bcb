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
