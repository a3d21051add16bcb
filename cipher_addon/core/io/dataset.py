"""A dataset folder of ``cipher synth`` (README, "Dataset format") read and checked as a whole, before any work
is done on it: ``transforms.json`` (every frame's camera and files, the video's lens) and ``scene.json`` when
there is one. A frame's index is its place in ``transforms.json``'s ``frames``: selection, the saved frames and
the evaluation all use it, whatever files are missing. Every path a dataset names stays inside its folder."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path, PurePath

import numpy as np

from ..base.conventions import intrinsics_params
from ..base.errors import InputError
from .cameras import CameraFrame, read_cameras, read_json_object, video_lens

FRAME_FILES = {"image": "file_path", "depth": "depth_file_path", "mask": "mask_path", "instances": "instance_path"}
"""``DatasetFrame`` field -> the key of ``transforms.json``'s frame that names its file."""


@dataclass
class DatasetFrame:
    """Frame ``index`` of a dataset: its camera and its files (inside the dataset; None where the frame names
    none; a named file may still be missing on disk)."""
    index: int
    camera: CameraFrame
    image: Path
    depth: Path | None
    mask: Path | None
    instances: Path | None


@dataclass
class DatasetFolder:
    """A checked dataset: ``frames`` in dataset order, ``scene`` (``scene.json``, {} without one), ``lens`` the
    video's (K (3, 3), OpenCV distortion (5,)) or None, ``fps`` or None."""
    path: Path
    frames: list[DatasetFrame]
    scene: dict
    lens: tuple[np.ndarray, np.ndarray] | None
    fps: float | None

    def intrinsics_of(self, kind: str) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) of the frames as a source of ``kind`` (``FrameSource.kind``) delivers them: the video's
        lens for its video, the pinhole camera of its frames for its images."""
        return intrinsics_params(self.lens[0] if kind == "video" and self.lens is not None else self.frames[0].camera.K)

    def images(self) -> list[tuple[int, Path]]:
        """(index, image path) of the frames whose image is on disk, in order."""
        return [(f.index, f.image) for f in self.frames if f.image.is_file()]


def known_intrinsics(given, dataset: DatasetFolder | None, kind: str) -> tuple[float, float, float, float] | None:
    """The (fx, fy, cx, cy) a job knows for frames of a source of ``kind`` (``FrameSource.kind``): the user's
    ``given`` when set, else the dataset's as that source delivers its frames (``DatasetFolder.intrinsics_of``),
    else None (to be estimated)."""
    if given is not None:
        return tuple(given)
    return None if dataset is None else dataset.intrinsics_of(kind)


def inside(folder: Path, name, where: str) -> Path:
    """``folder / name`` for a relative path ``name`` (a string) that stays inside ``folder``; ``InputError``
    naming ``where`` otherwise. Checked on the path as written (a ``..`` that climbs out, an absolute path), so a
    link the dataset's owner placed inside it is still followed."""
    if not isinstance(name, str) or not name:
        raise InputError(f"{where} must be a path (a non-empty string), found {name!r}")
    parts = PurePath(os.path.normpath(name)).parts
    if PurePath(name).is_absolute() or PurePath(name).drive or (parts and parts[0] == ".."):
        raise InputError(f"{where} = {name!r} leads outside the dataset folder {folder}: paths in a dataset must "
                         "stay inside it")
    return folder / name


def read_dataset(path: str | os.PathLike) -> DatasetFolder:
    """Read and check the dataset folder ``path``; ``InputError`` naming the file and the field of the first
    problem (no ``transforms.json``, malformed JSON, a frame without ``file_path``, a path outside the folder, a
    malformed camera or lens, a malformed ``scene.json``)."""
    path = Path(path)
    tf_path = path / "transforms.json"
    if not tf_path.is_file():
        raise InputError(f"{path} is no dataset: it has no transforms.json")
    cameras = read_cameras(tf_path)
    meta = read_json_object(tf_path)
    frames = []
    for i, (raw, camera) in enumerate(zip(meta["frames"], cameras)):
        if "file_path" not in raw:
            raise InputError(f"{tf_path}: frames[{i}] has no 'file_path'")
        files = {field: inside(path, raw[key], f"{tf_path}: frames[{i}].{key}") if key in raw else None
                 for field, key in FRAME_FILES.items()}
        frames.append(DatasetFrame(i, camera, **files))
    fps = meta.get("fps")
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0):
        raise InputError(f"{tf_path}: 'fps' must be a positive number, found {fps!r}")
    scene = read_json_object(path / "scene.json") if (path / "scene.json").exists() else {}
    if not isinstance(scene.get("labels", {}), dict):
        raise InputError(f"{path / 'scene.json'}: 'labels' must be an object (label number -> name)")
    return DatasetFolder(path, frames, scene, video_lens(tf_path), float(fps) if fps else None)
