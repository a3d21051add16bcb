"""A generated dataset as other tools read it (issue 18): nerfstudio's rays through the recorded principal point
land on the true surface (case 8), the truth is not offered as splatfacto's start (case 9), and --overwrite
never touches a folder that is not a dataset (case 10)."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.cipher_addon.core.io.cameras import read_cameras
from cipher.synth.config import SceneConfig, resolve, with_overrides
from cipher.synth.dataset import MARKER, generate, plan
from cipher.synth.geometry import Culvert

CIPHER = [str(Path(sys.executable).parent / "cipher"), "synth"]
TINY_FLAGS = ["--engine", "workbench", "--frames", "2", "--resolution", "96x54", "--seed", "3", "--quiet"]
SCENE = dict(shape="circular", diameter=1.5, trajectory="tilt", poles=1, corrosion_patches=1, seed=11,
             engine="workbench", frames=3, resolution="192x108", degrade="clean")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    generate(with_overrides(SceneConfig(), SCENE), out)
    return out


def nerfstudio_points(meta: dict, frame: dict, depth: np.ndarray, pixel_offset: float = 0.5):
    """World points of every pixel with a depth, as a loader written like nerfstudio's parser and cameras makes
    them: fl_x fl_y cx cy taken as written, the pixel (row i, column j) at (j + pixel_offset, i + pixel_offset),
    the ray (x - cx) / fx, -(y - cy) / fy, -1 in OpenGL camera axes, z-depth along it -> ((N, 3), (N,) rows, (N,)
    columns)."""
    i, j = np.nonzero(depth > 0)
    x, y = j + pixel_offset, i + pixel_offset
    rays = np.stack([(x - meta["cx"]) / meta["fl_x"], -(y - meta["cy"]) / meta["fl_y"], -np.ones_like(x)], 1)
    c2w = np.array(frame["transform_matrix"])
    return (rays * depth[i, j, None]) @ c2w[:3, :3].T + c2w[:3, 3], i, j


def test_nerfstudio_rays_through_the_recorded_intrinsics_land_on_the_true_surface(dataset):
    meta = json.loads((dataset / "transforms.json").read_text())
    culvert = Culvert(SceneConfig.from_dict(json.loads((dataset / "scene.json").read_text())["config"]))
    errors = {}
    for offset in (0.5, 0.0):        # nerfstudio's pixel centres, and the integer centres the file must not mean
        err = []
        for frame in meta["frames"]:
            depth = np.load(dataset / frame["depth_file_path"])
            labels = cv2.imread(str(dataset / frame["mask_path"]), cv2.IMREAD_UNCHANGED)
            instances = cv2.imread(str(dataset / frame["instance_path"]), cv2.IMREAD_UNCHANGED)
            pts, i, j = nerfstudio_points(meta, frame, depth, offset)
            err.append(culvert.surface_distance(pts, labels[i, j], instances[i, j]))
        errors[offset] = np.concatenate(err)
    assert np.median(errors[0.5]) < 5e-4 and np.percentile(errors[0.5], 99) < 2e-3, np.median(errors[0.5])
    assert np.median(errors[0.0]) > 10 * np.median(errors[0.5])   # half a pixel off is seen by this check
    # The project's own reader gives back the generator's K.
    np.testing.assert_allclose(read_cameras(dataset / "transforms.json")[0].K,
                               plan(with_overrides(SceneConfig(), SCENE))[2], atol=1e-9)


def test_the_truth_is_named_for_splatfacto_only_when_asked(dataset, tmp_path):
    meta = json.loads((dataset / "transforms.json").read_text())
    assert "ply_file_path" not in meta and meta["format_version"] == 2
    out = tmp_path / "with_truth"
    result = subprocess.run([*CIPHER, "--out", str(out), *TINY_FLAGS, "--truth-init-points"], capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "transforms.json").read_text())["ply_file_path"] == "gt_points.ply"
    # The same settings without the option are another dataset: refused there, not silently kept.
    again = subprocess.run([*CIPHER, "--out", str(out), *TINY_FLAGS], capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "truth_init_points" in again.stderr


def test_overwrite_never_touches_a_folder_that_is_not_a_dataset(tmp_path):
    foreign = tmp_path / "holiday"
    (foreign / "images").mkdir(parents=True)
    (foreign / "images" / "holiday.png").write_bytes(b"my photo")
    (foreign / "scene.json").write_text("my notes")
    for flags in ([], ["--overwrite"]):
        result = subprocess.run([*CIPHER, "--out", str(foreign), *TINY_FLAGS, *flags], capture_output=True,
                                text=True, timeout=300)
        assert result.returncode == 2 and "is not a dataset" in result.stderr, result.stderr
        assert "--overwrite" not in result.stderr and "Traceback" not in result.stderr
        assert (foreign / "images" / "holiday.png").read_bytes() == b"my photo"
        assert (foreign / "scene.json").read_text() == "my notes"
        assert sorted(p.name for p in foreign.rglob("*")) == ["holiday.png", "images", "scene.json"]


def test_overwrite_replaces_only_what_a_dataset_of_ours_holds(tmp_path):
    out = tmp_path / "ds"
    assert subprocess.run([*CIPHER, "--out", str(out), *TINY_FLAGS], timeout=300).returncode == 0
    (out / "notes.txt").write_text("mine")
    result = subprocess.run([*CIPHER, "--out", str(out), *TINY_FLAGS, "--seed", "4", "--overwrite"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "scene.json").read_text())["seed"] == 4 and (out / MARKER).is_file()
    assert (out / "notes.txt").read_text() == "mine"          # not a dataset's file: left alone


def test_a_culvert_too_short_for_its_poles_is_a_clear_error():
    # Poles stand 0.6-3 m ahead of where a dolly stops: a culvert that ends there has no room for them.
    cramped = with_overrides(SceneConfig(), {"frames": 100, "speed": 1.0, "length": 11.0, "start": 0.3,
                                             "poles": 1})
    with pytest.raises(ConfigError, match="no room for the poles.*culvert.length at least 11.10"):
        Culvert(resolve(cramped))
    assert Culvert(resolve(with_overrides(cramped, {"length": 11.2}))).defects
