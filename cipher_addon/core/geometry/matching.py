"""Feature detection and descriptor matching shared by pair selection and two-view reconstruction (OpenCV +
numpy)."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

DETECTOR_THRESHOLDS = {"orb": (20, 12, 7, 4, 2), "sift": (0.04, 0.02, 0.01, 0.005, 0.0025)}
"""The detector thresholds ``detect_features`` tries in turn, highest first: ORB's FAST threshold (grey levels),
SIFT's contrast threshold."""
NORMS = {"orb": cv2.NORM_HAMMING, "sift": cv2.NORM_L2}
"""The descriptor distance of each detector."""


def detect_features(grey: np.ndarray, mask: np.ndarray | None, kind: str, max_features: int, min_features: int
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """ORB or SIFT (``kind``) features of a uint8 grey image outside the uint8 ``mask``'s zeros (None: everywhere),
    at most ``max_features``, the detector's threshold lowered (``DETECTOR_THRESHOLDS``) until ``min_features`` are
    found or the lowest is reached -> ((N, 2) float32 pixel positions, (N, D) descriptors or None)."""
    if kind == "orb":
        make = lambda t: cv2.ORB_create(nfeatures=max_features, fastThreshold=t, edgeThreshold=15, patchSize=15)
    else:
        make = lambda t: cv2.SIFT_create(nfeatures=max_features, contrastThreshold=t)
    for threshold in DETECTOR_THRESHOLDS[kind]:
        keypoints, descriptors = make(threshold).detectAndCompute(grey, mask)
        if len(keypoints) >= min_features:
            break
    if descriptors is None:
        return np.zeros((0, 2), np.float32), None
    return np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2), descriptors


EXACT_FLOAT32 = 2 ** 24
"""Integers below this are exact in float32, and so are sums of them that stay below it."""


SPLIT_TABLE = 1_000_000
"""A distance table of at least this many entries is computed in two threads, half the rows each (the
reconstruction's 4000 SIFT features a frame; the selection's 600 ORB features stay in one)."""


def mutual_matches(desc_a: np.ndarray | None, desc_b: np.ndarray | None, norm: int, ratio: float,
                   exact: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of matches a -> b that pass Lowe's ratio test and are also b's best in a
    (cross-check), in increasing ia. ``norm``: cv2.NORM_HAMMING or cv2.NORM_L2. The same matches as OpenCV's
    brute-force matcher (``bf_mutual_matches``, what this was; tests/core/test_matching.py compares them), from one
    float32 product of the descriptors (``distance_table``) where its distances are exact, else by that matcher.
    ``exact``: (a's, b's) ``exact_descriptors`` (None: not exact), from a caller that matches each frame many times
    and keeps them."""
    if desc_a is None or desc_b is None or len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    exact_a, exact_b = exact or (exact_descriptors(desc_a, norm), exact_descriptors(desc_b, norm))
    if exact_a is None or exact_b is None:
        return bf_mutual_matches(desc_a, desc_b, norm, ratio)
    (a, sq_a), (b, sq_b) = exact_a, exact_b
    table = _shifted_table(a, b, sq_b)                                  # each row's distances less |a|^2
    rows = np.arange(len(table))
    best = np.argmin(table, axis=1)                                      # the first of equals, as OpenCV's
    nearest = table[rows, best] + sq_a
    table[rows, best] = np.inf
    second = table.min(axis=1) + sq_a
    if norm == cv2.NORM_L2:                                             # OpenCV's distances: float32 square roots
        nearest, second = np.sqrt(nearest), np.sqrt(second)
    passed = nearest.astype(float) < ratio * second.astype(float)
    ia, ib = rows[passed], best[passed]
    if not len(ia):
        return ia, ib
    # Each matched b's nearest a: the same distances as the table's columns, as rows (a column gather is slow).
    mutual = np.argmin(_shifted_table(b[ib], a, sq_a), axis=1) == ia
    return ia[mutual], ib[mutual]


def distance_table(desc_a: np.ndarray, desc_b: np.ndarray, norm: int) -> np.ndarray | None:
    """(Na, Nb) float32 distances between (Na, D) and (Nb, D) descriptors, exactly as OpenCV's brute-force matcher
    computes them, from one matrix product: Hamming distances of uint8 bit strings (``norm`` cv2.NORM_HAMMING)
    as popcount(a) + popcount(b) - 2 a.b of their bits, or squared L2 distances (cv2.NORM_L2; the matcher's are their
    square roots) as |a|^2 + |b|^2 - 2 a.b of integer-valued descriptors (SIFT's are: whole numbers up to 255,
    |a|^2 about 512^2) small enough that every term, partial sum and OpenCV's own sum of squared differences is an
    integer below ``EXACT_FLOAT32``. None when the descriptors are not such (real-valued, too large, another norm)."""
    exact_a, exact_b = exact_descriptors(desc_a, norm), exact_descriptors(desc_b, norm)
    if exact_a is None or exact_b is None:
        return None
    (a, sq_a), (b, sq_b) = exact_a, exact_b
    table = _shifted_table(a, b, sq_b)
    table += sq_a[:, None]
    return table


def exact_descriptors(desc: np.ndarray, norm: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(N, D) descriptors as float32 vectors whose products and squared lengths are exact (``distance_table``)
    -> ((N, D) vectors, (N,) squared lengths, both float32), or None: real-valued, too large, another norm. A
    frame's are the same whatever it is matched with: callers matching it many times keep them."""
    if norm == cv2.NORM_HAMMING and desc.dtype == np.uint8:
        vectors = np.unpackbits(desc, axis=1).astype(np.float32)
    elif norm == cv2.NORM_L2 and desc.dtype == np.float32:
        if not np.array_equal(desc, np.rint(desc)):
            return None
        vectors = desc
    else:
        return None
    sq = (vectors.astype(np.float64) ** 2).sum(axis=1)
    if len(sq) and 4 * sq.max() >= EXACT_FLOAT32:
        return None
    return vectors, sq.astype(np.float32)


def _shifted_table(a: np.ndarray, b: np.ndarray, sq_b: np.ndarray) -> np.ndarray:
    """(Na, Nb) float32 |b|^2 - 2 a.b of ``exact_descriptors``: each row's distances less its |a|^2, an exact shift
    (the same order and ties along a row; one pass over the table fewer, and the -2 folded into b), computed in
    two threads, half the rows each, from ``SPLIT_TABLE`` entries."""
    table = np.empty((len(a), len(b)), np.float32)
    minus_2b = -2 * b

    def rows(block):
        part = table[block]
        np.matmul(a[block], minus_2b.T, out=part)
        part += sq_b[None]

    if table.size < SPLIT_TABLE:
        rows(slice(None))
    else:
        with ThreadPoolExecutor(2) as pool:                             # numpy's product releases the GIL
            list(pool.map(rows, [slice(0, len(a) // 2), slice(len(a) // 2, None)]))
    return table


def bf_mutual_matches(desc_a: np.ndarray, desc_b: np.ndarray, norm: int,
                      ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """``mutual_matches`` by OpenCV's brute-force matcher (k = 2 nearest, then each matched b's nearest in a):
    the slow, obviously correct reference, and the matcher for descriptors ``distance_table`` cannot hold."""
    empty = np.zeros(0, int), np.zeros(0, int)
    bf = cv2.BFMatcher(norm)
    ab = [m[0] for m in bf.knnMatch(desc_a, desc_b, k=2) if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if not ab:
        return empty
    ia = np.array([m.queryIdx for m in ab], int)
    ib = np.array([m.trainIdx for m in ab], int)
    back = np.array([m.trainIdx for m in bf.match(desc_b[ib], desc_a)], int)
    mutual = back == ia
    return ia[mutual], ib[mutual]
