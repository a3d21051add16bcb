"""Training and held-out evaluation of the segmenter (``cipher train-segmenter``).

Data: scenes made by the generator (``synth``), realistic camera preset, pinhole images and their exact label
masks; three training scenes in four are rendered by Workbench (the fast mode), one in four by Cycles (k % 8 in 1,
6), so that the network sees path-traced light too. Scene k of a split uses seed ``SEED_BASE[split] + k``; every
other setting of the scene is drawn from ``numpy.random.default_rng(seed)`` by ``scene_overrides`` (recipe below),
so a scene is the same wherever it is generated:
- shape circular / box alternating (k even / odd), path dolly / pan / tilt (``PATHS``, cycling every two
  scenes; the held-out splits start elsewhere in the cycle so their shape-path pairs come in another order);
- defects turned up: 2-4 corrosion patches and 1-3 poles (none in one scene of eight, for each, so the network
  also sees scenes without them), 0-2 dents (deformation), 0-3 debris;
- start 1-12 m into the culvert, light 25-80 W, uneven lighting 0-0.8 in half the scenes, 0-2 hanging lights,
  open ends in one scene of five, and whatever the generator draws from the seed (size, material, invert,
  camera height, pitch ...);
- frames 1/3 s apart (``fps`` 3) so one scene gives views that differ, with the shutter shortened to 0.15 of the
  frame time so the exposure and therefore the motion blur are the realistic preset's at its 10 fps (50 ms).

Splits (seed ranges): ``train`` 10000+k; ``val`` 50000+k (the training recipe, other seeds: the per-class logit
offsets are calibrated on it); ``heldout`` 20000+k (other seeds, hence other sizes, materials, defect
layouts and lighting, and shape-path pairs in another order); ``cycles`` 30000+k (the held-out recipe rendered by
Cycles, to measure the gap between the render engines); ``defects3d`` 40000+k: 17-frame dolly or tilt videos at
the realistic preset's own 10 fps, reconstructed from the pair that CIPHER's selection picks (as ``cipher run``
would) to score the 3D defect list.

Training: cross-entropy weighted per class by ``class_weights`` (the class's pixel frequency in the training set to
the power -``weight_power``, normalised to a mean weight of 1 over the pixels, clipped to [0.05, 30]) plus
``jaccard`` x ``soft_jaccard_loss``; AdamW with a one-cycle schedule; augmentations: horizontal flips, gamma,
brightness, per-channel gain, Gaussian noise, occasional blur, and a random crop of ``crop_width`` columns (full
height: the floor stays at the bottom). Reproducible: ``torch.manual_seed(seed)`` before the weights are made, and
the order and augmentations of epoch e from ``numpy.random.default_rng([seed, e])``. After every epoch (and on
Ctrl-C) the state is saved atomically in ``checkpoint.pt``; the same command resumes from it. Afterwards
``calibrate_offsets`` picks per-class logit offsets that maximise the validation mIoU (a loss weighted for rare
classes over-predicts them, which costs IoU) and adds them to the head's bias.

Held-out scores (``evaluate_2d``): a confusion matrix summed over every pixel of every held-out frame; per class
IoU = TP / (TP + FP + FN); the headline mIoU is the mean over the classes present in the held-out truth except
deformation. Deformation is geometry without colour (a dent in the wall, the wall's own albedo): the network can
only see it through shading; its IoU is reported on its own and in ``miou_all`` (every present class). 2D defect
recall: a true defect instance with at least ``MIN_INSTANCE_PX`` pixels in a frame counts as found when at least a
third of its pixels are predicted as its class. ``evaluate_3d``: the defect list of ``semantics.fusion.defects`` on the
reconstructed pairs against the scene's defects (``semantics.fusion.defect_scores``: 0.3 m along the axis, 1 h).
"""
from __future__ import annotations

import io
import json
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..cipher_addon.core.base import atomic
from ..cipher_addon.core.base.errors import ConfigError, OutputExistsError
from ..cipher_addon.core.base.progress import Progress, notify
from ..cipher_addon.core.base.labels import CLASS_NAMES, DEFECT_CLASSES, NUM_CLASSES
from ..cipher_addon.core.semantics.segmenter import SegmenterNet, parameter_count, save_weights

SEED_BASE = {"train": 10000, "heldout": 20000, "cycles": 30000, "defects3d": 40000, "val": 50000}
PATHS = ("dolly", "pan", "tilt")
MIN_INSTANCE_PX = 20
DEFORMATION = CLASS_NAMES.index("deformation")


@dataclass
class TrainConfig:
    scenes: int = 64
    """training scenes (seeds 10000 ...; one in four rendered by Cycles)"""
    frames: int = 8
    """frames per training scene"""
    epochs: int = 48
    """passes over the training frames"""
    minutes: float | None = None
    """stop training after this many minutes (the schedule is not shortened: the card says it stopped early)"""
    seed: int = 0
    """seed of the weights' initialisation, the data order and the augmentations"""
    resolution: str = "256x144"
    """WxH of the generated frames"""
    batch: int = 8
    lr: float = 3e-3
    weight_decay: float = 1e-4
    crop_width: int = 128
    """training crops: this many columns (full height); 0 = whole frames"""
    weight_power: float = 0.5
    """cross-entropy class weights: pixel frequency to the power -weight_power (0 = unweighted)"""
    jaccard: float = 0.5
    """weight of the soft-Jaccard (IoU) term added to the cross-entropy (0 = cross-entropy only)"""
    val_scenes: int = 16
    """validation scenes of the training recipe (seeds 50000+) on which the per-class logit offsets are
    calibrated (0 = no calibration)"""
    val_frames: int = 4
    heldout_scenes: int = 6
    heldout_frames: int = 5
    cycles_scenes: int = 4
    cycles_frames: int = 4
    defect_scenes: int = 16
    """reconstructed held-out scenes for the 3D defect scores (0 = none)"""
    threads: int = 1
    """torch threads (on a shared machine one thread is several times faster than two fighting for cores)"""
    quick: bool = False
    """tiny everything (a smoke test of the whole command)"""

    def validate(self) -> None:
        for name in ("scenes", "frames", "epochs", "batch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.scenes > 10000:
            raise ConfigError("at most 10000 training scenes (the seed range 10000-19999)")
        if self.threads < 1:
            raise ConfigError(f"threads must be at least 1, got {self.threads}")
        if self.minutes is not None and self.minutes <= 0:
            raise ConfigError(f"minutes must be positive, got {self.minutes}")
        for name in ("weight_power", "jaccard", "val_scenes"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must not be negative, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ConfigError(f"lr must be positive, got {self.lr}")


QUICK = dict(scenes=2, frames=3, epochs=2, resolution="128x72", crop_width=0, heldout_scenes=1, heldout_frames=2,
             cycles_scenes=0, defect_scenes=0, val_scenes=1, val_frames=2, batch=4)


def quick_config(**overrides) -> TrainConfig:
    return TrainConfig(**{**QUICK, "quick": True, **overrides})


# ------------------------------------------------------------------------------------------------------ data
def scene_overrides(split: str, k: int, resolution: str, frames: int) -> dict:
    """The generator parameters of scene ``k`` of ``split`` (see the module docstring)."""
    if split not in SEED_BASE:
        raise ConfigError(f"split must be one of {', '.join(SEED_BASE)}, got {split!r}")
    seed = SEED_BASE[split] + k
    rng = np.random.default_rng(seed)
    shift = {"train": 0, "val": 0, "heldout": 1, "cycles": 2, "defects3d": 0}[split]
    shape = ("circular", "box")[k % 2]
    path = PATHS[(k // 2 + shift) % 3]
    o = dict(seed=seed, shape=shape, trajectory=path, resolution=resolution, frames=frames, engine="workbench",
             degrade="realistic",
             corrosion_patches=0 if k % 8 == 3 else int(rng.integers(2, 5)),
             poles=0 if k % 8 == 6 else int(rng.integers(1, 4)),
             dents=int(rng.integers(0, 3)), debris=int(rng.integers(0, 4)),
             start=round(float(rng.uniform(1.0, 12.0)), 2),
             lamp_power=round(float(rng.uniform(25, 80)), 1),
             uneven=round(float(rng.uniform(0, 0.8)), 2) if rng.random() < 0.5 else 0.0,
             extra_lights=int(rng.integers(0, 3)),
             ends="open" if rng.random() < 0.2 else "dark")
    if split == "defects3d":
        o.update(trajectory=("dolly", "tilt")[k % 2], frames=17, corrosion_patches=int(rng.integers(2, 5)),
                 poles=int(rng.integers(1, 4)))
    else:
        o.update(fps=3.0)
    # Cycles renders all of the "cycles" split and, so that the network learns path-traced light too, one
    # training (and validation) scene in four: k % 8 in (1, 6) gives both shapes and, over 24 scenes, all paths.
    if split == "cycles" or (split in ("train", "val") and k % 8 in (1, 6)):
        o.update(engine="cycles")
    return o


def _camera_model(split: str) -> dict | None:
    # fps 3 with a 0.15 shutter: the realistic preset's 50 ms exposure at its 10 fps.
    return None if split == "defects3d" else {"motion_blur_shutter": 0.15}


def generate_scenes(root: str | Path, split: str, count: int, resolution: str, frames: int,
                    progress: Progress | None = None, made: list | None = None) -> list[Path]:
    """Generate (or find complete) scenes 0..count-1 of ``split`` under ``root/split/scene_KKKK`` -> their paths.
    ``made``: a list that receives the paths of the scenes generated now (not found complete)."""
    from ..synth.config import SceneConfig, with_overrides
    from ..synth.dataset import generate

    paths = []
    for k in range(count):
        notify(progress, f"scenes {split}", k, count)
        cfg = with_overrides(SceneConfig(), scene_overrides(split, k, resolution, frames))
        model = _camera_model(split)
        if model:
            data = cfg.to_dict()
            data["camera_model"] = model
            cfg = SceneConfig.from_dict(data)
        out = Path(root) / split / f"scene_{k:04d}"
        if made is not None and not (out / "transforms.json").is_file():
            made.append(out)
        generate(cfg, out)
        paths.append(out)
    notify(progress, f"scenes {split}", count, count)
    return paths


def load_frames(paths: list[Path], with_instances: bool = False):
    """Every frame of the datasets -> (images (N, H, W, 3) uint8 RGB, labels (N, H, W) uint8[, instances
    (N, H, W) uint16], scene index (N,))."""
    import cv2

    images, labels, instances, scene = [], [], [], []
    for s, path in enumerate(paths):
        tf = json.loads((Path(path) / "transforms.json").read_text())
        for f in tf["frames"]:
            images.append(cv2.imread(str(Path(path) / f["file_path"]), cv2.IMREAD_COLOR)[..., ::-1])
            labels.append(cv2.imread(str(Path(path) / f["mask_path"]), cv2.IMREAD_UNCHANGED))
            if with_instances:
                instances.append(cv2.imread(str(Path(path) / f["instance_path"]), cv2.IMREAD_UNCHANGED))
            scene.append(s)
    out = [np.stack(images), np.stack(labels)]
    if with_instances:
        out.append(np.stack(instances))
    return (*out, np.array(scene))


def class_weights(labels: np.ndarray, n: int = NUM_CLASSES, power: float = 0.5) -> np.ndarray:
    """(n,) float32 loss weight per class: pixel frequency ** -power, normalised so the mean weight over the
    pixels is 1, clipped to [0.05, 30]; 1 for classes absent from ``labels``."""
    counts = np.bincount(labels.ravel(), minlength=n)[:n].astype(np.float64)
    freq = counts / counts.sum()
    w = np.where(freq > 0, np.maximum(freq, 1e-12) ** -power, 0.0)
    w /= (freq * w).sum()
    return np.where(freq > 0, np.clip(w, 0.05, 30.0), 1.0).astype(np.float32)


def augment(image: np.ndarray, label: np.ndarray, rng: np.random.Generator, crop_width: int = 0):
    """One training sample: (H, W, 3) uint8 and (H, W) labels -> (H, W', 3) float32 in [0, 1] and (H, W') int64."""
    import cv2

    h, w = label.shape
    if crop_width and crop_width < w:
        x0 = int(rng.integers(0, w - crop_width + 1))
        image, label = image[:, x0:x0 + crop_width], label[:, x0:x0 + crop_width]
    x = image.astype(np.float32) / 255.0
    if rng.random() < 0.5:
        x, label = x[:, ::-1], label[:, ::-1]
    x = x ** rng.uniform(0.7, 1.4)
    x = x * rng.uniform(0.6, 1.5) * rng.uniform(0.92, 1.08, 3).astype(np.float32)
    if rng.random() < 0.2:
        x = cv2.GaussianBlur(np.ascontiguousarray(x), (0, 0), rng.uniform(0.4, 1.0))
    x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape).astype(np.float32)
    return np.clip(x, 0, 1).astype(np.float32), np.ascontiguousarray(label).astype(np.int64)


def batch_tensors(images, labels):
    """Lists of augmented samples -> ((B, 3, H', W') normalised input, (B, H', W') labels), padded to 16."""
    import torch

    from ..cipher_addon.core.semantics.segmenter import to_input
    x, (h, w) = to_input(np.stack(images))
    y = torch.from_numpy(np.stack(labels))
    ph, pw = x.shape[2] - h, x.shape[3] - w
    if ph or pw:
        y = torch.nn.functional.pad(y, (0, pw, 0, ph), value=-100)     # padding is ignored by the loss
    return x, y


def soft_jaccard_loss(logits, y):
    """1 - mean soft IoU over the classes present in the batch's truth: (B, C, H, W) logits, (B, H, W) labels
    (-100 ignored) -> scalar tensor. Soft IoU of class c: sum(p_c t_c) / sum(p_c + t_c - p_c t_c) with p the
    softmax and t the one-hot truth, so the loss falls as the IoU that is scored rises."""
    import torch

    valid = (y >= 0).unsqueeze(1)
    p = torch.softmax(logits, 1) * valid
    t = torch.nn.functional.one_hot(y.clamp(min=0), logits.shape[1]).permute(0, 3, 1, 2) * valid
    inter = (p * t).sum((0, 2, 3))
    union = (p + t).sum((0, 2, 3)) - inter
    present = t.sum((0, 2, 3)) > 0
    return 1 - (inter[present] / union[present].clamp(min=1e-6)).mean()


def train_step(model, optimiser, x, y, weights, jaccard: float = 0.0) -> float:
    """One optimisation step on a batch -> the loss (weighted cross-entropy + jaccard * soft-Jaccard loss)."""
    import torch

    model.train()
    optimiser.zero_grad()
    logits, _ = model(x)
    loss = torch.nn.functional.cross_entropy(logits, y, weight=weights, ignore_index=-100)
    if jaccard:
        loss = loss + jaccard * soft_jaccard_loss(logits, y)
    loss.backward()
    optimiser.step()
    return float(loss.detach())


# ------------------------------------------------------------------------------------------------ evaluation
def predict_logits(model, images: np.ndarray, batch: int = 4) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, classes, H, W) float32 logits."""
    import torch

    from ..cipher_addon.core.semantics.segmenter import to_input
    model.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            x, (h, w) = to_input(images[i:i + batch])
            logits, _ = model(x)
            out.append(logits[:, :, :h, :w].numpy())
    return np.concatenate(out)


def predict(model, images: np.ndarray, batch: int = 4) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, H, W) uint8 labels."""
    return predict_logits(model, images, batch).argmax(1).astype(np.uint8)


def _miou_with_offsets(logits: np.ndarray, labels: np.ndarray, offsets: np.ndarray) -> float:
    return scores_2d((logits + offsets[None, :, None, None]).argmax(1).astype(np.uint8), labels)["miou"] or 0.0


def calibrate_offsets(logits: np.ndarray, labels: np.ndarray, steps=np.arange(-3.0, 3.01, 0.25),
                      rounds: int = 3) -> tuple[np.ndarray, float, float]:
    """Per-class logit offsets that maximise the mIoU (as ``scores_2d``) of (N, C, H, W) logits against
    (N, H, W) labels: coordinate ascent, each class in turn over ``steps``, until a round changes nothing
    (at most ``rounds``). A class weight that suits the loss over-predicts rare classes for the IoU; the offsets
    undo that. -> (offsets (C,) float32, mIoU before, mIoU after)."""
    offsets = np.zeros(logits.shape[1], np.float32)
    before = best = _miou_with_offsets(logits, labels, offsets)
    for _ in range(rounds):
        changed = False
        for c in range(logits.shape[1]):
            for step in steps:
                trial = offsets.copy()
                trial[c] = step
                m = _miou_with_offsets(logits, labels, trial)
                if m > best + 1e-4:
                    best, offsets, changed = m, trial, True
        if not changed:
            break
    return offsets, before, best


def scores_2d(pred: np.ndarray, labels: np.ndarray, instances: np.ndarray | None = None) -> dict:
    """Pixel scores of predicted against true label maps (N, H, W) (see the module docstring)."""
    from ..cipher_addon.core.semantics.fusion import confusion, iou_from_confusion

    cm = confusion(pred, labels)
    ious = iou_from_confusion(cm)
    present = [c for c in range(NUM_CLASSES) if cm[c].sum() > 0]
    counted = [c for c in present if c != DEFORMATION]
    out = {"per_class_iou": {CLASS_NAMES[c]: ious[c] for c in range(NUM_CLASSES)},
           "per_class_recall": {CLASS_NAMES[c]: float(cm[c, c] / cm[c].sum()) if cm[c].sum() else None
                                for c in range(NUM_CLASSES)},
           "per_class_precision": {CLASS_NAMES[c]: float(cm[c, c] / cm[:, c].sum()) if cm[:, c].sum() else None
                                   for c in range(NUM_CLASSES)},
           "present": [CLASS_NAMES[c] for c in present],
           "miou": float(np.mean([ious[c] or 0.0 for c in counted])) if counted else None,
           "miou_all": float(np.mean([ious[c] or 0.0 for c in present])) if present else None,
           "pixel_accuracy": float(np.trace(cm) / cm.sum()), "pixels": int(cm.sum()), "frames": int(len(pred)),
           "confusion": cm.tolist()}
    if instances is not None:
        found = {k: [0, 0] for k in DEFECT_CLASSES}
        for p, lab, inst in zip(pred, labels, instances):
            for i in np.unique(inst[inst > 0]):
                m = inst == i
                if m.sum() < MIN_INSTANCE_PX:
                    continue
                cls = int(np.bincount(lab[m]).argmax())
                name = CLASS_NAMES[cls]
                if name not in found:
                    continue
                found[name][1] += 1
                found[name][0] += int((p[m] == cls).mean() >= 1 / 3)
        out["instance_recall_2d"] = {k: (v[0] / v[1] if v[1] else None) for k, v in found.items()}
        out["instances_2d"] = {k: v[1] for k, v in found.items()}
    return out


def evaluate_2d(model, paths: list[Path]) -> dict:
    """Pixel scores over every frame of the datasets ``paths``, and per scene."""
    images, labels, instances, scene = load_frames(paths, with_instances=True)
    pred = predict(model, images)
    out = scores_2d(pred, labels, instances)
    out["per_scene"] = [{"scene": str(Path(p).name), "miou": scores_2d(pred[scene == s], labels[scene == s])["miou"]}
                        for s, p in enumerate(paths)]
    return out


def evaluate_3d(model, paths: list[Path], progress: Progress | None = None) -> dict:
    """For each dataset, the pair ``cipher run`` would take (``select_pair`` on its images), reconstructed,
    segmented, fused and its defects listed -> defect precision and recall per type (true defects visible with
    >= MIN_INSTANCE_PX pixels in either frame), 3D label accuracy."""
    import cv2

    from ..cipher_addon.core.geometry.align import align_two_cameras
    from ..cipher_addon.core.io.cameras import read_cameras
    from ..cipher_addon.core.base.errors import InputError
    from ..cipher_addon.core.io.frames import open_source
    from ..cipher_addon.core.io.ply import read_points
    from ..cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct
    from ..cipher_addon.core.selection.pairs import select_pair
    from ..cipher_addon.core.semantics.segmenter import segment
    from ..cipher_addon.core.semantics.fusion import (defect_scores, defects, fuse_views, gaussian_origins,
        label_accuracy_3d)
    from ..cipher_addon.core.geometry.two_view import ReconstructionError

    totals = {k: {"found": 0, "true": 0, "matched": 0, "matched_visible": 0} for k in DEFECT_CLASSES}
    rows, accs, errors = [], [], []
    for n, path in enumerate(paths):
        notify(progress, "3D defects", n, len(paths))
        path = Path(path)
        tf = json.loads((path / "transforms.json").read_text())
        scene = json.loads((path / "scene.json").read_text())
        try:
            a, b = select_pair(open_source(path / "images")).pair
        except InputError as e:
            rows.append({"scene": path.name, "error": str(e)})
            continue
        names = [tf["frames"][i]["file_path"] for i in (a, b)]
        rgb = [cv2.imread(str(path / nm), cv2.IMREAD_COLOR)[..., ::-1].copy() for nm in names]
        clock = time.perf_counter()
        seg = [segment(model, im) for im in rgb]
        try:
            rec = reconstruct(rgb[0], rgb[1], ReconstructConfig(intrinsics=(tf["fl_x"], tf["fl_y"], tf["cx"], tf["cy"]),
                                                                refine_steps=0),
                              features=tuple(np.concatenate(s, -1) for s in seg))
        except ReconstructionError as e:
            rows.append({"scene": path.name, "pair": [a, b], "error": str(e)})
            continue
        cams = read_cameras(path / "transforms.json")
        sim = align_two_cameras(rec.c2w_gl[0], rec.c2w_gl[1], cams[a].c2w, cams[b].c2w)
        fused = fuse_views(rec, seg[0][0], seg[1][0])
        origins = gaussian_origins(rec)
        conf = rec.confidence[origins[0], origins[1][:, 1], origins[1][:, 0]] if origins is not None else None
        found = defects(rec.gaussians, fused, rec.info, rec.c2w_gl[0], scale=sim.scale, origins=origins,
                        confidence=conf)
        inst = [cv2.imread(str(path / tf["frames"][i]["instance_path"]), cv2.IMREAD_UNCHANGED) for i in (a, b)]
        ids, counts = np.unique(np.concatenate([m.ravel() for m in inst]), return_counts=True)
        visible = {int(i) for i, c in zip(ids, counts) if i > 0 and c >= MIN_INSTANCE_PX}
        sc = defect_scores(found, scene, sim, visible_instances=visible)
        gt = read_points(path / "gt_points.ply")
        acc = label_accuracy_3d(fused.argmax(1), sim.apply(rec.gaussians.means),
                                np.column_stack([gt["x"], gt["y"], gt["z"]]), gt["label"])
        accs.append(acc)
        for k, v in sc["per_type"].items():
            totals[k]["found"] += v["found"]
            totals[k]["true"] += v["true"]
            totals[k]["matched"] += v["matched"]
        for m in sc["matches"]:
            if m["instance"] in visible:
                totals[m["type"]]["matched_visible"] += 1
            errors.append(m)
        rows.append({"scene": path.name, "pair": [a, b], "label_accuracy_3d": acc, "defects_found": len(found),
                     "per_type": sc["per_type"], "seconds": time.perf_counter() - clock})
    notify(progress, "3D defects", len(paths), len(paths))
    per_type = {k: {"found": v["found"], "true_visible": v["true"],
                    "precision": v["matched"] / v["found"] if v["found"] else None,
                    "recall": v["matched_visible"] / v["true"] if v["true"] else None} for k, v in totals.items()}
    failed = [r for r in rows if "error" in r]
    return {"per_type": per_type, "label_accuracy_3d": float(np.mean(accs)) if accs else None,
            "scenes": len(paths), "reconstructed": len(paths) - len(failed), "failed": failed,
            "axis_error_m_median": float(np.median([m["axis_error_m"] for m in errors])) if errors else None,
            "clock_error_h_median": float(np.median([m["clock_error_h"] for m in errors])) if errors else None,
            "per_scene": rows}


# -------------------------------------------------------------------------------------------------- training
def _save_checkpoint(path: Path, model, optimiser, scheduler, epoch: int, log: list, fingerprint: dict) -> None:
    import torch

    buf = io.BytesIO()
    torch.save({"model": model.state_dict(), "optimiser": optimiser.state_dict(),
                "scheduler": scheduler.state_dict(), "epoch": epoch, "log": log, "fingerprint": fingerprint}, buf)
    atomic.write_bytes(path, buf.getvalue())


def _fingerprint(cfg: TrainConfig) -> dict:
    keep = ("scenes", "frames", "epochs", "seed", "resolution", "batch", "lr", "weight_decay", "crop_width",
            "weight_power", "jaccard")
    return {k: getattr(cfg, k) for k in keep}


@dataclass
class TrainResult:
    weights: Path
    card: Path
    metrics: dict


def train(out: str | Path, cfg: TrainConfig | None = None, progress: Progress | None = None,
          overwrite: bool = False) -> TrainResult:
    """The whole job: generate the scenes, train (resuming ``out/checkpoint.pt``), evaluate on the held-out
    splits, write ``out/segmenter.pt``, ``out/model_card.md`` and ``out/training.json``."""
    import torch

    cfg = cfg or TrainConfig()
    cfg.validate()
    out = Path(out)
    started = time.perf_counter()
    # Work that a resumed call skips (generation, finished epochs) keeps the time it took when it was done.
    timings_path = out / "timings.json"
    timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
    data = out / "data"
    clock = time.perf_counter()
    made: list = []
    train_paths = generate_scenes(data, "train", cfg.scenes, cfg.resolution, cfg.frames, progress, made)
    if made:
        timings["generate_train_s"] = timings.get("generate_train_s", 0.0) + time.perf_counter() - clock
    images, labels, _ = load_frames(train_paths)
    weights = class_weights(labels, power=cfg.weight_power)

    fingerprint = _fingerprint(cfg)
    ckpt_path = out / "checkpoint.pt"
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    torch.use_deterministic_algorithms(True, warn_only=True)
    model = SegmenterNet()
    optimiser = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = int(np.ceil(len(images) / cfg.batch))
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch,
                                                    pct_start=0.15)
    start_epoch, log = 0, []
    if ckpt_path.is_file():
        state = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        if state.get("fingerprint") != fingerprint:
            if not overwrite:
                raise OutputExistsError(f"{ckpt_path} is from a training with other settings; pass --overwrite to "
                                        "start again, or choose another folder")
        else:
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
            samples = [augment(images[i], labels[i], rng, cfg.crop_width) for i in idx]
            x, y = batch_tensors([a for a, _ in samples], [b for _, b in samples])
            losses.append(train_step(model, optimiser, x, y, w, cfg.jaccard))
            scheduler.step()
        notify(progress, f"epoch {epoch + 1}/{cfg.epochs}", steps_per_epoch, steps_per_epoch)
        log.append({"epoch": epoch + 1, "loss": float(np.mean(losses)), "seconds": time.perf_counter() - clock})
        _save_checkpoint(ckpt_path, model, optimiser, scheduler, epoch + 1, log, fingerprint)
        if cfg.minutes is not None and time.perf_counter() - clock > 60 * cfg.minutes and epoch + 1 < cfg.epochs:
            stopped_early = f"stopped after epoch {epoch + 1} of {cfg.epochs}: the {cfg.minutes} min budget ran out"
            break
    if epoch_done := len(log) - len(state_log):
        timings["train_s"] = timings.get("train_s", 0.0) + time.perf_counter() - clock
        timings["epochs_timed"] = timings.get("epochs_timed", 0) + epoch_done
    atomic.write_json(timings_path, timings)
    model.eval()
    clock = time.perf_counter()
    calibration = None
    if cfg.val_scenes:
        val = generate_scenes(data, "val", cfg.val_scenes, cfg.resolution, cfg.val_frames, progress)
        val_images, val_labels, _ = load_frames(val)
        offsets, before, after = calibrate_offsets(predict_logits(model, val_images), val_labels)
        with torch.no_grad():
            model.head.bias += torch.from_numpy(offsets)
        calibration = {"offsets": offsets.tolist(), "val_miou_before": before, "val_miou_after": after}
    timings["calibrate_s"] = time.perf_counter() - clock
    weights_path = save_weights(model, out / "segmenter.pt")

    clock = time.perf_counter()
    metrics: dict = {}
    heldout = generate_scenes(data, "heldout", cfg.heldout_scenes, cfg.resolution, cfg.heldout_frames, progress)
    metrics["heldout_workbench"] = evaluate_2d(model, heldout) if heldout else None
    cycles = generate_scenes(data, "cycles", cfg.cycles_scenes, cfg.resolution, cfg.cycles_frames, progress)
    metrics["heldout_cycles"] = evaluate_2d(model, cycles) if cycles else None
    metrics["training_frames"] = scores_2d(predict(model, images[::max(1, len(images) // 64)]),
                                           labels[::max(1, len(images) // 64)])
    timings["evaluate_2d_s"] = time.perf_counter() - clock
    clock = time.perf_counter()
    d3 = generate_scenes(data, "defects3d", cfg.defect_scenes, cfg.resolution, 17, progress)
    metrics["defects_3d"] = evaluate_3d(model, d3, progress) if d3 else None
    timings["evaluate_3d_s"] = time.perf_counter() - clock
    timings["this_call_s"] = time.perf_counter() - started
    atomic.write_json(timings_path, timings)

    record = {"config": asdict(cfg), "parameters": parameter_count(model), "class_weights": weights.tolist(),
              "calibration": calibration,
              "evaluated": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "training_frames": int(len(images)), "log": log, "stopped_early": stopped_early,
              "timings_s": timings, "metrics": metrics, "software": _software(),
              "scenes": {split: [scene_overrides(split, k, cfg.resolution, n) for k in range(count)]
                         for split, count, n in (("train", cfg.scenes, cfg.frames),
                                                 ("val", cfg.val_scenes, cfg.val_frames),
                                                 ("heldout", cfg.heldout_scenes, cfg.heldout_frames),
                                                 ("cycles", cfg.cycles_scenes, cfg.cycles_frames),
                                                 ("defects3d", cfg.defect_scenes, 17))}}
    atomic.write_json(out / "training.json", record)
    card = atomic.write_bytes(out / "model_card.md", model_card(record).encode())
    return TrainResult(weights_path, card, record)


def _software() -> dict:
    import torch
    return {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
            "machine": platform.machine(), "threads": torch.get_num_threads()}


# ------------------------------------------------------------------------------------------------ model card
def _f(v, digits=3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _calibration_lines(calibration: dict | None, cfg: dict) -> list[str]:
    if not calibration:
        return ["- No logit calibration."]
    return [f"- Calibration: per-class offsets added to the logits (folded into the head's bias), chosen by "
            f"coordinate ascent on the mIoU of {cfg['val_scenes']} validation scenes x {cfg['val_frames']} frames of "
            f"the training recipe (seeds {SEED_BASE['val']}+, one in four Cycles; not the held-out scenes): "
            + ", ".join(f"{n} {o:+.2f}" for n, o in zip(CLASS_NAMES, calibration["offsets"]))
            + f"; validation mIoU {calibration['val_miou_before']:.3f} before, {calibration['val_miou_after']:.3f} "
              "after."]


def model_card(record: dict) -> str:
    """The model card (markdown) of a training record (``training.json``)."""
    cfg, m, t = record["config"], record["metrics"], record["timings_s"]
    lines = ["# CIPHER segmenter: model card", "",
             f"A compact U-Net (plain torch, {record['parameters']:,} parameters, widths "
             "16-32-48-64-96, 8 features per pixel, 9 classes) trained from scratch on generated culverts by "
             "`cipher train-segmenter`. Classes: " + ", ".join(f"{i} {n}" for i, n in enumerate(CLASS_NAMES)) + ".",
             "", "## Training data", "",
             f"- {cfg['scenes']} scenes x {cfg['frames']} frames = {record['training_frames']} frames at "
             f"{cfg['resolution']}, seeds {SEED_BASE['train']}-{SEED_BASE['train'] + cfg['scenes'] - 1}; three "
             "scenes in four rendered by Workbench (fast mode: flat albedo per label with procedural stains, direct "
             "lamp light), one in four (k % 8 in 1, 6) path traced by Cycles with the generator's default settings; "
             "realistic camera preset (noise, vignetting, motion blur, particles), pinhole images.",
             "- Recipe per scene (`scene_overrides` in `cipher_addon/core/train_segmenter.py`): circular / box "
             "alternating, dolly / pan / tilt cycling, 2-4 corrosion patches and 1-3 poles (none in one scene of "
             "eight each), 0-2 dents, 0-3 debris, start 1-12 m, lamp 25-80 W, uneven light in half, 0-2 hanging "
             "lights, open ends in a fifth; frames 1/3 s apart with the realistic 50 ms exposure.",
             "", "## Settings", "",
             f"- {cfg['epochs']} epochs, batch {cfg['batch']}, AdamW (lr {cfg['lr']}, weight decay "
             f"{cfg['weight_decay']}) with a one-cycle schedule, seed {cfg['seed']}; crops of "
             f"{cfg['crop_width'] or 'all'} columns at full height; augmentations: horizontal flip, gamma 0.7-1.4, "
             "brightness 0.6-1.5, per-channel gain 0.92-1.08, Gaussian noise up to 0.03, blur in a fifth.",
             f"- Loss: cross-entropy with class weights (pixel frequency to the power -{cfg['weight_power']}, "
             "normalised, clipped to [0.05, 30]): " + ", ".join(
                 f"{n} {w:.2f}" for n, w in zip(CLASS_NAMES, record["class_weights"])) +
             f"; plus {cfg['jaccard']} x a soft-Jaccard loss (1 - mean soft IoU over the classes in the batch), "
             "which optimises what the scores measure.",
             *_calibration_lines(record.get("calibration"), cfg),
             f"- Timings: generating the training scenes {t.get('generate_train_s', 0):.0f} s, training "
             f"{t.get('train_s', 0):.0f} s ({t.get('epochs_timed', 0)} epochs), calibration "
             f"{t.get('calibrate_s', 0):.0f} s; the latest evaluation: 2D "
             f"{t.get('evaluate_2d_s', 0):.0f} s, 3D {t.get('evaluate_3d_s', 0):.0f} s (held-out scenes generated "
             "before are reused); on "
             f"{record['software']['machine']} ({record['software']['threads']} torch thread(s), a 2-core CPU shared "
             f"with other jobs), torch {record['software']['torch']}; evaluated {record.get('evaluated', '')}.",
             "- Loss per epoch: " + ", ".join(f"{e['loss']:.3f}" for e in record["log"]) + "."]
    if record.get("stopped_early"):
        lines.append(f"- **Training {record['stopped_early']}.**")
    lines += ["", "## Held-out scores", "",
              "IoU = TP / (TP + FP + FN) over every pixel of every held-out frame (one confusion matrix). **mIoU**: "
              "the mean over the classes present in the held-out truth, except deformation; deformation is "
              "geometry without colour (a dent keeps the wall's albedo and shows only through shading), so its IoU "
              "is given on its own and **mIoU (all)** includes it. 2D instance recall: a true defect with at least "
              f"{MIN_INSTANCE_PX} pixels in a frame is found when a third of its pixels get its class.", ""]
    sets = [("Workbench, held-out seeds", m.get("heldout_workbench"),
             f"{cfg['heldout_scenes']} scenes x {cfg['heldout_frames']} frames, seeds {SEED_BASE['heldout']}+"),
            ("Cycles, held-out seeds", m.get("heldout_cycles"),
             f"{cfg['cycles_scenes']} scenes x {cfg['cycles_frames']} frames, seeds {SEED_BASE['cycles']}+ "
             "(path traced: the render-engine gap)"),
            ("Training frames (a sample)", m.get("training_frames"), "for comparison")]
    header = "| class | " + " | ".join(name for name, s, _ in sets if s) + " |"
    lines += [header, "|---" * (1 + sum(1 for _, s, _ in sets if s)) + "|"]
    for c in CLASS_NAMES:
        cells = []
        for _, s, _ in sets:
            if s:
                cells.append(_f(s["per_class_iou"][c]) + ("" if c in s["present"] else " (absent)"))
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    for key, title in (("miou", "**mIoU**"), ("miou_all", "mIoU (all)"), ("pixel_accuracy", "pixel accuracy")):
        lines.append(f"| {title} | " + " | ".join(_f(s[key]) for _, s, _ in sets if s) + " |")
    lines += [""] + [f"- {name}: {desc}." for name, s, desc in sets if s]
    wb = m.get("heldout_workbench")
    if wb:
        lines += ["", "Per held-out scene (Workbench) mIoU: " + ", ".join(
            f"{r['scene']} {_f(r['miou'])}" for r in wb["per_scene"]) + "."]
        lines += ["", f"Held-out scene 0 (seed {SEED_BASE['heldout']}, workbench, {cfg['heldout_frames']} frames at "
                      f"{cfg['resolution']}): mIoU {_f(wb['per_scene'][0]['miou'])} (the test "
                      "`tests/core/test_semantics.py` regenerates this scene and checks the shipped weights on it)."]
        if "instance_recall_2d" in wb:
            lines += ["", "2D defect instance recall (Workbench held-out): " + ", ".join(
                f"{k} {_f(v)} (of {wb['instances_2d'][k]})" for k, v in wb["instance_recall_2d"].items()) + "."]
    cy = m.get("heldout_cycles")
    if cy and "instance_recall_2d" in cy:
        lines += ["", "2D defect instance recall (Cycles held-out): " + ", ".join(
            f"{k} {_f(v)} (of {cy['instances_2d'][k]})" for k, v in cy["instance_recall_2d"].items()) + "."]
    d3 = m.get("defects_3d")
    if d3:
        lines += ["", "## Defects in 3D (held-out reconstructions)", "",
                  f"{cfg['defect_scenes']} scenes (seeds {SEED_BASE['defects3d']}+, dolly and tilt, 17 frames at the "
                  "realistic preset's 10 fps); in each, the pair CIPHER's selection chooses ("
                  + ", ".join(f"{r['scene']} {r['pair'][0]}-{r['pair'][1]}" for r in d3.get("per_scene", [])
                              if "pair" in r) +
                  ") reconstructed (true intrinsics, no refinement), both frames "
                  "segmented, fused, clustered (`semantics.defects`) and scored with `semantics.defect_scores` "
                  "(same type within 0.3 m along the axis and 1 h of the true defect's extent; recall over the true "
                  f"defects with at least {MIN_INSTANCE_PX} pixels in either frame). The clustering's two rules (a "
                  "defect's mean probability at least 0.6; an unverified pole placed at its base) were chosen on "
                  f"other scenes of the same recipe (seeds {SEED_BASE['defects3d'] + 100}-"
                  f"{SEED_BASE['defects3d'] + 107}), not on these. Reconstructed: {d3.get('reconstructed', '?')} of "
                  f"{d3.get('scenes', '?')} pairs" + "".join(f"; {r['scene']} failed: {r['error']}"
                                                            for r in d3.get("failed", [])) + ".", "",
                  "| type | found | true (visible) | precision | recall |", "|---|---|---|---|---|"]
        for k, v in d3["per_type"].items():
            lines.append(f"| {k} | {v['found']} | {v['true_visible']} | {_f(v['precision'])} | {_f(v['recall'])} |")
        lines += ["", f"3D label accuracy (each Gaussian's fused label against the nearest true surface point's): "
                      f"{_f(d3['label_accuracy_3d'])}; median error of the matched defects: "
                      f"{_f(d3['axis_error_m_median'])} m along the axis, {_f(d3['clock_error_h_median'], 2)} h."]
    lines += ["", "## Limitations", "",
              "- Trained on generated culverts only. On real footage the domain gap is **unmeasured** (no ground "
              "truth): `cipher segment` shows what it does on real frames, nothing more.",
              "- Workbench frames have flat, label-coloured albedo; a quarter of the training scenes are path "
              "traced, and the Cycles column measures what remains of the gap between the engines.",
              "- Joints are grooves 3 cm wide: 1-3 pixels near the camera at 256x144, less than a pixel (and a dotted "
              "line in the truth) further away, which bounds their IoU.",
              "- Deformation has no colour of its own; the network sees it only through shading.", ""]
    return "\n".join(lines)
