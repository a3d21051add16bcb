"""Pair selection without the generator: the real CCTV frames, bad input, the CLI's imports and the static-logo
mask."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.selection.pairs import SelectionConfig, SelectionRefused, select_pair

from core_helpers import CIPHER

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


def test_real_cctv_gives_a_pair_or_a_clear_refusal_and_drops_the_overlay():
    folder = REAL / "sewer_cctv_pan"
    try:
        selection = select_pair(open_source(folder))
    except SelectionRefused as e:
        assert "no pair" in str(e)
        return
    a, b = selection.pair
    assert 0 <= a < b < 10
    assert sum(c.static for c in selection.candidates) > 0


@pytest.mark.parametrize("clip, band", [("sewer_cctv_pan", "bottom"), ("sewer_cctv_clips/1_16_left", "top"),
                                        ("sewer_cctv_clips/4_3_right", "top"), ("sewer_cctv_clips/8_3_right", "top")])
def test_the_burnt_in_text_of_real_clips_is_found(clip, band):
    """Each real clip carries OSD text that compression and interlacing make flicker (std 11-19 grey levels where
    the scene's is 47); in the band named (its sixth of the frame: the distance counter and date at the top, the
    "From MH ... To MH" line at the bottom, seen in the frames) a line of it is found as overlay, and the overlay
    stays a small part of the frame."""
    overlay = select_pair(open_source(REAL / clip), SelectionConfig(method="first-last")).overlay
    assert overlay is not None and overlay.mean() < 0.2
    h, w = overlay.shape
    rows = overlay[3:h // 6] if band == "top" else overlay[h - h // 6:h - 3]
    assert rows[:, 3:-3].any(axis=0).sum() > 0.15 * w               # a line at least 15 % of the width long


def _write_images(folder: Path, images) -> Path:
    for k, img in enumerate(images):
        cv2.imwrite(str(folder / f"{k}.png"), img)
    return folder


def _broken_video(folder: Path) -> Path:
    (folder / "broken.mp4").write_bytes(b"\x00not a video" * 50)
    return folder / "broken.mp4"


def _empty_folder(folder: Path) -> Path:
    (folder / "empty").mkdir()
    return folder / "empty"


NOISE = np.random.default_rng(0).integers(0, 255, (72, 128, 3), dtype=np.uint8)


@pytest.mark.parametrize("make, message", [
    (lambda d: d / "missing.mp4", "no such file"),
    (_broken_video, "cannot open the video"),
    (_empty_folder, "no images"),
    (lambda d: _write_images(d, [np.full((72, 128, 3), 90, np.uint8)]), "fewer than two"),
    (lambda d: _write_images(d, [np.zeros((72, 128, 3), np.uint8)] * 4), "fewer than two"),
    (lambda d: _write_images(d, [NOISE] * 4), "identical"),
])
def test_bad_input_gives_one_clear_error(tmp_path, make, message):
    target = make(tmp_path)
    result = subprocess.run([CIPHER, "select", str(target), "--quiet"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr


def test_importing_the_selection_cli_does_not_load_torch():
    code = "import sys, cipher.cipher_addon.cli.select, cipher.cipher_addon.cli; print('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "False"


def test_a_static_logo_is_masked_out_of_feature_detection():
    from cipher.cipher_addon.core.selection.pairs import _static_mask

    rng = np.random.default_rng(1)
    frames = []
    for k in range(10):
        grey = cv2.GaussianBlur(rng.integers(0, 255, (90, 160), dtype=np.uint8), (0, 0), 1.5)
        cv2.putText(grey, "CAM 3", (5, 80), cv2.FONT_HERSHEY_SIMPLEX, 0.5, 255, 1)
        frames.append(grey)
    mask = _static_mask(frames, SelectionConfig())
    assert mask is not None
    assert (mask[68:84, 5:60] == 0).mean() > 0.8  # the logo
    assert (mask[:50] == 255).mean() > 0.99  # the moving scene


@pytest.mark.parametrize("clip", ["sewer_cctv_pan", "sewer_cctv_clips/1_16_left", "sewer_cctv_clips/4_3_right",
                                  "sewer_cctv_clips/8_3_right"])
def test_a_real_clip_ends_reconstructed_or_refused_at_selection_never_with_a_pair_that_fails(clip, tmp_path):
    from cipher.cipher_addon.core.run.config import RunConfig
    from cipher.cipher_addon.core.run.job import run
    from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig

    path = REAL / clip
    if not path.is_dir():
        pytest.fail(f"the real clip {path} is missing (../shared/data/real/)")
    cfg = RunConfig(reconstruction=ReconstructConfig(refine_steps=0), semantics=False)
    try:
        result = run(path, tmp_path, cfg)
    except SelectionRefused as e:
        assert "no pair" in str(e)
        saved = tmp_path / "selection.json"
        assert not saved.exists() or json.loads(saved.read_text())["pair"] is None
        assert not (tmp_path / "reconstruction").exists()
    else:
        assert result.metrics.gaussians > 0 and (tmp_path / "reconstruction" / "gaussians.ply").is_file()
