"""Interlaced video: found by its combing, and rebuilt from one field.

An interlaced frame weaves two fields filmed a field period apart: the top field (rows 0, 2, 4 ...) and the bottom
field (rows 1, 3, 5 ...). Where the scene moves between them, neighbouring rows disagree: combing. It is measured
on the pixels that moved since the previous frame, as the energy of each row's difference from the mean of the rows
just above and below (the other field) against the same with the rows two above and below (its own field): smooth
progressive frames keep the first well below the second, noise alone makes them equal, combing makes the first
larger (``COMBING_LIMIT``).

Handling (``deinterlace``): every frame is rebuilt from its top field, the bottom field's rows replaced by the mean
of the rows above and below (line doubling on the frame's own pixel grid). The frame keeps its size and every kept
row its place, so intrinsics, lens, masks and pixel coordinates stay as they are; the vertical detail is halved.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import islice
from typing import Iterable, Iterator

import numpy as np

from ..base.errors import ConfigError

MODES = ("auto", "on", "off")
"""auto: deinterlace when the first frames comb (``check_source``); on: always; off: frames as decoded."""
COMBING_LIMIT = 1.2
"""Combing ratio from which frames are interlaced (noise alone gives 1). Measured: the generator's interlaced
video (``camera_model.interlace``, a 17-frame dolly at 320x180) 1.80, the same scene progressive 0.33; renders woven
a frame apart 2.8; the real CCTV clips in ``../shared/data/real/`` 0.43-0.54 (progressive)."""
MOTION_LEVEL = 8
"""Grey levels (0-255) by which a pixel must change from the previous frame to count as moving."""
CHECK_FRAMES = 32
"""Frames read from the start of the input by ``check_source`` (``checked_frames``)."""


@dataclass
class Interlace:
    """What the input's combing said and what was done about it."""
    mode: str
    """the setting (``MODES``)"""
    combing: float | None
    """the combing ratio of the frames checked (None: not checked, or nothing moved in them)"""
    moving_fraction: float
    """the fraction of the checked frames' pixels that moved (the pixels the ratio is measured on)"""
    frames: int
    """frames checked"""
    field: int | None
    """the field the frames are rebuilt from (0: top, rows 0, 2, 4 ...); None: frames as decoded"""

    def to_json(self) -> dict:
        return {"mode": self.mode, "combing": self.combing, "combing_limit": COMBING_LIMIT,
                "moving_fraction": self.moving_fraction, "frames_checked": self.frames,
                "deinterlaced": self.field is not None, **({} if self.field is None else {"field": self.field})}

    def describe(self) -> str:
        """One sentence for the CLI and the report."""
        if self.mode == "off":
            return "Interlace check off: frames as decoded"
        done = "deinterlaced (rebuilt from the top field)" if self.field is not None else "progressive"
        if self.mode == "on":
            return f"Interlace on: {done}"
        measured = ("nothing moved" if self.combing is None else
                    f"combing {self.combing:.2f} (limit {COMBING_LIMIT}) over the {self.moving_fraction:.1%} of "
                    "the pixels that moved")
        return f"Interlace check: {done}; {measured} in the first {self.frames} frames"


def combing(greys: Iterable[np.ndarray]) -> tuple[float | None, float, int]:
    """(H, W) uint8 grey frames in order -> (combing ratio over the pixels that moved since the previous frame,
    or None when none did; the fraction of pixels that moved; frames read)."""
    across = within = 0.0
    moving = total = frames = 0
    previous = None
    for grey in greys:
        frames += 1
        f = np.asarray(grey, np.float32)
        if previous is not None and f.shape == previous.shape and f.shape[0] >= 8:
            moved = np.abs(f - previous)[2:-2] > MOTION_LEVEL
            other = f[2:-2] - 0.5 * (f[1:-3] + f[3:-1])                  # against the other field's rows
            own = f[2:-2] - 0.5 * (f[:-4] + f[4:])                       # against its own field's rows
            across += float(np.sum(other[moved] ** 2))
            within += float(np.sum(own[moved] ** 2))
            moving += int(moved.sum())
            total += moved.size
        previous = f
    if not moving or within <= 0:
        return None, 0.0, frames
    return across / within, moving / total, frames


def check_source(source, mode: str = "auto") -> tuple[object, Interlace]:
    """A ``FrameSource`` and the setting (``MODES``) -> (the source, rebuilt from its top field when it is
    interlaced, and what was found). auto reads the first ``CHECK_FRAMES`` frames."""
    kept, found, greys = checked_frames(source, mode)
    greys.close()
    return kept, found


def checked_frames(source, mode: str = "auto") -> tuple[object, Interlace, Iterator[tuple[int, np.ndarray]]]:
    """``check_source``, and the (index, (H, W) uint8 grey) frames of the source it returns, decoding each once:
    auto checks the first ``CHECK_FRAMES`` frames of the decode they go on with (as they come), and decodes again
    from the start, rebuilt from the top field, only when they comb. Close the iterator when stopping early."""
    if mode not in MODES:
        raise ConfigError(f"select.interlace must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "off":
        return source, Interlace(mode, None, 0.0, 0, None), source.frames(grey=True)
    if mode == "on":
        kept = replace(source, field=0)
        return kept, Interlace(mode, None, 0.0, 0, 0), kept.frames(grey=True)
    greys, first = source.frames(grey=True), []

    def checked():
        for item in islice(greys, CHECK_FRAMES):
            first.append(item)
            yield item[1]

    try:
        ratio, moving, frames = combing(checked())
    except BaseException:
        greys.close()
        raise
    if ratio is not None and ratio >= COMBING_LIMIT:
        greys.close()
        kept = replace(source, field=0)
        return kept, Interlace(mode, ratio, moving, frames, 0), kept.frames(grey=True)
    return source, Interlace(mode, ratio, moving, frames, None), _continued(first, greys)


def _continued(first: list, rest: Iterator) -> Iterator:
    """The items of ``first`` (let go as they are handed out), then those of the generator ``rest`` (closed with
    this one)."""
    first.reverse()
    try:
        while first:
            yield first.pop()
        yield from rest
    finally:
        rest.close()


def deinterlace(image: np.ndarray, field: int = 0) -> np.ndarray:
    """(H, W) or (H, W, C) uint8 frame rebuilt from one field (0: top, rows 0, 2, 4 ...): those rows kept, each
    other row the rounded mean of the kept rows above and below it (the nearest kept row at the edges)."""
    h = image.shape[0]
    kept_last = h - 1 - (h - 1 - field) % 2                               # the last row of the kept field
    rows = np.arange(1 - field, h, 2)
    above, below = np.clip(rows - 1, field, kept_last), np.clip(rows + 1, field, kept_last)
    out = image.copy()
    out[rows] = ((image[above].astype(np.uint16) + image[below] + 1) // 2).astype(image.dtype)
    return out
