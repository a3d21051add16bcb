"""The generator in Blender: a culvert built into the current scene from the settings (``scene.cipher``), and a
dataset rendered exactly as ``cipher synth`` renders it.

- ``scene_config``: the settings' generator parameters as a ``SceneConfig``.
- ``CIPHER_OT_generate_culvert`` (``cipher.generate_culvert``): the culvert's meshes, lights and camera in a
  collection of their own (``CIPHER Culvert``) in the current scene, built by ``synth.blender_scene`` (the same
  builders as the dataset's renders); the camera is keyframed along the trajectory, one key a frame: dataset
  frame i is scene frame i (the frame range is 0 .. frames-1, the scene's fps the dataset's). Everything it
  makes is tagged with the custom property ``cipher_generated``; running it again first removes what the
  previous run made (objects, their data, materials, the camera's action, the collection), nothing else. It
  leaves the scene's world and render engine alone (the dataset's renders set their own).
- ``CIPHER_OT_render_dataset`` (``cipher.render_dataset``): the dataset of the same parameters, written by
  ``synth/cli.py`` in a child process (a dataset render starts from a factory file, which would replace the
  user's scene): a Blender executable runs it as ``blender -b --factory-startup --python-expr ...`` (the
  expression puts this Blender's ``sys.path`` first, so the extension's bundled wheels are found, and runs
  ``synth/cli.py``), the ``bpy`` module runs ``python synth/cli.py``. The parameters travel as the
  unresolved ``SceneConfig`` in a ``--config`` JSON, so the files are byte for byte those of
  ``synth.dataset.generate`` with the same config. Esc terminates the child: the generator claims its folder
  with a marker and writes each file atomically (a frame's image last, ``transforms.json`` at the very end),
  so a cancelled dataset is incomplete but never corrupt: the folder holds the marker ``.cipher_synth.json``,
  the frames whose image was written (with their depth, mask and instance maps; the frame in flight may have
  some of those without its image), the render scratch folder ``.render_tmp/`` and no ``transforms.json``
  (the temporary files of an interrupted atomic write are removed). Rendering again with the same settings
  resumes it (only frames without an image are rendered); other settings are refused unless Overwrite is on.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import uuid
from pathlib import Path

import bpy
import numpy as np

from ..core.base.errors import ConfigError
from .jobs import JobOperator, ProcessJob
from .settings import CIPHER_PG_settings, abspath

COLLECTION = "CIPHER Culvert"
GENERATED_KEY = "cipher_generated"
"""Custom property on every data-block ``generate_culvert`` made: the id of that run."""
CONFIG_KEY = "cipher_config"
"""Custom property on the culvert collection: the resolved configuration (JSON) it was built from."""
EXTENSION_ROOT = Path(__file__).resolve().parents[2]
SYNTH_CLI = EXTENSION_ROOT / "synth" / "cli.py"
DEGRADE_PRESETS = ("clean", "realistic", "harsh", "cctv")
"""``synth.degrade.PRESETS`` (not imported here: it pulls in OpenCV, which registration must not)."""
_ID_COLLECTIONS = ("objects", "meshes", "materials", "cameras", "lights", "actions", "node_groups", "images",
                   "textures", "worlds", "curves", "collections")


def _number(value: float) -> float:
    """A float property's single-precision value as the decimal the user typed (1.2, not 1.2000000477)."""
    return float(f"{value:.6g}")


def scene_config(s: CIPHER_PG_settings):
    """The ``SceneConfig`` of the settings (unresolved: what is left to the seed stays None); ``ConfigError``
    names a bad parameter."""
    from ...synth.config import SceneConfig, validate, with_overrides

    def seeded(name: str, kind):  # None (drawn from the seed) where the parameter's Auto is on
        return None if getattr(s, f"auto_{name}") else kind(getattr(s, name))

    box = s.shape == "box"
    config = with_overrides(SceneConfig(), {
        "seed": int(s.seed), "shape": s.shape, "diameter": None if box else seeded("diameter", _number),
        "width": seeded("width", _number) if box else None, "height": seeded("height", _number) if box else None,
        "length": _number(s.length), "corrosion_patches": seeded("corrosion_patches", int),
        "poles": seeded("poles", int),
        "lamp_power": _number(s.lamp_power), "uneven": _number(s.uneven), "extra_lights": int(s.extra_lights),
        "trajectory": s.trajectory, "frames": int(s.frames) or None, "fps": _number(s.fps),
        "resolution": f"{s.resolution_x}x{s.resolution_y}", "engine": s.engine, "degrade": s.degrade})
    validate(config)
    return config


# ------------------------------------------------------------------------------------------------ culvert
def _id_sets() -> dict:
    return {name: set(getattr(bpy.data, name)) for name in _ID_COLLECTIONS}


def remove_generated(tag: str) -> int:
    """Remove every data-block tagged ``cipher_generated == tag`` (objects first, then their data, the
    collection last); user objects that were put into the collection move to the scene's top collection.
    Returns how many data-blocks went."""
    removed = 0
    for ob in [ob for ob in bpy.data.objects if ob.get(GENERATED_KEY) == tag]:
        bpy.data.objects.remove(ob)
        removed += 1
    for name in _ID_COLLECTIONS:
        if name in ("objects", "collections"):
            continue
        ids = getattr(bpy.data, name)
        for block in [b for b in ids if b.get(GENERATED_KEY) == tag]:
            ids.remove(block)
            removed += 1
    for coll in [c for c in bpy.data.collections if c.get(GENERATED_KEY) == tag]:
        for ob in [ob for ob in coll.objects if len(ob.users_collection) == 1]:  # the user's: keep it
            for scene in bpy.data.scenes:
                if coll in scene.collection.children_recursive:
                    scene.collection.objects.link(ob)
        bpy.data.collections.remove(coll)
        removed += 1
    return removed


def previous_tag(scene: bpy.types.Scene) -> str | None:
    """The tag of the culvert ``generate_culvert`` last built in ``scene``, if it is still there."""
    coll = scene.cipher.culvert_collection
    if coll is not None and coll.get(GENERATED_KEY):
        return coll[GENERATED_KEY]
    for coll in scene.collection.children_recursive:
        if coll.get(GENERATED_KEY):
            return coll[GENERATED_KEY]
    return None


def _fcurve(action, ob, path: str, index: int):
    if hasattr(action, "fcurve_ensure_for_datablock"):  # 4.4+ (slotted actions)
        return action.fcurve_ensure_for_datablock(ob, path, index=index)
    return action.fcurves.new(path, index=index, action_group="Object Transforms")


def animate_camera(ob: bpy.types.Object, poses: np.ndarray, first_frame: int = 0) -> bpy.types.Action:
    """Keyframe ``ob`` (location, quaternion rotation) at the (N, 4, 4) c2w_gl ``poses``, pose i at frame
    ``first_frame + i``, with linear interpolation in between."""
    from mathutils import Matrix

    n = len(poses)
    loc, quat = np.zeros((n, 3)), np.zeros((n, 4))
    for i, pose in enumerate(poses):
        t, q, _ = Matrix(np.asarray(pose, float).tolist()).decompose()
        loc[i], quat[i] = t, q
        if i and quat[i] @ quat[i - 1] < 0:  # the same rotation, on the side that interpolates the short way
            quat[i] = -quat[i]
    ob.rotation_mode = "QUATERNION"
    ob.location, ob.rotation_quaternion = loc[0].tolist(), quat[0].tolist()
    action = bpy.data.actions.new(f"{ob.name} path")
    ob.animation_data_create().action = action
    frames = first_frame + np.arange(n, dtype=np.float64)
    for path, values in (("location", loc), ("rotation_quaternion", quat)):
        for j in range(values.shape[1]):
            fc = _fcurve(action, ob, path, j)
            fc.keyframe_points.add(n)
            fc.keyframe_points.foreach_set("co", np.column_stack([frames, values[:, j]]).astype(np.float32).ravel())
            for key in fc.keyframe_points:
                key.interpolation = "LINEAR"
            fc.update()
    return action


def build_culvert_in_scene(scene: bpy.types.Scene, config) -> tuple[bpy.types.Collection, object, np.ndarray]:
    """Replace the culvert CIPHER made in ``scene`` by the one of ``config`` (``SceneConfig``) -> (collection,
    resolved config, (N, 4, 4) poses). The config is resolved (and may raise ``ConfigError``) first."""
    from ...synth.blender_scene import build_culvert
    from ...synth.dataset import plan

    resolved, culvert, _, poses = plan(config)
    old = previous_tag(scene)
    if old:
        remove_generated(old)
    tag = uuid.uuid4().hex
    before = _id_sets()
    collection = bpy.data.collections.new(COLLECTION)
    scene.collection.children.link(collection)
    camera = build_culvert(resolved, culvert, scene, collection, world=False)
    animate_camera(camera, poses, 0)
    for name, ids in before.items():
        for block in set(getattr(bpy.data, name)) - ids:
            block[GENERATED_KEY] = tag
    collection[CONFIG_KEY] = json.dumps(resolved.to_dict())
    scene.cipher.culvert_collection = collection

    r = scene.render
    w, h = resolved.resolution_wh
    r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    fps = resolved.camera.fps
    r.fps = max(1, int(round(fps)))
    r.fps_base = r.fps / fps
    scene.frame_start, scene.frame_end = 0, len(poses) - 1
    scene.frame_set(0)
    return collection, resolved, poses


class CIPHER_OT_generate_culvert(bpy.types.Operator):
    """Build the culvert of the CIPHER settings in this scene: meshes, lights and a camera keyframed along the
    trajectory (replaces the culvert CIPHER made here before, nothing else)"""
    bl_idname = "cipher.generate_culvert"
    bl_label = "Generate Culvert"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            config = scene_config(context.scene.cipher)
            collection, resolved, poses = build_culvert_in_scene(context.scene, config)
        except ConfigError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        cv = resolved.culvert
        size = (f"{cv.diameter:g} m circular" if cv.shape == "circular" else f"{cv.width:g} x {cv.height:g} m box")
        self.report({"INFO"}, f"Culvert: {size} {cv.material}, {cv.length:g} m; camera keyed on frames "
                              f"0-{len(poses) - 1}")
        return {"FINISHED"}


# ------------------------------------------------------------------------------------------------ dataset
def is_blender_executable(path: str) -> bool:
    return bool(path) and os.path.basename(path).lower().startswith("blender") and os.access(path, os.X_OK)


def render_command(config_file: Path, out: Path, overwrite: bool, binary: str | None = None) -> list[str]:
    """The child process that writes the dataset (see the module docstring); ``binary`` defaults to
    ``bpy.app.binary_path`` (empty in the ``bpy`` module)."""
    args = ["--out", str(out), "--config", str(config_file)] + (["--overwrite"] if overwrite else [])
    binary = bpy.app.binary_path if binary is None else binary
    if is_blender_executable(binary):
        paths = [p for p in sys.path if p and os.path.isdir(p)]
        expr = (f"import runpy, sys; sys.path[:0] = [p for p in {paths!r} if p not in sys.path]; "
                f"runpy.run_path({str(SYNTH_CLI)!r}, run_name='__main__')")
        return [binary, "-b", "--factory-startup", "--python-exit-code", "1", "--python-expr", expr, "--", *args]
    return [sys.executable, str(SYNTH_CLI), *args]


def dataset_state(out: Path, frames: int) -> str:
    """What the user finds in a dataset folder after a cancelled render."""
    done = len(list((out / "images").glob("frame_*.png"))) if (out / "images").is_dir() else 0
    return f"{out} holds {done} of {frames} frames, no transforms.json"


class CIPHER_OT_render_dataset(JobOperator, bpy.types.Operator):
    """Render the dataset of the CIPHER settings into the dataset folder, as `cipher synth` does (in a separate
    Blender process; Esc cancels, rendering again with the same settings resumes)"""
    bl_idname = "cipher.render_dataset"
    bl_label = "Render Dataset"
    bl_options = {"REGISTER"}

    def make_job(self, context):
        from ...synth.config import resolve

        s = context.scene.cipher
        out = abspath(s.dataset_path)
        if out is None:
            raise ConfigError("set the dataset folder first")
        config = scene_config(s)
        self._frames = resolve(config).camera.frames  # every parameter checked before the child starts
        self._out = out
        tmp = Path(tempfile.mkdtemp(prefix="cipher-render-"))
        (tmp / "config.json").write_text(json.dumps(config.to_dict()))

        def cleanup(returncode):
            from ...synth.dataset import remove_partial_writes

            shutil.rmtree(tmp, ignore_errors=True)
            if returncode != 0:
                remove_partial_writes(out)

        return ProcessJob(render_command(tmp / "config.json", out, s.overwrite), label="Render dataset",
                          on_exit=cleanup)

    def finish(self, context, value):
        out, s = self._out, context.scene.cipher
        if not (out / "transforms.json").is_file():
            self.report({"ERROR"}, f"the render ended without writing {out / 'transforms.json'}")
            return {"CANCELLED"}
        if not s.input_path:
            s.input_path = str(out)
        self.report({"INFO"}, f"Dataset written: {out} ({self._frames} frames)")
        return {"FINISHED"}

    def cancelled_message(self, context, outcome):
        return (f"Cancelled: {dataset_state(self._out, self._frames)}; Render Dataset again with the same "
                "settings resumes it")


classes = (CIPHER_OT_generate_culvert, CIPHER_OT_render_dataset)

register, unregister = bpy.utils.register_classes_factory(classes)
