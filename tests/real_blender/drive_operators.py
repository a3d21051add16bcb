"""Every operator of the installed extension in a real Blender's background mode (.ci/real-blender):

    blender -b --factory-startup --python-exit-code 1 --python drive_operators.py -- --work DIR

Generate Culvert, Render Dataset (a child Blender), Select Pair, Reconstruct, Compare with Ground Truth, Import
Gaussians, Export Gaussians, Load Defects, Frame Defect, Map Culvert (with the extension's own pycolmap wheel) and
Open Report, each checked for what it made; an operator the extension registers that is not driven here fails the
run. Writes into DIR: the dataset, the reconstruction, the map, ``empty.blend`` (the factory scene, nothing of
CIPHER's) and ``loaded.blend`` (everything the operators made) for the UI session (drive_ui.py), and
``operators.json`` (the seconds each operator took). Then checks that Solid shading as set by default shows
imported Gaussians' colours (``solid_colours``).
"""
import argparse
import importlib
import importlib.util
import json
import sys
import time
from pathlib import Path

import addon_utils
import bpy

EXTENSION = "bl_ext.user_default.cipher"
"""The extension as ``blender --command extension install-file -r user_default`` installs it."""
DATASET = dict(resolution_x=320, resolution_y=180, trajectory="dolly", frames=17, diameter=1.5, seed=4,
               degrade="clean", engine="workbench")
"""The panel's settings of tests/dataset_helpers.py's PAIR_SCENE: a culvert whose frames reconstruct."""


def module(name: str):
    return importlib.import_module(f"{EXTENSION}.{name}")


def check(condition: bool, what: str) -> None:
    if not condition:
        raise SystemExit(f"drive_operators: {what}")


def kinds(kind: str) -> list:
    imp = module("cipher_addon.blender.import_gaussians")
    return [ob for ob in bpy.data.objects if ob.get(imp.KIND_KEY) == kind]


def generate_culvert(s, work: Path) -> str:
    for key, value in DATASET.items():
        setattr(s, key, value)
    bpy.ops.cipher.generate_culvert()
    gen = module("cipher_addon.blender.generate")
    camera = bpy.context.scene.camera
    check(s.culvert_collection is not None and s.culvert_collection.name == gen.COLLECTION, "no culvert collection")
    check(camera is not None and camera.animation_data is not None, "the camera is not keyed")
    return f"{len(s.culvert_collection.objects)} objects, frames 0-{bpy.context.scene.frame_end}"


def render_dataset(s, work: Path) -> str:
    s.dataset_path = str(work / "dataset")
    bpy.ops.cipher.render_dataset()
    frames = json.loads((work / "dataset" / "transforms.json").read_text())["frames"]
    check(len(frames) == DATASET["frames"], f"{len(frames)} frames rendered")
    check(all((work / "dataset" / f["file_path"]).is_file() for f in frames), "an image is missing")
    return f"{len(frames)} frames in {s.dataset_path}"


def select_pair(s, work: Path) -> str:
    s.input_path = s.dataset_path
    bpy.ops.cipher.select_pair()
    images = module("cipher_addon.blender.analysis").frame_images()
    check(s.frame_a != s.frame_b and sorted(images) == ["A", "B"], f"pair {s.frame_a}, {s.frame_b}, {sorted(images)}")
    return f"frames {s.frame_a} and {s.frame_b} ({s.selection_info})"


def reconstruct(s, work: Path) -> str:
    s.recon_path, s.refine_steps = str(work / "recon"), 0
    try:
        bpy.ops.cipher.reconstruct()
    except RuntimeError as e:  # the selection may pick a pair this method cannot reconstruct: a wide one does
        print(f"drive_operators: frames {s.frame_a}, {s.frame_b} did not reconstruct ({e}); frames 0, 16")
        s.frame_a, s.frame_b = 0, 16
        bpy.ops.cipher.reconstruct()
    (ob,) = kinds("gaussians")
    check(len(ob.data.vertices) > 1000 and len(kinds("camera")) == 2, "too few Gaussians or no cameras")
    return f"{len(ob.data.vertices):,} Gaussians, frames {s.frame_a} and {s.frame_b}"


def compare_ground_truth(s, work: Path) -> str:
    bpy.ops.cipher.compare_ground_truth()
    metrics = json.loads(s.metrics_json)
    (ob,) = kinds("gaussians")
    check(metrics.get("rotation_error_deg") is not None, f"no rotation error in {sorted(metrics)}")
    check(ob.matrix_world != ob.matrix_world.Identity(4), "the alignment did not move the Gaussians")
    return f"rotation error {metrics['rotation_error_deg']:.2f} deg, F-score {metrics.get('fscore')}"


def import_gaussians(s, work: Path) -> str:
    ply = work / "recon" / "gaussians.ply"
    count = len(kinds("gaussians")[0].data.vertices)
    bpy.ops.cipher.import_gaussians(filepath=str(ply), display="POINTS")
    (ob,) = kinds("gaussians")  # the import replaced what CIPHER made from this file
    check(len(ob.data.vertices) == count, f"{len(ob.data.vertices)} Gaussians, {count} before")
    return f"{ply.name} again as points: {len(ob.data.vertices):,}"


def export_gaussians(s, work: Path) -> str:
    import numpy as np

    read_gaussians = module("cipher_addon.core.io.gaussians_ply").read_gaussians
    (ob,) = kinds("gaussians")
    bpy.context.view_layer.objects.active = ob
    path = work / "recon" / "exported.ply"
    bpy.ops.cipher.export_gaussians(filepath=str(path), apply_transform=True)  # Compare's alignment applied
    local = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", local)
    world = local.reshape(-1, 3) @ np.array(ob.matrix_world)[:3, :3].T + np.array(ob.matrix_world)[:3, 3]
    means = read_gaussians(path).means
    worst = float(np.abs(means - world).max()) if len(means) == len(world) else float("inf")
    check(worst < 1e-4, f"{len(means)} exported Gaussians of {len(world)}, positions off by {worst}")
    return f"{len(means):,} Gaussians in world space to {path.name}"


def load_defects(s, work: Path) -> str:
    from mathutils import Vector

    write_defects = module("cipher_addon.core.semantics.defect_file").write_defects
    (ob,) = kinds("gaussians")
    points = [ob.data.vertices[k].co for k in (0, len(ob.data.vertices) // 2)]
    rows = [{"type": kind, "distance_along_axis": 1.0 + k, "clock_hours": 3.0, "extent_along_axis": 0.2,
             "extent_around": 0.1, "confidence": 0.9, "gaussians": 10, "centroid": list(p), "units": "m"}
            for k, (kind, p) in enumerate(zip(("corrosion", "pole"), points))]
    write_defects(work / "recon" / "defects.json", rows, {"units": "m", "scale_m_per_unit": 1.0})
    bpy.ops.cipher.load_defects()
    state = bpy.context.scene.cipher_defects
    check(len(state.items) == 2 and all(d.object.parent == ob for d in state.items), "defects not parented")
    check((state.items[1].object.location - Vector(points[1])).length < 1e-5, "a defect is misplaced")
    return f"{len(state.items)} defects on {ob.name}"


def frame_defect(s, work: Path) -> str:
    bpy.ops.cipher.frame_defect(index=1)
    state = bpy.context.scene.cipher_defects
    check(bpy.context.view_layer.objects.active == state.items[1].object, "the defect is not active")
    return f"active: {state.items[1].object.name}"


def extension_site_packages() -> Path:
    """Where Blender installs the wheels of enabled extensions (this Blender's Python version)."""
    return (Path(bpy.utils.user_resource("EXTENSIONS")) / ".local" / "lib"
            / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages")


def bundled_pycolmap() -> str:
    """Enabling the extension installed its pycolmap wheel for this Blender's Python (cp313 for Debian's 4.3)."""
    spec = importlib.util.find_spec("pycolmap")
    check(spec is not None, f"no pycolmap: the extension's wheel for Python {sys.version_info[0]}."
                            f"{sys.version_info[1]} was not installed")
    check(Path(spec.origin).is_relative_to(extension_site_packages()),
          f"pycolmap from {spec.origin}, not the extension's wheel")
    dist = next(extension_site_packages().glob("pycolmap-*.dist-info"))
    return f"{dist.name} in {extension_site_packages()}"


def map_culvert(s, work: Path) -> str:
    """The whole culvert from the dataset in stretches of 10 frames, with the extension's own pycolmap: imported as
    one Gaussian object with a camera per chosen frame. Where the wheel is gone from disk by now (Render Dataset's
    child Blender runs ``read_factory_settings``, which removes every extension's wheels while none is enabled in
    it), the refusal with the install command instead, the scene unchanged and no map written."""
    s.map_path, s.input_path = str(work / "map"), s.dataset_path
    s.map_shape, s.auto_map_diameter, s.map_diameter = "circular", False, DATASET["diameter"]
    s.map_stretch_frames = 10
    if not module("cipher_addon.blender.operators").pycolmap_available():
        check(not (extension_site_packages() / "pycolmap").exists(), "pycolmap is installed but not found")
        before = len(bpy.data.objects)
        try:
            bpy.ops.cipher.map_culvert()
        except RuntimeError as e:
            check("pip install pycolmap" in str(e), f"refused for another reason: {e}")
            check(len(bpy.data.objects) == before and not (work / "map").exists(), "a refused map changed something")
            return ("REFUSED: the extension's wheels were removed from disk by Render Dataset's child Blender "
                    "(synth's read_factory_settings)")
        check(False, "Map Culvert started without pycolmap")
    bpy.ops.cipher.map_culvert()
    record = json.loads((work / "map" / "map.json").read_text())
    imported = module("cipher_addon.blender.import_gaussians").imported_objects
    (ob,), cameras = imported(work / "map" / "map.ply", "gaussians"), imported(work / "map" / "map.ply", "camera")
    check(len(record["pairs"]) >= 2 and record["unit"] == "metre", f"{len(record['pairs'])} pairs, {record['unit']}")
    check(len(ob.data.vertices) == record["gaussians"] and len(cameras) == len(record["frames"])
          and s.compare_target == "map", "the map is not imported")
    return f"{len(record['pairs'])} pairs, {len(record['frames'])} cameras, {record['gaussians']:,} Gaussians"


def open_map_report(s, work: Path) -> str:
    """Without a report in the Map Folder: one clear error (a report there would open a browser, not driven)."""
    s.map_path = str(work / "no-map")
    try:
        bpy.ops.cipher.open_map_report()
    except RuntimeError as e:
        check("report" in str(e).lower(), f"unclear error: {e}")
        return f"refused: {str(e).strip()[:80]}"
    check(False, "Open Report opened a report that does not exist")


def solid_colours(work: Path) -> str:
    """A red and a blue Gaussian imported into a new empty scene and rendered by Workbench at Solid shading's
    default settings (colour from the material, studio light): the left one's pixel reddest, the right one's
    bluest, as in the bpy module (tests/blender/test_import_view.py)."""
    import numpy as np

    gaussians, imp = module("cipher_addon.core.io.gaussians"), module("cipher_addon.blender.import_gaussians")
    colours = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    path = work / "red_blue.ply"
    module("cipher_addon.core.io.gaussians_ply").write_gaussians(path, gaussians.Gaussians(
        means=np.float32([[-0.5, 0, 0], [0.5, 0, 0]]), scales=np.full((2, 3), 0.3, np.float32),
        rotations=np.tile(np.float32([1, 0, 0, 0]), (2, 1)), opacities=np.ones(2, np.float32),
        sh=((colours - 0.5) / gaussians.SH_C0).astype(np.float32)[:, None, :]))
    scene = bpy.data.scenes.new("solid colours")
    scene.camera = bpy.data.objects.new("solid colours", bpy.data.cameras.new("solid colours"))
    scene.collection.objects.link(scene.camera)
    scene.camera.location, scene.camera.rotation_euler = (0.0, -4.0, 0.0), (np.pi / 2, 0.0, 0.0)
    scene.render.engine, scene.render.resolution_x, scene.render.resolution_y = "BLENDER_WORKBENCH", 64, 32
    scene.render.filepath = str(work / "solid_colours.png")
    shading = scene.display.shading
    check((shading.color_type, shading.light) == ("MATERIAL", "STUDIO"), f"Solid's defaults are {shading.color_type}")
    with bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0]):
        imp.import_gaussians(path)
        bpy.ops.render.render(write_still=True, scene=scene.name)
    px = np.array(bpy.data.images.load(scene.render.filepath).pixels[:]).reshape(32, 64, 4)[16, :, :3]
    check(np.argmax(px[16]) == 0 and np.argmax(px[48]) == 2, f"Solid drew {px[16]} and {px[48]}, not red and blue")
    return f"red {px[16].round(2).tolist()}, blue {px[48].round(2).tolist()}"


DRIVEN = (generate_culvert, render_dataset, select_pair, reconstruct, compare_ground_truth, import_gaussians,
          export_gaussians, load_defects, frame_defect, map_culvert, open_map_report)
"""In order: each needs what the ones before it made."""


def main() -> None:
    parser = argparse.ArgumentParser(prog="drive_operators.py")
    parser.add_argument("--work", type=Path, required=True)
    work = parser.parse_args(sys.argv[sys.argv.index("--") + 1:]).work
    work.mkdir(parents=True, exist_ok=True)
    addon_utils.enable(EXTENSION, default_set=True)
    check(EXTENSION in bpy.context.preferences.addons, f"{EXTENSION} is not enabled")
    print(f"drive_operators: the extension's pycolmap: {bundled_pycolmap()}")
    registered = {name for name in dir(bpy.ops.cipher) if not name.startswith("_")}
    undriven = registered - {f.__name__ for f in DRIVEN}
    check(not undriven, f"operators registered but not driven here: {sorted(undriven)}")
    bpy.ops.wm.save_as_mainfile(filepath=str(work / "empty.blend"), copy=True)
    s, seconds = bpy.context.scene.cipher, {}
    for drive in DRIVEN:
        start = time.perf_counter()
        what = drive(s, work)
        seconds[drive.__name__] = round(time.perf_counter() - start, 2)
        print(f"drive_operators: cipher.{drive.__name__}: {what} ({seconds[drive.__name__]:.1f} s)")
    bpy.ops.wm.save_as_mainfile(filepath=str(work / "loaded.blend"), copy=True)
    print(f"drive_operators: Solid shading's colours: {solid_colours(work)}")
    (work / "operators.json").write_text(json.dumps(seconds, indent=1))


main()
