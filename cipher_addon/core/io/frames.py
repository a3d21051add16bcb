"""Reading inspection footage: a video file, a folder of images, or a dataset made by ``cipher synth``.

Frames are decoded once, in order, and handed out as uint8 RGB (H, W, 3) arrays with their 0-based index (a
dataset's images: the frame's index in the dataset, which stays the same when some of its images are missing);
``FrameSource.read`` picks a few of them. Decoding runs on a thread of its own, ``READ_AHEAD`` frames ahead of
the caller (OpenCV releases the GIL while it decodes), so that the caller's work on one frame overlaps the
decoding of the next.
"""
from __future__ import annotations

import queue
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Generator, Iterator, TypeVar

import numpy as np

from ..base.errors import InputError
from .dataset import read_dataset
from .interlace import deinterlace

READ_AHEAD = 4
"""Frames decoded ahead of the one the caller holds (``read_ahead``)."""
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv"}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}


def is_dataset(path: str | Path) -> bool:
    """Whether ``path`` is a dataset folder (it holds a ``transforms.json``)."""
    path = Path(path)
    return path.is_dir() and (path / "transforms.json").is_file()


def frame_name(index: int) -> str:
    """A dataset's file name of frame ``index`` (0-based) in its ``images/``: ``frame_00012.png``."""
    return f"frame_{index:05d}.png"


def natural_key(name: str):
    """Sort key that orders ``frame2`` before ``frame10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


@dataclass
class FrameSource:
    """Where frames come from: a video (``video``) or an ordered list of image files (``images``)."""
    path: Path
    video: Path | None = None
    images: list[Path] | None = None
    fps: float | None = None
    count: int | None = None
    """Number of frames, as the container states it (a video's header may be off by a few)."""
    field: int | None = None
    """Interlaced input: every frame is rebuilt from this field (``interlace.deinterlace``); None: as decoded."""
    indices: list[int] | None = None
    """The index of each of ``images`` (a dataset's frame indices); None: their places in the list."""

    def _indexed_images(self) -> dict[int, Path]:
        return dict(zip(self.indices if self.indices is not None else range(len(self.images)), self.images))

    @property
    def kind(self) -> str:
        return "video" if self.video is not None else "images"

    def frames(self, grey: bool = False) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (index, uint8 RGB (H, W, 3), or (H, W) grey with ``grey``) for every frame, decoding each
        once, ``READ_AHEAD`` frames ahead on a thread of its own."""
        return read_ahead(self._decoded(grey), READ_AHEAD)

    def _decoded(self, grey: bool) -> Iterator[tuple[int, np.ndarray]]:
        import cv2

        colour = (lambda bgr: cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)) if grey else (lambda bgr: bgr[..., ::-1])
        convert = lambda bgr: colour(self._deinterlaced(bgr))  # noqa: E731
        if self.video is not None:
            cap = cv2.VideoCapture(str(self.video))
            if not cap.isOpened():
                raise InputError(f"{self.video}: cannot open the video (unknown format or corrupt file)")
            try:
                index = 0
                while True:
                    ok, bgr = cap.read()
                    if not ok:
                        break
                    yield index, convert(bgr)
                    index += 1
            finally:
                cap.release()
            if index == 0:
                raise InputError(f"{self.video}: the video holds no readable frame")
            return
        shape = None
        for index, path in self._indexed_images().items():
            bgr = _read_bgr(path)
            if shape is not None and bgr.shape != shape:
                raise InputError(f"{path}: size {bgr.shape[1]}x{bgr.shape[0]} differs from the first frame's "
                                 f"{shape[1]}x{shape[0]}")
            shape = bgr.shape
            yield index, convert(bgr)

    def read(self, indices) -> dict[int, np.ndarray]:
        """{index: (H, W, 3) uint8 RGB} of the frames ``indices`` (0-based): only those images of an image list
        are read, a video is decoded up to the last one. ``InputError`` for a frame past the end."""
        wanted = sorted({int(i) for i in indices})
        if not wanted:
            return {}
        if self.images is not None:
            images = self._indexed_images()
            for i in wanted:
                if i > max(images):
                    raise InputError(f"{self.path}: frame {i} is past the last frame ({max(images)})")
                if i not in images:
                    raise InputError(f"{self.path}: frame {i} is missing (it has frames {_spans(list(images))})")
            return {i: np.ascontiguousarray(self._deinterlaced(_read_bgr(images[i]))[..., ::-1]) for i in wanted}
        out, frames = {}, self.frames()
        try:
            for index, rgb in frames:
                if index in wanted:
                    out[index] = rgb
                if index >= wanted[-1]:
                    break
        finally:
            frames.close()
        missing = [i for i in wanted if i not in out]
        if missing:
            raise InputError(f"{self.path}: frame {missing[0]} is past the last frame")
        return out

    def _deinterlaced(self, image: np.ndarray) -> np.ndarray:
        return image if self.field is None else deinterlace(image, self.field)

    def frame_time(self, index: int) -> float | None:
        """Seconds from the start of the video, when the frame rate is known."""
        return index / self.fps if self.fps else None


def open_source(path: str | Path, prefer_images: bool = False) -> FrameSource:
    """A video file, an image folder (natural sort by name) or a ``cipher synth`` dataset folder (its
    ``video.mp4``, else its ``images/``) -> ``FrameSource``. With ``prefer_images`` a dataset gives its
    ``images/`` when it has them: the exact pinhole frames of its ``transforms.json``, pixel-aligned with its
    truth, rather than its lens-distorted, compressed video. Raises ``InputError`` naming the problem."""
    import cv2

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_file():
        if path.suffix.lower() not in VIDEO_SUFFIXES:
            raise InputError(f"{path}: not a video file (expected one of {', '.join(sorted(VIDEO_SUFFIXES))})")
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise InputError(f"{path}: cannot open the video (unknown format or corrupt file)")
        fps = cap.get(cv2.CAP_PROP_FPS) or None
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
        cap.release()
        return FrameSource(path, video=path, fps=fps if fps and fps < 1000 else None, count=count)
    if is_dataset(path):
        dataset = read_dataset(path)
        has_images = (path / "images").is_dir()
        if (path / "video.mp4").exists() and not (prefer_images and has_images):
            video = open_source(path / "video.mp4")
            return FrameSource(path, video=video.video, fps=dataset.fps or video.fps, count=video.count)
        listed = dataset.images()
        if not listed:
            raise InputError(f"{path}: no images: none of those its transforms.json names is there")
        return FrameSource(path, images=[p for _, p in listed], fps=dataset.fps, count=len(listed),
                           indices=[i for i, _ in listed])
    images = _images_in(path)
    return FrameSource(path, images=images, count=len(images))


T = TypeVar("T")


class _End:
    """What the producer of ``read_ahead`` puts last: None, or the exception that ended it."""

    def __init__(self, error: BaseException | None):
        self.error = error


def read_ahead(items: Generator[T, None, None], depth: int) -> Iterator[T]:
    """The generator ``items``, run on a thread of its own at most ``depth`` items ahead of the caller: an
    exception it raises is raised here, and closing the returned generator stops and closes it there."""
    ready: queue.Queue = queue.Queue(depth)
    stop = threading.Event()

    def produce() -> None:
        error = None
        try:
            for item in items:
                ready.put(item)
                if stop.is_set():
                    break
            items.close()                           # here: a video is released on the thread that opened it
        except BaseException as e:  # handed to the caller, raised there
            error = e
        ready.put(_End(error))

    thread = threading.Thread(target=produce, name="cipher-read-ahead", daemon=True)
    thread.start()
    try:
        while not isinstance(item := ready.get(), _End):
            yield item
        if item.error is not None:
            raise item.error
    finally:
        stop.set()
        while thread.is_alive():            # unblock a producer waiting for room, until it has seen ``stop``
            try:
                ready.get(timeout=0.01)
            except queue.Empty:
                pass


def _spans(indices: list[int]) -> str:
    """Sorted frame indices as ranges: ``0-5, 9-16``."""
    spans, start = [], None
    for k, i in enumerate(indices):
        if start is None:
            start = i
        if k + 1 == len(indices) or indices[k + 1] != i + 1:
            spans.append(f"{start}-{i}" if i > start else str(i))
            start = None
    return ", ".join(spans)


def _images_in(folder: Path) -> list[Path]:
    images = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
                    key=lambda p: natural_key(p.name))
    if not images:
        raise InputError(f"{folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in the folder")
    return images


def _read_bgr(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 BGR of an image file; ``InputError`` when it cannot be read."""
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{path}: cannot read the image (missing, corrupt or not an image)")
    return bgr
