"""The extension's whole-culvert map (operators.py's ``cipher.map_culvert`` and ``cipher.open_map_report``, Compare
on a map) on a short generated dolly run, with the real bpy: one Gaussian object, its cameras, the defects as
empties parented to it, and Compare's alignment of all of it onto the truth."""
import json

import bpy
import numpy as np
import pytest

from cipher.cipher_addon.blender import analysis, import_gaussians as imp, operators
from cipher.cipher_addon.blender.defects import DEFECT_KEY
from cipher.cipher_addon.core.io.cameras import read_cameras
from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

RUN = dict(trajectory="dolly", frames=30, speed=0.8, resolution="256x144", engine="workbench", seed=5,
           diameter=1.4, length=4.0, start=0.5, degrade="clean")
"""A 2.4 m dolly run at 8 cm a frame (30 frames, 256x144: enough features to join the pairs)."""


def settings(**values):
    s = bpy.context.scene.cipher
    for key, value in values.items():
        setattr(s, key, value)
    return s


@pytest.fixture(scope="module")
def dolly(tmp_path_factory):
    out = tmp_path_factory.mktemp("dolly") / "dataset"
    generate(with_overrides(SceneConfig(), RUN), out)
    return out


@pytest.fixture(scope="module")
def mapped(dolly, tmp_path_factory):
    """The map operator run once (blocking: background mode) -> (map folder, its scene's facts)."""
    if not operators.pycolmap_available():
        pytest.skip("pycolmap is not installed in this Python (the map's bundle adjuster)")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("map")
    settings(input_path=str(dolly), map_path=str(out), map_diameter=1.4, map_stretch_frames=10, refine_steps=0)
    assert bpy.ops.cipher.map_culvert() == {"FINISHED"}
    ply = out / "map.ply"
    obs = imp.imported_objects(ply, "gaussians")
    cams = {ob.name: np.array(ob.matrix_world) for ob in imp.imported_objects(ply, "camera")}
    empties = [ob for ob in bpy.data.objects if ob.get(DEFECT_KEY) is not None]
    facts = {"objects": [(ob.name, len(ob.data.vertices)) for ob in obs], "cameras": cams,
             "empties": [(ob.parent.name if ob.parent else None, tuple(ob.location)) for ob in empties],
             "compare_target": bpy.context.scene.cipher.compare_target,
             "listed": len(bpy.context.scene.cipher_defects.items)}
    return out, facts


def test_the_map_is_one_gaussian_object_with_its_cameras_and_defects(mapped):
    out, facts = mapped
    record = json.loads((out / "map.json").read_text())
    assert record["unit"] == "metre"                                     # the diameter given scaled it
    assert len(record["pairs"]) >= 2                                     # a chain, not one pair
    (name, count), = facts["objects"]                                    # ONE Gaussian object
    assert count == len(read_gaussians(out / "map.ply")) == record["gaussians"]
    truth = read_cameras(out / "cameras.json")
    assert sorted(facts["cameras"]) == sorted(c.name for c in truth) and len(truth) == len(record["frames"])
    for c in truth:                                                      # where cameras.json puts them
        assert np.allclose(facts["cameras"][c.name], c.c2w, atol=1e-4)
    rows = json.loads((out / "defects.json").read_text())["defects"]
    assert facts["listed"] == len(facts["empties"]) == len(rows)
    assert all(parent == name for parent, _ in facts["empties"])         # Compare's alignment carries them
    placed = np.array(sorted(loc for _, loc in facts["empties"]))
    assert np.allclose(placed, sorted(tuple(d["centroid"]) for d in rows), atol=1e-5)
    start, end = truth[0].c2w[:3, 3], truth[-1].c2w[:3, 3]
    axis = (end - start) / np.linalg.norm(end - start)
    for _, loc in facts["empties"]:                                      # along the culvert, inside its wall
        offset = np.asarray(loc) - start
        along = offset @ axis
        assert -0.5 < along < np.linalg.norm(end - start) + 3.0
        assert np.linalg.norm(offset - along * axis) < 1.0
    assert facts["compare_target"] == "map"


def test_compare_aligns_the_map_and_all_its_cameras_onto_the_truth(mapped, dolly):
    out, _ = mapped
    settings(map_path=str(out), compare_target="map", compare_path=str(dolly))
    assert bpy.ops.cipher.compare_ground_truth() == {"FINISHED"}      # imports the map itself: a fresh file
    ply = out / "map.ply"
    ob, = imp.imported_objects(ply, "gaussians")
    metrics = analysis.metrics(bpy.context.scene)
    assert metrics["frames"] == json.loads((out / "map.json").read_text())["frames"]
    assert abs(metrics["scale"] - 1) < 0.05                              # a metric map: Sim(3) scale near 1
    assert metrics["trajectory_error_pct_of_path"] < 3.0 and metrics["chamfer"] > 0
    assert np.array(ob.matrix_world)[:3, :3] == pytest.approx(metrics["scale"] * np.array(
        ob.matrix_world.to_3x3().normalized()), abs=1e-5)
    distances = np.empty(len(ob.data.vertices), np.float32)
    ob.data.attributes["distance"].data.foreach_get("value", distances)
    assert np.isfinite(distances).all() and np.median(distances) < 0.3  # metres to the true surface
    truth = {c.name: c.c2w for c in read_cameras(dolly / "transforms.json")}
    moved = imp.imported_objects(ply, "camera")
    assert len(moved) == len(metrics["frames"])
    errors = [np.linalg.norm(np.array(c.matrix_world)[:3, 3] - truth[c.name][:3, 3]) for c in moved]
    assert max(errors) < 0.1                                             # every camera onto its true one
    true_cams = [o for o in bpy.data.objects if o.get(analysis.COMPARE_KEY) == str(out.resolve())]
    assert len(true_cams) == len(metrics["frames"])


def test_the_nominal_size_follows_the_shape_and_its_auto_toggles():
    s = settings()
    assert s.map_stretch_frames == MapConfig.stretch_frames
    assert operators.map_config(s).nominal is None                       # Auto: the unit is the first baseline
    s.map_diameter = 1.2                                                 # a value given turns its Auto off
    assert operators.map_config(s).diameter == 1.2
    settings(map_shape="box", map_width=2.0)
    assert operators.map_config(s).nominal is None                       # the height is still Auto
    s.map_height = 1.5
    cfg = operators.map_config(s)
    assert (cfg.diameter, cfg.width, cfg.height) == (None, 2.0, 1.5)


def test_missing_folders_and_a_missing_report_are_one_clean_error(tmp_path, dolly):
    settings(input_path=str(dolly))
    for call, needle in ((bpy.ops.cipher.map_culvert, "map folder"), (bpy.ops.cipher.open_map_report, "map folder")):
        with pytest.raises(RuntimeError, match=needle) as err:
            call()
        assert "Traceback" not in str(err.value)
    settings(map_path=str(tmp_path))
    with pytest.raises(RuntimeError, match="report.html: missing"):
        bpy.ops.cipher.open_map_report()
    settings(compare_target="map", compare_path=str(dolly))
    with pytest.raises(RuntimeError, match="map.ply: missing"):
        bpy.ops.cipher.compare_ground_truth()
    assert not [ob for ob in bpy.data.objects]


def test_without_pycolmap_the_map_is_refused_before_any_work(tmp_path, dolly, monkeypatch):
    monkeypatch.setattr(operators, "pycolmap_available", lambda: False)
    settings(input_path=str(dolly), map_path=str(tmp_path / "map"))
    with pytest.raises(RuntimeError, match="pip install pycolmap") as err:
        bpy.ops.cipher.map_culvert()
    assert "Traceback" not in str(err.value) and not (tmp_path / "map").exists()
