"""Training for real footage (experiments/segmenter_training/): the crawler-run split, OSD pixels ignored, and the
wide appearance randomisation."""
import json

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.labels import CLASS_NAMES
from cipher.experiments.segmenter_training.scenes import IGNORE, _camera_model, load_frames, scene_overrides
from cipher.experiments.segmenter_training.step import WALL_TINTS, augment, recolour
from cipher.synth.config import SceneConfig, resolve, with_overrides

WALL, DEBRIS = CLASS_NAMES.index("wall"), CLASS_NAMES.index("debris")


def test_crawler_split_is_a_cctv_inspection_run():
    """Crawler scenes resolve in the generator to inspection runs of the cctv camera, longer than the frames
    taken from them, with seeds of their own and joints and debris drawn wider than the generator's defaults."""
    runs = [scene_overrides("crawler", k, "256x144", 12) for k in range(4)]
    assert runs[0] == scene_overrides("crawler", 0, "256x144", 12)
    assert [o["seed"] for o in runs] == [60000, 60001, 60002, 60003]
    assert all(o["trajectory"] == "inspection" and o["degrade"] == "cctv" for o in runs)
    assert all(0.03 <= o["joint_width"] <= 0.10 and 2 <= o["debris"] <= 6 for o in runs)
    data = with_overrides(SceneConfig(), runs[0]).to_dict()
    data["camera_model"] = _camera_model("crawler")
    cfg = resolve(SceneConfig.from_dict(data))
    assert cfg.camera.frames > 12
    realism = cfg.camera_realism()
    assert realism.osd != "off" and realism.anamorphic and not realism.interlace
    assert realism.motion_blur_shutter / cfg.camera.fps == pytest.approx(0.028)      # 28 ms, as at 25 fps


def _dataset(root, frames=5, h=8, w=16):
    """A dataset folder as the generator writes it: frame k's image is grey k, its mask wall, its OSD mask the
    top-left 2x3 pixels."""
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    (root / "osd").mkdir()
    records = []
    for k in range(frames):
        cv2.imwrite(str(root / "images" / f"{k}.png"), np.full((h, w, 3), k, np.uint8))
        cv2.imwrite(str(root / "masks" / f"{k}.png"), np.full((h, w), WALL, np.uint8))
        osd = np.zeros((h, w), np.uint8)
        osd[:2, :3] = 255
        cv2.imwrite(str(root / "osd" / f"{k}.png"), osd)
        records.append({"file_path": f"images/{k}.png", "mask_path": f"masks/{k}.png",
                        "osd_mask_path": f"osd/{k}.png"})
    (root / "transforms.json").write_text(json.dumps({"frames": records}))
    return root


def test_frames_are_taken_evenly_and_osd_pixels_ignored(tmp_path):
    images, labels, scene = load_frames([_dataset(tmp_path / "a")], most=3)
    assert images[:, 0, 0, 0].tolist() == [0, 2, 4] and scene.tolist() == [0, 0, 0]   # first, middle, last
    assert (labels[:, :2, :3] == IGNORE).all() and (labels[:, 2:] == WALL).all()
    assert len(load_frames([tmp_path / "a"])[0]) == 5
    _, y = augment(images[0], labels[0], np.random.default_rng(0))
    assert (y == -100).sum() == 6 and set(np.unique(y)) == {-100, WALL}                # flipped or not
    for seed in range(4):                                    # zoomed or not (a zoom may crop the OSD corner away)
        assert set(np.unique(augment(images[0], labels[0], np.random.default_rng(seed), appearance=1.0)[1])) <= {
            -100, WALL}


def test_recolour_tints_the_wall_as_a_real_pipe_and_debris_on_its_own():
    """A grey frame: the wall comes out as one of the pipe tints (x 0.67-1.5, channels jittered by 10 %); the
    debris' colour differs from the wall's in most draws (its own gain in 0.7)."""
    label = np.full((4, 8), WALL, np.uint8)
    label[:, 4:] = DEBRIS
    x = np.full((4, 8, 3), 0.5, np.float32)
    differ = 0
    for seed in range(40):
        out = recolour(x, label, np.random.default_rng(seed))
        ratio = (out[0, 0] / 0.5) / WALL_TINTS                       # per tint: jitter x brightness, (6, 3)
        inside = (ratio >= 0.9 * np.exp(-0.4) - 1e-6).all(1) & (ratio <= 1.1 * np.exp(0.4) + 1e-6).all(1)
        assert (inside & (ratio.max(1) / ratio.min(1) <= 1.1 / 0.9 + 1e-6)).any()
        assert np.allclose(out[:, :4], out[0, 0])                      # the wall: one colour
        differ += not np.allclose(out[0, 4], out[0, 0])
    assert differ >= 20


def test_appearance_augmentation_keeps_range_shape_and_labels():
    rng = np.random.default_rng(1)
    image = (np.random.default_rng(2).random((36, 64, 3)) * 255).astype(np.uint8)
    label = np.random.default_rng(3).integers(0, 9, (36, 64)).astype(np.uint8)
    for _ in range(20):
        x, y = augment(image, label, rng, crop_width=48, appearance=1.0)
        assert x.shape == (36, 48, 3) and y.shape == (36, 48) and x.dtype == np.float32
        assert 0.0 <= x.min() and x.max() <= 1.0 and set(np.unique(y)) <= set(range(9))
