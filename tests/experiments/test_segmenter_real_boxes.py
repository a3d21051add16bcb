"""The real-stills scorer (experiments/segmenter_training/real_boxes.py): YOLO boxes read into pixels, a box's
share of matching pixels, per-class shares found; on a hand-built case and on the real sewer stills."""
import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.base.labels import CLASS_NAMES
from cipher.cipher_addon.core.semantics import segmenter as seg
from cipher.experiments.segmenter_training.real_boxes import (MIN_SHARE, REAL_STILLS, Box, box_share,
                                                              evaluate_real_boxes, main, read_boxes, score_boxes)

JOINT, POLE, DEBRIS, WALL = (CLASS_NAMES.index(c) for c in ("joint", "pole", "debris", "wall"))


def test_yolo_boxes_become_pixel_bounds(tmp_path):
    """Centre and size in fractions of the image -> pixel bounds, clipped to the image."""
    f = tmp_path / "a.txt"
    f.write_text("0 0.5 0.5 0.5 0.25\n1 0.05 0.9 0.2 0.4\n\n")
    boxes = read_boxes(f, 200, 100)
    assert boxes == [Box("joint", 50, 38, 150, 62), Box("obstacle", 0, 70, 30, 100)]
    f.write_text("2 0.5 0.5 0.1 0.1\n")
    with pytest.raises(InputError, match="class 2"):
        read_boxes(f, 200, 100)
    f.write_text("0 0.5 0.5\n")
    with pytest.raises(InputError, match="class cx cy w h"):
        read_boxes(f, 200, 100)


def test_hand_built_boxes_are_scored_by_their_matching_pixels():
    """A 20x20 joint box with 20 joint pixels (5 %: found), one with 19 (not); an obstacle box found by pole and
    debris pixels together (3 + 3 of 100), one whose pixels are joint (a wrong class: not found)."""
    labels = np.full((60, 60), WALL, np.uint8)
    labels[0, 0:20] = JOINT                                     # box A: 20 of 400
    labels[20, 20:39] = JOINT                                   # box B: 19 of 400
    labels[40, 40:43] = POLE
    labels[41, 40:43] = DEBRIS                                  # box C: 6 of 100
    labels[50:60, 0:10] = JOINT                                 # box D: joint, not an obstacle class
    boxes = [Box("joint", 0, 0, 20, 20), Box("joint", 20, 20, 40, 40), Box("obstacle", 40, 40, 50, 50),
             Box("obstacle", 0, 50, 10, 60)]
    assert box_share(labels, boxes[0]) == pytest.approx(MIN_SHARE)
    r = score_boxes([labels], [boxes])
    assert [b["found"] for b in r["per_box"]] == [True, False, True, False]
    assert [b["share"] for b in r["per_box"]] == pytest.approx([0.05, 0.0475, 0.06, 0.0])
    assert r["joint"] == {"found": 1, "boxes": 2, "share": 0.5}
    assert r["obstacle"] == {"found": 1, "boxes": 2, "share": 0.5}
    assert score_boxes([labels], [[]])["joint"]["share"] is None


@pytest.mark.skipif(not REAL_STILLS.is_dir(), reason="the real stills (../shared/data/real/) are not here")
def test_real_stills_are_scored(capsys):
    """The shipped segmenter on the 8 real stills: all 7 joint and 14 obstacle boxes scored, each box's share
    is that of its matching pixels in the prediction; the command prints the same counts."""
    model = seg.load_segmenter()
    r = evaluate_real_boxes(model)
    assert len(r["images"]) == 8
    assert (r["joint"]["boxes"], r["obstacle"]["boxes"]) == (7, 14)
    assert all(0.0 <= b["share"] <= 1.0 and b["found"] == (b["share"] >= MIN_SHARE) for b in r["per_box"])
    assert r["joint"]["found"] == sum(b["found"] for b in r["per_box"] if b["kind"] == "joint")
    assert all(sum(s.values()) == pytest.approx(1.0) for s in r["class_shares"])
    assert main([]) == 0
    out = capsys.readouterr().out
    assert f"joint: {r['joint']['found']} of 7 boxes found" in out
    assert f"obstacle: {r['obstacle']['found']} of 14 boxes found" in out


def test_a_folder_without_labelled_stills_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="no labelled stills"):
        evaluate_real_boxes(None, tmp_path)
