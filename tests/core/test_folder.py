"""The reconstruction folder with its two frames (core/splats/folder.py), written from a real reconstruction."""
import json
from pathlib import Path

import cv2
import numpy as np

from cipher.cipher_addon.core.io.cameras import read_cameras
from cipher.cipher_addon.core.io.frames import frame_name
from cipher.cipher_addon.core.splats.folder import OUTPUTS, write_reconstruction_with_frames
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct

from core_helpers import given

TUM = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "tum_fr1_xyz_pair"


def test_the_folder_holds_the_frames_under_their_dataset_names(tmp_path):
    rgb = [cv2.imread(str(TUM / f"img_{t}.png"))[..., ::-1].copy() for t in ("prev", "curr")]
    rec = reconstruct(rgb[0], rgb[1], ReconstructConfig(intrinsics=given(np.loadtxt(TUM / "kinect_params.txt")),
                                                        refine_steps=0))
    out = tmp_path / "recon"
    out.mkdir()
    (out / "preview.png").write_bytes(b"an older preview")
    written = write_reconstruction_with_frames(rec, out, (7, 12), rgb, {"source_frames": [7, 12]},
                                               with_preview=False)

    assert written == [frame_name(7), frame_name(12), *(n for n in OUTPUTS if n != "preview.png")]
    assert sorted(p.name for p in out.iterdir()) == sorted(written)  # the older preview is gone
    for name, image in zip(written, rgb):
        np.testing.assert_array_equal(cv2.imread(str(out / name))[..., ::-1], image)
    assert [c.name for c in read_cameras(out / "cameras.json")] == ["frame_00007", "frame_00012"]
    assert json.loads((out / "reconstruction.json").read_text())["source_frames"] == [7, 12]
