"""Feature detection and descriptor matching shared by pair selection and two-view reconstruction (OpenCV +
numpy)."""
from __future__ import annotations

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


def mutual_matches(desc_a: np.ndarray | None, desc_b: np.ndarray | None, norm: int,
                   ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of matches a -> b that pass Lowe's ratio test and are also b's best in a
    (cross-check; only the matched b's are queried back). ``norm``: cv2.NORM_HAMMING or cv2.NORM_L2."""
    empty = np.zeros(0, int), np.zeros(0, int)
    if desc_a is None or desc_b is None or len(desc_a) < 2 or len(desc_b) < 2:
        return empty
    bf = cv2.BFMatcher(norm)
    ab = [m[0] for m in bf.knnMatch(desc_a, desc_b, k=2) if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if not ab:
        return empty
    ia = np.array([m.queryIdx for m in ab], int)
    ib = np.array([m.trainIdx for m in ab], int)
    back = np.array([m.trainIdx for m in bf.match(desc_b[ib], desc_a)], int)
    mutual = back == ia
    return ia[mutual], ib[mutual]
