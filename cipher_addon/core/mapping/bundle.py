"""The joint refinement of every chosen camera: tracks of SIFT features matched between nearby chosen frames,
triangulated from the chain's cameras, then COLMAP's bundle adjuster (pycolmap, Cauchy loss, intrinsics fixed)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..base.conventions import c2w_gl_to_w2c_cv, principal_point_to_file, w2c_cv_to_c2w_gl
from ..base.errors import ConfigError
from .components import components
from .link import Features, verified_matches

MIN_TRIANGULATION_DEG = 0.5
"""a track whose widest pair of rays meets at less than this is not triangulated (its depth is noise)"""


@dataclass
class Tracks:
    """Feature tracks: observation ``frame`` (M,) positions in the frame list, ``keypoint`` (M,) indices into
    that frame's features, ``track`` (M,) the track each belongs to (0 .. T-1)."""
    frame: np.ndarray
    keypoint: np.ndarray
    track: np.ndarray

    @property
    def count(self) -> int:
        return int(self.track.max()) + 1 if len(self.track) else 0


def build_tracks(features: list[Features], window: int) -> Tracks:
    """Matches of each frame with the next ``window`` frames (``link.verified_matches``), joined into tracks
    (union-find); a track holding two keypoints of one frame is dropped."""
    offsets = np.cumsum([0] + [len(f.points) for f in features])

    def matches():
        for i in range(len(features)):
            for j in range(i + 1, min(i + 1 + window, len(features))):
                ia, ib = verified_matches(features[i], features[j])
                yield from zip(offsets[i] + ia, offsets[j] + ib)

    roots = components(int(offsets[-1]), matches())
    frame = np.repeat(np.arange(len(features)), np.diff(offsets))
    keypoint = np.arange(len(roots)) - offsets[frame]
    _, track, size = np.unique(roots, return_inverse=True, return_counts=True)
    seen = size[track] >= 2
    frame, keypoint, track = frame[seen], keypoint[seen], track[seen]
    _, where, count = np.unique(track * len(features) + frame, return_inverse=True, return_counts=True)
    twice = np.unique(track[count[where.ravel()] > 1])
    keep = ~np.isin(track, twice)
    _, track = np.unique(track[keep], return_inverse=True)
    return Tracks(frame[keep], keypoint[keep], track.ravel())


def _project(points: np.ndarray, K: np.ndarray, w2c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world points, per-point (N, 4, 4) OpenCV w2c -> ((N, 2) pixels, (N,) depth)."""
    cam = np.einsum("nij,nj->ni", w2c[:, :3, :3], points) + w2c[:, :3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return cam[:, :2] / cam[:, 2:] * np.diag(K)[:2] + K[:2, 2], cam[:, 2]


def triangulate(tracks: Tracks, features: list[Features], K: np.ndarray, c2w: np.ndarray, max_error_px: float):
    """Each track's point from its two observations farthest apart in the frame list, with the cameras (N, 4, 4)
    c2w_gl; observations reprojected farther than ``max_error_px`` (or behind the camera) dropped, tracks left with
    fewer than two or too little parallax dropped -> (the tracks kept, renumbered; (T, 3) their points)."""
    w2c = np.stack([c2w_gl_to_w2c_cv(m) for m in c2w])
    pixels = np.stack([features[f].points[k] for f, k in zip(tracks.frame, tracks.keypoint)]) \
        if len(tracks.frame) else np.zeros((0, 2))
    order = np.lexsort((tracks.frame, tracks.track))
    first_of = np.searchsorted(tracks.track[order], np.arange(tracks.count))
    last_of = np.append(first_of[1:], len(order)) - 1
    first, last = order[first_of], order[last_of]
    points = np.zeros((tracks.count, 3))
    for fa, fb in set(zip(tracks.frame[first], tracks.frame[last])):
        sel = (tracks.frame[first] == fa) & (tracks.frame[last] == fb)
        X = cv2.triangulatePoints(K @ w2c[fa][:3], K @ w2c[fb][:3], pixels[first[sel]].T, pixels[last[sel]].T)
        points[sel] = (X[:3] / X[3]).T
    centres = c2w[:, :3, 3]
    rays = [points - centres[tracks.frame[i]] for i in (first, last)]
    cos = np.sum(rays[0] * rays[1], 1) / np.maximum(np.linalg.norm(rays[0], axis=1) * np.linalg.norm(rays[1], axis=1),
                                                     1e-12)
    wide = cos < np.cos(np.radians(MIN_TRIANGULATION_DEG))
    uv, z = _project(points[tracks.track], K, w2c[tracks.frame])
    good = (z > 0) & (np.linalg.norm(uv - pixels, axis=1) < max_error_px) & wide[tracks.track]
    counts = np.bincount(tracks.track[good], minlength=tracks.count)
    good &= counts[tracks.track] >= 2
    kept_tracks, renumbered = np.unique(tracks.track[good], return_inverse=True)
    return Tracks(tracks.frame[good], tracks.keypoint[good], renumbered.ravel()), points[kept_tracks]


@dataclass
class Adjusted:
    """The bundle adjustment's result: cameras (N, 4, 4) c2w_gl, points (T, 3), and what it measured."""
    c2w: np.ndarray
    points: np.ndarray
    report: dict


def reprojection_errors(tracks: Tracks, features: list[Features], points, K, c2w) -> np.ndarray:
    """(M,) pixel distance of every observation from its point's projection."""
    w2c = np.stack([c2w_gl_to_w2c_cv(m) for m in c2w])
    pixels = np.stack([features[f].points[k] for f, k in zip(tracks.frame, tracks.keypoint)])
    return np.linalg.norm(_project(points[tracks.track], K, w2c[tracks.frame])[0] - pixels, axis=1)


def bundle_adjust(features: list[Features], K: np.ndarray, size: tuple[int, int], c2w: np.ndarray, window: int,
                  max_error_px: float) -> Adjusted:
    """Tracks over the frames (``build_tracks``), triangulated from the cameras ``c2w`` (N, 4, 4) c2w_gl, and two
    rounds of pycolmap's bundle adjuster (the first camera fixed, and the distance of the second along one axis:
    COLMAP's TWO_CAMS_FROM_WORLD gauge); between them observations off by more than ``max_error_px`` are dropped.
    Frames are (width, height) ``size``; K (3, 3) OpenCV convention, kept fixed."""
    try:
        import pycolmap
    except ImportError:
        raise ConfigError("cipher map refines its cameras with COLMAP's bundle adjuster: install pycolmap "
                          "(pip install pycolmap)") from None
    tracks, points = triangulate(build_tracks(features, window), features, K, c2w, 4 * max_error_px)
    report = {"tracks_built": int(tracks.count)}
    if tracks.count < 10:
        report["skipped"] = f"only {tracks.count} tracks could be triangulated: the chain's cameras are kept"
        return Adjusted(c2w, points, report)
    before = reprojection_errors(tracks, features, points, K, c2w)
    report["reprojection_px_before"] = {"median": float(np.median(before)), "rms": float(np.sqrt(np.mean(before ** 2)))}
    rounds = []
    for round_ in range(2):
        if round_:
            good = reprojection_errors(tracks, features, points, K, c2w) < max_error_px
            counts = np.bincount(tracks.track[good], minlength=tracks.count)
            good &= counts[tracks.track] >= 2
            kept, renumbered = np.unique(tracks.track[good], return_inverse=True)
            tracks, points = Tracks(tracks.frame[good], tracks.keypoint[good], renumbered.ravel()), points[kept]
        c2w, points, summary = _solve(pycolmap, tracks, features, points, K, size, c2w)
        rounds.append({"tracks": int(tracks.count), "observations": int(len(tracks.track)), **summary})
    after = reprojection_errors(tracks, features, points, K, c2w)
    report.update(rounds=rounds, reprojection_px_after={"median": float(np.median(after)),
                                                        "rms": float(np.sqrt(np.mean(after ** 2)))},
                  mean_track_length=float(len(tracks.track) / max(tracks.count, 1)))
    return Adjusted(c2w, points, report)


def _solve(pycolmap, tracks: Tracks, features, points, K, size, c2w):
    """One bundle adjustment in pycolmap -> (c2w (N, 4, 4), points (T, 3), its summary)."""
    cx, cy = principal_point_to_file(K[0, 2], K[1, 2])                 # COLMAP: pixel centres at +0.5
    camera = pycolmap.Camera(model="PINHOLE", width=int(size[0]), height=int(size[1]),
                             params=[K[0, 0], K[1, 1], cx, cy], camera_id=1)
    recon = pycolmap.Reconstruction()
    recon.add_camera_with_trivial_rig(camera)
    for i, (f, m) in enumerate(zip(features, c2w)):
        w2c = c2w_gl_to_w2c_cv(m)
        image = pycolmap.Image(name=f"frame_{i:05d}", keypoints=f.points + 0.5, camera_id=1, image_id=i + 1)
        recon.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(w2c[:3, :3]), w2c[:3, 3]))
    ids = []
    order = np.argsort(tracks.track, kind="stable")
    starts = np.searchsorted(tracks.track[order], np.arange(tracks.count + 1))
    for t in range(tracks.count):
        track = pycolmap.Track()
        for o in order[starts[t]:starts[t + 1]]:
            track.add_element(int(tracks.frame[o]) + 1, int(tracks.keypoint[o]))
        ids.append(recon.add_point3D(points[t], track))
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = options.refine_principal_point = options.refine_extra_params = False
    options.print_summary = False
    options.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    options.ceres.loss_function_scale = 1.0
    config = pycolmap.BundleAdjustmentConfig()
    for i in range(len(features)):
        config.add_image(i + 1)
    config.set_constant_cam_intrinsics(1)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    summary = pycolmap.create_default_bundle_adjuster(options, config, recon).solve()
    adjusted = []
    for i in range(len(features)):
        w2c = np.eye(4)
        w2c[:3] = recon.image(i + 1).cam_from_world().matrix()
        adjusted.append(w2c_cv_to_c2w_gl(w2c))
    return (np.stack(adjusted), np.array([recon.point3D(p).xyz for p in ids]),
            {"termination": str(summary.termination_type).split(".")[-1],
             "usable": bool(summary.is_solution_usable())})
