"""A reconstruction folder against a generated dataset's ground truth (``cipher evaluate``, ``cipher run``).

Alignment: the two reconstructed cameras are mapped onto the true ones with the pose-based Sim(3) of
``align.align_two_cameras`` (two centres alone leave a rotation free): camera A lands exactly on the true camera A
and the scale is the ratio of the baselines. Everything else is measured in the dataset's world, in metres:
- pose: rotation error and translation-direction error of the relative pose (independent of the alignment),
  and the position error of camera B after it;
- depth of both input views: AbsRel, RMSE, delta < 1.25 on the pixels with a verified depth (confidence > 0),
  and the same with the suffix ``_all`` on every pixel with a depth (completed ones included);
- geometry: the aligned Gaussian centres against the true surface points (``gt_points.ply``): accuracy and
  precision against all of them; completeness and recall over those that either input camera sees (visible in
  its truth depth map) and that the two true cameras view at least ``min_parallax_deg`` apart (the part of the
  surface any two-view method can place; the same for every method): accuracy, completeness, Chamfer distance (their mean), precision,
  recall and F-score at ``threshold`` metres, and per label (the Gaussian's label is the label of the true point
  nearest to it);
- novel views: the Gaussians rendered at the true poses of held-out frames (those between the pair, up to
  ``max_views``, and up to two just outside it) against the true images: PSNR and SSIM over the whole image, PSNR
  over the pixels the Gaussians cover, the covered fraction, and LPIPS when its weights are installed (``lpips``).
What the dataset lacks (no depth, no gt_points.ply, no images) is listed in ``unavailable`` with the reason.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from . import lpips as lpips_module
from ..geometry.align import Sim3, align_two_cameras
from ..io.cameras import read_cameras, read_json_object
from ..io.dataset import DatasetFolder, read_dataset
from ..base.conventions import c2w_gl_to_w2c_cv
from ..base.errors import InputError
from ..base.optional import torch_single_threaded
from ..io.gaussians_ply import read_gaussians
from .metrics import depth_metrics, geometry_metrics, nearest_neighbours, psnr, ssim
from ..io.ply import read_points
from ..base.progress import Progress, notify
from ..geometry.two_view import direction_error_deg, relative_from_poses, rotation_error_deg

FSCORE_THRESHOLD_M = 0.02
"""Default distance under which a point counts as matched for precision, recall and F-score, metres."""
HEADLINE = ("psnr", "ssim", "depth_abs_rel", "rotation_error_deg", "translation_error_deg", "chamfer")
"""The metrics a one-line summary shows."""


def headline(metrics: dict) -> list[tuple[str, float]]:
    """(name, value) of the ``HEADLINE`` metrics an evaluation's ``metrics`` measured."""
    return [(k, metrics[k]) for k in HEADLINE if metrics.get(k) is not None]


@dataclass
class Evaluation:
    """``metrics`` (what ``metrics.json`` holds); ``sim3`` maps the reconstruction's world into the dataset's;
    ``frames`` the dataset frame indices of A and B; ``point_errors`` (N,) distance of each Gaussian (file order,
    aligned) to the nearest true surface point, metres (None without ``gt_points.ply``); ``point_labels`` (N,) that
    point's label (the smallest where several lie at that distance; None without labelled true points); ``views``
    per held-out frame (index, rendered RGB (H, W, 3) float, true RGB) for pictures; ``dataset`` the dataset it
    was measured against (read and checked)."""
    metrics: dict
    sim3: Sim3
    frames: tuple[int, int]
    point_errors: np.ndarray | None
    point_labels: np.ndarray | None
    views: list = field(default_factory=list)
    dataset: DatasetFolder | None = None

    @property
    def unavailable(self) -> dict[str, str]:
        """What could not be measured, and why."""
        return self.metrics["unavailable"]


def _pair_indices(recon: Path, names: list[str], dataset_names: list[str]) -> tuple[int, int]:
    """Dataset frame indices of A and B: ``reconstruction.json``'s ``source_frames`` when present, else the
    cameras' file names (``CameraFrame.name``, the stems) matched against the dataset's."""
    info = recon / "reconstruction.json"
    if info.is_file():
        frames = read_json_object(info).get("source_frames")
        if frames:
            if not (isinstance(frames, list) and len(frames) == 2 and all(
                    isinstance(i, int) and not isinstance(i, bool) and 0 <= i < len(dataset_names) for i in frames)):
                raise InputError(f"{info}: source_frames must be two frame indices of the dataset (0 to "
                                 f"{len(dataset_names) - 1}), found {frames!r}")
            return frames[0], frames[1]
    try:
        return tuple(dataset_names.index(n) for n in names)
    except ValueError:
        raise InputError(f"cannot tell which dataset frames {names} are: name them like the dataset's images, "
                         "or give source_frames in reconstruction.json") from None


def evaluate(dataset: str | Path | DatasetFolder, recon: str | Path, threshold: float = FSCORE_THRESHOLD_M,
             max_views: int = 5, min_parallax_deg: float = 1.0, progress: Progress | None = None) -> Evaluation:
    """Measure the reconstruction folder ``recon`` against the dataset folder ``dataset`` (a path, or the
    ``DatasetFolder`` a caller has read already; see the module docstring). Raises ``InputError`` when either is
    missing or malformed. The novel views are rendered in threads while the rest is measured."""
    data = dataset if isinstance(dataset, DatasetFolder) else read_dataset(dataset)
    recon = Path(recon)
    cams = [f.camera for f in data.frames]
    est = read_cameras(recon / "cameras.json")
    if len(est) != 2:
        raise InputError(f"{recon / 'cameras.json'} must hold two cameras (A then B), it holds {len(est)}")
    g = read_gaussians(recon / "gaussians.ply")
    a, b = _pair_indices(recon, [c.name for c in est], [c.name for c in cams])
    true = [cams[a], cams[b]]
    sim = align_two_cameras(est[0].c2w, est[1].c2w, true[0].c2w, true[1].c2w)
    m: dict = {"frames": [a, b], "scale": sim.scale, "unavailable": {}}

    notify(progress, "evaluate", 0, 4)
    with ExitStack() as threads:
        rendering = _start_novel_views(g, sim, data, a, b, max_views, threads)
        errors, point_labels = _pose_depth_geometry(g, sim, data, recon, est, true, threshold, min_parallax_deg,
                                                    m, progress)
        notify(progress, "evaluate", 3, 4)
        views = _finish_novel_views(rendering, m, progress)
    notify(progress, "evaluate", 4, 4)
    return Evaluation(m, sim, (a, b), errors, point_labels, views, data)


def _pose_depth_geometry(g, sim: Sim3, data: DatasetFolder, recon: Path, est, true, threshold: float,
                         min_parallax_deg: float, m: dict,
                         progress: Progress | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The pose, depth and geometry metrics of the module docstring into ``m`` -> (``Evaluation.point_errors``,
    ``Evaluation.point_labels``)."""
    a, b = m["frames"]
    R_est, t_est = relative_from_poses(*[c2w_gl_to_w2c_cv(c.c2w) for c in est])
    R_true, t_true = relative_from_poses(*[c2w_gl_to_w2c_cv(c.c2w) for c in true])
    m["rotation_error_deg"] = rotation_error_deg(R_est, R_true)
    m["translation_error_deg"] = direction_error_deg(t_est, t_true)
    m["camera_b_position_error_m"] = float(np.linalg.norm(sim.apply_c2w(est[1].c2w)[:3, 3] - true[1].c2w[:3, 3]))

    notify(progress, "evaluate", 1, 4)
    truth_depth = [_load(data.frames[i].depth) for i in (a, b)]
    preds = [_load(recon / f"depth_{t}.npy") for t in "ab"]
    # A reconstruction at a working size below the dataset's (ReconstructConfig.max_size): truth at its size.
    truth_at = [t if t is None or p is None or t.shape == p.shape else
                cv2.resize(t, p.shape[::-1], interpolation=cv2.INTER_NEAREST) for t, p in zip(truth_depth, preds)]
    confs = [_load(recon / f"confidence_{t}.npy") for t in "ab"]
    surface = sum(int(np.count_nonzero(np.nan_to_num(t) > 0)) for t in truth_at if t is not None)
    if all(d is not None for d in truth_at) and all(p is not None for p in preds) and surface:
        verified = [c > 0 if c is not None else np.ones(p.shape, bool) for c, p in zip(confs, preds)]
        for suffix, masks in (("", verified), ("_all", [None, None])):
            per_view = [depth_metrics(p * sim.scale, t, mk) for p, t, mk in zip(preds, truth_at, masks)]
            count = sum(v["count"] for v in per_view)
            for key in ("abs_rel", "rmse", "delta_1_25"):
                vals = [(v[key], v["count"]) for v in per_view if v["count"]]
                m[f"depth_{key}{suffix}"] = sum(x * c for x, c in vals) / count if count else None
            m[f"depth_pixels{suffix}"] = count
        m["depth_verified_fraction"] = m["depth_pixels"] / surface
    elif any(d is None for d in truth_depth):
        m["unavailable"]["depth"] = "the dataset has no depth maps"
    elif any(p is None for p in preds):
        m["unavailable"]["depth"] = "the reconstruction has no depth_a.npy / depth_b.npy"
    else:
        m["unavailable"]["depth"] = (f"the true depth maps of frames {a} and {b} show no surface (no finite "
                                     "depth > 0)")

    notify(progress, "evaluate", 2, 4)
    return _geometry(g, sim, data, true, truth_depth, threshold, min_parallax_deg, m)


def _geometry(g, sim: Sim3, data: DatasetFolder, true, truth_depth, threshold: float, min_parallax_deg: float,
              m: dict) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The geometry metrics of the module docstring into ``m`` -> (``Evaluation.point_errors``,
    ``Evaluation.point_labels``)."""
    errors = point_labels = None
    gt_path = data.path / "gt_points.ply"
    if gt_path.is_file() and len(g):
        gt = read_points(gt_path)
        xyz = np.column_stack([gt["x"], gt["y"], gt["z"]]).astype(float)
        labels = gt.get("label")
        means = sim.apply(g.means.astype(float))
        errors, point_labels = nearest_neighbours(means, xyz, labels)
        seen = _visible(xyz, true, truth_depth, min_parallax_deg)
        if seen.any():
            geo = geometry_metrics(means, xyz, threshold, point_labels, labels, true_seen=seen,
                                   pred_nearest=(errors, point_labels))
            names = data.scene.get("labels", {})
            if "per_label" in geo:
                geo["per_label"] = {names.get(str(k), str(k)): v for k, v in geo["per_label"].items()}
            m.update({k: v for k, v in geo.items() if k != "threshold"}, fscore_threshold_m=threshold,
                     geometry_min_parallax_deg=min_parallax_deg)
        else:
            m["unavailable"]["geometry"] = "no true surface point is visible in the two frames' depth maps"
    else:
        m["unavailable"]["geometry"] = "the dataset has no gt_points.ply" if not gt_path.is_file() \
            else "the reconstruction holds no Gaussians"
    return errors, point_labels


def _load(path: Path | None) -> np.ndarray | None:
    """An (H, W) map from the ``.npy`` file ``path`` (float); None when there is none. ``InputError`` naming the
    file when it is no such array."""
    if path is None or not path.is_file():
        return None
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise InputError(f"{path}: not a NumPy .npy array ({e})") from None
    if not isinstance(array, np.ndarray) or array.ndim != 2 or not np.issubdtype(array.dtype, np.number):
        raise InputError(f"{path}: expected an (H, W) numeric map, found {getattr(array, 'shape', '?')} "
                         f"{getattr(array, 'dtype', type(array).__name__)}")
    return array.astype(np.float32)


def _visible(xyz: np.ndarray, cams, depths, min_parallax_deg: float, tolerance: float = 0.02) -> np.ndarray:
    """(M,) bool: true surface points that camera A or B sees (in front, inside, at its truth depth) and that
    the two cameras view at least ``min_parallax_deg`` apart (elsewhere two views determine no depth)."""
    rays = [xyz - cam.c2w[:3, 3] for cam in cams]
    cos = np.sum(rays[0] * rays[1], 1) / np.maximum(np.linalg.norm(rays[0], axis=1) * np.linalg.norm(rays[1], axis=1), 1e-12)
    seen = np.zeros(len(xyz), bool)
    for cam, depth in zip(cams, depths):
        if depth is None:
            continue
        w2c = c2w_gl_to_w2c_cv(cam.c2w)
        X = xyz @ w2c[:3, :3].T + w2c[:3, 3]
        z = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(cam.fl_x * X[:, 0] / z + cam.cx)
            v = np.rint(cam.fl_y * X[:, 1] / z + cam.cy)
        ok = (z > 0) & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
        d = np.zeros(len(xyz))
        d[ok] = depth[v[ok].astype(int), u[ok].astype(int)]
        seen |= ok & (d > 0) & (np.abs(d - z) < tolerance + 0.01 * z)
    return seen & (cos <= np.cos(np.radians(min_parallax_deg)))


def held_out_frames(a: int, b: int, count: int, max_views: int) -> list[int]:
    """Frames between a and b (at most ``max_views``, evenly spaced) and up to two just outside the pair."""
    inner = list(range(a + 1, b))
    if len(inner) > max_views:
        inner = sorted(set(np.linspace(a + 1, b - 1, max_views).round().astype(int).tolist()))
    step = max(1, (b - a) // 4)
    outer = [i for i in (a - step, b + step) if 0 <= i < count]
    return inner + outer


def _start_novel_views(g, sim: Sim3, data: DatasetFolder, a: int, b: int, max_views: int,
                       threads: ExitStack) -> tuple[list, str | None, str | None]:
    """Start rendering and measuring the held-out frames (the module docstring's novel views) -> (their futures,
    why there are none or None, why LPIPS is not measured or None). The views are rendered in threads of their own
    (one per core), each render in one thread with torch single-threaded until ``threads`` closes: torch's OpenMP
    threads spin while they wait for each other (a 512x288 view of 187k Gaussians took 2.7 s with them, 1.0 s
    without, on the loaded 2-core machine), and the rest of the evaluation runs meanwhile."""
    try:
        from ..splats.render import render_gaussians
    except ImportError:
        return [], "torch is not installed (the renderer needs it)", None
    on_disk = {i for i, _ in data.images()}
    frames = [i for i in held_out_frames(a, b, len(data.frames), max_views) if i in on_disk]
    if not frames:
        return [], "no frame with an image lies between or next to the pair", None
    truths = []
    for i in frames:
        path = data.frames[i].image
        truth = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if truth is None:
            return [], f"cannot read {path}", None
        truths.append(truth[..., ::-1].astype(np.float32) / 255)
    ok_lpips, why = lpips_module.lpips_available()
    inverse = sim.inverse()

    def measure(i, truth):
        cam = data.frames[i].camera
        out = render_gaussians(g, cam.K, c2w_gl_to_w2c_cv(inverse.apply_c2w(cam.c2w)), cam.w, cam.h,
                               with_features=False, workers=1)
        rgb = out["rgb"].clamp(0, 1).numpy()
        covered = out["alpha"].numpy() > 0.5
        row = {"frame": i, "between": a < i < b, "psnr": psnr(rgb, truth), "ssim": ssim(rgb, truth),
               "coverage": float(covered.mean()),
               "psnr_covered": psnr(rgb, truth, covered) if covered.any() else None,
               "lpips": lpips_module.lpips(rgb, truth) if ok_lpips else None}
        return row, (i, rgb, truth)

    threads.enter_context(torch_single_threaded())
    pool = threads.enter_context(ThreadPoolExecutor(max(1, min(len(frames), os.cpu_count() or 1))))
    return [pool.submit(measure, i, truth) for i, truth in zip(frames, truths)], None, None if ok_lpips else why


def _finish_novel_views(rendering: tuple[list, str | None, str | None], m: dict, progress: Progress | None) -> list:
    """The started novel views' rows and means into ``m`` (or why there are none) -> [(frame, rendered RGB,
    true RGB)]."""
    futures, reason, lpips_note = rendering
    if reason is not None:
        m["unavailable"]["novel_views"] = reason
    if lpips_note is not None:
        m["lpips_note"] = lpips_note
    if not futures:
        return []
    views, rows = [], []
    notify(progress, "novel views", 0, len(futures))
    for k, future in enumerate(futures):
        row, view = future.result()
        rows.append(row)
        views.append(view)
        notify(progress, "novel views", k + 1, len(futures))
    between = [r for r in rows if r["between"]] or rows
    for key in ("psnr", "ssim", "lpips", "coverage", "psnr_covered"):
        vals = [r[key] for r in between if r[key] is not None and np.isfinite(r[key])]
        m[key] = float(np.mean(vals)) if vals else None
    m["novel_views"] = rows
    m["novel_view_frames"] = "frames between the pair" if any(r["between"] for r in rows) else "frames next to the pair"
    return views


def error_image(rendered: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(H, 3W, 3) uint8: render, truth and the absolute error (x4, colour-mapped) side by side."""
    err = np.abs(rendered - truth).mean(axis=2)
    heat = cv2.applyColorMap(np.clip(err * 4 * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1]
    to8 = lambda x: (np.clip(x, 0, 1) * 255).astype(np.uint8)  # noqa: E731
    return np.hstack([to8(rendered), to8(truth), heat])
