"""Progress reporting and cancellation shared by the CLI and the add-on."""
from __future__ import annotations

import sys
import time
from typing import Callable, Optional

from .errors import Cancelled

Progress = Callable[[str, int, int], Optional[bool]]
"""``progress(stage, done, total)``; returning False asks the work to stop (it raises ``Cancelled``)."""


def notify(progress: Progress | None, stage: str, done: int, total: int) -> None:
    """Tell ``progress`` (if any) that ``done`` of ``total`` steps of ``stage`` are done; ``Cancelled`` when it
    answers False."""
    if progress is not None and progress(stage, done, total) is False:
        raise Cancelled(f"cancelled during {stage} ({done}/{total})")


class ProgressBar:
    """A one-line text progress bar on stderr; usable as a ``Progress`` callback."""

    def __init__(self, stream=sys.stderr, width: int = 30):
        self.stream, self.width = stream, width
        self.stage, self.start, self.shown = None, 0.0, 0.0

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.monotonic()
        if stage != self.stage:
            if self.stage is not None:
                self.stream.write("\n")
            self.stage, self.start = stage, now
        elif done < total and now - self.shown < 0.2:
            return  # redraw at most five times a second
        self.shown = now
        frac = done / total if total else 1.0
        bar = "#" * int(frac * self.width)
        rate = f" {(now - self.start) / done:.2f} s each" if done else ""
        self.stream.write(f"\r{stage:>12} [{bar:<{self.width}}] {done}/{total}{rate}")
        if done >= total:
            self.stream.write("\n")
            self.stage = None
        self.stream.flush()
