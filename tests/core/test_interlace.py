"""Interlaced input: the combing measure on real CCTV frames (progressive as delivered, combed when two of them are
woven into one frame) and the field rebuild against a direct per-row reference."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.io.interlace import COMBING_LIMIT, check_source, combing, deinterlace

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
