"""The add-on's generator operators (generate.py), its select, reconstruct and compare operators (analysis.py), and
the job runner behind them (jobs.py) (headless bpy)."""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import bpy
import numpy as np
import pytest

from cipher.cipher_addon.blender import generate as gen
from cipher.cipher_addon.blender import import_gaussians as imp
from cipher.cipher_addon.blender import analysis, distance_colours, jobs, settings as addon_settings, ui
from cipher.cipher_addon.core.base.errors import Cancelled, ConfigError, InputError
from cipher.cipher_addon.core.evaluation.summary import MAIN_METRICS, metric_rows
from cipher.cipher_addon.core.io.frames import frame_name
from cipher.synth.config import SceneConfig
from cipher.synth.dataset import generate, plan

from blender_helpers import attribute
from dataset_helpers import pair_scene

TINY = dict(frames=3, resolution_x=64, resolution_y=36, engine="workbench")
"""Settings of the smallest dataset the tests render (64x36, 3 frames, Workbench)."""


# ---------------------------------------------------------------------------------------------- helpers
def settings(**values):
    s = bpy.context.scene.cipher
    for key, value in values.items():
        setattr(s, key, value)
    return s


def scene_counts():
    return {kind: len(getattr(bpy.data, kind)) for kind in
            ("objects", "meshes", "cameras", "lights", "collections", "materials", "images", "actions",
             "node_groups")}


def one_clean_error(call, *needles):
    """Run an operator that must fail: one line, no traceback, naming ``needles``; nothing in the scene
    changes."""
    before = scene_counts()
    with pytest.raises(RuntimeError) as err:
        call()
    message = str(err.value)
    assert "Traceback" not in message and message.count("\n") <= 1, message
    for needle in needles:
        assert needle in message, message
    assert scene_counts() == before
    return message


def files_of(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny dataset rendered by the operator -> (folder, the SceneConfig dict the settings gave)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("tiny") / "dataset"
    s = settings(**TINY, dataset_path=str(out))
    config = gen.scene_config(s).to_dict()
    assert bpy.ops.cipher.render_dataset() == {"FINISHED"}
    return out, config


@pytest.fixture(scope="module")
def pair_dataset(tmp_path_factory):
    return pair_scene(tmp_path_factory.mktemp("pair") / "dataset")


@pytest.fixture(scope="module")
def reconstructed(pair_dataset, tmp_path_factory):
    """Select, then reconstruct (refinement off; the preview still needs torch) -> what the scene held."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("recon") / "recon"
    s = settings(input_path=str(pair_dataset), recon_path=str(out), refine_steps=0)
    assert bpy.ops.cipher.select_pair() == {"FINISHED"}
    selected = (s.frame_a, s.frame_b)
    try:
        bpy.ops.cipher.reconstruct()
    except RuntimeError:  # the selection may pick a pair this method cannot reconstruct: force a wide one
        s.frame_a, s.frame_b = 0, 16
        assert bpy.ops.cipher.reconstruct() == {"FINISHED"}
    (ob,) = [o for o in bpy.data.objects if o.get(imp.KIND_KEY) == "gaussians"]
    return {"folder": out, "selected": selected, "pair": (s.frame_a, s.frame_b), "object": ob.name,
            "attributes": {a.name for a in ob.data.attributes}, "count": len(ob.data.vertices),
            "cameras": sorted(o.name for o in bpy.data.objects if o.get(imp.KIND_KEY) == "camera")}


# ------------------------------------------------------------------------------------------ registration
def test_operators_settings_and_sections_are_registered():
    for name in ("generate_culvert", "render_dataset", "select_pair", "reconstruct", "compare_ground_truth",
                 "import_gaussians", "map_culvert", "open_map_report"):
        assert getattr(bpy.ops.cipher, name).get_rna_type().identifier.startswith("CIPHER_OT_")
    assert isinstance(bpy.context.scene.cipher, addon_settings.CIPHER_PG_settings)
    assert [title for title, _ in ui.SECTIONS] == ["Generate", "Select", "Reconstruct", "Whole culvert", "Compare",
                                                "Gaussians", "Defects"]


def test_default_settings_are_the_generators_defaults():
    from cipher.synth import degrade

    assert gen.scene_config(bpy.context.scene.cipher).to_dict() == SceneConfig().to_dict()
    assert gen.DEGRADE_PRESETS == tuple(degrade.PRESETS)
    from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig

    assert bpy.context.scene.cipher.refine_steps == ReconstructConfig().refine_steps
    s = settings(diameter=1.2, corrosion_patches=0, poles=2, shape="circular", auto_diameter=False,
                 auto_corrosion_patches=False, auto_poles=False)
    config = gen.scene_config(s)
    assert (config.culvert.diameter, config.defects.corrosion_patches, config.defects.poles) == (1.2, 0, 2)
    s = settings(shape="box", width=2.0, auto_width=False)
    config = gen.scene_config(s)
    assert (config.culvert.diameter, config.culvert.width, config.culvert.height) == (None, 2.0, None)


class _Layout:
    """Records a draw function's calls and checks that every property and operator it names exists."""

    def __init__(self, seen):
        self.seen = seen

    def __getattr__(self, name):
        def call(*args, **kwargs):
            if name == "prop":
                data, prop = args[:2]
                assert prop in data.bl_rna.properties, prop
            elif name == "operator":
                getattr(bpy.ops.cipher, args[0].split(".")[1]).get_rna_type()
            self.seen.append(name)
            return _Layout(self.seen)
        return call


def test_every_panel_section_draws():
    s = settings(metrics_json=json.dumps({"psnr": 21.5, "fscore": 0.8, "lpips": None, "frames": [0, 16]}),
                 selection_info="cipher, score 1.000")
    analysis.load_frame_image("A", 3, np.zeros((36, 64, 3), np.uint8))
    distance_colours.distance_material()
    seen = []
    for shape in ("circular", "box"):
        s.shape = shape
        for _, draw in ui.SECTIONS:
            draw(_Layout(seen), bpy.context)
    assert "template_color_ramp" in seen and seen.count("operator") >= 2 * 6
    assert metric_rows(analysis.metrics(bpy.context.scene)) == [("psnr", "21.5"), ("lpips", "n/a"), ("fscore", "0.8")]


# ------------------------------------------------------------------------------------------------ culvert
def test_generate_culvert_builds_the_culvert_and_keys_the_camera_on_every_frame():
    s = settings(frames=12, diameter=1.3, auto_diameter=False, extra_lights=1, uneven=0.5, seed=2)
    assert bpy.ops.cipher.generate_culvert() == {"FINISHED"}
    scene = bpy.context.scene
    (collection,) = [c for c in scene.collection.children if c.get(gen.GENERATED_KEY)]
    assert collection.name == gen.COLLECTION and s.culvert_collection == collection
    kinds = sorted(ob.type for ob in collection.objects)
    assert kinds.count("CAMERA") == 1 and kinds.count("LIGHT") == 3 and "MESH" in kinds  # 2 spots + 1 hanging
    assert "wall" in collection.objects and all(ob.get(gen.GENERATED_KEY) for ob in collection.objects)
    camera = scene.camera
    assert camera.name in collection.objects
    resolved, _, K, poses = plan(gen.scene_config(s))
    assert json.loads(collection[gen.CONFIG_KEY]) == resolved.to_dict()
    assert (scene.frame_start, scene.frame_end) == (0, 11) and scene.render.fps / scene.render.fps_base == 10
    assert (scene.render.resolution_x, scene.render.resolution_y) == (256, 144)
    from bpy_extras import anim_utils

    action = camera.animation_data.action
    curves = (anim_utils.action_get_channelbag_for_slot(action, camera.animation_data.action_slot).fcurves
              if hasattr(camera.animation_data, "action_slot") else action.fcurves)
    assert sorted(len(fc.keyframe_points) for fc in curves) == [12] * 7
    for k in range(12):
        scene.frame_set(k)
        np.testing.assert_allclose(np.array(camera.matrix_world), poses[k], atol=1e-5)
    assert camera.data.lens == pytest.approx(resolved.camera.focal_mm)


def test_generate_again_replaces_only_what_cipher_made():
    mine = bpy.data.objects.new("my cube", bpy.data.meshes.new("my cube"))
    bpy.context.scene.collection.objects.link(mine)
    material = bpy.data.materials.new("my material")
    settings(frames=5, diameter=1.0, auto_diameter=False)
    bpy.ops.cipher.generate_culvert()
    first = scene_counts()
    wall = bpy.data.objects["wall"]
    guest = bpy.data.objects.new("my empty", None)  # the user put an object of their own into the collection
    wall.users_collection[0].objects.link(guest)
    settings(frames=7)
    assert bpy.ops.cipher.generate_culvert() == {"FINISHED"}
    assert scene_counts() == {**first, "objects": first["objects"] + 1}
    assert [c.name for c in bpy.data.collections] == [gen.COLLECTION]
    assert bpy.data.objects["my cube"] == mine and bpy.data.materials["my material"] == material
    assert "my empty" in bpy.context.scene.collection.objects  # kept, moved to the scene's own collection
    assert not any(m.name.endswith(".001") for m in bpy.data.materials) and bpy.context.scene.frame_end == 6


def test_a_bad_parameter_is_one_clean_error_and_builds_nothing():
    settings(frames=5000)
    one_clean_error(bpy.ops.cipher.generate_culvert, "past the culvert's length")
    settings(frames=5, resolution_x=100, resolution_y=200)
    one_clean_error(bpy.ops.cipher.generate_culvert, "camera.resolution")
    one_clean_error(bpy.ops.cipher.render_dataset, "dataset folder")


# ------------------------------------------------------------------------------------------------ dataset
def test_render_dataset_writes_what_generate_writes(tiny, tmp_path):
    out, config = tiny
    direct = tmp_path / "direct"
    generate(SceneConfig.from_dict(config), direct)
    ours, theirs = files_of(out), files_of(direct)
    assert sorted(ours) == sorted(theirs) and "transforms.json" in ours and "images/frame_00002.png" in ours
    assert json.loads(ours["transforms.json"]) == json.loads(theirs["transforms.json"])
    for name in ours:
        assert ours[name] == theirs[name], name


def test_render_command_runs_the_cli_script_in_a_blender_executable(tmp_path):
    """With a Blender executable the child is ``blender -b --factory-startup --python-expr`` whose expression
    runs synth/cli.py as a script with this Python's sys.path; the same expression works in plain Python."""
    blender = tmp_path / "blender"
    blender.write_text("#!/bin/sh\n")
    blender.chmod(0o755)
    argv = gen.render_command(tmp_path / "c.json", tmp_path / "out", True, binary=str(blender))
    assert argv[:5] == [str(blender), "-b", "--factory-startup", "--python-exit-code", "1"]
    assert argv[5] == "--python-expr" and argv[7:] == ["--", "--out", str(tmp_path / "out"), "--config",
                                                       str(tmp_path / "c.json"), "--overwrite"]
    done = subprocess.run([sys.executable, "-c", argv[6], "--", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "usage: cipher synth" in done.stdout
    assert gen.render_command(tmp_path / "c.json", tmp_path / "o", False, binary="")[:2] == [
        sys.executable, str(gen.SYNTH_CLI)]


def test_a_failed_render_reports_the_clis_one_line_error(tiny):
    out, _ = tiny
    settings(**TINY, seed=9, dataset_path=str(out))  # other settings, same folder, no overwrite
    one_clean_error(bpy.ops.cipher.render_dataset, "holds a dataset made with other settings")


@pytest.mark.slow
def test_a_cancelled_render_leaves_an_incomplete_dataset_that_resumes(tmp_path):
    out = tmp_path / "dataset"
    settings(frames=40, resolution_x=64, resolution_y=36, engine="workbench", dataset_path=str(out))
    operator = type("Operator", (), {})()  # the job exactly as the operator's modal path starts it
    job = gen.CIPHER_OT_render_dataset.make_job(operator, bpy.context).start()
    while not job.finished and not (job.progress and job.progress[0] == "rendering" and job.progress[1] >= 2):
        time.sleep(0.02)
    job.cancel()
    outcome = job.wait(30)
    assert outcome.status == jobs.CANCELLED
    assert (out / ".cipher_synth.json").is_file() and not (out / "transforms.json").exists()
    assert not list(out.rglob(".*.tmp"))  # no half-written file
    done = len(list((out / "images").glob("*.png")))
    assert 2 <= done < 40
    assert gen.dataset_state(out, 40) == f"{out} holds {done} of 40 frames, no transforms.json"
    assert bpy.ops.cipher.render_dataset() == {"FINISHED"}  # the same settings resume
    assert (out / "transforms.json").is_file() and len(list((out / "images").glob("*.png"))) == 40


# ---------------------------------------------------------------------------------------------- select
def test_select_pair_stores_the_pair_and_loads_both_frames(tiny):
    out, _ = tiny
    s = settings(input_path=str(out), selection_method="first-last")
    assert bpy.ops.cipher.select_pair() == {"FINISHED"}
    assert (s.frame_a, s.frame_b) == (0, 2) and "first-last" in s.selection_info
    images = analysis.frame_images()
    assert images["A"].name == "CIPHER frame A (0)" and images["B"].name == "CIPHER frame B (2)"
    assert tuple(images["A"].size) == (64, 36) and images["A"].packed_file is not None
    import cv2

    truth = cv2.imread(str(out / "images" / "frame_00002.png"))[..., ::-1]
    pixels = np.empty(64 * 36 * 4, np.float32)
    images["B"].pixels.foreach_get(pixels)
    np.testing.assert_allclose(pixels.reshape(36, 64, 4)[::-1, :, :3] * 255, truth, atol=0.5)
    # The informative method refuses frames this small: one clean error, the earlier result stays.
    s.selection_method = "cipher"
    one_clean_error(bpy.ops.cipher.select_pair, "no pair of frames is informative")
    assert (s.frame_a, s.frame_b) == (0, 2) and len(analysis.frame_images()) == 2


def test_the_informative_pair_of_a_dataset(pair_dataset):
    s = settings(input_path=str(pair_dataset))
    assert bpy.ops.cipher.select_pair() == {"FINISHED"}
    assert 0 <= s.frame_a < s.frame_b <= 16 and s.selection_score > 0
    assert sorted(analysis.frame_images()) == ["A", "B"]


def test_a_missing_input_is_one_clean_error(tmp_path):
    settings(input_path=str(tmp_path / "nowhere.mp4"), recon_path=str(tmp_path / "r"), frame_a=0, frame_b=3)
    one_clean_error(bpy.ops.cipher.select_pair, "nowhere.mp4", "no such file or folder")
    one_clean_error(bpy.ops.cipher.reconstruct, "nowhere.mp4")
    settings(input_path="")
    one_clean_error(bpy.ops.cipher.select_pair, "set the input")
    one_clean_error(bpy.ops.cipher.compare_ground_truth, "ground-truth dataset")
    settings(input_path=str(tmp_path))
    one_clean_error(bpy.ops.cipher.select_pair, "no images")


# ------------------------------------------------------------------------------------------ reconstruct
def test_reconstruct_writes_the_folder_and_imports_the_gaussians(reconstructed):
    folder = reconstructed["folder"]
    a, b = reconstructed["pair"]
    for name in ("gaussians.ply", "cameras.json", "depth_a.npy", "confidence_b.npy", "reconstruction.json",
                 frame_name(a), frame_name(b)):
        assert (folder / name).is_file(), name
    assert (folder / "preview.png").is_file() == analysis.torch_available()  # the preview renders with torch
    info = json.loads((folder / "reconstruction.json").read_text())
    assert info["source_frames"] == [a, b] and info["intrinsics_source"] == "given"
    assert reconstructed["object"] == "gaussians" and reconstructed["count"] > 1000
    assert {"colour", "opacity", "scale", "rotation"} <= reconstructed["attributes"]
    assert reconstructed["cameras"] == [Path(frame_name(i)).stem for i in (a, b)]


def test_without_torch_the_reconstruction_skips_refinement_and_preview(pair_dataset, tmp_path, monkeypatch,
                                                                         capfd):
    monkeypatch.setattr(analysis, "torch_available", lambda: False)
    (tmp_path / "preview.png").write_bytes(b"stale")
    settings(input_path=str(pair_dataset), recon_path=str(tmp_path), frame_a=0, frame_b=16, refine_steps=10)
    assert bpy.ops.cipher.reconstruct() == {"FINISHED"}
    info = json.loads((tmp_path / "reconstruction.json").read_text())
    assert info["reconstruction"]["refine_steps"] == 0 and "torch" in info["skipped"] and "refine_loss" not in info
    assert not (tmp_path / "preview.png").exists() and (tmp_path / "gaussians.ply").is_file()
    assert "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu" in capfd.readouterr().out
    assert [o.name for o in bpy.data.objects if o.get(imp.KIND_KEY) == "gaussians"] == ["gaussians"]


# -------------------------------------------------------------------------------------------- compare
@pytest.mark.slow
def test_compare_aligns_colours_by_distance_and_shows_the_metrics(reconstructed, pair_dataset, monkeypatch):
    from cipher.cipher_addon.core.evaluation import evaluate as evaluate_module
    from cipher.cipher_addon.core.evaluation.metrics import nearest_distances
    from cipher.cipher_addon.core.io.ply import read_points

    evaluations = []  # evaluate() once (its novel views take a while); the second compare reuses it
    real = evaluate_module.evaluate

    def evaluate_once(*args, **kwargs):
        if not evaluations:
            evaluations.append(real(*args, **kwargs))
        return evaluations[0]

    monkeypatch.setattr(evaluate_module, "evaluate", evaluate_once)
    folder = reconstructed["folder"]
    # An import of half the Gaussians: the distances follow them (matched by position).
    bpy.ops.cipher.import_gaussians(filepath=str(folder / "gaussians.ply"), density=0.5)
    ob = bpy.data.objects["gaussians"]
    before = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", before)
    s = settings(input_path=str(pair_dataset), recon_path=str(folder))
    assert bpy.ops.cipher.compare_ground_truth() == {"FINISHED"}

    (ev,) = evaluations
    matrix = np.array(ob.matrix_world)
    np.testing.assert_allclose(matrix, ev.sim3.matrix(), atol=1e-5)
    after = np.empty_like(before)
    ob.data.vertices.foreach_get("co", after)
    np.testing.assert_array_equal(after, before)  # the data stay in the reconstruction's units
    distance = attribute(ob, "distance")
    assert len(distance) == len(ob.data.vertices) and np.median(distance) < 0.03
    # Independently: the aligned points' distances to the true surface samples.
    gt = read_points(pair_dataset / "gt_points.ply")
    world = after.reshape(-1, 3).astype(float) @ matrix[:3, :3].T + matrix[:3, 3]
    expect = nearest_distances(world, np.column_stack([gt["x"], gt["y"], gt["z"]]).astype(float))
    np.testing.assert_allclose(distance, expect, atol=1e-4)  # matrix_world is float32
    assert ob.modifiers[-1].name == distance_colours.DISTANCE_MODIFIER
    assert ob.modifiers[-1].node_group.nodes["Set Material"].inputs["Material"].default_value.name == \
        distance_colours.DISTANCE_MATERIAL

    metrics = json.loads(s.metrics_json)
    for key in ("rotation_error_deg", "translation_error_deg", "chamfer", "accuracy", "completeness", "fscore"):
        assert isinstance(metrics[key], float), key
    names = [name for name, _ in metric_rows(metrics)]
    assert names[:2] == [k for k in MAIN_METRICS if k in metrics][:2]

    a, b = reconstructed["pair"]
    assert tuple(ev.frames) == (a, b)
    truth = json.loads((pair_dataset / "transforms.json").read_text())["frames"]
    (true_a,) = [o for o in bpy.data.objects if o.name.startswith("true A")]
    (true_b,) = [o for o in bpy.data.objects if o.name.startswith("true B")]
    np.testing.assert_allclose(np.array(true_a.matrix_world), truth[a]["transform_matrix"], atol=1e-5)
    np.testing.assert_allclose(np.array(true_b.matrix_world), truth[b]["transform_matrix"], atol=1e-5)
    predicted_a = bpy.data.objects[Path(frame_name(a)).stem]  # the alignment puts A onto the true A
    np.testing.assert_allclose(np.array(predicted_a.matrix_world), truth[a]["transform_matrix"], atol=1e-4)

    # Again: the same objects, nothing doubled; the colour range follows the setting.
    counts = scene_counts()
    assert bpy.ops.cipher.compare_ground_truth() == {"FINISHED"}
    assert scene_counts() == counts and np.array_equal(attribute(ob, "distance"), distance)
    s.distance_max = 0.1
    node = distance_colours.distance_material().node_tree.nodes["Distance Range"]
    assert node.inputs["From Max"].default_value == pytest.approx(0.1)


# ------------------------------------------------------------------------------------------- job runner
def _until_cancelled(started):
    def work(progress):
        started.set()
        from cipher.cipher_addon.core.base.progress import notify

        for k in range(10_000):
            notify(progress, "waiting", k, 10_000)
            time.sleep(0.002)
        return "finished"
    return work


def test_a_thread_job_cancelled_through_its_progress_callback_changes_nothing():
    before = scene_counts()
    job = jobs.ThreadJob(_until_cancelled(threading.Event()), label="Test").start()
    job.reported.wait()
    assert job.progress[0] == "waiting" and not job.finished
    job.cancel()
    outcome = job.wait()
    assert outcome.status == jobs.CANCELLED and outcome.message == "Cancelled" and job.finished
    assert job.progress_callback("waiting", 1, 2) is False
    assert scene_counts() == before


def test_thread_job_outcomes():
    assert jobs.ThreadJob(lambda progress: 42).run() == jobs.Outcome(jobs.DONE, 42)

    def bad_input(progress):
        raise InputError("frame.png: cannot read")

    def bug(progress):
        return {}["missing"]

    assert jobs.ThreadJob(bad_input).start().wait(5) == jobs.Outcome(jobs.FAILED, message="frame.png: cannot read")
    assert jobs.ThreadJob(bug).run().message == "KeyError: 'missing'"
    assert jobs.ThreadJob(lambda p: (_ for _ in ()).throw(Cancelled("x"))).run().status == jobs.CANCELLED


def test_a_process_job_parses_progress_and_reports_the_error_line():
    script = ("import sys, time\n"
              "for k in range(3):\n"
              "    sys.stderr.write(f'\\r   rendering [{\"#\" * k:<30}] {k}/3 0.10 s each'); sys.stderr.flush()\n"
              "sys.stderr.write('\\nEGL Error (0x3009): noise\\ncipher synth: error: camera.frames must be in [1, 9]\\n')\n"
              "sys.exit(2)\n")
    job = jobs.ProcessJob([sys.executable, "-c", script], label="Child")
    outcome = job.run()
    assert outcome == jobs.Outcome(jobs.FAILED, message="camera.frames must be in [1, 9]")
    assert job.progress == ("rendering", 2, 3)
    assert jobs.parse_progress("ground truth [##########] 1/1 0.00 s each") == ("ground truth", 1, 1)
    assert jobs.error_message(["Traceback (most recent call last):", "  File x", "ValueError: bad"], 1) == \
        "ValueError: bad (exit status 1)"
    ok = jobs.ProcessJob([sys.executable, "-c", "print('hi')"]).run()
    assert ok.status == jobs.DONE
    missing = jobs.ProcessJob(["/nonexistent/blender"]).run()
    assert missing.status == jobs.FAILED and "cannot start /nonexistent/blender" in missing.message


def test_a_cancelled_process_job_is_terminated():
    exits = []
    script = ("import os, sys, time\n"
              "sys.stderr.write(f'pid {os.getpid()}\\n')\n"
              "sys.stderr.write('waiting [#   ] 1/4\\n'); sys.stderr.flush()\n"
              "time.sleep(3600)\n")
    job = jobs.ProcessJob([sys.executable, "-c", script], on_exit=exits.append).start()
    job.reported.wait()  # the child runs: it has reported progress (or ended, which the next line catches)
    assert job.progress == ("waiting", 1, 4) and not job.finished
    job.cancel()
    assert job.wait() == jobs.Outcome(jobs.CANCELLED, message="Cancelled")
    assert exits == [-signal.SIGTERM]  # the cancel's signal ended it, and its exit was collected once
    pid = int(job.lines[0].split()[1])
    with pytest.raises(ProcessLookupError):  # no such process any more
        os.kill(pid, 0)


# The modal path (a UI session), driven with stand-ins for Blender's window manager, workspace and events.
class _WindowManager:
    def __init__(self):
        self.log = []

    def event_timer_add(self, step, window=None):
        self.log.append(("timer", step))
        return "timer"

    def event_timer_remove(self, timer):
        self.log.append(("timer removed",))

    def modal_handler_add(self, op):
        self.log.append(("modal",))

    def progress_begin(self, lo, hi):
        self.log.append(("progress", lo, hi))

    def progress_update(self, value):
        self.log.append(("update", value))

    def progress_end(self):
        self.log.append(("progress end",))


class _Workspace:
    def __init__(self):
        self.texts = []

    def status_text_set(self, text):
        self.texts.append(text)


class _Context:
    def __init__(self):
        self.window, self.window_manager, self.workspace = object(), _WindowManager(), _Workspace()


class _Event:
    def __init__(self, type, value="NOTHING"):
        self.type, self.value = type, value


class _Probe(jobs.JobOperator):
    def __init__(self, work):
        self.work, self.reports, self.applied = work, [], []

    def report(self, kind, message):
        self.reports.append((set(kind), message))

    def make_job(self, context):
        return jobs.ThreadJob(self.work, label="Probe")

    def finish(self, context, value):
        self.applied.append(value)
        return {"FINISHED"}


def _drive(op, context, esc_after=None):
    ticks = 0
    while True:
        ticks += 1
        if esc_after is not None and ticks == esc_after:
            assert op.modal(context, _Event("ESC", "PRESS")) == {"RUNNING_MODAL"}
        result = op.modal(context, _Event("TIMER"))
        if result != {"PASS_THROUGH"}:
            return result
        assert ticks < 1000
        time.sleep(0.01)


def test_the_modal_operator_polls_shows_progress_and_applies_on_the_main_thread(monkeypatch):
    monkeypatch.setattr(jobs, "bpy_background", lambda: False)

    def work(progress):
        for k in range(5):
            progress("step", k, 5)
            time.sleep(0.02)
        return threading.current_thread().name

    op, context = _Probe(work), _Context()
    assert op.invoke(context, _Event("LEFTMOUSE")) == {"RUNNING_MODAL"} and jobs.busy()
    assert not _Probe.poll(context)
    assert op.modal(context, _Event("MOUSEMOVE")) == {"PASS_THROUGH"}
    assert _drive(op, context) == {"FINISHED"}
    assert op.applied == ["cipher-Probe"] and not jobs.busy()  # the work ran in its thread, finish here
    assert any(t and t.startswith("Probe: step") and "Esc" in t for t in context.workspace.texts)
    assert context.workspace.texts[-1] is None and ("progress end",) in context.window_manager.log
    assert ("timer", jobs.TIMER_STEP) in context.window_manager.log


def test_esc_cancels_the_modal_operator_and_nothing_is_applied(monkeypatch):
    monkeypatch.setattr(jobs, "bpy_background", lambda: False)
    op, context = _Probe(_until_cancelled(threading.Event())), _Context()
    before = scene_counts()
    assert op.invoke(context, _Event("LEFTMOUSE")) == {"RUNNING_MODAL"}
    assert _drive(op, context, esc_after=3) == {"CANCELLED"}
    assert op.reports == [({"WARNING"}, "Cancelled")] and op.applied == [] and not jobs.busy()
    assert "Probe: cancelling..." in context.workspace.texts and scene_counts() == before


def test_a_bad_input_fails_before_any_job_starts(monkeypatch):
    monkeypatch.setattr(jobs, "bpy_background", lambda: False)

    class Refusing(_Probe):
        def make_job(self, context):
            raise ConfigError("set the input first")

    op, context = Refusing(None), _Context()
    assert op.invoke(context, _Event("LEFTMOUSE")) == {"CANCELLED"}
    assert op.reports == [({"ERROR"}, "set the input first")] and context.window_manager.log == []


def test_generate_culvert_keys_an_inspection_run_as_the_generator_plans_it():
    from cipher.synth.dataset import plan

    s = settings(trajectory="inspection", frames=12, resolution_x=64, resolution_y=36, seed=3)
    assert bpy.ops.cipher.generate_culvert() == {"FINISHED"}
    cam = bpy.context.scene.camera
    poses = plan(gen.scene_config(s))[3]
    for frame in (0, 6, 11):
        bpy.context.scene.frame_set(frame)
        np.testing.assert_allclose(np.array(cam.matrix_world), poses[frame], atol=1e-4)
