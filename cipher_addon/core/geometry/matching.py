"""Descriptor matching shared by pair selection and two-view reconstruction (OpenCV + numpy)."""
from __future__ import annotations

import cv2
import numpy as np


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
