"""Joining two reconstructed pairs: the similarity that carries the later pair's frame into the earlier one's,
from the points both pairs give a depth (3D-3D, RANSAC over Umeyama fits), and the per-frame features
it and the bundle adjustment match with."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..base.conventions import unproject
from ..base.errors import InputError
from ..geometry.align import Sim3, umeyama
from ..geometry.matching import mutual_matches
from ..geometry.two_view import ReconstructionError
from ..splats.reconstruct import Reconstruction

RANSAC_ROUNDS = 300
"""random three-point fits tried per link"""
SAME_FRAME_STEP = 4
"""a frame both pairs hold is sampled every this many pixels (its pixels are their own correspondences)"""


@dataclass
class Features:
    """A chosen frame's SIFT keypoints ``points`` (N, 2) float64 pixels (OpenCV convention) and ``descriptors``
    (N, 128) float32."""
    points: np.ndarray
    descriptors: np.ndarray


def detect(rgb: np.ndarray, count: int, ignore: np.ndarray | None = None) -> Features:
    """SIFT features of an (H, W, 3) uint8 frame, CLAHE-normalised as the reconstruction matches them, none on the
    (H, W) bool ``ignore`` pixels."""
    grey = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    mask = None if ignore is None else np.where(ignore, 0, 255).astype(np.uint8)
    keypoints, descriptors = cv2.SIFT_create(nfeatures=count, contrastThreshold=0.01).detectAndCompute(grey, mask)
    if descriptors is None:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
    return Features(np.array([k.pt for k in keypoints], float).reshape(-1, 2), descriptors)


def verified_matches(a: Features, b: Features, threshold_px: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of mutual ratio-tested matches a -> b that agree with one fundamental matrix (MAGSAC)."""
    ia, ib = mutual_matches(a.descriptors, b.descriptors, cv2.NORM_L2, 0.8)
    if len(ia) < 15:
        return np.zeros(0, int), np.zeros(0, int)
    try:
        F, inliers = cv2.findFundamentalMat(a.points[ia], b.points[ib], cv2.USAC_MAGSAC, threshold_px, 0.999, 2000)
    except cv2.error:
        return np.zeros(0, int), np.zeros(0, int)
    if F is None or inliers is None:
        return np.zeros(0, int), np.zeros(0, int)
    keep = inliers.ravel() > 0
    return ia[keep], ib[keep]


TRAVEL_MIN_IN_FRONT = 0.5
"""a pair travels when at least this share of its verified matches (``verified_matches``: one fundamental matrix)
fit the essential matrix of the known intrinsics and triangulate in front of both cameras. A turn of the head
without travel leaves the essential matrix undetermined: few fit it, and those at random depths. Measured with the
map's features on a crawler run's frames (scene 24 of the ablation, 256x144): pairs of a head turn 6-34 % (one
pair at the turn's slow start 87 %), pairs of a drive or from a stop into a drive 86-96 %; on a synthetic pipe a
pure turn of 6-10 degrees 0-9 %, 10 cm forward or back 85 %."""
MIN_TRAVEL_MATCHES = 15
"""fewer verified matches than this: too few to tell (``turn_without_travel`` says nothing)"""


def turn_without_travel(a: Features, b: Features, K: np.ndarray) -> str | None:
    """Why two frames' features say that the camera turned without travelling between them (``TRAVEL_MIN_IN_FRONT``
    with the map's (3, 3) ``K``), or None: it travelled, or too few matches to tell (the reconstruction, which
    matches more, then decides). A pre-check on SIFT features the map holds anyway: milliseconds, against the
    second or more a reconstruction takes to fail on such a pair."""
    ia, ib = verified_matches(a, b)
    if len(ia) < MIN_TRAVEL_MATCHES:
        return None
    try:
        E, mask = cv2.findEssentialMat(a.points[ia], b.points[ib], K, cv2.USAC_MAGSAC, 0.9999, 1.0)
        in_front = 0 if E is None or E.shape != (3, 3) else cv2.recoverPose(E, a.points[ia], b.points[ib], K,
                                                                            mask=mask)[0]
    except cv2.error:
        in_front = 0
    if in_front >= TRAVEL_MIN_IN_FRONT * len(ia):
        return None
    return (f"a turn without travel (pre-check: {in_front} of {len(ia)} verified SIFT matches fit the essential "
            "matrix in front of both cameras)")


@dataclass
class Link:
    """How a pair was joined to the previous one: ``sim3`` maps its reconstruction's world into the previous
    pair's; ``common`` correspondences of which ``inliers`` agree, with their median disagreement
    ``residual`` (fraction of the distance from the camera); ``shared_frame`` the frame both pairs hold, or None;
    ``method`` 'points' (fitted to the common points) or 'shared frame' (``through_shared_frame``: its common
    points are the frame's pixels both pairs give a depth)."""
    sim3: Sim3
    common: int
    inliers: int
    residual: float
    shared_frame: int | None
    method: str = "points"

    def to_json(self) -> dict:
        return {"scale": self.sim3.scale, "common_points": self.common, "inliers": self.inliers,
                "median_residual": self.residual, "shared_frame": self.shared_frame, "method": self.method}


LINK_MIN_AGREEING_SHARE = 0.05
"""a link on which fewer than this share of its common points agree, joining a pair whose direction of travel is
warned about (``ReconstructionInfo.direction_warning``), is not trusted (``untrusted``): such a pair's depths are
mostly completed from a pipe fitted to a wrong pose, and the similarity fitted to them lands anywhere. On the 54 maps of 22 generated
dolly and crawler runs at hand, the four links with 2.5-3.8 % agreeing were those of the two crawler runs that
mapped badly (share 1/3, scenes 10 and 43), each beside a pair uncertain by +-9 to +-50 degrees; they put a pair at
5-34 times its true length in the map (one 1.1 m off); the two links of 3.4 % and 5.6 % on good maps joined pairs
without that warning."""


MAX_SPEED_CHANGE = 20.0
"""a link that has the camera travel more than this many times faster or slower per frame in the later pair than
in the earlier one is not trusted (``untrusted``, the later pair blamed). On the maps at hand the changes between
neighbouring pairs of good maps lay within 0.12-7.95 times (stops and drives of crawler runs); the broken joins of
three crawler runs: 28, 92-109 and 0.02 times."""


MAX_SPEED_OVER_MEDIAN = 8.0
"""a pair whose camera travels more than this many times as far per video frame as the median pair's is not
trusted: the chain refuses it once ``SPEED_MEDIAN_MIN_PAIRS`` pairs are accepted (against their median, the speed
measured from its first frame's camera as the map already holds it: ``chain.speeds_per_frame``), and the finished
map warns of one that still gets through (against every pair's median, ``job._speed_jumps``). A crawler's or a
dolly's speed varies, but not so: on the 41 maps of generated runs at hand at most 4.8 times the whole map's median
on the 34 with a trajectory error of 4.3 % of the path or less (4.4 times the median of the pairs before it),
10.3-2271 times on the 7 with 10.8-17.5 %. Such a pair's own step may look ordinary: crawler scene 10 of share 1/3
had frames 130-136 at 1.2 times the chain's median on their own cameras (0.08 m apart, truly 0.07 m), and 30 times
from frame 130 as the previous pair placed it: the join, fitted to its points, put the frame both pairs hold 2.8 m
from where the previous pair had it."""
SPEED_MEDIAN_MIN_PAIRS = 3
"""the chain compares a pair's speed with the median of the pairs accepted before it from this many on"""


def untrusted(link: Link, earlier: tuple[tuple[int, int], Reconstruction],
              later: tuple[tuple[int, int], Reconstruction]) -> tuple[str, str] | None:
    """Why ``link`` of the pair ``later`` to ``earlier`` ((frames, reconstruction) each) is not trusted
    (``LINK_MIN_AGREEING_SHARE``, ``MAX_SPEED_CHANGE``) -> (the pair to blame: 'later' or 'earlier', one
    sentence), or None."""
    (frames_e, rec_e), (frames_l, rec_l) = earlier, later
    speed = link.sim3.scale * (frames_e[1] - frames_e[0]) / max(frames_l[1] - frames_l[0], 1)
    if not 1 / MAX_SPEED_CHANGE <= speed <= MAX_SPEED_CHANGE:
        return "later", (f"it has the camera travel {speed:.3g} times as far per frame as in the previous pair")
    share = link.inliers / max(link.common, 1)
    uncertain = [name for name, rec in (("later", rec_l), ("earlier", rec_e))
                 if rec.info.direction_warning]
    if share >= LINK_MIN_AGREEING_SHARE or not uncertain:
        return None
    rec = rec_l if uncertain[0] == "later" else rec_e
    return uncertain[0], (f"only {link.inliers} of its {link.common} common points ({100 * share:.1f} %) agree with "
                          f"the join, and the {uncertain[0]} pair leaves its direction of travel uncertain "
                          f"(+-{rec.info.pose_rms_direction_deg:.0f} degrees; three in four fits of halves of its "
                          f"matches turn it by {rec.info.pose_halves_direction_deg:.0f} or more)")


def _points_at(rec: Reconstruction, view: int, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixels of a view -> ((N, 3) points in the reconstruction's world, (N,) bool: with a depth, verified or
    completed from the pipe: the RANSAC sorts out the completions that are off)."""
    h, w = rec.depth.shape[1:]
    uv = np.clip(np.rint(pixels).astype(int), 0, [w - 1, h - 1])
    depth = rec.depth[view][uv[:, 1], uv[:, 0]]
    ok = depth > 0
    return unproject(depth, rec.K, rec.c2w_gl[view], uv.astype(float)), ok


def correspondences(earlier: tuple[tuple[int, int], Reconstruction], later: tuple[tuple[int, int], Reconstruction],
                    features: dict[int, Features]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int | None]:
    """Points both pairs place, over every frame of one matched with every frame of the other (a frame both hold:
    its own pixels) -> ((N, 3) in the later pair's world, (N, 3) in the earlier's, (N,) their distances
    from the earlier pair's camera, the shared frame or None)."""
    src, dst, reach, shared = [], [], [], None
    (frames_e, rec_e), (frames_l, rec_l) = earlier, later
    for ve, fe in enumerate(frames_e):
        for vl, fl in enumerate(frames_l):
            if fe == fl:
                shared = fe
                h, w = rec_e.depth.shape[1:]
                v, u = np.mgrid[0:h:SAME_FRAME_STEP, 0:w:SAME_FRAME_STEP]
                pe = pl = np.stack([u.ravel(), v.ravel()], 1).astype(float)
            else:
                ie, il = verified_matches(features[fe], features[fl])
                pe, pl = features[fe].points[ie], features[fl].points[il]
            xe, ok_e = _points_at(rec_e, ve, pe)
            xl, ok_l = _points_at(rec_l, vl, pl)
            ok = ok_e & ok_l
            src.append(xl[ok])
            dst.append(xe[ok])
            reach.append(np.linalg.norm(xe[ok] - rec_e.c2w_gl[ve][:3, 3], axis=1))
    return np.concatenate(src), np.concatenate(dst), np.concatenate(reach), shared


def through_shared_frame(earlier, later, shared: int, min_points: int, tolerance: float) -> Link | None:
    """The link that puts the later pair's camera of the frame both pairs hold onto the earlier pair's (its
    rotation and centre), scaled by the median ratio of the two pairs' depths at that frame's pixels where both
    give one (ratios within ``tolerance`` of it agree, and give the scale again) -> None when fewer than
    ``min_points`` pixels agree. (frames, reconstruction) each; ``shared`` the frame."""
    (frames_e, rec_e), (frames_l, rec_l) = earlier, later
    view_e, view_l = frames_e.index(shared), frames_l.index(shared)
    depth_e, depth_l = rec_e.depth[view_e], rec_l.depth[view_l]
    both = (depth_e > 0) & (depth_l > 0)
    if both.sum() < min_points:
        return None
    ratio = depth_e[both] / depth_l[both]
    agree = np.abs(ratio / np.median(ratio) - 1) < tolerance
    if agree.sum() < min_points:
        return None
    scale = float(np.median(ratio[agree]))
    c2w_e, c2w_l = rec_e.c2w_gl[view_e], rec_l.c2w_gl[view_l]
    R = c2w_e[:3, :3] @ c2w_l[:3, :3].T
    sim3 = Sim3(scale, R, c2w_e[:3, 3] - scale * R @ c2w_l[:3, 3])
    return Link(sim3, int(both.sum()), int(agree.sum()), float(np.median(np.abs(ratio[agree] / scale - 1))), shared,
                "shared frame")


def join(earlier, later, features: dict[int, Features], min_points: int, tolerance: float) -> Link:
    """The ``Link`` of the pair ``later`` ((frames, reconstruction)) to ``earlier``: RANSAC over three-point
    Umeyama fits of ``correspondences``, refitted on the inliers of the best; where too few agree and the pairs hold
    a frame in common, ``through_shared_frame`` (a dark culvert's pairs verify few pixels of it: too few for the
    three-point fits, enough for one ratio). ``ReconstructionError`` when fewer than ``min_points`` agree either way:
    the pairs share too little view."""
    src, dst, reach, shared = correspondences(earlier, later, features)
    try:
        return _fitted(src, dst, reach, shared, min_points, tolerance, (earlier[0], later[0]))
    except ReconstructionError:
        link = None if shared is None else through_shared_frame(earlier, later, shared, min_points, tolerance)
        if link is None:
            raise
        return link


def _fitted(src, dst, reach, shared, min_points: int, tolerance: float, frames) -> Link:
    """``join``'s RANSAC over three-point Umeyama fits of the correspondences (N, 3) ``src`` -> ``dst`` (``reach``
    (N,) their distances from the earlier camera); ``frames`` the earlier and later pairs' frames."""
    (earlier, later) = frames
    refuse = ReconstructionError(f"frames {later[0]} and {later[1]} share too little view with the previous "
                                 f"pair (frames {earlier[0]} and {earlier[1]}): {len(src)} points both place")
    if len(src) < min_points:
        raise refuse
    rng = np.random.default_rng(0)
    best = np.zeros(len(src), bool)
    for _ in range(RANSAC_ROUNDS):
        pick = rng.choice(len(src), 3, replace=False)
        try:
            fit = umeyama(src[pick], dst[pick])
        except InputError:
            continue
        agree = np.linalg.norm(fit.apply(src) - dst, axis=1) < tolerance * reach
        if agree.sum() > best.sum():
            best = agree
    if best.sum() < min_points:
        raise refuse
    for _ in range(3):                                                   # refit on the inliers until they settle
        fit = umeyama(src[best], dst[best])
        error = np.linalg.norm(fit.apply(src) - dst, axis=1) / reach
        best = error < tolerance
        if best.sum() < min_points:
            raise refuse
    return Link(fit, len(src), int(best.sum()), float(np.median(error[best])), shared)
