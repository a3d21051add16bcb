"""Training for real footage (experiments/segmenter_training/): the crawler-run split, OSD pixels ignored, the
wide appearance randomisation, the wide-joint split and the joints' own brightness."""
import json

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.labels import CLASS_NAMES
from cipher.experiments.segmenter_training.scenes import IGNORE, _camera_model, load_frames, scene_overrides
from cipher.experiments.segmenter_training.step import WALL_TINTS, augment, recolour, tone_class
from cipher.synth.config import SceneConfig, resolve, with_overrides

WALL, JOINT, DEBRIS = CLASS_NAMES.index("wall"), CLASS_NAMES.index("joint"), CLASS_NAMES.index("debris")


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


def test_validation_crawler_runs_are_the_crawler_recipe_on_seeds_of_their_own():
    train = [scene_overrides("crawler", k, "256x144", 12) for k in range(100)]
    val = [scene_overrides("crawler_val", k, "256x144", 12) for k in range(8)]
    assert [o["seed"] for o in val] == list(range(80000, 80008))
    assert not {o["seed"] for o in val} & {o["seed"] for o in train}
    assert all(o["trajectory"] == "inspection" and o["degrade"] == "cctv" for o in val)
    assert _camera_model("crawler_val") == _camera_model("crawler")


def test_joint_split_is_the_training_recipe_with_wide_joints():
    """Wide-joint scenes: the training recipe's other settings (shape, path, engine cycle) on seeds of their own,
    joints 5-15 cm wide; the generator's own default stays the 3 cm groove, and the generator takes the widths."""
    scenes = [scene_overrides("joints", k, "256x144", 8) for k in range(16)]
    train = [scene_overrides("train", k, "256x144", 8) for k in range(16)]
    assert [o["seed"] for o in scenes] == list(range(70000, 70016))
    assert [(o["shape"], o["trajectory"], o["engine"]) for o in scenes] == [
        (o["shape"], o["trajectory"], o["engine"]) for o in train]
    assert all(0.05 <= o["joint_width"] <= 0.15 and 1.0 <= o["segment_length"] <= 2.5 for o in scenes)
    assert max(o["joint_width"] for o in scenes) - min(o["joint_width"] for o in scenes) > 0.05
    assert "joint_width" not in train[0] and SceneConfig().culvert.joint_width == 0.03
    cfg = resolve(with_overrides(SceneConfig(), scenes[0]))
    assert cfg.culvert.joint_width == scenes[0]["joint_width"]
    assert cfg.culvert.segment_length == scenes[0]["segment_length"]


@pytest.mark.parametrize("name, most, tint", [("joint", 2.5, 0.1), ("debris", 3.0, 0.25)])
def test_class_tone_scales_that_class_only(name, most, tint):
    cls = CLASS_NAMES.index(name)
    label = np.full((4, 8), WALL, np.uint8)
    label[:, 2:4] = cls
    x = np.random.default_rng(0).uniform(0.2, 0.4, (4, 8, 3)).astype(np.float32)
    gains = []
    for seed in range(40):
        out = tone_class(x, label, name, np.random.default_rng(seed))
        assert np.array_equal(out[label != cls], x[label != cls])
        ratio = out[label == cls] / x[label == cls]                                  # (pixels, 3)
        assert np.allclose(ratio, ratio[0], rtol=1e-5)                                # one gain for the class
        assert (0.4 * (1 - tint) - 1e-5 <= ratio[0]).all() and (ratio[0] <= most * (1 + tint) + 1e-5).all()
        gains.append(ratio[0].mean())
    assert min(gains) < 0.8 and max(gains) > 1.3                                     # darker and lighter
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    image = (x * 255).astype(np.uint8)
    plain = augment(image, label, rng_a)                     # a share of 0 draws nothing: augment as before
    assert all(np.array_equal(a, b) for a, b in zip(plain, augment(image, label, rng_b, joint_tone=0.0,
                                                                        debris_tone=0.0)))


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


@pytest.mark.slow
def test_quick_training_with_wide_joints_tones_and_crawler_validation(tmp_path):
    """A quick training with a wide-joint scene, both tones and a validation crawler run: each split is generated
    where it belongs, the calibration sees the run's frames (its OSD ignored), and the card says what was used."""
    from cipher.experiments.segmenter_training.config import quick_config
    from cipher.experiments.segmenter_training.training import train, validation_frames

    cfg = quick_config(joint_scenes=1, joint_tone=0.5, debris_tone=0.5, val_crawler_scenes=1, crawler_frames=3)
    record = train(tmp_path, cfg).metrics
    scene = json.loads((tmp_path / "data" / "joints" / "scene_0000" / "scene.json").read_text())["config"]
    assert scene["culvert"]["joint_width"] == record["scenes"]["joints"][0]["joint_width"] >= 0.05
    assert record["scenes"]["crawler_val"][0]["seed"] == 80000 and record["training_frames"] == (2 + 1) * 3
    images, labels = validation_frames(cfg, tmp_path / "data")
    assert len(images) == 2 + 3 and (labels[2:] == IGNORE).any() and not (labels[:2] == IGNORE).any()
    card = (tmp_path / "model_card.md").read_text()
    assert "seeds 70000-70000" in card and "seeds 80000+" in card and "50% the debris" in card
