"""Writes a generated culvert dataset (format in the README, "Dataset format"), resumably and atomically.

Order of work: validate and resolve the config (fails before any rendering), claim the output folder
(``.cipher_synth.json`` holds the resolved config; a restart with the same config resumes, another config
is refused without ``overwrite``), render each missing frame (its image is written last, so a frame with an
image is complete), then the video, ``gt_points.ply``, ``scene.json`` and finally ``transforms.json``,
which marks the dataset complete.
"""
from __future__ import annotations

import platform
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cipher_addon.core.base import atomic
from ..cipher_addon.core.io import ply
from ..cipher_addon.core.io.cameras import FORMAT_VERSION as CAMERAS_FORMAT_VERSION
from ..cipher_addon.core.io.cameras import LENS_KEYS, intrinsics_json
from ..cipher_addon.core.base.claim import claim_folder
from ..cipher_addon.core.base.errors import InputError
from ..cipher_addon.core.base.progress import Progress, notify
from ..cipher_addon.core.io.frames import frame_name
from . import degrade
from .config import SceneConfig, resolve
from ..cipher_addon.core.base.labels import CLASS_NAMES
from .geometry import Culvert
from . import footage
from .trajectory import camera_poses, plan_run

MARKER = ".cipher_synth.json"
FRAME_FOLDERS = ("images", "depth", "masks", "instances", *footage.FOLDERS)
"""The folders of a dataset that hold one file per frame."""
OUTPUTS = (*FRAME_FOLDERS, "video.mp4", "transforms.json", "scene.json", "gt_points.ply", "README.md", ".render_tmp",
           MARKER)
FORMAT_VERSION = 1


@dataclass
class Dataset:
    """A dataset on disk: its folder, resolved config, K (3, 3), poses (N, 4, 4) c2w_gl."""
    path: Path
    config: SceneConfig
    K: np.ndarray
    poses: np.ndarray

    def frame_name(self, i: int) -> str:
        """Frame ``i``'s file name without its extension (``frame_00012``; ``io.frames.frame_name`` less .png)."""
        return Path(frame_name(i)).stem


def plan(config: SceneConfig) -> tuple[SceneConfig, Culvert, np.ndarray, np.ndarray]:
    """Resolve ``config`` -> (resolved config with its defect list, culvert, K, c2w_gl poses)."""
    resolved = resolve(config)
    culvert = Culvert(resolved)
    resolved.defects.items = [d.to_dict() for d in culvert.defects]
    return resolved, culvert, footage.delivered_intrinsics(resolved), camera_poses(resolved, culvert)


def _claim(out: Path, fingerprint: dict, overwrite: bool) -> str:
    """Prepare ``out``; -> 'fresh', 'resume' or 'complete'. ``overwrite`` replaces a dataset of ours (its marker
    says so): its files (``OUTPUTS``) are removed, the marker last, and nothing else in the folder; a folder
    without the marker is never written into unless it is empty."""
    if overwrite and (out / MARKER).is_file():
        for name in OUTPUTS:
            p = out / name
            if name != MARKER:                      # kept until the claim replaces it: the folder stays ours
                shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
    if claim_folder(out, MARKER, fingerprint, what="a dataset", overwrite=overwrite,
                    remedy="pass --overwrite to write this dataset there instead, or choose another folder"):
        return "complete" if (out / "transforms.json").exists() else "resume"
    return "fresh"


def remove_partial_writes(out: Path) -> int:
    """Remove what interrupted atomic writes left in the dataset folder ``out`` and its frame folders -> how many."""
    return sum(atomic.remove_partial_writes(folder) for folder in (out, *(out / name for name in FRAME_FOLDERS)))


def generate(config: SceneConfig, out: str | Path, overwrite: bool = False,
             progress: Progress | None = None, truth_init_points: bool = False) -> Dataset:
    """Generate (or resume, or find complete) the dataset of ``config`` in folder ``out``. ``overwrite``: replace
    a dataset of other settings there (never a folder that is not a dataset). ``truth_init_points``: name
    ``gt_points.ply``, the true surface, as ``transforms.json``'s ``ply_file_path`` (the points nerfstudio's
    splatfacto starts from): ground truth handed to the method, so off by default."""
    out = Path(out)
    resolved, culvert, K, poses = plan(config)
    realism = resolved.camera_realism()
    fingerprint = {"format_version": FORMAT_VERSION, "config": resolved.record(),
                   **({"truth_init_points": True} if truth_init_points else {})}
    dataset = Dataset(out, resolved, K, poses)
    from .blender_scene import rendering_record
    rendering = rendering_record(resolved)  # what this Blender build renders with; one that cannot fails here
    state = _claim(out, fingerprint, overwrite)
    if state == "complete":
        return dataset
    if state == "resume":
        remove_partial_writes(out)                                        # a killed run's half-written files
    n = len(poses)
    names = [dataset.frame_name(i) for i in range(n)]
    todo = [i for i in range(n) if not (out / "images" / f"{names[i]}.png").exists()]
    camera = footage.Footage(resolved, culvert, poses, out, names)  # renders -> the frames' files
    if todo:
        from .blender_scene import CulvertScene

        notify(progress, "building", 0, 1)
        tmp = out / ".render_tmp"
        tmp.mkdir(exist_ok=True)
        scene = CulvertScene(camera.render_config, culvert, camera.K_render, tmp, camera.pixel_aspect)
        notify(progress, "building", 1, 1)

        # One frame's finishing runs on a second thread while Blender renders the next (frames stay in order;
        # leaving the block waits for the last one).
        with ThreadPoolExecutor(max_workers=1) as finisher:
            pending = None
            for k, i in enumerate(todo):
                notify(progress, "rendering", k, len(todo))
                pose = scene.set_pose(poses[i])
                frame = scene.render_frame()
                if pending is not None:
                    pending.result()
                pending = finisher.submit(camera.finish, i, frame, pose)
            pending.result()
        notify(progress, "rendering", len(todo), len(todo))
        shutil.rmtree(tmp, ignore_errors=True)
    notify(progress, "video", 0, 1)
    from .video import write_video
    # The delivered video carries the lens distortion (applied to the finished frames); images/ stay pinhole.
    w, h = resolved.resolution_wh
    K_video = degrade.video_intrinsics(K, realism, w, h)
    maps = degrade.distortion_maps(K, realism, w, h, K_video)
    write_video(out / "video.mp4", (_distort(_read_rgb(out / "images" / f"{nm}.png"), maps) for nm in names),
                resolved.camera.fps, realism.video_bitrate_kbps)
    notify(progress, "video", 1, 1)
    notify(progress, "ground truth", 0, 1)
    pts, nrm, lab, inst = culvert.sample_surface(spacing=resolved.culvert.gt_spacing)
    ply.write_points(out / "gt_points.ply", pts, nrm, label=lab.astype(np.uint8), instance=inst.astype(np.uint16))
    atomic.write_json(out / "scene.json", {**_scene_record(resolved, culvert, realism), "rendering": rendering})
    inspection = resolved.camera.trajectory == "inspection"
    atomic.write_bytes(out / "README.md", (DATASET_README + (INSPECTION_README if inspection else "")
                                           + camera.readme).encode())
    transforms = _transforms(dataset, realism, K_video, names, truth_init_points)
    for i, entry in enumerate(transforms["frames"]):
        entry.update(camera.frame_record(i))
    transforms["video"].update(camera.video_record())
    atomic.write_json(out / "transforms.json", transforms)
    notify(progress, "ground truth", 1, 1)
    return dataset


def _distort(image: np.ndarray, maps) -> np.ndarray:
    import cv2

    if maps is None:
        return image
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _read_rgb(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"cannot read {path}")
    return img[..., ::-1]


def _transforms(dataset: Dataset, realism: degrade.DegradeConfig, Kv: np.ndarray, names: list[str],
                truth_init_points: bool) -> dict:
    cfg, K = dataset.config, dataset.K
    w, h = cfg.resolution_wh
    frames = [{"file_path": f"images/{nm}.png", "transform_matrix": dataset.poses[i].tolist(),
               "depth_file_path": f"depth/{nm}.npy", "mask_path": f"masks/{nm}.png",
               "instance_path": f"instances/{nm}.png", "time": i / cfg.camera.fps, "frame_index": i}
              for i, nm in enumerate(names)]
    lens = {k: getattr(realism, k) for k in LENS_KEYS}
    video = {"file_path": "video.mp4", "fps": cfg.camera.fps, "bitrate_kbps": realism.video_bitrate_kbps,
             "camera_model": "OPENCV" if any(lens.values()) else "PINHOLE", **intrinsics_json(Kv, w, h), **lens}
    truth = {"ply_file_path": "gt_points.ply"} if truth_init_points else {}
    return {"format_version": CAMERAS_FORMAT_VERSION, "camera_model": "PINHOLE", **intrinsics_json(K, w, h),
            "depth_unit_scale_factor": 1.0, "fps": cfg.camera.fps, "video": video, **truth, "frames": frames}


def software_versions() -> dict:
    import cv2

    versions = {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__}
    try:
        import bpy

        versions["blender"] = bpy.app.version_string
    except ImportError:
        pass
    try:
        import av

        versions["pyav"] = av.__version__
    except ImportError:
        pass
    from importlib.metadata import PackageNotFoundError, version
    try:
        versions["cipher"] = version("cipher-culvert")
    except PackageNotFoundError:
        versions["cipher"] = "source"
    return versions


def _scene_record(config: SceneConfig, culvert: Culvert, realism: degrade.DegradeConfig) -> dict:
    record = _scene_fields(config, culvert, realism)
    if config.camera.trajectory == "inspection":
        record["events"] = plan_run(config, culvert).records(config.camera.fps, config.camera.frames)
    return record


def _scene_fields(config: SceneConfig, culvert: Culvert, realism: degrade.DegradeConfig) -> dict:
    return {"format_version": FORMAT_VERSION, "seed": config.seed, "config": config.record(),
            "camera_realism": realism.to_dict(), "labels": {str(k): v for k, v in enumerate(CLASS_NAMES)},
            "defects": culvert.defect_records(),
            "culvert": {"rise_m": culvert.profile.rise, "span_m": culvert.profile.span,
                        "perimeter_m": culvert.profile.perimeter, "joints_y_m": culvert.joints.tolist(),
                        "floor_height_m": culvert.floor_height},
            "conventions": "world +Z up, culvert along +Y from y=0, invert at z=0, centreline x=0; clock "
                           "position looking along +Y, 12 = crown, 3 = +X; poses c2w with OpenGL camera axes; "
                           "depth = z-depth in metres, 0 = no surface",
            "software": software_versions()}


DATASET_README = """\
# CIPHER synthetic culvert dataset

Made by `cipher synth`. Everything is in metres; the world is +Z up, the culvert runs along +Y.

- `transforms.json`: nerfstudio layout. `transform_matrix` is camera-to-world with OpenGL/Blender camera axes.
  `images/`, `depth/`, `masks/` and `instances/` share one exact pinhole camera (PINHOLE, `fl_x fl_y cx cy`
  with pixel centres at +0.5 as nerfstudio, instant-ngp and COLMAP read them: OpenCV's K has `cx - 0.5`,
  `cy - 0.5`). `format_version` 2 (files without it, from before, held OpenCV's `cx cy`).
- `images/frame_NNNNN.png`: 8-bit sRGB frames after the camera model (noise, motion blur, vignetting, exposure,
  particles ...), without lens distortion, pixel-aligned with the truth.
- `video.mp4`: what a robot delivers: the same frames with the lens distortion of `transforms.json`'s
  `video` entry (its own K, a little longer in focal length so no corner is black, and OpenCV `k1 k2 p1 p2
  k3`), H.264 at the camera's bitrate.
- `depth/frame_NNNNN.npy`: float32 z-depth along the optical axis in metres; 0 = no surface.
  nerfstudio reads the scale as a parser option: train with `--depth-unit-scale-factor 1.0`.
- `masks/frame_NNNNN.png`: uint8 semantic labels (map in `scene.json`; 0 = background/no surface, which
  nerfstudio's mask handling ignores). `instances/frame_NNNNN.png`: uint16 defect instance ids (0 = none).
- `scene.json`: every parameter and the seed, the label map, each defect with position, extent, distance
  along the axis and clock position, software versions.
- `gt_points.ply`: samples of the true surface: x y z nx ny nz (normals into the culvert), label, instance.
  Not named in `transforms.json` (a `ply_file_path` would start splatfacto from the truth) unless the dataset
  was made with `--truth-init-points`.
"""

INSPECTION_README = """\
- `scene.json`'s `events`: the inspection run as it happened, in time order, tiling the frames: each with its
  `kind` (drive, stop, turn_toward, look, turn_back, reverse, jolt), frames `start_frame` to `end_frame`
  (excluded), `start_s`/`end_s`, `y_m` (distance along the axis at its start and end) and its own fields (cruise
  speeds, why it stopped, the defect the head turns to with its position and the head's yaw/pitch and rate, a
  jolt's cause and size).
"""
