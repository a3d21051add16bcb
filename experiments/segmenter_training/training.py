"""The whole training job (``train``): claim the folder, generate the scenes, train (resuming the checkpoint),
calibrate, evaluate on the held-out splits, and write the weights, ``training.json`` and the model card."""
from __future__ import annotations

import io
import json
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ...cipher_addon.core.base import atomic
from ...cipher_addon.core.base.claim import claim_folder
from ...cipher_addon.core.base.progress import Progress, notify
from ...cipher_addon.core.semantics.segmenter import SegmenterNet, load_segmenter, parameter_count, save_weights
from .card import model_card
from .config import TrainConfig
from .defects_3d import evaluate_3d
from .real_boxes import REAL_STILLS, evaluate_real_boxes
from .scenes import generate_scenes, load_frames, scene_overrides
from .scoring import calibrate_offsets, evaluate_2d, predict, predict_logits, scores_2d
from .step import augment, batch_tensors, class_weights, train_step

CHECKPOINT = "checkpoint.pt"
"""The training's state after its latest finished epoch, and the fingerprint of its settings."""


@dataclass
class TrainResult:
    weights: Path
    card: Path
    metrics: dict


def train(out: str | Path, cfg: TrainConfig | None = None, progress: Progress | None = None,
          overwrite: bool = False) -> TrainResult:
    """The whole job: generate the scenes, train (resuming ``out/checkpoint.pt``), evaluate on the held-out
    splits, write ``out/segmenter.pt``, ``out/model_card.md`` and ``out/training.json``. A checkpoint of other
    settings is refused (``OutputExistsError``) unless ``overwrite``: then the training starts again."""
    cfg = cfg or TrainConfig()
    cfg.validate()
    out = Path(out)
    started = time.perf_counter()
    resume = claim_folder(out, CHECKPOINT, _fingerprint(cfg), what="a training", overwrite=overwrite,
                          remedy="pass --overwrite to start again, or choose another folder",
                          read=_checkpoint_fingerprint, write=False)
    # Work that a resumed call skips (generation, finished epochs) keeps the time it took when it was done.
    timings_path = out / "timings.json"
    timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
    data = out / "data"
    images, labels = _training_frames(cfg, data, timings, progress)
    weights = class_weights(labels, power=cfg.weight_power)
    model, log, stopped_early = _fit(out / CHECKPOINT, cfg, images, labels, weights, resume, timings, progress)
    atomic.write_json(timings_path, timings)
    model.eval()
    clock = time.perf_counter()
    calibration = _calibrate(model, cfg, data, progress)
    timings["calibrate_s"] = time.perf_counter() - clock
    weights_path = save_weights(model, out / "segmenter.pt")
    metrics = _evaluate(model, cfg, data, images, labels, timings, progress)
    timings["this_call_s"] = time.perf_counter() - started
    atomic.write_json(timings_path, timings)
    record = _record(cfg, model, weights, calibration, len(images), log, stopped_early, timings, metrics)
    atomic.write_json(out / "training.json", record)
    card = atomic.write_bytes(out / "model_card.md", model_card(record).encode())
    return TrainResult(weights_path, card, record)


def _fingerprint(cfg: TrainConfig) -> dict:
    keep = ("scenes", "frames", "epochs", "seed", "resolution", "batch", "lr", "weight_decay", "crop_width",
            "weight_power", "jaccard", "crawler_scenes", "crawler_frames", "appearance", "init", "joint_scenes",
            "joint_tone", "debris_tone")
    return {k: getattr(cfg, k) for k in keep}


def _checkpoint_fingerprint(path: Path) -> dict | None:
    import torch

    return torch.load(path, map_location="cpu", weights_only=True).get("fingerprint")


def _save_checkpoint(path: Path, model, optimiser, scheduler, epoch: int, log: list, fingerprint: dict) -> None:
    import torch

    buf = io.BytesIO()
    torch.save({"model": model.state_dict(), "optimiser": optimiser.state_dict(),
                "scheduler": scheduler.state_dict(), "epoch": epoch, "log": log, "fingerprint": fingerprint}, buf)
    atomic.write_bytes(path, buf.getvalue())


def _training_frames(cfg: TrainConfig, data: Path, timings: dict, progress: Progress | None):
    """The training scenes, generated unless complete (the time of those made now is added to ``timings``)
    -> (images (N, H, W, 3) uint8, labels (N, H, W) uint8)."""
    clock = time.perf_counter()
    made: list = []
    paths = generate_scenes(data, "train", cfg.scenes, cfg.resolution, cfg.frames, progress, made)
    paths += generate_scenes(data, "joints", cfg.joint_scenes, cfg.resolution, cfg.frames, progress, made)
    runs = generate_scenes(data, "crawler", cfg.crawler_scenes, cfg.resolution, cfg.crawler_frames, progress, made)
    if made:
        timings["generate_train_s"] = timings.get("generate_train_s", 0.0) + time.perf_counter() - clock
    return _scene_and_run_frames(paths, runs, cfg.crawler_frames)


def _scene_and_run_frames(scenes: list[Path], runs: list[Path], run_frames: int):
    """Every frame of the ``scenes`` and ``run_frames`` of each crawler run (evenly spaced) -> (images (N, H, W, 3)
    uint8, labels (N, H, W) uint8, ``IGNORE`` under an OSD)."""
    images, labels, _ = load_frames(scenes)
    if runs:
        run_images, run_labels, _ = load_frames(runs, most=run_frames)
        images, labels = np.concatenate([images, run_images]), np.concatenate([labels, run_labels])
    return images, labels


def _seeded_model(cfg: TrainConfig, steps_per_epoch: int):
    """The network, seeded by ``cfg.seed``, its AdamW optimiser and one-cycle schedule."""
    import torch

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    torch.use_deterministic_algorithms(True, warn_only=True)
    model = SegmenterNet()
    if cfg.init:
        model.load_state_dict(load_segmenter(cfg.init).state_dict())
    optimiser = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch,
                                                    pct_start=0.15)
    return model, optimiser, scheduler


def _fit(ckpt_path: Path, cfg: TrainConfig, images: np.ndarray, labels: np.ndarray, weights: np.ndarray,
         resume: bool, timings: dict, progress: Progress | None):
    """Train the epochs not yet in the checkpoint (all of them unless ``resume``), saving it after each ->
    (model, log: {epoch, loss, seconds} per finished epoch, why training stopped early or None). The time of the
    epochs trained now is added to ``timings``."""
    import torch

    steps_per_epoch = int(np.ceil(len(images) / cfg.batch))
    model, optimiser, scheduler = _seeded_model(cfg, steps_per_epoch)
    start_epoch, log = 0, []
    if resume:
        state = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, log = int(state["epoch"]), list(state["log"])
    state_log = list(log)
    w = torch.from_numpy(weights)
    clock = time.perf_counter()
    stopped_early = None
    # Every finished epoch is in the checkpoint: an interruption (Ctrl-C, Cancelled) loses the current one only.
    for epoch in range(start_epoch, cfg.epochs):
        rng = np.random.default_rng([cfg.seed, epoch])
        order = rng.permutation(len(images))
        losses = []
        for s in range(steps_per_epoch):
            notify(progress, f"epoch {epoch + 1}/{cfg.epochs}", s, steps_per_epoch)
            idx = order[s * cfg.batch:(s + 1) * cfg.batch]
            samples = [augment(images[i], labels[i], rng, cfg.crop_width, cfg.appearance, cfg.joint_tone,
                               cfg.debris_tone) for i in idx]
            x, y = batch_tensors([a for a, _ in samples], [b for _, b in samples])
            losses.append(train_step(model, optimiser, x, y, w, cfg.jaccard))
            scheduler.step()
        notify(progress, f"epoch {epoch + 1}/{cfg.epochs}", steps_per_epoch, steps_per_epoch)
        log.append({"epoch": epoch + 1, "loss": float(np.mean(losses)), "seconds": time.perf_counter() - clock})
        _save_checkpoint(ckpt_path, model, optimiser, scheduler, epoch + 1, log, _fingerprint(cfg))
        if cfg.minutes is not None and time.perf_counter() - clock > 60 * cfg.minutes and epoch + 1 < cfg.epochs:
            stopped_early = f"stopped after epoch {epoch + 1} of {cfg.epochs}: the {cfg.minutes} min budget ran out"
            break
    if epoch_done := len(log) - len(state_log):
        timings["train_s"] = timings.get("train_s", 0.0) + time.perf_counter() - clock
        timings["epochs_timed"] = timings.get("epochs_timed", 0) + epoch_done
    return model, log, stopped_early


def validation_frames(cfg: TrainConfig, data: Path, progress: Progress | None = None):
    """The calibration's frames: the validation scenes and the validation crawler runs (generated unless
    complete) -> (images (N, H, W, 3) uint8, labels (N, H, W) uint8, ``IGNORE`` under an OSD)."""
    val = generate_scenes(data, "val", cfg.val_scenes, cfg.resolution, cfg.val_frames, progress)
    runs = generate_scenes(data, "crawler_val", cfg.val_crawler_scenes, cfg.resolution, cfg.crawler_frames,
                           progress)
    return _scene_and_run_frames(val, runs, cfg.crawler_frames)


def _calibrate(model, cfg: TrainConfig, data: Path, progress: Progress | None) -> dict | None:
    """Per-class logit offsets maximising the validation frames' mIoU (``validation_frames``), added to the head's
    bias -> the offsets and the mIoU before and after (None without validation scenes)."""
    import torch

    if not cfg.val_scenes:
        return None
    val_images, val_labels = validation_frames(cfg, data, progress)
    offsets, before, after = calibrate_offsets(predict_logits(model, val_images), val_labels)
    with torch.no_grad():
        model.head.bias += torch.from_numpy(offsets)
    return {"offsets": offsets.tolist(), "val_miou_before": before, "val_miou_after": after}


def _evaluate(model, cfg: TrainConfig, data: Path, images: np.ndarray, labels: np.ndarray, timings: dict,
              progress: Progress | None) -> dict:
    """The held-out scores: 2D on the Workbench and Cycles splits and a sample of the training frames, 3D
    defects on the reconstructed videos (seconds of each in ``timings``)."""
    clock = time.perf_counter()
    metrics: dict = {}
    heldout = generate_scenes(data, "heldout", cfg.heldout_scenes, cfg.resolution, cfg.heldout_frames, progress)
    metrics["heldout_workbench"] = evaluate_2d(model, heldout) if heldout else None
    cycles = generate_scenes(data, "cycles", cfg.cycles_scenes, cfg.resolution, cfg.cycles_frames, progress)
    metrics["heldout_cycles"] = evaluate_2d(model, cycles) if cycles else None
    metrics["training_frames"] = scores_2d(predict(model, images[::max(1, len(images) // 64)]),
                                           labels[::max(1, len(images) // 64)])
    metrics["real_boxes"] = evaluate_real_boxes(model) if REAL_STILLS.is_dir() else None
    timings["evaluate_2d_s"] = time.perf_counter() - clock
    clock = time.perf_counter()
    d3 = generate_scenes(data, "defects3d", cfg.defect_scenes, cfg.resolution, 17, progress)
    metrics["defects_3d"] = evaluate_3d(model, d3, progress) if d3 else None
    timings["evaluate_3d_s"] = time.perf_counter() - clock
    return metrics


def _record(cfg: TrainConfig, model, weights: np.ndarray, calibration: dict | None, frames: int, log: list,
            stopped_early: str | None, timings: dict, metrics: dict) -> dict:
    """``training.json``: the settings, the training's course, the scores and every scene's recipe."""
    return {"config": asdict(cfg), "parameters": parameter_count(model), "class_weights": weights.tolist(),
            "calibration": calibration,
            "evaluated": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "training_frames": int(frames), "log": log, "stopped_early": stopped_early,
            "timings_s": timings, "metrics": metrics, "software": _software(),
            "scenes": {split: [scene_overrides(split, k, cfg.resolution, n) for k in range(count)]
                       for split, count, n in (("train", cfg.scenes, cfg.frames),
                                               ("joints", cfg.joint_scenes, cfg.frames),
                                               ("crawler", cfg.crawler_scenes, cfg.crawler_frames),
                                               ("val", cfg.val_scenes, cfg.val_frames),
                                               ("crawler_val", cfg.val_crawler_scenes, cfg.crawler_frames),
                                               ("heldout", cfg.heldout_scenes, cfg.heldout_frames),
                                               ("cycles", cfg.cycles_scenes, cfg.cycles_frames),
                                               ("defects3d", cfg.defect_scenes, 17))}}


def _software() -> dict:
    import torch
    return {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
            "machine": platform.machine(), "threads": torch.get_num_threads()}
