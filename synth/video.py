"""H.264 video of the frames, as a robot would deliver it (PyAV with libx264).

Encoding runs in a fresh Python process fed raw frames on stdin: in a process that has rendered with bpy,
libx264's output for identical frames was measured to change from run to run, and a dataset must be
repeatable byte for byte. This file therefore imports nothing from the project and also runs as a script.
"""
from __future__ import annotations

import os
import subprocess
import sys
from fractions import Fraction
from itertools import chain
from pathlib import Path
from typing import BinaryIO, Iterable

import numpy as np


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float, bitrate_kbps: float) -> Path:
    """uint8 (H, W, 3) RGB frames -> H.264 (yuv420p, average bitrate target) MP4, written atomically."""
    path = Path(path)
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise ValueError("a video needs at least one frame")
    h, w = first.shape[:2]
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        proc = subprocess.Popen([sys.executable, __file__, str(tmp), repr(float(fps)), repr(float(bitrate_kbps)),
                                 str(w), str(h)], stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            for frame in chain([first], frames):
                if frame.shape != (h, w, 3):
                    raise ValueError(f"video frames must all be ({h}, {w}, 3), got {frame.shape}")
                proc.stdin.write(np.ascontiguousarray(frame, np.uint8).tobytes())
        finally:
            proc.stdin.close()
            err = proc.stderr.read().decode(errors="replace")
            proc.wait()
        if proc.returncode != 0:
            raise OSError(f"video encoding failed: {err.strip().splitlines()[-1] if err.strip() else proc.returncode}")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _encode(out: str, fps: float, bitrate_kbps: float, width: int, height: int, source: BinaryIO) -> None:
    """Encode raw RGB frames of ``width`` x ``height`` read from ``source`` until it ends."""
    import av
    import cv2

    size = width * height * 3
    with av.open(out, "w", options={"fflags": "+bitexact"}) as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.bit_rate = int(bitrate_kbps * 1000)
        stream.options = {"preset": "medium", "tune": "film", "threads": "1"}
        while len(raw := source.read(size)) == size:
            rgb = np.frombuffer(raw, np.uint8).reshape(height, width, 3)
            # Convert to YUV 4:2:0 (BT.601, as decoders assume) here rather than in libswscale.
            yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
            for packet in stream.encode(av.VideoFrame.from_ndarray(yuv, format="yuv420p")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


if __name__ == "__main__":
    _out, _fps, _kbps, _w, _h = sys.argv[1:6]
    _encode(_out, float(_fps), float(_kbps), int(_w), int(_h), sys.stdin.buffer)
