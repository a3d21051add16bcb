"""Burnt-in text (an OSD) found by the selection is ignored by the reconstruction: no match, depth or Gaussian
comes from its pixels."""
import shutil

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.run.config import RunConfig
from cipher.cipher_addon.core.run.job import run
from cipher.cipher_addon.core.selection.pairs import select_pair
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct

from dataset_helpers import pair_scene


def _burn(image: np.ndarray) -> np.ndarray:
    """The image with a fixed OSD: distance counter, date and manholes, white with a black edge."""
    for k, text in enumerate(("DIST 0012.3 m", "2026-12-18 14:02", "MH 4 -> MH 5")):
        cv2.putText(image, text, (8, 22 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(image, text, (8, 22 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return image


@pytest.fixture(scope="module")
def osd(tmp_path_factory):
    out = tmp_path_factory.mktemp("osd")
    pair_scene(out / "dataset")
    folder = out / "images"
    shutil.copytree(out / "dataset" / "images", folder)
    for path in folder.iterdir():
        cv2.imwrite(str(path), _burn(cv2.imread(str(path))))
    text = _burn(np.zeros((180, 320, 3), np.uint8)).max(axis=2) > 0
    return folder, text


def test_the_overlay_is_found_and_no_gaussian_comes_from_it(osd, tmp_path):
    folder, text = osd
    selection = select_pair(open_source(folder))
    ignore = selection.overlay_at(320, 180)
    assert ignore is not None and ignore[text].mean() > 0.99
    rows, cols = np.nonzero(text)
    band = np.zeros_like(text)     # the text's rows: its lines are masked as boxes widened along them
    band[max(rows.min() - 10, 0):rows.max() + 11] = True
    assert ignore[~band].mean() < 0.01                                    # the mask is the text, not the scene
    frames = dict(open_source(folder).frames())
    a, b = (frames[i] for i in selection.pair)
    cfg = ReconstructConfig(refine_steps=0)
    plain = reconstruct(a, b, cfg)
    view, pixel = plain.origins
    assert text[pixel[:, 1], pixel[:, 0]].sum() > 100                     # without the mask the text is scene
    masked = reconstruct(a, b, cfg, ignore=ignore)
    view, pixel = masked.origins
    assert not ignore[pixel[:, 1], pixel[:, 0]].any()
    assert masked.info.ignored_fraction == pytest.approx(ignore.mean())
    near = cv2.dilate(ignore.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert not (near & (masked.confidence > 0)).any()                     # no verified depth from a text window


def test_cipher_run_passes_the_overlay_on(osd, tmp_path):
    folder, text = osd
    result = run(folder, tmp_path, RunConfig(reconstruction=ReconstructConfig(refine_steps=0), semantics=False))
    overlay = cv2.imread(str(tmp_path / "overlay.png"), cv2.IMREAD_GRAYSCALE) > 0
    assert overlay[text].mean() > 0.99
    info = (tmp_path / "reconstruction" / "reconstruction.json").read_text()
    assert '"ignored_fraction"' in info and result.metrics.gaussians > 1000


def test_cipher_reconstruct_takes_a_users_mask(osd, tmp_path, capsys):
    from cipher.cipher_addon.cli import main

    folder, text = osd
    a, b = sorted(folder.iterdir())[4], sorted(folder.iterdir())[14]
    mask = tmp_path / "mask.png"
    cv2.imwrite(str(mask), text.astype(np.uint8) * 255)
    assert main(["reconstruct", str(a), str(b), "--out", str(tmp_path / "rec"), "--mask", str(mask),
                 "--refine-steps", "0", "--quiet"]) == 0
    assert '"ignored_fraction"' in (tmp_path / "rec" / "reconstruction.json").read_text()
    cv2.imwrite(str(mask), np.zeros((90, 160), np.uint8))
    assert main(["reconstruct", str(a), str(b), "--out", str(tmp_path / "bad"), "--mask", str(mask),
                 "--quiet"]) == 2
    assert "mask of pixels to ignore is 160x90, the frames 320x180" in capsys.readouterr().err
