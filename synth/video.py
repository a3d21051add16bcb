"""H.264 video of the frames, as a robot would deliver it (PyAV with libx264)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float, bitrate_kbps: float) -> Path:
    """uint8 (H, W, 3) RGB frames -> H.264 (yuv420p, constant bitrate target) MP4, written atomically."""
    import av
    from fractions import Fraction

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        with av.open(str(tmp), "w", options={"fflags": "+bitexact"}) as container:
            stream = None
            for frame in frames:
                if stream is None:
                    stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
                    stream.height, stream.width = frame.shape[:2]
                    stream.pix_fmt = "yuv420p"
                    stream.bit_rate = int(bitrate_kbps * 1000)
                    # One encoder thread and bit-exact muxing: the same frames always give the same bytes.
                    stream.options = {"preset": "medium", "tune": "film", "threads": "1"}
                for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
                    container.mux(packet)
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
