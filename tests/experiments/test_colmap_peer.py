"""The COLMAP peer's frames: where a run's frames carry an on-screen display, COLMAP extracts no feature on it."""
import json

import cv2
import numpy as np
import pytest

from cipher.experiments.colmap_peer import ColmapConfig, _frames_for_colmap, _sfm
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

pycolmap = pytest.importorskip("pycolmap")


def test_colmap_extracts_no_feature_on_the_overlay(tmp_path):
    data = tmp_path / "data"
    generate(with_overrides(SceneConfig(), dict(engine="workbench", frames=6, resolution="160x90", seed=1,
                                                trajectory="dolly", degrade="clean")), data)
    # An overlay over the middle of every frame (the cctv preset's text: osd/ masks, 255 on the text).
    transforms = json.loads((data / "transforms.json").read_text())
    (data / "osd").mkdir()
    text = np.zeros((90, 160), np.uint8)
    text[30:60, 40:120] = 255
    for k, frame in enumerate(transforms["frames"]):
        cv2.imwrite(str(data / "osd" / f"frame_{k:05d}.png"), text)
        frame["osd_mask_path"] = f"osd/frame_{k:05d}.png"
    (data / "transforms.json").write_text(json.dumps(transforms))
    out = tmp_path / "colmap"
    names, K, prepared = _frames_for_colmap(data, out / "images", out / "masks", None)
    assert prepared == {"deinterlaced": False, "overlay_masked": True}
    _sfm(out, names, K, ColmapConfig(), prepared["overlay_masked"], None)
    db = pycolmap.Database.open(str(out / "database.db"))
    inside = outside = 0
    for name in names:
        xy = db.read_keypoints(db.read_image_with_name(name).image_id)[:, :2] - 0.5   # COLMAP: centres at +0.5
        on_text = (xy[:, 0] > 39.5) & (xy[:, 0] < 119.5) & (xy[:, 1] > 29.5) & (xy[:, 1] < 59.5)   # the text
        inside += int(on_text.sum())
        outside += int((~on_text).sum())
    db.close()
    assert inside == 0 and outside > 100 * len(names)
