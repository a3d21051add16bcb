"""Semantic Gaussians: per-pixel class probabilities fused into the Gaussians of a two-view reconstruction, the
defects found among them, and their scores against a generated dataset's truth (numpy only; no torch, no bpy).

Classes are those of ``base.labels.CLASS_NAMES``; the defect classes are corrosion, pole, debris and deformation.

Fusion (``fuse_views``): each Gaussian takes the probabilities of the pixel it came from
(``Reconstruction.origins``: ``reconstruct`` makes one Gaussian per kept pixel of frame A, then of frame B), averaged
with those of the other frame's pixel where the other frame sees the same point (the Gaussian projected with
``rec.K`` and ``rec.w2c`` lands on a pixel whose depth agrees within 5 %). Gaussians that were not made by
``reconstruct`` (an external backend) are fused the same way from every view that sees them.

Defects (``defects``): Gaussians whose most likely class is a defect class are grouped per class into connected
components on voxel grids of ``voxel_footprints`` Gaussian footprints (the footprint: a Gaussian's middle scale,
about 0.6 pixel at its depth); the grid is coarser for the Gaussians with larger footprints (one octave per level),
so a defect far away, sampled more sparsely, stays one component. Components of fewer than ``min_gaussians`` are
dropped. Each defect is described in the culvert's own terms:
- ``distance_along_axis``: from camera A's centre to the defect's centroid along the culvert axis (the fitted pipe
  axis when the reconstruction fitted a pipe, else camera A's viewing direction), in metres when the scale (metres per
  reconstruction unit) is known, else in baselines: ``units`` says which (``"m"`` or ``"baseline"``);
- ``clock_hours`` (and ``clock_deg``): the direction of the centroid from the axis, looking along the direction of
  travel (the axis, oriented the way camera A looks), 12 o'clock = camera A's up projected perpendicular to the
  axis, 3 o'clock to the right (``conventions``); without a fitted pipe the axis passes through the middle of the
  Gaussians' cross-section (robust extents), which is the profile's centre for a box culvert;
- ``extent_along_axis``, ``extent_around`` (arc length at the defect's distance from the axis) and
  ``extent_around_deg``: the 2nd-98th percentile spans of its Gaussians (as placed: a thin pole whose depth was
  not verified lies on the wall behind it, which stretches its extent along the axis);
- ``confidence`` (mean probability of its class), ``gaussians`` (count), ``centroid`` (reconstruction world).
``defect_file.write_defects`` writes the list to ``defects.json``.

Scores against the truth (``defect_scores``): found defects are mapped into the dataset's world with the
evaluation's Sim(3); there the culvert runs along +Y (distance along the axis = y) and the clock position follows
``conventions`` (from the centreline at half the rise). A found defect matches a true one of the same type when
both its distance along the axis and its clock angle lie within the tolerances of the true defect's extent (its
centre +- half its extent, widened by the tolerance); each true defect matches at most one found defect (greedy,
nearest first). Precision: matched / found; recall: matched / true defects visible in the two frames (when the
visible instances are given, else all).
"""
from __future__ import annotations

import numpy as np

from ..base.conventions import clock_deg_from_xz, clock_hours
from ..base.errors import InputError
from ..evaluation.metrics import nearest_neighbours
from ..base.labels import CLASS_NAMES, DEFECT_CLASSES, NUM_CLASSES

DEPTH_AGREEMENT = 0.05
"""Relative depth difference under which the other frame sees the same point."""
DEFECT_IDS = tuple(CLASS_NAMES.index(k) for k in DEFECT_CLASSES)
MIN_CONFIDENCE = 0.6
"""A defect whose Gaussians' mean probability of its class is lower is dropped (chosen on scenes of the
``defects3d`` recipe of ``experiments/segmenter_training``, seeds 40100-40107, not those it is scored on; the model
card ``assets/segmenter.md`` says so)."""
POLE_BASE_QUANTILE = 0.1
"""An unverified pole is placed at the mean of its Gaussians nearest along the axis, up to this quantile."""


# ---------------------------------------------------------------------------------------------------- fusion
def _project(points, K, w2c, view):
    """Points (N, 3) into their views (N,) -> ((N, 2) pixel coordinates, (N,) z)."""
    W = np.asarray(w2c, float)[np.asarray(view)]
    X = np.einsum("nij,nj->ni", W[:, :3, :3], np.asarray(points, float)) + W[:, :3, 3]
    z = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K[0, 0] * X[:, 0] / z + K[0, 2], K[1, 1] * X[:, 1] / z + K[1, 2]], 1)
    return uv, z


def _sees(points, K, w2c, view, depth) -> tuple[np.ndarray, np.ndarray]:
    """Whether ``view`` sees each point at its depth map's surface (within 5 %) -> ((N,) bool, (N, 2) int pixel)."""
    uv, z = _project(points, K, w2c, np.full(len(points), view))
    h, w = depth.shape
    u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
    inside = np.isfinite(uv).all(1) & (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    ui, vi = np.where(inside, u, 0).astype(int), np.where(inside, v, 0).astype(int)
    d = np.where(inside, depth[vi, ui], 0.0)
    same = inside & (d > 0) & (np.abs(d - z) < DEPTH_AGREEMENT * np.abs(z))
    return same, np.stack([ui, vi], 1)


def _check_probs(probs, shape, name):
    p = np.asarray(probs)
    if p.ndim != 3 or p.shape[:2] != tuple(shape) or p.shape[2] < 1:
        raise InputError(f"{name} must be (H, W, C) with (H, W) = {tuple(shape)}, got {p.shape}")
    return p.astype(np.float32)


def fuse_views(rec, probs_a: np.ndarray, probs_b: np.ndarray) -> np.ndarray:
    """Per-Gaussian class probabilities (N, C) float32 from both frames' (H, W, C) probability maps (see the module
    docstring). ``rec`` a ``splats.reconstruct.Reconstruction``: its ``origins`` (None: another backend made the
    Gaussians) say which pixel each Gaussian came from."""
    shape = rec.depth.shape[1:]
    probs = [_check_probs(probs_a, shape, "probs_a"), _check_probs(probs_b, shape, "probs_b")]
    if probs[0].shape != probs[1].shape:
        raise InputError(f"probs_a {probs[0].shape} and probs_b {probs[1].shape} differ")
    means = np.asarray(rec.gaussians.means, float)
    n, c = len(means), probs[0].shape[2]
    origins = rec.origins
    total = np.zeros((n, c), np.float64)
    weight = np.zeros(n)
    if origins is not None:
        view, pix = origins
        for i in (0, 1):
            own = view == i
            total[own] += probs[i][pix[own, 1], pix[own, 0]]
            weight[own] += 1
            same, p = _sees(means[own], rec.K, rec.w2c, 1 - i, rec.depth[1 - i])
            idx = np.flatnonzero(own)[same]
            total[idx] += probs[1 - i][p[same, 1], p[same, 0]]
            weight[idx] += 1
    else:
        for i in (0, 1):
            same, p = _sees(means, rec.K, rec.w2c, i, rec.depth[i])
            total[same] += probs[i][p[same, 1], p[same, 0]]
            weight[same] += 1
        lost = weight == 0                                               # seen by no depth map: nearest pixel of A
        if lost.any():
            uv, _ = _project(means[lost], rec.K, rec.w2c, np.zeros(lost.sum(), int))
            h, w = shape
            u = np.clip(np.nan_to_num(np.rint(uv[:, 0])), 0, w - 1).astype(int)
            v = np.clip(np.nan_to_num(np.rint(uv[:, 1])), 0, h - 1).astype(int)
            total[lost] = probs[0][v, u]
            weight[lost] = 1
    fused = total / weight[:, None]
    return (fused / np.maximum(fused.sum(1, keepdims=True), 1e-12)).astype(np.float32)


# ------------------------------------------------------------------------------------------------ clustering
def _components(n: int, edges: np.ndarray) -> np.ndarray:
    """Connected components of ``n`` nodes and (E, 2) edges -> (n,) root id of each node (the smallest in it)."""
    parent = np.arange(n)
    if len(edges) == 0:
        return parent
    a, b = edges[:, 0], edges[:, 1]
    while True:
        pa, pb = parent[a], parent[b]
        if np.array_equal(pa, pb):
            return parent
        m = np.minimum(pa, pb)
        np.minimum.at(parent, pa, m)
        np.minimum.at(parent, pb, m)
        while True:                                                      # pointer jumping to the roots
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand


_OFFSETS = np.array([o for o in np.ndindex(3, 3, 3) if o != (1, 1, 1)]) - 1


def cluster_points(points: np.ndarray, footprints: np.ndarray, voxel_footprints: float = 3.0,
                   max_levels: int = 6, extra_edges: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) points with (N,) footprints -> (N,) component id. Level k holds the points whose footprint is at
    most 2^k times the median; at level k the points of levels <= k are put on a grid of ``voxel_footprints``
    median footprints times 2^k, and every voxel holding a level-k point is joined to its points and to the
    points of the 26 voxels around it. ``extra_edges`` (E, 2): more pairs of point indices to join."""
    n = len(points)
    if n == 0:
        return np.zeros(0, int)
    f0 = float(np.median(footprints)) if np.median(footprints) > 0 else 1e-6
    level = np.clip(np.ceil(np.log2(np.maximum(footprints, 1e-12) / f0)), 0, max_levels).astype(int)
    edges = []
    for k in range(int(level.max()) + 1):
        sel = np.flatnonzero(level <= k)
        size = voxel_footprints * f0 * 2.0 ** k
        keys = np.floor(points[sel] / size).astype(np.int64)
        keys -= keys.min(0) - 1
        span = keys.max(0) + 2
        code = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        uniq, first, inv = np.unique(code, return_index=True, return_inverse=True)
        rep = sel[first]                                                  # one point stands for its voxel
        active = np.zeros(len(uniq), bool)
        active[inv[level[sel] == k]] = True
        members = active[inv]
        edges.append(np.stack([sel[members], rep[inv[members]]], 1))
        vk = keys[first[active]]
        src = rep[active]
        for off in _OFFSETS:
            q = vk + off
            qc = (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]
            pos = np.clip(np.searchsorted(uniq, qc), 0, len(uniq) - 1)
            hit = uniq[pos] == qc
            edges.append(np.stack([src[hit], rep[pos[hit]]], 1))
    if extra_edges is not None and len(extra_edges):
        edges.append(np.asarray(extra_edges, int))
    return _components(n, np.concatenate(edges))


def pixel_edges(origins, members: np.ndarray, points: np.ndarray, centre: np.ndarray,
                max_gap: float = 0.3) -> np.ndarray:
    """Pairs (E, 2) of positions in ``members`` whose Gaussians came from 8-adjacent pixels of the same view and
    lie within ``max_gap`` times their distance from ``centre`` of each other (no depth edge between them)."""
    view, pix = origins
    view, pix = view[members], pix[members]
    out = []
    for i in (0, 1):
        sel = np.flatnonzero(view == i)
        if len(sel) < 2:
            continue
        p = pix[sel]
        w = int(p[:, 0].max()) + 3
        code = (p[:, 1] + 1) * w + (p[:, 0] + 1)
        order = np.argsort(code)
        sorted_code = code[order]
        for du, dv in ((1, 0), (0, 1), (1, 1), (-1, 1)):
            q = code + dv * w + du
            pos = np.clip(np.searchsorted(sorted_code, q), 0, len(sel) - 1)
            hit = sorted_code[pos] == q
            a, b = sel[hit], sel[order[pos[hit]]]
            gap = np.linalg.norm(points[a] - points[b], axis=1)
            near = gap <= max_gap * np.linalg.norm(points[a] - centre, axis=1)
            out.append(np.stack([a[near], b[near]], 1))
    return np.concatenate(out) if out else np.zeros((0, 2), int)


def _axis_frame(gaussian_means: np.ndarray, rec_info, c2w_a: np.ndarray):
    """-> (axis point (3,), unit axis direction (3,) oriented the way camera A looks, up (3,), right (3,),
    whether the axis is the fitted pipe's)."""
    c2w_a = np.asarray(c2w_a, float)
    forward, up_a, centre_a = -c2w_a[:3, 2], c2w_a[:3, 1], c2w_a[:3, 3]
    pipe = rec_info.pipe_axis() if rec_info is not None else None
    if pipe is not None:
        point, d = pipe
    else:
        d, point = forward / np.linalg.norm(forward), centre_a
    if d @ forward < 0:
        d = -d
    up = up_a - (up_a @ d) * d
    up /= np.linalg.norm(up)
    right = np.cross(d, up)
    if pipe is None and len(gaussian_means):
        r = gaussian_means - point
        a, b = r @ right, r @ up
        point = point + right * (np.percentile(a, 98) + np.percentile(a, 2)) / 2 \
            + up * (np.percentile(b, 98) + np.percentile(b, 2)) / 2
    return point, d, up, right, pipe is not None


def defects(gaussians, labels_probs: np.ndarray, rec_info, c2w_a: np.ndarray, scale: float | None = None,
            min_gaussians: int = 12, voxel_footprints: float = 3.0, origins=None,
            confidence: np.ndarray | None = None, min_confidence: float = MIN_CONFIDENCE) -> list[dict]:
    """The defects among the Gaussians (see the module docstring) -> list of dicts sorted by distance along the
    axis. ``gaussians`` a ``Gaussians``; ``labels_probs`` (N, C) per-Gaussian probabilities (``fuse_views``);
    ``rec_info`` the reconstruction's ``ReconstructionInfo`` (its pipe axis is used when present) or None;
    ``c2w_a`` (4, 4) camera A's c2w_gl in the reconstruction world; ``scale`` metres per reconstruction unit, or
    None.

    Optional: ``origins`` (``Reconstruction.origins``: (view, pixel)) also joins Gaussians of 8-adjacent pixels of one
    view (without a depth edge between them): a thin pole, whose unverified pixels were completed onto the wall
    behind it, stays one defect; ``confidence`` (N,) the depth confidence of each Gaussian's pixel: where a
    defect has verified Gaussians (confidence > 0), its centroid is their mean (completed depths place thin
    things on the wall behind them). A pole without verified Gaussians is placed at its end nearest to camera A
    along the axis (the Gaussians up to ``POLE_BASE_QUANTILE`` of its span): the rays through a pole that stands
    out of the wall meet the wall behind it further along the axis the further they pass from its base, so its
    base is where they meet the wall nearest. Defects whose mean probability is below ``min_confidence`` are
    dropped."""
    means = np.asarray(gaussians.means, float)
    probs = np.asarray(labels_probs, float)
    if probs.ndim != 2 or len(probs) != len(means):
        raise InputError(f"labels_probs must be (N, C) with N = {len(means)} Gaussians, got {probs.shape}")
    if probs.shape[1] < NUM_CLASSES:
        raise InputError(f"labels_probs needs {NUM_CLASSES} classes ({', '.join(CLASS_NAMES)}), got {probs.shape[1]}")
    labels = np.argmax(probs[:, :NUM_CLASSES], axis=1)
    footprint = np.sort(np.asarray(gaussians.scales, float), axis=1)[:, 1]
    point, d, up, right, fitted = _axis_frame(means, rec_info, c2w_a)
    centre_a = np.asarray(c2w_a, float)[:3, 3]
    unit = float(scale) if scale else 1.0
    out = []
    for cls in DEFECT_IDS:
        idx = np.flatnonzero(labels == cls)
        if len(idx) < min_gaussians:
            continue
        extra = pixel_edges(origins, idx, means[idx], centre_a) if origins is not None else None
        comp = cluster_points(means[idx], footprint[idx], voxel_footprints, extra_edges=extra)
        roots, counts = np.unique(comp, return_counts=True)
        for root in roots[counts >= min_gaussians]:
            members = idx[comp == root]
            X = means[members]
            mean_prob = float(probs[members, cls].mean())
            if mean_prob < min_confidence:
                continue
            verified = np.asarray(confidence)[members] > 0 if confidence is not None else np.zeros(len(X), bool)
            t = (X - centre_a) @ d
            if verified.sum() >= 3:
                centroid = X[verified].mean(0)
            elif CLASS_NAMES[cls] == "pole":
                centroid = X[t <= np.quantile(t, POLE_BASE_QUANTILE)].mean(0)
            else:
                centroid = X.mean(0)
            r = X - point
            r_perp = r - np.outer(r @ d, d)
            ang = np.degrees(np.arctan2(r_perp @ right, r_perp @ up))
            c_perp = (centroid - point) - ((centroid - point) @ d) * d
            c_ang = float(np.degrees(np.arctan2(c_perp @ right, c_perp @ up)) % 360)
            rel = (ang - c_ang + 180) % 360 - 180
            span_deg = float(np.percentile(rel, 98) - np.percentile(rel, 2))
            radius = float(np.median(np.linalg.norm(r_perp, axis=1)))
            out.append({
                "type": CLASS_NAMES[cls], "label": int(cls),
                "distance_along_axis": float((centroid - centre_a) @ d) * unit,
                "clock_hours": round(clock_hours(c_ang), 2), "clock_deg": round(c_ang, 2),
                "extent_along_axis": float(np.percentile(t, 98) - np.percentile(t, 2)) * unit,
                "extent_around": float(np.radians(span_deg) * radius) * unit,
                "extent_around_deg": round(span_deg, 2),
                "units": "m" if scale else "baseline",
                "confidence": mean_prob,
                "gaussians": int(len(members)),
                "verified_gaussians": int(verified.sum()),
                "centroid": centroid.tolist(),
                "axis": "fitted pipe" if fitted else "camera A's view direction",
                "members": members,
            })
    out.sort(key=lambda e: e["distance_along_axis"])
    return out


# ------------------------------------------------------------------------------------------------ evaluation
def _wrap_deg(a):
    return (np.asarray(a, float) + 180) % 360 - 180


def defect_scores(found: list[dict], scene_defects, sim3, axis_tolerance_m: float = 0.3,
                  clock_tolerance_h: float = 1.0, centre_z: float | None = None,
                  visible_instances=None) -> dict:
    """Precision and recall per defect type (see the module docstring).

    ``found``: ``defects`` output (its ``centroid`` in the reconstruction world); ``scene_defects``: a dataset's
    ``scene.json`` (dict) or its ``defects`` list; ``sim3``: reconstruction world -> dataset world (metres);
    ``centre_z``: height of the culvert's centreline (default: half the rise from ``scene.json``);
    ``visible_instances``: ids of the true defects seen in the two frames (recall counts only those; None: all)."""
    if isinstance(scene_defects, dict):
        truth = scene_defects.get("defects", [])
        culvert = scene_defects.get("culvert", {})
        if centre_z is None and "rise_m" in culvert:
            centre_z = culvert["rise_m"] / 2
        perimeter = culvert.get("perimeter_m")
    else:
        truth, perimeter = list(scene_defects), None
    if centre_z is None:
        raise InputError("defect_scores needs centre_z (the centreline height) when given a list of defects")
    radius = perimeter / (2 * np.pi) if perimeter else 2 * centre_z / 2
    tol_deg = 30.0 * clock_tolerance_h
    est = []
    for e in found:
        X = sim3.apply(np.asarray(e["centroid"], float)[None])[0]
        est.append((e["type"], float(X[1]), float(clock_deg_from_xz(X[0], X[2] - centre_z))))
    kinds = sorted(set(DEFECT_CLASSES))
    per_type, matches = {}, []
    for kind in kinds:
        f_idx = [i for i, e in enumerate(est) if e[0] == kind]
        t_idx = [j for j, t in enumerate(truth) if t.get("kind", t.get("label")) == kind]
        pairs = []
        for j in t_idx:
            t = truth[j]
            ext = t.get("extent_m", [0.0, 0.0])
            if kind in ("corrosion", "deformation"):
                half_y, half_deg = ext[1] / 2, np.degrees(ext[0] / 2 / radius)
            elif kind == "pole":
                axis = np.asarray(t.get("axis", [0, 0, 0]), float)
                half_y, half_deg = abs(axis[1]) * ext[1] / 2, 0.0
            else:
                half_y, half_deg = ext[1] / 2 if len(ext) > 1 else 0.0, 0.0
            for i in f_idx:
                dy = abs(est[i][1] - t["distance_along_axis_m"])
                dc = abs(float(_wrap_deg(est[i][2] - t["clock_deg"])))
                if dy <= half_y + axis_tolerance_m and dc <= half_deg + tol_deg:
                    pairs.append((dy / axis_tolerance_m + dc / tol_deg, i, j, dy, dc))
        used_f, used_t = set(), set()
        for score, i, j, dy, dc in sorted(pairs):
            if i in used_f or j in used_t:
                continue
            used_f.add(i)
            used_t.add(j)
            matches.append({"type": kind, "found": i, "instance": truth[j].get("instance"), "axis_error_m": dy,
                            "clock_error_h": dc / 30.0})
        counted = [j for j in t_idx if visible_instances is None or truth[j].get("instance") in visible_instances]
        hit = len([j for j in counted if j in used_t])
        per_type[kind] = {"found": len(f_idx), "true": len(counted), "matched": len(used_f),
                          "precision": len(used_f) / len(f_idx) if f_idx else None,
                          "recall": hit / len(counted) if counted else None}
    n_found = sum(v["found"] for v in per_type.values())
    n_true = sum(v["true"] for v in per_type.values())
    n_hit = sum(len([m for m in matches if m["type"] == k and (visible_instances is None or
                                                                   m["instance"] in visible_instances)])
                for k in kinds)
    return {"per_type": per_type, "precision": len(matches) / n_found if n_found else None,
            "recall": n_hit / n_true if n_true else None, "matches": matches,
            "tolerances": {"axis_m": axis_tolerance_m, "clock_h": clock_tolerance_h,
                           "rule": "within the tolerance of the true defect's extent (centre +- half extent)"}}


def label_accuracy(gaussian_labels: np.ndarray, truth_labels: np.ndarray) -> float:
    """Fraction of the (N,) Gaussian labels equal to the (N,) labels of the true surface points nearest to them
    (``evaluation.evaluate.Evaluation.point_labels``); NaN for no Gaussian."""
    gaussian_labels, truth_labels = np.asarray(gaussian_labels), np.asarray(truth_labels)
    if len(gaussian_labels) != len(truth_labels):
        raise InputError(f"{len(gaussian_labels)} labels for {len(truth_labels)} Gaussians")
    if len(gaussian_labels) == 0:
        return float("nan")
    return float(np.mean(truth_labels == gaussian_labels))


def label_accuracy_3d(gaussian_labels: np.ndarray, aligned_means: np.ndarray, gt_xyz: np.ndarray,
                      gt_labels: np.ndarray) -> float:
    """``label_accuracy`` against the label of the true surface point (``gt_points.ply``, (M, 3) metres and (M,)
    labels) nearest to each aligned centre (N, 3) metres (the smallest label at a tie)."""
    return label_accuracy(gaussian_labels, nearest_neighbours(aligned_means, gt_xyz, np.asarray(gt_labels))[1])


def confusion(pred: np.ndarray, true: np.ndarray, n: int = NUM_CLASSES) -> np.ndarray:
    """(n, n) int64 counts, row = true class, column = predicted class."""
    p, t = np.asarray(pred).ravel().astype(np.int64), np.asarray(true).ravel().astype(np.int64)
    ok = (t >= 0) & (t < n) & (p >= 0) & (p < n)
    return np.bincount(t[ok] * n + p[ok], minlength=n * n).reshape(n, n)


def iou_from_confusion(cm: np.ndarray, classes=None) -> dict:
    """{class id: IoU} from a confusion matrix (None where the class is in neither truth nor prediction)."""
    classes = range(len(cm)) if classes is None else classes
    out = {}
    for c in classes:
        inter = cm[c, c]
        union = cm[c, :].sum() + cm[:, c].sum() - inter
        out[int(c)] = float(inter / union) if union else None
    return out


def iou_per_class(pred_labels: np.ndarray, true_labels: np.ndarray, classes) -> dict:
    """{class id: IoU} of two label maps of one shape over ``classes`` (None where a class is absent from both)."""
    pred_labels, true_labels = np.asarray(pred_labels), np.asarray(true_labels)
    if pred_labels.shape != true_labels.shape:
        raise InputError(f"label maps differ in shape: {pred_labels.shape} and {true_labels.shape}")
    n = max(int(max(classes, default=0)) + 1, int(pred_labels.max(initial=0)) + 1, int(true_labels.max(initial=0)) + 1)
    return iou_from_confusion(confusion(pred_labels, true_labels, n), classes)


def mean_iou(ious: dict, present=None) -> float | None:
    """Mean of the IoUs of ``present`` classes (default: those with a value)."""
    keys = [k for k in ious if ious[k] is not None] if present is None else list(present)
    vals = [ious[k] or 0.0 for k in keys]
    return float(np.mean(vals)) if vals else None
