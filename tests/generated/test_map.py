"""cipher map on a generated dolly run: the chained, jointly refined cameras against the truth, the metric scale
from the diameter, the files it writes; without a nominal size or ground truth, what it says instead; cancelling."""
import json
import shutil

import numpy as np
import pytest

from cipher.cipher_addon.cli import main
from cipher.cipher_addon.core.base.errors import Cancelled
from cipher.cipher_addon.core.io.cameras import read_cameras
from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.cipher_addon.core.mapping.job import run_map
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

RUN = dict(trajectory="dolly", frames=100, speed=0.8, resolution="256x144", engine="workbench", seed=5,
           diameter=1.4, length=10.0, start=0.5, degrade="clean")
"""An 8 m dolly run at 8 cm a frame (100 frames)."""
STRETCH = 10
"""frames per stretch for it (0.8 m)"""


REVERSING = dict(trajectory="inspection", seed=9, frames=130, resolution="256x144", engine="workbench", diameter=1.4,
                 length=5.0, start=0.5, degrade="clean", reverses=1.0, joint_stops=1.0, stop_min_s=0.5, stop_max_s=1.0,
                 poles=0, debris=0, dents=0, corrosion_patches=0, speed=0.5, accel=0.4, segment_length=1.6)
"""A crawler's run of 130 frames: it drives 1.2 m, stops at a joint, reverses 0.37 m, stops and drives on."""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("dolly")
    generate(with_overrides(SceneConfig(), RUN), out)
    return out


def _config(**map_settings) -> MapConfig:
    return MapConfig(reconstruction=ReconstructConfig(refine_steps=0), stretch_frames=STRETCH, **map_settings)


@pytest.mark.slow
def test_map_of_a_dolly_run_against_the_truth(run, tmp_path):
    stages = []
    result = run_map(run, tmp_path, _config(diameter=1.4), progress=lambda s, d, t: stages.append(s))
    r = result.record
    assert {"chain", "bundle adjustment", "fuse"} <= set(stages)
    ev = r["evaluation"]
    assert ev["path_length_m"] > 6.5                                      # the chain reached the end of the run
    assert r["ended_early"] is None and not r["warnings"]
    assert ev["trajectory_error_pct_of_path"] < 1.0                      # the target
    assert ev["scale_error_pct"] < 2.0                                   # the target, with the diameter
    before = r["evaluation_before_bundle_adjustment"]["trajectory_error_pct_of_path"]
    assert ev["trajectory_error_pct_of_path"] < before                   # the bundle adjustment helped
    assert r["unit"] == "metre" and r["metres_per_unit"] == 1.0
    frames = {f for p in r["pairs"] for f in p["frames"]}
    assert sorted(frames) == r["frames"]
    cameras = read_cameras(tmp_path / "cameras.json")
    assert [int(c.name.split("_")[1]) for c in cameras] == r["frames"]
    assert all((tmp_path / "frames" / f"{c.name}.png").is_file() for c in cameras)
    truth = json.loads((run / "transforms.json").read_text())["frames"]
    first, last = cameras[0], cameras[-1]
    true_span = np.linalg.norm(np.array(truth[r["frames"][-1]]["transform_matrix"])[:3, 3]
                               - np.array(truth[r["frames"][0]]["transform_matrix"])[:3, 3])
    assert abs(np.linalg.norm(last.c2w[:3, 3] - first.c2w[:3, 3]) / true_span - 1) < 0.03   # metres in the file
    g = read_gaussians(tmp_path / "map.ply")
    assert len(g) == r["gaussians"] == r["fusion"]["after"] < r["fusion"]["before"]
    axis = g.means - first.c2w[:3, 3]                                    # the wall lies at the pipe's radius
    along = last.c2w[:3, 3] - first.c2w[:3, 3]
    along /= np.linalg.norm(along)
    radial = np.linalg.norm(axis - np.outer(axis @ along, along), axis=1)
    assert 0.4 < np.median(radial) < 1.1
    axis, wall, inventory = r["wall"]["axis"], r["wall"]["wall"], r["defects"]   # the unrolled wall, the defects
    assert abs(axis["radius"] - 0.7) < 0.07 and wall["covered"] > 0.5
    assert abs(wall["rows"] * wall["pixel"] - (ev["path_length_m"] + 2 * axis["radius"])) < 0.5
    assert (tmp_path / "wall.png").is_file() and (tmp_path / "report.html").is_file()
    truth = inventory["against_truth"]
    assert truth["matched"] <= min(truth["found"], truth["true"])
    if inventory.get("defects"):
        assert json.loads((tmp_path / "defects.json").read_text())["units"] == "m"
        assert all(-0.5 < d["distance_along_axis"] < ev["path_length_m"] + 2 for d in inventory["defects"])


@pytest.mark.slow
def test_map_without_a_size_or_truth_says_its_unit(run, tmp_path, capsys):
    frames = tmp_path / "frames_in"
    frames.mkdir()
    for k in range(30):                                                  # 2.4 m as a folder of images
        shutil.copy(run / "images" / f"frame_{k:05d}.png", frames / f"frame_{k:05d}.png")
    out = tmp_path / "map"
    assert main(["map", str(frames), "--out", str(out), "--refine-steps", "0", "--map-stretch-frames", str(STRETCH),
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "unit: the first pair's baseline" in printed and "not measured: ground_truth" in printed
    r = json.loads((out / "map.json").read_text())
    assert r["metres_per_unit"] is None and "evaluation" not in r and r["intrinsics_source"] in ("estimated",
                                                                                                  "default")
    cameras = {int(c.name.split("_")[1]): c for c in read_cameras(out / "cameras.json")}
    a, b = r["pairs"][0]["frames"]
    assert abs(np.linalg.norm(cameras[b].c2w[:3, 3] - cameras[a].c2w[:3, 3]) - 1.0) < 1e-6
    assert "first pair's baseline" in json.loads((out / "cameras.json").read_text())["scale_note"]
    assert main(["map", str(frames), "--out", str(out), "--quiet"]) == 2      # no silent overwrite
    assert "already holds a map" in capsys.readouterr().err


def test_a_cancelled_map_writes_nothing(run, tmp_path):
    with pytest.raises(Cancelled):
        run_map(run, tmp_path / "map", _config(), progress=lambda stage, done, total: stage != "chain")
    assert not (tmp_path / "map").exists() or not any((tmp_path / "map").iterdir())


@pytest.mark.slow
def test_a_reverse_keeps_the_chain_and_the_distance_along(tmp_path_factory, tmp_path):
    data = tmp_path_factory.mktemp("reversing")
    generate(with_overrides(SceneConfig(), REVERSING), data)
    events = json.loads((data / "scene.json").read_text())["events"]
    reverse = next(e for e in events if e["kind"] == "reverse")
    r = run_map(data, tmp_path, MapConfig(reconstruction=ReconstructConfig(refine_steps=0), diameter=1.4,
                                          segmenter="off")).record
    assert r["ended_early"] is None
    assert r["frames"][-1] >= reverse["end_frame"] + 15                   # the chain went on past the reverse
    ev = r["evaluation"]
    assert ev["trajectory_error_pct_of_path"] < 1.0 and ev["scale_error_pct"] < 2.0
    # Distance along the map's axis, against the truth's along the culvert (+Y), from the first chosen camera.
    axis = r["wall"]["axis"]
    cameras = {int(c.name.split("_")[1]): c.c2w[:3, 3] for c in read_cameras(tmp_path / "cameras.json")}
    truth = json.loads((data / "transforms.json").read_text())["frames"]
    frames = r["frames"]
    along = np.array([(cameras[f] - axis["origin"]) @ axis["direction"] for f in frames])
    true_along = np.array([truth[f]["transform_matrix"][1][3] for f in frames])
    true_along -= true_along[0]
    assert np.max(np.abs(along - true_along)) < 0.05                     # metres, forward and back
    backwards = [f for f in frames if reverse["start_frame"] <= f < reverse["end_frame"]]
    if len(backwards) >= 2:                                              # the reverse's cameras go back along it
        assert along[frames.index(backwards[-1])] < along[frames.index(backwards[0])]
    wall = r["wall"]["wall"]
    assert abs(wall["rows"] * wall["pixel"] - (true_along.max() - min(true_along.min(), 0) + 2 * axis["radius"])) < 0.1


@pytest.mark.slow
def test_a_stop_longer_than_a_stretch_grows_it_and_says_why(tmp_path_factory, tmp_path):
    data = tmp_path_factory.mktemp("stopping")
    generate(with_overrides(SceneConfig(), dict(REVERSING, stop_min_s=3.5, stop_max_s=4.0, frames=160)), data)
    stops = [e for e in json.loads((data / "scene.json").read_text())["events"] if e["kind"] == "stop"]
    assert max(e["end_frame"] - e["start_frame"] for e in stops) > 24       # longer than a stretch (10 fps)
    r = run_map(data, tmp_path, MapConfig(reconstruction=ReconstructConfig(refine_steps=0), diameter=1.4,
                                          segmenter="off", stretch_frames=24)).record
    grown = [(p, s) for p in r["pairs"] for s in p.get("shorter_stretches", [])]
    assert grown                                                        # a stretch inside a stop finds no pair
    for p, s in grown:                     # the shorter stretch from the same first frame, and why it failed
        assert s["stretch"][0] == p["stretch"][0] and s["stretch"][1] < p["stretch"][1]
        assert "no pair of frames is informative" in s["reason"]
        inside = [e for e in stops if e["start_frame"] <= s["stretch"][0] and s["stretch"][1] <= e["end_frame"] + 1]
        assert inside, (s, stops)                                       # it lay within a stop
    assert r["evaluation"]["trajectory_error_pct_of_path"] < 1.0


@pytest.mark.slow
def test_frames_between_join_the_bundle_adjustment_and_only_the_chosen_cameras_come_back(run, tmp_path):
    """``ba_frames_between``: every 3rd frame of the video between the chosen ones is decoded again and joins the
    bundle adjustment's tracks; the map still holds the chosen frames' cameras only, within the issue's target."""
    r = run_map(run, tmp_path, _config(diameter=1.4, ba_frames_between=3, track_window=8)).record
    chosen = r["frames"]
    expected = len([f for f in range(chosen[0], chosen[-1], 3) if f not in set(chosen)])
    assert r["bundle_adjustment"]["frames_between"] == expected > 0
    assert [int(c.name.split("_")[1]) for c in read_cameras(tmp_path / "cameras.json")] == chosen
    assert r["evaluation"]["trajectory_error_pct_of_path"] < 1.0
    assert r["evaluation"]["scale_error_pct"] < 2.0
