"""Reconstruction on the real CCTV clips in ../shared/data/real/: it matches a pair at least as robustly as the
selection that passed it, and a pair it then cannot use fails for its geometry (a turn of the camera head without
travel), not for want of matches; what it does reconstruct of such a turn is flagged."""
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.geometry.two_view import match_features
from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.selection.pairs import SelectionConfig, SelectionRefused, select_pair

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
CLIPS = ["sewer_cctv_pan", "sewer_cctv_clips/1_16_left", "sewer_cctv_clips/4_3_right", "sewer_cctv_clips/8_3_right"]


def _selection(clip):
    path = REAL / clip
    if not path.is_dir():
        pytest.fail(f"the real clip {path} is missing (../shared/data/real/)")
    source = open_source(path)
    try:
        selection = select_pair(source)
    except SelectionRefused:
        return None, None
    return selection, selection.source_of(source)


@pytest.mark.parametrize("clip", CLIPS)
def test_reconstruction_matches_what_the_selection_matched(clip):
    """Every pair the selection passes: the reconstruction's matches (SIFT, and ORB where SIFT finds few), judged
    as the selection judges its own (a fundamental matrix by RANSAC within 0.4 % of the diagonal), agree with one
    motion at least as often. Measured: 4_3_right (6, 7) 150 against 25, (7, 9) 132 against 28; 8_3_right (0, 1)
    220 against 50, where SIFT alone gave 35."""
    selection, source = _selection(clip)
    if selection is None:
        return                                                      # refused at selection: nothing to match
    for c in selection.ranked(SelectionConfig().max_candidates):
        frames = source.read((c.a, c.b))
        h, w = frames[c.a].shape[:2]
        grey = [cv2.cvtColor(frames[i], cv2.COLOR_RGB2GRAY) for i in (c.a, c.b)]
        pa, pb = match_features(*grey, ignore=selection.overlay_at(w, h))
        _, inliers = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 0.004 * np.hypot(w, h), 0.99, 200)
        assert inliers is not None and inliers.sum() >= c.inliers, (c.a, c.b, len(pa), c.inliers)


@pytest.mark.parametrize("clip", ["sewer_cctv_clips/4_3_right", "sewer_cctv_clips/8_3_right"])
def test_a_turn_of_the_camera_head_is_refused_for_its_geometry_or_flagged(clip, tmp_path):
    """The selection passes pairs of these clips, in which the head turns and the crawler stands still. A pair
    tried and given up names its geometry (no depth, points behind the cameras), never too few matches agreeing
    with one motion; a reconstruction of such a turn carries a warning."""
    from cipher.cipher_addon.core.run.config import RunConfig
    from cipher.cipher_addon.core.run.job import run
    from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig

    cfg = RunConfig(reconstruction=ReconstructConfig(refine_steps=0), semantics=False)
    try:
        result = run(REAL / clip, tmp_path, cfg)
    except SelectionRefused as e:
        reasons = str(e)
        assert "no pair that passed could be reconstructed" in reasons or "no pair of frames" in reasons
        assert re.search(r"only \d+ of \d+ matches agree", reasons) is None, reasons
    else:
        assert result.metrics.warnings, result.metrics
