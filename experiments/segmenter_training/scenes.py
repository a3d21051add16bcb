"""The training and held-out scenes: the recipe of scene k of each split (the package docstring), their
generation and their frames."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...cipher_addon.core.base.errors import ConfigError
from ...cipher_addon.core.base.progress import Progress, notify

SEED_BASE = {"train": 10000, "heldout": 20000, "cycles": 30000, "defects3d": 40000, "val": 50000, "crawler": 60000,
             "joints": 70000, "crawler_val": 80000}
PATHS = ("dolly", "pan", "tilt")
CRAWLER_FPS = 0.5
"""Frame rate of the crawler runs of the training (``crawler`` split): a run of 2-3.5 m with its stops and head
turns in 10-40 frames."""
CCTV_SHUTTER_S = 0.028
"""The crawler runs' exposure: the ``cctv`` preset's 0.7 of a frame at 25 fps."""


def scene_overrides(split: str, k: int, resolution: str, frames: int) -> dict:
    """The generator parameters of scene ``k`` of ``split`` (the package docstring)."""
    if split not in SEED_BASE:
        raise ConfigError(f"split must be one of {', '.join(SEED_BASE)}, got {split!r}")
    if split in ("crawler", "crawler_val"):
        return _crawler_overrides(split, k, resolution)
    seed = SEED_BASE[split] + k
    rng = np.random.default_rng(seed)
    shift = {"train": 0, "val": 0, "joints": 0, "heldout": 1, "cycles": 2, "defects3d": 0}[split]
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
    if split == "joints":
        # Real joints are rings 5-15 cm wide; the generator's default groove is 3 cm (1-3 pixels near the camera).
        o.update(joint_width=round(float(rng.uniform(0.05, 0.15)), 3),
                 joint_depth=round(float(rng.uniform(0.005, 0.03)), 4),
                 segment_length=round(float(rng.uniform(1.0, 2.5)), 2))
    # Cycles renders all of the "cycles" split and, so that the network learns path-traced light too, one
    # training (and validation) scene in four: k % 8 in (1, 6) gives both shapes and, over 24 scenes, all paths.
    if split == "cycles" or (split in ("train", "val", "joints") and k % 8 in (1, 6)):
        o.update(engine="cycles")
    return o


def _crawler_overrides(split: str, k: int, resolution: str) -> dict:
    """Scene ``k`` of the ``crawler`` (training) or ``crawler_val`` (calibration) split: a CCTV crawler's run
    (``inspection`` path, ``cctv`` camera) through a culvert drawn more widely than the other splits': joints
    3-10 cm wide, 2-6 debris rocks, 0-2 poles."""
    seed = SEED_BASE[split] + k
    rng = np.random.default_rng(seed)
    return dict(seed=seed, shape=("circular", "box")[k % 2], trajectory="inspection", resolution=resolution,
                frames=None, fps=CRAWLER_FPS, engine="workbench", degrade="cctv",
                run_distance=round(float(rng.uniform(2.0, 3.5)), 2), start=round(float(rng.uniform(1.0, 8.0)), 2),
                joint_width=round(float(rng.uniform(0.03, 0.10)), 3),
                corrosion_patches=int(rng.integers(0, 4)), poles=int(rng.integers(0, 3)),
                dents=int(rng.integers(0, 2)), debris=int(rng.integers(2, 7)),
                lamp_power=round(float(rng.uniform(25, 80)), 1),
                uneven=round(float(rng.uniform(0, 0.8)), 2) if rng.random() < 0.5 else 0.0,
                extra_lights=int(rng.integers(0, 2)), ends="dark")


def _camera_model(split: str) -> dict | None:
    if split in ("crawler", "crawler_val"):
        # The cctv look at 0.5 fps: its exposure kept at 28 ms, and progressive (a field half a frame, 1 s,
        # apart would comb far more than at 25 fps).
        return {"motion_blur_shutter": CCTV_SHUTTER_S * CRAWLER_FPS, "interlace": False}
    # fps 3 with a 0.15 shutter: the realistic preset's 50 ms exposure at its 10 fps.
    return None if split == "defects3d" else {"motion_blur_shutter": 0.15}


def generate_scenes(root: str | Path, split: str, count: int, resolution: str, frames: int,
                    progress: Progress | None = None, made: list | None = None) -> list[Path]:
    """Generate (or find complete) scenes 0..count-1 of ``split`` under ``root/split/scene_KKKK`` -> their paths.
    ``made``: a list that receives the paths of the scenes generated now (not found complete)."""
    from ...synth.config import SceneConfig, with_overrides
    from ...synth.dataset import generate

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


IGNORE = 255
"""Label of pixels the loss ignores: burnt-in OSD text (it hides the surface that the label map shows)."""


def load_frames(paths: list[Path], with_instances: bool = False, most: int | None = None):
    """Every frame of the datasets (at most ``most`` per dataset, evenly spaced) -> (images (N, H, W, 3) uint8
    RGB, labels (N, H, W) uint8 (``IGNORE`` under an OSD)[, instances (N, H, W) uint16], scene index (N,))."""
    import cv2

    images, labels, instances, scene = [], [], [], []
    for s, path in enumerate(paths):
        frames = json.loads((Path(path) / "transforms.json").read_text())["frames"]
        if most and len(frames) > most:
            frames = [frames[i] for i in np.linspace(0, len(frames) - 1, most).round().astype(int)]
        for f in frames:
            images.append(cv2.imread(str(Path(path) / f["file_path"]), cv2.IMREAD_COLOR)[..., ::-1])
            label = cv2.imread(str(Path(path) / f["mask_path"]), cv2.IMREAD_UNCHANGED)
            if f.get("osd_mask_path"):
                label[cv2.imread(str(Path(path) / f["osd_mask_path"]), cv2.IMREAD_UNCHANGED) > 0] = IGNORE
            labels.append(label)
            if with_instances:
                instances.append(cv2.imread(str(Path(path) / f["instance_path"]), cv2.IMREAD_UNCHANGED))
            scene.append(s)
    out = [np.stack(images), np.stack(labels)]
    if with_instances:
        out.append(np.stack(instances))
    return (*out, np.array(scene))
