"""Interlaced input: the combing measure on real CCTV frames (progressive as delivered, combed when two of them are
woven into one frame) and the field rebuild against a direct per-row reference."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.io.interlace import (CHECK_FRAMES, COMBING_LIMIT, check_source, checked_frames, combing,
                                                   deinterlace)

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
CLIPS = [REAL / "sewer_cctv_pan", *sorted((REAL / "sewer_cctv_clips").iterdir())]


def weave(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """One interlaced frame: rows 0, 2, 4 ... of ``top``, rows 1, 3, 5 ... of ``bottom``."""
    out = top.copy()
    out[1::2] = bottom[1::2]
    return out


def test_the_rebuild_keeps_one_field_and_fills_the_other_from_its_neighbours():
    rng = np.random.default_rng(0)
    for h, field in ((9, 0), (9, 1), (10, 0), (10, 1)):
        image = rng.integers(0, 256, (h, 5, 3), dtype=np.uint8)
        out = deinterlace(image, field)
        kept = list(range(field, h, 2))
        for y in range(h):                                              # the reference, one row at a time
            if y in kept:
                want = image[y]
            else:
                above = max(k for k in kept if k < y) if y > kept[0] else kept[0]
                below = min(k for k in kept if k > y) if y < kept[-1] else kept[-1]
                want = (image[above].astype(int) + image[below] + 1) // 2
            np.testing.assert_array_equal(out[y], want, err_msg=f"h {h} field {field} row {y}")
        np.testing.assert_array_equal(deinterlace(out, field), out)   # only the kept field matters


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.name)
def test_real_cctv_clips_are_progressive_and_comb_when_woven(clip):
    """Measured: the four real clips 0.43-0.54, far under the limit; two of their frames 40 ms apart woven into
    one comb far over it."""
    source = open_source(clip)
    kept, found = check_source(source)
    assert found.field is None and kept is source and found.combing < 0.7 * COMBING_LIMIT, found
    assert found.frames == 10 and found.moving_fraction > 0.05
    grey = [g for _, g in source.frames(grey=True)]
    woven = [weave(a, b) for a, b in zip(grey[:-1], grey[1:])]
    ratio, _, _ = combing(woven)
    assert ratio > 2 * COMBING_LIMIT, ratio
    assert combing(deinterlace(w) for w in woven)[0] < COMBING_LIMIT


def test_an_interlaced_folder_is_read_rebuilt_from_its_top_field(tmp_path):
    rgb = [im for _, im in open_source(REAL / "sewer_cctv_pan").frames()]
    woven = [weave(a, b) for a, b in zip(rgb[:-1], rgb[1:])]
    for k, im in enumerate(woven):
        cv2.imwrite(str(tmp_path / f"frame_{k:02d}.png"), im[..., ::-1])
    source, found = check_source(open_source(tmp_path))
    assert found.field == 0 and found.to_json()["deinterlaced"] and "deinterlaced" in found.describe()
    np.testing.assert_array_equal(source.read([3])[3], deinterlace(woven[3]))
    frames = dict(source.frames())
    np.testing.assert_array_equal(frames[5], deinterlace(woven[5]))
    off, said = check_source(open_source(tmp_path), "off")
    assert off.field is None and said.frames == 0 and said.combing is None
    assert check_source(open_source(REAL / "sewer_cctv_pan"), "on")[1].field == 0


@pytest.mark.parametrize("woven", [False, True], ids=["progressive", "interlaced"])
def test_checked_frames_are_those_of_a_plain_decode_of_the_source_checked(tmp_path, woven):
    """More frames than the check reads (the real pan's, played back and forth), as delivered or two by two woven:
    the check's frames go on into the rest of the same decode, or the interlaced input is decoded again rebuilt;
    either way every frame once, in order, equal to a plain decode of the source ``check_source`` returns."""
    rgb = [im for _, im in open_source(REAL / "sewer_cctv_pan").frames()]
    played = (rgb + rgb[::-1]) * 3
    assert len(played) > CHECK_FRAMES + 5
    if woven:
        played = [weave(a, b) for a, b in zip(played[:-1], played[1:])]
    for k, im in enumerate(played):
        cv2.imwrite(str(tmp_path / f"frame_{k:02d}.png"), im[..., ::-1])
    for mode in ("auto", "on", "off"):
        kept, found, greys = checked_frames(open_source(tmp_path), mode)
        got = list(greys)
        plain = list(kept.frames(grey=True))
        assert (found.field is not None) == (mode == "on" or mode == "auto" and woven), (mode, found)
        assert [i for i, _ in got] == list(range(len(played))) == [i for i, _ in plain]
        assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(got, plain)), mode
        assert found == check_source(open_source(tmp_path), mode)[1]
