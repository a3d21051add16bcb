"""The joint refinement of every chosen camera: tracks of SIFT features matched between nearby chosen frames,
triangulated from the chain's cameras, then rounds of COLMAP's bundle adjuster (pycolmap, Cauchy loss, intrinsics
fixed), each leaving out the observations the previous one put behind a camera, off their point or on nearly
parallel rays."""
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
    c2w_gl, then ``screen``ed with ``max_error_px`` -> (the tracks kept, renumbered; (T, 3) their points)."""
    w2c = np.stack([c2w_gl_to_w2c_cv(m) for m in c2w])
    pixels = _pixels(tracks, features)
    first, last = _ends(tracks)
    points = np.zeros((tracks.count, 3))
    for fa, fb in set(zip(tracks.frame[first], tracks.frame[last])):
        sel = (tracks.frame[first] == fa) & (tracks.frame[last] == fb)
        X = cv2.triangulatePoints(K @ w2c[fa][:3], K @ w2c[fb][:3], pixels[first[sel]].T, pixels[last[sel]].T)
        points[sel] = (X[:3] / X[3]).T
    return screen(tracks, features, points, K, c2w, max_error_px)[:2]


def _pixels(tracks: Tracks, features: list[Features]) -> np.ndarray:
    """(M, 2) pixel of every observation."""
    return np.stack([features[f].points[k] for f, k in zip(tracks.frame, tracks.keypoint)]) \
        if len(tracks.frame) else np.zeros((0, 2))


def _ends(tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
    """(T,) each track's observation in its first frame and in its last (indices into the observations)."""
    order = np.lexsort((tracks.frame, tracks.track))
    first_of = np.searchsorted(tracks.track[order], np.arange(tracks.count))
    last_of = np.append(first_of[1:], len(order))[:tracks.count] - 1
    return order[first_of], order[last_of]


def screen(tracks: Tracks, features: list[Features], points: np.ndarray, K: np.ndarray, c2w: np.ndarray,
           max_error_px: float) -> tuple[Tracks, np.ndarray, dict]:
    """The observations a bundle adjustment may use: those in front of their camera and reprojected within
    ``max_error_px``, of tracks left with two or more whose rays from the first and the last of them (cameras
    (N, 4, 4) c2w_gl, (T, 3) ``points``) meet at ``MIN_TRIANGULATION_DEG`` or more -> (the tracks kept,
    renumbered; their points; observations dropped by reason: 'behind' a camera, 'off' by more than
    ``max_error_px``, 'flat' (their track's rays nearly parallel) or 'lone' (the only one left of its track))."""
    w2c = np.stack([c2w_gl_to_w2c_cv(m) for m in c2w])
    uv, z = _project(points[tracks.track], K, w2c[tracks.frame])
    behind = ~(z > 0)
    off = ~behind & ~(np.linalg.norm(uv - _pixels(tracks, features), axis=1) < max_error_px)
    good = ~behind & ~off
    first = np.full(tracks.count, len(c2w))
    last = np.full(tracks.count, -1)
    np.minimum.at(first, tracks.track[good], tracks.frame[good])
    np.maximum.at(last, tracks.track[good], tracks.frame[good])
    lone = good & (first == last)[tracks.track]
    good &= ~lone
    seen = last > first
    rays = [points[seen] - c2w[ends[seen], :3, 3] for ends in (first, last)]
    cos = np.ones(tracks.count)
    cos[seen] = np.sum(rays[0] * rays[1], 1) / np.maximum(np.linalg.norm(rays[0], axis=1)
                                                          * np.linalg.norm(rays[1], axis=1), 1e-12)
    flat = good & ~(cos < np.cos(np.radians(MIN_TRIANGULATION_DEG)))[tracks.track]
    good &= ~flat
    kept_tracks, renumbered = np.unique(tracks.track[good], return_inverse=True)
    dropped = {"behind": int(behind.sum()), "off": int(off.sum()), "flat": int(flat.sum()), "lone": int(lone.sum())}
    return Tracks(tracks.frame[good], tracks.keypoint[good], renumbered.ravel()), points[kept_tracks], dropped


@dataclass
class Adjusted:
    """The bundle adjustment's result: cameras (N, 4, 4) c2w_gl, points (T, 3), and what it measured."""
    c2w: np.ndarray
    points: np.ndarray
    report: dict


def reprojection_errors(tracks: Tracks, features: list[Features], points, K, c2w) -> np.ndarray:
    """(M,) pixel distance of every observation from its point's projection."""
    w2c = np.stack([c2w_gl_to_w2c_cv(m) for m in c2w])
    return np.linalg.norm(_project(points[tracks.track], K, w2c[tracks.frame])[0] - _pixels(tracks, features), axis=1)


MAX_ROUNDS = 3
"""bundle adjustments at most: after each, the observations ``screen`` drops are left out of the next"""


def bundle_adjust(features: list[Features], K: np.ndarray, size: tuple[int, int], c2w: np.ndarray, window: int,
                  max_error_px: float) -> Adjusted:
    """Tracks over the frames (``build_tracks``), triangulated from the cameras ``c2w`` (N, 4, 4) c2w_gl, and up to
    ``MAX_ROUNDS`` rounds of pycolmap's bundle adjuster (Cauchy loss of 1 px; the first camera fixed, and the
    distance of the second along one axis: COLMAP's TWO_CAMS_FROM_WORLD gauge): after each, the observations
    ``screen`` drops with ``max_error_px`` (behind a camera, off, of nearly parallel rays) are left out of the next,
    until it drops none. The report's figures after it are over the observations kept, with those dropped after the
    last round counted apart (their errors would swamp an RMS). Frames are (width, height) ``size``; K (3, 3)
    OpenCV convention, kept fixed."""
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
    report["reprojection_px_before"] = _figures(reprojection_errors(tracks, features, points, K, c2w))
    rounds = []
    for _ in range(MAX_ROUNDS):
        adjusted, moved, summary = _solve(pycolmap, tracks, features, points, K, size, c2w)
        rounds.append({"tracks": int(tracks.count), "observations": int(len(tracks.track)), **summary})
        if not summary["usable"]:
            break
        c2w = adjusted
        tracks, points, dropped = screen(tracks, features, moved, K, c2w, max_error_px)
        rounds[-1]["dropped_after"] = dropped
        if not sum(dropped.values()):
            break
    report.update(rounds=rounds, reprojection_px_after=_figures(reprojection_errors(tracks, features, points, K,
                                                                                    c2w)),
                  mean_track_length=float(len(tracks.track) / max(tracks.count, 1)))
    return Adjusted(c2w, points, report)


def _figures(errors: np.ndarray) -> dict:
    """(M,) reprojection errors, pixels -> their median, 90th percentile and RMS."""
    return {"median": float(np.median(errors)), "p90": float(np.percentile(errors, 90)),
            "rms": float(np.sqrt(np.mean(errors ** 2))), "observations": int(len(errors))}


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
             "usable": bool(summary.is_solution_usable()), "brief": summary.brief_report()})


def frames_between(chosen: list[int], step: int) -> list[int]:
    """Every ``step``-th frame from the first of the sorted ``chosen`` frames to the last, less those chosen
    (none when ``step`` is 0)."""
    if step <= 0 or not chosen:
        return []
    taken = set(chosen)
    return [f for f in range(chosen[0], chosen[-1], step) if f not in taken]


def cameras_between(chosen: list[int], c2w: np.ndarray, frames: list[int]) -> np.ndarray:
    """(M, 4, 4) c2w_gl of ``frames`` (each within the span of the sorted ``chosen``, whose cameras are (N, 4, 4)
    ``c2w``): from the chosen frames either side, the centre on the line between theirs and the rotation along the
    shortest turn between theirs, in proportion to the frame's index."""
    out = []
    for f in frames:
        j = min(int(np.searchsorted(chosen, f, side="right")) - 1, len(chosen) - 2)
        w = (f - chosen[j]) / (chosen[j + 1] - chosen[j])
        a, b = c2w[j], c2w[j + 1]
        m = np.eye(4)
        m[:3, :3] = a[:3, :3] @ cv2.Rodrigues(w * cv2.Rodrigues(a[:3, :3].T @ b[:3, :3])[0])[0]
        m[:3, 3] = (1 - w) * a[:3, 3] + w * b[:3, 3]
        out.append(m)
    return np.stack(out) if out else np.zeros((0, 4, 4))


def adjust_with_frames_between(chosen: list[int], features: list[Features], c2w: np.ndarray,
                               between: dict[int, Features], K: np.ndarray, size: tuple[int, int], window: int,
                               max_error_px: float) -> Adjusted:
    """``bundle_adjust`` over the ``chosen`` frames (sorted; their ``features`` and cameras (N, 4, 4) ``c2w``) and
    the frames ``between`` them ({frame: features}; cameras from ``cameras_between``) together -> the chosen
    frames' cameras. A chosen frame matches only a few chosen frames on (a crawler's dark frames: SIFT matches
    fade within about 20 frames, 2-3 chosen ones), so their tracks are short and leave the adjustment a bend of
    the whole map that costs almost nothing; frames between them join the same features into longer tracks
    (crawler runs of the ablation, every 3rd frame, ``window`` 8, three runs each: scene 12 mean track length
    2.9 -> 4.1, trajectory error 1.4 -> 0.34 % of the path; scene 6 0.76 -> 0.25 %; scene 0 0.24 -> 0.20 % once,
    0.80-0.85 % twice: two optima, Ceres' threads pick one, so it is not the map's default yet)."""
    extra = sorted(between)
    if not extra:
        return bundle_adjust(features, K, size, c2w, window, max_error_px)
    frames = sorted(chosen + extra)
    where = {f: i for i, f in enumerate(frames)}
    given = {f: (feat, m) for f, feat, m in zip(chosen, features, c2w)}
    given.update({f: (between[f], m) for f, m in zip(extra, cameras_between(chosen, c2w, extra))})
    adjusted = bundle_adjust([given[f][0] for f in frames], K, size, np.stack([given[f][1] for f in frames]),
                             window, max_error_px)
    adjusted.report["frames_between"] = len(extra)
    return Adjusted(adjusted.c2w[[where[f] for f in chosen]], adjusted.points, adjusted.report)
