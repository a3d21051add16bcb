"""The descriptor matcher (``matching.mutual_matches``, one float32 product of the descriptors) returns exactly
the matches of OpenCV's brute-force matcher (``bf_mutual_matches``), in the same order: on real frames' SIFT and ORB
features (the reconstruction's and the selection's detectors), and where distances tie."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.geometry.matching import (NORMS, bf_mutual_matches, detect_features, distance_table,
                                                        exact_descriptors, mutual_matches)

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
PAIRS = [("tum_fr1_xyz_pair/img_prev.png", "tum_fr1_xyz_pair/img_curr.png"),
         ("sewer_cctv_clips/4_3_right/4_3_right_93400.png", "sewer_cctv_clips/4_3_right/4_3_right_93490.png"),
         ("sewer_stills/00212205.png", "sewer_stills/00212206.png")]


def _grey(name):
    path = REAL / name
    if not path.is_file():
        pytest.fail(f"the real frame {path} is missing (../shared/data/real/)")
    clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
    return clahe.apply(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))


def _same(desc_a, desc_b, norm, ratio):
    """The matches, the same found fresh, from the frames' kept ``exact_descriptors`` and by OpenCV's matcher."""
    slow = bf_mutual_matches(desc_a, desc_b, norm, ratio)
    kept = (exact_descriptors(desc_a, norm), exact_descriptors(desc_b, norm))
    for fast in (mutual_matches(desc_a, desc_b, norm, ratio), mutual_matches(desc_a, desc_b, norm, ratio, kept)):
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
    return len(slow[0])


@pytest.mark.parametrize("pair", PAIRS)
@pytest.mark.parametrize("kind, max_features", [("sift", 4000), ("orb", 600), ("orb", 4000)])
def test_real_frames_give_the_brute_force_matches(pair, kind, max_features):
    desc = [detect_features(_grey(name), None, kind, max_features, max_features)[1] for name in pair]
    assert distance_table(*desc, NORMS[kind]) is not None                # the fast path, not the fallback
    for ratio in (0.8, 0.9):
        assert _same(*desc, NORMS[kind], ratio) > 20


def test_distances_are_opencvs():
    """The table holds OpenCV's distances bit for bit (squared, for L2)."""
    grey = [_grey(name) for name in PAIRS[0]]
    for kind in ("sift", "orb"):
        desc = [detect_features(g, None, kind, 500, 500)[1] for g in grey]
        table = distance_table(*desc, NORMS[kind])
        ref = np.array([[m.distance for m in row]
                        for row in cv2.BFMatcher(NORMS[kind]).knnMatch(*desc, k=len(desc[1]))], np.float32)
        order = np.array([[m.trainIdx for m in row] for row in cv2.BFMatcher(NORMS[kind]).knnMatch(*desc,
                                                                                                   k=len(desc[1]))])
        mine = np.take_along_axis(table, order, axis=1)
        assert np.array_equal(np.sqrt(mine) if kind == "sift" else mine, ref)


def test_ties_go_as_opencvs():
    """Duplicated descriptors tie exactly: the nearest and the cross-check pick the first of equals, as OpenCV does,
    and a tie for the nearest fails the ratio test in both."""
    rng = np.random.default_rng(0)
    sift = rng.integers(0, 40, (300, 128)).astype(np.float32)
    orb = rng.integers(0, 256, (300, 32)).astype(np.uint8)
    for desc, norm in ((sift, cv2.NORM_L2), (orb, cv2.NORM_HAMMING)):
        a = desc[rng.integers(0, 300, 400)]                              # repeats in a: ties for the cross-check
        b = np.concatenate([desc, desc[rng.integers(0, 300, 50)]])       # repeats in b: ties for the nearest
        b = b[rng.permutation(len(b))]
        noise = rng.integers(-1, 2, a.shape)
        noisy = np.clip(a.astype(int) + noise, 0, 255).astype(desc.dtype)
        for query in (a, noisy):
            assert _same(query, b, norm, 0.8) > 10
            assert _same(b, query, norm, 0.8) > 10


def test_descriptors_it_cannot_hold_exactly_go_to_opencv():
    rng = np.random.default_rng(1)
    real_valued = rng.random((50, 128), dtype=np.float32)
    large = rng.integers(0, 2000, (50, 128)).astype(np.float32)
    for desc in (real_valued, large):
        assert distance_table(desc, desc[::-1].copy(), cv2.NORM_L2) is None
        _same(desc, desc[::-1].copy(), cv2.NORM_L2, 0.8)


def test_too_few_descriptors_give_no_matches():
    one = np.zeros((1, 128), np.float32)
    for a, b in ((None, one), (one, one), (np.zeros((5, 128), np.float32), None)):
        ia, ib = mutual_matches(a, b, cv2.NORM_L2, 0.8)
        assert len(ia) == len(ib) == 0
