"""The overlay mask the selection finds on a generated CCTV crawler run, against the generator's exact OSD pixel
masks (``osd/``): it covers the burnt-in text, the changing characters of the distance counter and the clock
included, and not much of the scene beside it."""
import json

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.selection.pairs import select_pair
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

from generated.test_selection import CRAWLER_TURN


@pytest.fixture(scope="module")
def crawler(tmp_path_factory):
    out = tmp_path_factory.mktemp("crawler_osd")
    generate(with_overrides(SceneConfig(), CRAWLER_TURN), out)
    return out


def test_the_mask_covers_the_text_and_little_else(crawler):
    selection = select_pair(open_source(crawler))
    frames = json.loads((crawler / "transforms.json").read_text())["frames"]
    truth = np.stack([cv2.imread(str(crawler / f["osd_mask_path"]), cv2.IMREAD_GRAYSCALE) > 0 for f in frames])
    h, w = truth.shape[1:]
    mask = selection.overlay_at(w, h)
    assert mask is not None
    covered = [mask[t].mean() for t in truth if t.any()]
    # Measured: 100 % of the text's pixels, in every frame; 10 % of the frame masked beside the text (the text
    # itself: 14 %): each line is masked as its box widened by pairs.TEXT_LINE_GROW heights along its row.
    assert np.mean(covered) > 0.999 and min(covered) > 0.995, (np.mean(covered), min(covered))
    assert (mask & ~truth.any(axis=0)).mean() < 0.12
