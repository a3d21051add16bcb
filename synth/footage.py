"""A dataset's frames from its renders, through the camera model (``synth.degrade``) frame after frame: the truth
at the delivered pixels, the sensor's picture, the OSD and its mask, and the auto exposure that a feedback AGC
carries from one frame to the next (resumable: read back from the camera/ record of the frame before).

Per frame it writes ``depth/``, ``masks/``, ``instances/``, with an OSD ``osd/`` (uint8 mask, 255 where the
burnt-in text changed the frame), with a feedback AGC ``camera/`` (JSON: gain, flicker, and ``metered``: what the
AGC read off the sensor's frame, before the OSD), and ``images/`` last.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..cipher_addon.core.base import atomic
from ..cipher_addon.core.base.conventions import blender_intrinsics
from . import degrade, osd
from .config import SceneConfig, with_overrides
from .geometry import Culvert
from .lighting import shade

SENSOR_WIDTH_MM = 36.0
FOLDERS = ("osd", "camera")
"""Per-frame folders that some camera models add to a dataset."""


def render_camera(config: SceneConfig) -> tuple[SceneConfig, np.ndarray]:
    """-> (``config`` at the size Blender renders, ``degrade.render_grid``; that render's K, with the pixel aspect
    ``degrade.render_pixel_aspect``: Blender's sensor fit is horizontal there, so fy = fx * aspect_x / aspect_y)."""
    w, h = config.resolution_wh
    realism = config.camera_realism()
    size = degrade.render_grid(w, h, realism)
    K = blender_intrinsics(config.camera.focal_mm, SENSOR_WIDTH_MM, *size)
    aspect_x, aspect_y = degrade.render_pixel_aspect(realism)
    K[1, 1] *= aspect_x / aspect_y
    return (config if size == (w, h) else with_overrides(config, {"resolution": f"{size[0]}x{size[1]}"})), K


def delivered_intrinsics(config: SceneConfig) -> np.ndarray:
    """(3, 3) K of a resolved config's delivered frames (fx = 4/3 fy for an anamorphic camera)."""
    return degrade.delivered_intrinsics(render_camera(config)[1], config.camera_realism())


class Footage:
    """The camera over a dataset's frames: ``config`` (resolved), ``culvert``, c2w_gl ``poses`` (N, 4, 4), the
    dataset folder ``out`` and its frame ``names``."""

    def __init__(self, config: SceneConfig, culvert: Culvert, poses: np.ndarray, out: Path, names: list[str]):
        self.config, self.culvert, self.poses, self.out, self.names = config, culvert, poses, Path(out), names
        self.realism = config.camera_realism()
        self.render_config, self.K_render = render_camera(config)
        self.pixel_aspect = degrade.render_pixel_aspect(self.realism)
        self.fps = config.camera.fps
        self._last = None  # (index, its camera state) of the frame finished last, for a feedback AGC

    def osd_text(self, i: int) -> list[str] | None:
        """The OSD's lines on frame ``i`` (None without an OSD): the counter at the camera's distance along the
        axis (its y, metres), the clock at the frame's time."""
        if self.realism.osd == "off":
            return None
        return osd.lines(float(self.poses[i][1, 3]), i / self.fps, self.realism)

    def _path(self, folder: str, i: int, suffix: str) -> Path:
        return self.out / folder / f"{self.names[i]}{suffix}"

    def _gain(self, i: int) -> float | None:
        """Frame ``i``'s gain from a feedback AGC (None: the camera's own rule, and frame 0 starts settled)."""
        if not self.realism.feedback_exposure or i == 0:
            return None
        if self._last is not None and self._last[0] == i - 1:
            state = self._last[1]
        else:  # resumed: the frame before was written by an earlier run
            state = json.loads(self._path("camera", i - 1, ".json").read_text())
        return degrade.next_gain(state["gain"], state["metered"], self.realism, self.fps)

    def finish(self, i: int, frame, pose: np.ndarray) -> None:
        """Frame ``i``'s files from its renders (``blender_scene.FrameRender`` at ``render_config``'s size, and
        the pose Blender rendered with); the image last, so a frame with an image is complete."""
        cfg, n = self.realism, len(self.poses)
        depth, labels, instances = (degrade.delivered_truth(a, cfg) for a in (frame.depth, frame.labels,
                                                                              frame.instances))
        rgb = frame.rgb if frame.rgb is not None else shade(frame.depth, frame.labels, self.K_render, pose,
                                                           self.config, self.culvert)
        atomic.write_npy(self._path("depth", i, ".npy"), np.ascontiguousarray(depth))
        atomic.write_png(self._path("masks", i, ".png"), np.ascontiguousarray(labels))
        atomic.write_png(self._path("instances", i, ".png"), np.ascontiguousarray(instances))
        sensor, info = degrade.apply_camera(rgb, frame.depth, self.K_render, self.poses[i - 1] if i > 0 else None,
                                            self.poses[i], self.poses[i + 1] if i + 1 < n else None, cfg,
                                            self.config.seed, i, gain=self._gain(i))
        texts = self.osd_text(i)
        if texts is None:
            image = degrade.deliver(sensor, cfg)
        else:
            image, mask = degrade.deliver_with_osd(sensor, cfg, texts)
            atomic.write_png(self._path("osd", i, ".png"), mask.astype(np.uint8) * 255)
        if cfg.feedback_exposure:
            state = {**info, "metered": degrade.exposure_meter(sensor, cfg)}
            atomic.write_json(self._path("camera", i, ".json"), state)
            self._last = (i, state)
        atomic.write_png(self._path("images", i, ".png"), image)

    def frame_record(self, i: int) -> dict:
        """What ``transforms.json`` adds to frame ``i``'s entry: ``osd_mask_path`` and ``osd_text`` with an OSD,
        ``exposure_gain`` and ``exposure_flicker`` with a feedback AGC."""
        record = {}
        if self.realism.osd != "off":
            record.update(osd_mask_path=f"osd/{self.names[i]}.png", osd_text=self.osd_text(i))
        if self.realism.feedback_exposure:
            info = json.loads(self._path("camera", i, ".json").read_text())
            record.update(exposure_gain=info["gain"], exposure_flicker=info["flicker"])
        return record

    @property
    def readme(self) -> str:
        """What the dataset's README.md adds about this camera ("" for a camera without CCTV knobs)."""
        r = self.realism
        cctv = r.anamorphic or r.interlace or r.osd != "off" or r.feedback_exposure or r.chroma_blur_px > 0
        return README if cctv else ""

    def video_record(self) -> dict:
        """What ``transforms.json``'s ``video`` entry adds: ``field_order`` "tt" (top field first) when
        interlaced."""
        return {"field_order": "tt"} if self.realism.interlace else {}


README = """\
- With the `cctv` camera (or its knobs in `camera_realism`): `images/` and `video.mp4` are the delivered
  frames. `anamorphic`: a 4:3 sensor stretched to 16:9, so `fl_x` = 4/3 `fl_y` (non-square pixels); the truth
  was rendered with non-square pixels at 3 times the width and is sampled exactly on the delivered pixels' rays.
  `interlace`: odd rows half a frame later than even rows (`video.field_order` "tt"). `osd/frame_NNNNN.png`
  (`osd_mask_path`): 255 exactly where the burnt-in text (`osd_text`: distance counter from the camera's distance
  along the axis, date and time, manholes) changed the frame. `exposure_gain`: the feedback AGC's gain per frame.
"""
