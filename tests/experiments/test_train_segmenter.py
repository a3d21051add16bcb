"""Training the segmenter (experiments/segmenter_training/): its steps, loss, calibration, scene recipe, and the
shipped weights against their model card."""
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from cipher.cipher_addon.cli import main
from cipher.cipher_addon.core.semantics import segmenter as seg
from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.experiments.segmenter_training.scenes import PATHS, SEED_BASE, generate_scenes, load_frames, scene_overrides
from cipher.experiments.segmenter_training.scoring import calibrate_offsets, predict, scores_2d
from cipher.experiments.segmenter_training.step import (augment, batch_tensors, class_weights, soft_jaccard_loss,
                                                        train_step)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def one_thread():
    """One torch thread, as the trainer uses (two threads on a shared two-core machine are many times slower)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_training_step_runs_and_learns(tmp_path, one_thread):
    """The code path of ``cipher train-segmenter`` on a 2-scene 64x36 set: data, weights, augmentation, steps."""
    paths = generate_scenes(tmp_path, "train", 2, "64x36", 2)
    images, labels, scene = load_frames(paths)
    assert images.shape == (4, 36, 64, 3) and labels.shape == (4, 36, 64) and list(scene) == [0, 0, 1, 1]
    weights = class_weights(labels)
    assert np.isfinite(weights).all() and (weights > 0).all()
    rng = np.random.default_rng(0)
    samples = [augment(images[i], labels[i], rng, crop_width=48) for i in range(4)]
    assert samples[0][0].shape == (36, 48, 3) and samples[0][1].shape == (36, 48)
    torch.manual_seed(0)
    model = seg.SegmenterNet()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    w = torch.from_numpy(weights)
    x, y = batch_tensors([a for a, _ in samples], [b for _, b in samples])
    assert x.shape == (4, 3, 48, 48) and (y[:, 36:] == -100).all()                 # padding ignored
    for _ in range(2):                                                               # two iterations, augmented
        fresh = [augment(images[i], labels[i], rng) for i in range(4)]
        assert np.isfinite(train_step(model, opt, *batch_tensors(*zip(*fresh)), w))
    fixed = batch_tensors([im.astype(np.float32) / 255 for im in images], [lb.astype(np.int64) for lb in labels])
    losses = [train_step(model, opt, *fixed, w, jaccard=1.0) for _ in range(6)]
    assert np.isfinite(losses).all()
    assert losses[-1] < losses[0]


def soft_iou_reference(probs, labels, c):
    """Soft IoU of class c written pixel by pixel (labels < 0 ignored)."""
    inter = union = 0.0
    for b, i, j in np.ndindex(*labels.shape):
        if labels[b, i, j] < 0:
            continue
        p, t = float(probs[b, c, i, j]), float(labels[b, i, j] == c)
        inter += p * t
        union += p + t - p * t
    return inter / union


def test_soft_jaccard_loss_against_a_per_pixel_reference():
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(2, 4, 5, 6, generator=g)
    y = torch.randint(0, 3, (2, 5, 6), generator=g)                                 # class 3 absent: not scored
    y[0, 0, :3] = -100
    probs = torch.softmax(logits, 1).numpy()
    expected = 1 - np.mean([soft_iou_reference(probs, y.numpy(), c) for c in range(3)])
    assert float(soft_jaccard_loss(logits, y)) == pytest.approx(expected, abs=1e-6)
    sure = torch.nn.functional.one_hot(y.clamp(min=0), 4).permute(0, 3, 1, 2).float() * 40
    assert float(soft_jaccard_loss(sure, y)) < 1e-6                                 # certain and right: no loss


def test_calibrated_offsets_undo_a_biased_class():
    rng = np.random.default_rng(2)
    labels = rng.integers(0, 4, (3, 20, 30)).astype(np.uint8)
    labels[:, :, :4] = 0
    logits = 2.0 * np.eye(4, dtype=np.float32)[labels].transpose(0, 3, 1, 2)
    logits += rng.normal(0, 0.8, logits.shape).astype(np.float32)
    logits[:, 2] -= 2.5                                                              # class 2 under-predicted
    offsets, before, after = calibrate_offsets(logits, labels)
    assert before == pytest.approx(scores_2d(logits.argmax(1).astype(np.uint8), labels)["miou"])
    assert after > before + 0.1
    assert offsets[2] - np.median(np.delete(offsets, 2)) >= 1.5                      # it found the class's bias
    shifted = (logits + offsets[None, :, None, None]).argmax(1).astype(np.uint8)
    assert scores_2d(shifted, labels)["miou"] == pytest.approx(after)


def test_scene_recipe_is_documented_and_seeded():
    a = scene_overrides("train", 3, "256x144", 8)
    assert a == scene_overrides("train", 3, "256x144", 8)
    assert a["seed"] == 10003 and a["corrosion_patches"] == 0                       # one scene in eight: none
    held = [scene_overrides("heldout", k, "256x144", 5)["seed"] for k in range(6)]
    train = [scene_overrides("train", k, "256x144", 8)["seed"] for k in range(100)]
    assert not set(held) & set(train)
    assert scene_overrides("cycles", 0, "256x144", 3)["engine"] == "cycles"
    engines = [scene_overrides("train", k, "256x144", 8)["engine"] for k in range(64)]
    assert engines.count("cycles") == 16                                             # one training scene in four
    cyc = [scene_overrides("train", k, "256x144", 8) for k in range(24) if engines[k] == "cycles"]
    assert {o["shape"] for o in cyc} == {"circular", "box"} and {o["trajectory"] for o in cyc} == set(PATHS)
    val = [scene_overrides("val", k, "256x144", 4)["seed"] for k in range(16)]
    assert not set(val) & set(train) and not set(val) & set(held)
    with pytest.raises(ConfigError):
        scene_overrides("test", 0, "256x144", 3)


# ------------------------------------------------------------------------------------------ shipped weights
def _card_figure():
    card = (ROOT / "assets" / "segmenter.md").read_text()
    m = re.search(r"Held-out scene 0 \(seed (\d+), workbench, (\d+) frames at (\d+x\d+)\): mIoU ([0-9.]+)", card)
    assert m, "assets/segmenter.md states the held-out scene 0 figure"
    return int(m[1]), int(m[2]), m[3], float(m[4])


def test_shipped_weights_reach_the_card_figure(tmp_path):
    seed, frames, resolution, figure = _card_figure()
    assert seed == SEED_BASE["heldout"] and seed >= SEED_BASE["heldout"] > SEED_BASE["train"] + 9999
    model = seg.load_segmenter()
    paths = generate_scenes(tmp_path, "heldout", 1, resolution, frames)
    images, labels, instances, _ = load_frames(paths, with_instances=True)
    scores = scores_2d(predict(model, images), labels, instances)
    assert scores["miou"] >= figure - 0.03, scores["per_class_iou"]


@pytest.mark.slow
def test_train_segmenter_quick(tmp_path, capsys):
    assert main(["train-segmenter", "--out", str(tmp_path), "--quick", "--quiet"]) == 0
    assert (tmp_path / "segmenter.pt").is_file() and "Held-out scores" in (tmp_path / "model_card.md").read_text()
    seg.load_segmenter(tmp_path / "segmenter.pt")
    files = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    capsys.readouterr()
    assert main(["train-segmenter", "--out", str(tmp_path), "--quick", "--epochs", "3", "--quiet"]) == 2
    err = capsys.readouterr().err                     # the checkpoint's settings differ: refused, nothing touched
    assert "other settings (different: epochs)" in err and "--overwrite" in err
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")} == files


def test_train_segmenter_has_a_flag_for_every_setting(tmp_path, capsys):
    """Each TrainConfig field is a flag of `cipher train-segmenter`, its docstring its help; a bad value is refused
    before anything is written."""
    import dataclasses
    from cipher.cipher_addon.cli.segment import FLAGS
    from cipher.experiments.segmenter_training.config import TrainConfig
    with pytest.raises(SystemExit):
        main(["train-segmenter", "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    for f in dataclasses.fields(TrainConfig):
        if f.name != "quick":
            flag = FLAGS.get(f.name, "--" + f.name.replace("_", "-"))
            assert f"{flag} " in shown, f.name
    assert "wide, varied joints" in shown                          # the joint_scenes field's docstring
    out = tmp_path / "train"
    assert main(["train-segmenter", "--out", str(out), "--appearance", "1.5", "--quiet"]) == 2
    assert "appearance is a share of the samples" in capsys.readouterr().err and not out.exists()
