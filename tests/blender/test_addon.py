"""The Blender extension: packaging, registration and the Gaussian splat import (headless bpy)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from cipher.cipher_addon.blender import import_gaussians as imp
from cipher.cipher_addon.core.io import ply
from cipher.cipher_addon.core.base.conventions import blender_camera_from_intrinsics, blender_intrinsics
from cipher.cipher_addon.core.base.errors import ConfigError, InputError
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians
from cipher.cipher_addon.core.splats.display import point_attributes, select_gaussians

from blender_helpers import attribute

ROOT = Path(__file__).resolve().parents[2]
DONUT = ROOT.parent / "shared" / "data" / "real" / "gaussians_sh0" / "donut_fused.ply"
DONUT_COUNT = 45_624


# ---------------------------------------------------------------------------------------------- helpers
def raw(path=DONUT):
    """The file's own vertex table, read without the Gaussian conventions."""
    return ply.read_vertices(path)[0]



def evaluated_point_clouds(ob) -> list:
    """The point clouds ``ob``'s modifier makes (one per palette entry), among the depsgraph's instances (Blender
    4.2 has no ``Object.evaluated_geometry``)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    return [inst.object.data for inst in depsgraph.object_instances if inst.is_instance and inst.parent
            and inst.parent.original == ob and inst.object.type == "POINTCLOUD"]


def instance_matrices(ob) -> dict:
    """{instance index: (4, 4) world matrix} of the instances the object's modifier makes."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    return {inst.persistent_id[1]: np.array(inst.matrix_world) for inst in depsgraph.object_instances
            if inst.is_instance and inst.parent and inst.parent.original == ob}


def rotation_matrices(q):
    w, x, y, z = q.T.astype(np.float64)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def small_gaussians(n=50, seed=1, features=0, extra=None):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return Gaussians(means=rng.normal(size=(n, 3)).astype(np.float32),
                     scales=rng.uniform(0.01, 0.1, (n, 3)).astype(np.float32),
                     rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                     opacities=rng.uniform(0.05, 0.95, n).astype(np.float32),
                     sh=rng.normal(size=(n, 4, 3)).astype(np.float32),
                     features=rng.normal(size=(n, features)).astype(np.float32) if features else None,
                     extra=extra or {})


def random_c2w(rng):
    q = rng.normal(size=4)
    c2w = np.eye(4)
    c2w[:3, :3] = rotation_matrices((q / np.linalg.norm(q))[None])[0]
    c2w[:3, 3] = rng.normal(size=3)
    return c2w


def projection_intrinsics(camera, scene):
    """(fl_x, fl_y, cx, cy) of a Blender camera, from Blender's own projection matrix."""
    r = scene.render
    w, h = r.resolution_x, r.resolution_y
    p = np.array(camera.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=w, y=h,
                                           scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y))
    return p[0, 0] * w / 2, p[1, 1] * h / 2, (1 - p[0, 2]) / 2 * w - 0.5, (1 + p[1, 2]) / 2 * h - 0.5


def scene_counts():
    return {kind: len(getattr(bpy.data, kind)) for kind in
            ("objects", "meshes", "cameras", "collections", "node_groups", "materials")}


# ------------------------------------------------------------------------------------------ registration
def test_the_package_imports_without_blender():
    code = "import sys, cipher, cipher.synth.config, cipher.cipher_addon.core.io.gaussians; print('bpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_blender_modules_import_in_one_direction():
    """No import cycle among cipher_addon/blender's modules (lazy imports inside functions count), and the
    registered ones register after what they import."""
    import ast

    from cipher.cipher_addon import blender

    folder = ROOT / "cipher_addon" / "blender"
    names = {p.stem for p in folder.glob("*.py")} - {"__init__"}
    imports = {}
    for name in names:
        found = set()
        for node in ast.walk(ast.parse((folder / f"{name}.py").read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                found |= {node.module} if node.module else {a.name for a in node.names}
        imports[name] = found & names
    below = {}

    def under(name, path=()):
        assert name not in path, f"import cycle: {' -> '.join((*path, name))}"
        if name not in below:
            below[name] = set().union(*({m} | under(m, (*path, name)) for m in imports[name]))
        return below[name]

    for name in sorted(names):
        under(name)
    order = [m.__name__.rsplit(".", 1)[1] for m in blender.modules]
    assert order[0] == "settings" and {"generate", "analysis", "defects", "ui"} <= set(order)
    for k, name in enumerate(order):
        assert not below[name] & set(order[k + 1:]), f"{name} imports a module registered after it"
    assert "settings" in below["generate"] & below["analysis"] & below["defects"]


def test_operator_menu_and_panel_are_registered():
    assert bpy.ops.cipher.import_gaussians.get_rna_type().identifier == "CIPHER_OT_import_gaussians"
    assert hasattr(bpy.types, "CIPHER_PT_main") and bpy.types.CIPHER_PT_main.bl_category == "CIPHER"
    from cipher.cipher_addon.blender import operators, ui

    assert operators.menu_import in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    assert [title for title, _ in ui.SECTIONS] == ["Generate", "Select", "Reconstruct", "Whole culvert", "Compare",
                                                   "Gaussians", "Defects"]


@pytest.mark.slow  # a few seconds once wheels/ is filled; a fresh machine first downloads 348 MB of wheels
def test_the_extension_zip_builds_installs_and_imports(tmp_path):
    """`make addon` builds and validates one zip a platform, each with its own OpenCV wheel and pycolmap's wheels
    for Python 3.11 and 3.13 (none for macOS x64); a fresh Blender user folder installs and enables the linux-x64
    one (OpenCV and the pycolmap of this Python land in the extensions' site-packages and import from there),
    and its operator imports a real file."""
    subprocess.run(["make", "-s", "-C", str(ROOT), "addon", f"ADDON_PYTHON={sys.executable}",
                    f"ADDON_DIST={tmp_path}"], check=True, capture_output=True)
    import zipfile

    wheel_tags = {"linux_x64": "manylinux_2_17_x86_64.manylinux2014_x86_64", "windows_x64": "win_amd64",
                  "macos_arm64": "macosx_13_0_arm64", "macos_x64": "macosx_13_0_x86_64"}
    pycolmap_tags = {"linux_x64": "manylinux_2_28_x86_64", "windows_x64": "win_amd64",
                     "macos_arm64": "macosx_14_0_arm64"}
    assert sorted(p.name for p in tmp_path.glob("*.zip")) == sorted(f"cipher-0.1.0-{p}.zip" for p in wheel_tags)
    for platform, tag in wheel_tags.items():
        names = zipfile.ZipFile(tmp_path / f"cipher-0.1.0-{platform}.zip").namelist()
        assert "__init__.py" in names and "cipher_addon/blender/import_gaussians.py" in names
        assert not any(n.startswith(("tests/", "bench/", ".venv", "wheels/.")) for n in names)
        assert {n.split("/")[0] for n in names} == {"__init__.py", "blender_manifest.toml", "README.md", "assets",
                                                   "cipher_addon", "synth", "experiments", "wheels"}  # nothing else
        assert not any("__pycache__" in n for n in names)
        wheels = sorted(n for n in names if n.startswith("wheels/"))
        pycolmap = pycolmap_tags.get(platform)
        assert wheels == [f"wheels/opencv_python_headless-4.11.0.86-cp37-abi3-{tag}.whl"] + (
            [f"wheels/pycolmap-4.2.1-cp{v}-cp{v}-{pycolmap}.whl" for v in (311, 313)] if pycolmap else [])
    zip_path = tmp_path / "cipher-0.1.0-linux_x64.zip"

    child = f"""
import json, os, sys
import bpy, addon_utils
result = bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo="user_default",
                                                  enable_on_install=True)
module = "bl_ext.user_default.cipher"
site = os.path.join(bpy.utils.user_resource("EXTENSIONS"), ".local", "lib", "python3.11", "site-packages")
out = {{"enabled": addon_utils.check(module)[1],
        "operator": bpy.ops.cipher.import_gaussians.get_rna_type().identifier,
        "from": bpy.types.CIPHER_OT_import_gaussians.__module__,
        "panel": hasattr(bpy.types, "CIPHER_PT_main"),
        "cv2": os.path.isdir(os.path.join(site, "cv2")),
        "pycolmap": [n for n in os.listdir(os.path.join(site, "pycolmap")) if n.endswith(".so")]}}
sys.path.insert(0, site)  # the extension's copy, also where this Python has its own
import pycolmap
out["pycolmap_loads"] = pycolmap.__file__.startswith(site) and hasattr(pycolmap, "Reconstruction")
bpy.ops.cipher.import_gaussians(filepath={str(DONUT)!r})
out["count"] = len(bpy.data.objects["donut_fused"].data.vertices)
addon_utils.disable(module)
out["after_disable"] = hasattr(bpy.types, "CIPHER_OT_import_gaussians")
print("RESULT " + json.dumps(out))
"""
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "user")}
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, env=env, cwd=tmp_path,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    assert out == {"enabled": True, "operator": "CIPHER_OT_import_gaussians",
                   "from": "bl_ext.user_default.cipher.cipher_addon.blender.operators", "panel": True,
                   "cv2": True, "pycolmap": ["_core.cpython-311-x86_64-linux-gnu.so"],
                   "pycolmap_loads": True, "count": DONUT_COUNT,
                   "after_disable": False}


# ---------------------------------------------------------------------------------------------- import
def test_import_holds_the_files_values_as_attributes():
    assert bpy.ops.cipher.import_gaussians(filepath=str(DONUT)) == {"FINISHED"}
    ob = bpy.data.objects["donut_fused"]
    assert ob[imp.SOURCE_KEY] == str(DONUT.resolve())
    assert [c.name for c in ob.users_collection] == [imp.COLLECTION]
    assert imp.COLLECTION in bpy.context.scene.collection.children
    types = {a.name: (a.data_type, a.domain, len(a.data)) for a in ob.data.attributes if not a.name.startswith(".")}
    assert types == {"position": ("FLOAT_VECTOR", "POINT", DONUT_COUNT),
                     "colour": ("FLOAT_COLOR", "POINT", DONUT_COUNT),
                     "opacity": ("FLOAT", "POINT", DONUT_COUNT),
                     "scale": ("FLOAT_VECTOR", "POINT", DONUT_COUNT),
                     "rotation": ("QUATERNION", "POINT", DONUT_COUNT)}
    assert ob.data.color_attributes.active_color.name == "colour"

    v = raw()
    xyz = np.stack([v[k] for k in "xyz"], 1)
    np.testing.assert_array_equal(attribute(ob, "position", 3), xyz)
    np.testing.assert_allclose(attribute(ob, "opacity"), 1 / (1 + np.exp(-v["opacity"].astype(float))), rtol=1e-6)
    np.testing.assert_allclose(attribute(ob, "scale", 3),
                               np.exp(np.stack([v[f"scale_{i}"] for i in range(3)], 1).astype(float)), rtol=1e-6)
    q = np.stack([v[f"rot_{i}"] for i in range(4)], 1).astype(float)
    np.testing.assert_allclose(attribute(ob, "rotation", 4), q / np.linalg.norm(q, axis=1, keepdims=True),
                               atol=1e-6)
    srgb = np.clip(0.5 + SH_C0 * np.stack([v[f"f_dc_{c}"] for c in range(3)], 1).astype(float), 0, 1)
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    colour = attribute(ob, "colour", 4)
    np.testing.assert_allclose(colour[:, :3], linear, atol=1e-6)
    assert np.all(colour[:, 3] == 1)


def test_ellipsoids_are_instances_rotated_and_scaled_per_gaussian():
    bpy.ops.cipher.import_gaussians(filepath=str(DONUT), scale_factor=3.0)
    ob = bpy.data.objects["donut_fused"]
    (modifier,) = ob.modifiers
    assert modifier.type == "NODES" and modifier.node_group.name == imp.NODE_GROUP
    mats = instance_matrices(ob)
    assert len(mats) == DONUT_COUNT
    pick = np.arange(0, DONUT_COUNT, 997)
    got = np.stack([mats[i] for i in pick])
    pos, rot, scale = (attribute(ob, name, w)[pick] for name, w in (("position", 3), ("rotation", 4), ("scale", 3)))
    expect = rotation_matrices(rot) * (3.0 * scale[:, None, :])
    np.testing.assert_allclose(got[:, :3, :3], expect, atol=1e-6)
    np.testing.assert_allclose(got[:, :3, 3], pos, atol=1e-6)


def test_points_display_is_point_clouds_with_the_mean_scale_as_radius():
    bpy.ops.cipher.import_gaussians(filepath=str(DONUT), display="POINTS", scale_factor=1.5)
    ob = bpy.data.objects["donut_fused"]
    clouds = evaluated_point_clouds(ob)
    assert sum(len(cloud.points) for cloud in clouds) == DONUT_COUNT
    entries = np.empty(DONUT_COUNT, np.int32)
    ob.data.attributes[imp.PALETTE_ATTRIBUTE].data.foreach_get("value", entries)
    order = {tuple(p): i for i, p in enumerate(attribute(ob, "position", 3))}
    radius_of = 1.5 * attribute(ob, "scale", 3).mean(axis=1)
    for cloud in clouds:                                  # one cloud per palette entry, of that entry's material
        n = len(cloud.points)
        position, radius = np.empty((n, 3), np.float32), np.empty(n, np.float32)
        cloud.attributes["position"].data.foreach_get("vector", position.ravel())
        cloud.attributes["radius"].data.foreach_get("value", radius)
        index = np.array([order[tuple(p)] for p in position])
        (material,) = cloud.materials
        assert set(entries[index]) == {material[imp.PALETTE_KEY]}
        np.testing.assert_allclose(radius, radius_of[index], rtol=1e-5)
        assert "colour" in cloud.attributes


def test_opacity_threshold_and_density_reduce_the_count():
    opacity = 1 / (1 + np.exp(-raw()["opacity"].astype(float)))
    above = int((opacity >= 0.5).sum())
    assert 0 < above < DONUT_COUNT
    result = imp.import_gaussians(DONUT, imp.ImportOptions(opacity_threshold=0.5))
    assert (result.count, result.skipped) == (above, DONUT_COUNT - above)
    assert attribute(result.object, "opacity").min() >= 0.5

    result = imp.import_gaussians(DONUT, imp.ImportOptions(opacity_threshold=0.5, density=0.25))
    assert result.count == round(0.25 * above) and len(result.object.data.vertices) == result.count
    first = attribute(result.object, "position", 3)
    bpy.ops.cipher.import_gaussians(filepath=str(DONUT), opacity_threshold=0.5, density=0.25)
    np.testing.assert_array_equal(attribute(bpy.data.objects["donut_fused"], "position", 3), first)  # seeded


def test_features_and_extra_fields_become_float_attributes(tmp_path):
    g = small_gaussians(features=3, extra={"confidence": np.arange(50, dtype=np.uint8),
                                           "opacity_raw": np.linspace(0, 1, 50).astype(np.float32)})
    write_gaussians(tmp_path / "splats.ply", g)
    ob = imp.import_gaussians(tmp_path / "splats.ply").object
    for j in range(3):
        np.testing.assert_array_equal(attribute(ob, f"feature_{j}"), g.features[:, j])
    np.testing.assert_array_equal(attribute(ob, "confidence"), np.arange(50))
    np.testing.assert_array_equal(attribute(ob, "opacity_raw"), g.extra["opacity_raw"])
    assert all(ob.data.attributes[n].data_type == "FLOAT" for n in ("feature_0", "feature_2", "confidence"))
    assert ob["cipher_sh_degree"] == 1 and not any(a.name.startswith(("f_rest", "sh")) for a in ob.data.attributes)
    # A file field whose name CIPHER's attributes use (files in the wild) is kept under ply_<name>.
    g.extra = {"scale": np.ones(50, np.float32), "position": np.zeros(50, np.float32)}
    names = [name for name, _, _ in point_attributes(g, np.arange(50))]
    assert names[-2:] == ["ply_scale", "ply_position"] and len(set(names)) == len(names)


def test_without_quaternion_attributes_rotation_is_an_euler_vector(monkeypatch):
    monkeypatch.setattr(imp, "supports_quaternion_attributes", lambda: False)
    ob = imp.import_gaussians(DONUT, imp.ImportOptions(density=0.05)).object
    assert ob.data.attributes["rotation"].data_type == "FLOAT_VECTOR"
    assert ob.modifiers[0].node_group[imp.TAG_KEY].endswith("/euler")
    mats = instance_matrices(ob)
    pick = np.arange(0, len(mats), 37)
    got = np.stack([mats[i] for i in pick])[:, :3, :3]
    scale = attribute(ob, "scale", 3)[pick]
    v = raw()
    q = np.stack([v[f"rot_{i}"] for i in range(4)], 1).astype(float)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    keep = select_gaussians(np.zeros(DONUT_COUNT), density=0.05)
    np.testing.assert_allclose(got, rotation_matrices(q[keep][pick]) * (2.0 * scale[:, None, :]), atol=1e-5)


# --------------------------------------------------------------------------------------------- cameras
def test_cameras_json_gives_cameras_that_project_like_the_intrinsics(tmp_path):
    rng = np.random.default_rng(4)
    write_gaussians(tmp_path / "splats.ply", small_gaussians())
    poses = [random_c2w(rng), random_c2w(rng)]
    # The file's principal point has pixel centres at +0.5 (nerfstudio's): K's is half a pixel less.
    meta = {"fl_x": 500.0, "fl_y": 500.0, "cx": 320.0, "cy": 240.0, "w": 640, "h": 480,
            "frames": [{"file_path": "images/frame_00000.png", "transform_matrix": poses[0].tolist()},
                       {"file_path": "images/frame_00007.png", "transform_matrix": poses[1].tolist(),
                        "fl_x": 610.0, "fl_y": 610.0, "cx": 300.75, "cy": 252.25}]}
    (tmp_path / "cameras.json").write_text(json.dumps(meta))
    result = imp.import_gaussians(tmp_path / "splats.ply")
    assert [c.name for c in result.cameras] == ["frame_00000", "frame_00007"]
    scene = bpy.context.scene
    assert (scene.render.resolution_x, scene.render.resolution_y) == (640, 480) and scene.camera == result.cameras[0]
    for cam, pose in zip(result.cameras, poses):
        assert cam.type == "CAMERA" and cam[imp.SOURCE_KEY] == str((tmp_path / "splats.ply").resolve())
        np.testing.assert_allclose(np.array(cam.matrix_world), pose, atol=1e-6)
    # The pure inverse, checked both ways: the forward formula and Blender's own projection.
    first = result.cameras[0].data
    assert blender_intrinsics(first.lens, first.sensor_width, 640, 480)[0, 0] == pytest.approx(500.0)
    np.testing.assert_allclose(projection_intrinsics(result.cameras[0], scene), (500, 500, 319.5, 239.5), atol=1e-3)
    np.testing.assert_allclose(projection_intrinsics(result.cameras[1], scene), (610, 610, 300.25, 251.75),
                               atol=1e-3)
    assert imp.import_gaussians(tmp_path / "splats.ply", imp.ImportOptions(import_cameras=False)).cameras == []
    assert not any(ob.type == "CAMERA" for ob in bpy.data.objects)


@pytest.mark.parametrize("k", [(500, 500, 319.5, 239.5, 640, 480), (480, 720, 250.0, 170.5, 640, 360),
                               (700, 350, 200.0, 330.0, 480, 640), (1000, 1000, 959.5, 539.5, 1920, 1080)])
def test_blender_camera_from_intrinsics_matches_blenders_projection(k):
    s = blender_camera_from_intrinsics(*k)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    bpy.context.scene.collection.objects.link(cam)
    for key in ("lens", "sensor_width", "sensor_fit", "shift_x", "shift_y"):
        setattr(cam.data, key, s[key])
    r = bpy.context.scene.render
    r.resolution_x, r.resolution_y, r.pixel_aspect_x, r.pixel_aspect_y = (
        s["resolution_x"], s["resolution_y"], s["pixel_aspect_x"], s["pixel_aspect_y"])
    np.testing.assert_allclose(projection_intrinsics(cam, bpy.context.scene), k[:4], atol=1e-3)


# -------------------------------------------------------------------------------------------- failures
def test_a_malformed_ply_is_one_clean_error_and_changes_nothing(tmp_path):
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nend_hea\x00\x01")
    before = scene_counts()
    with pytest.raises(RuntimeError) as err:
        bpy.ops.cipher.import_gaussians(filepath=str(bad))
    message = str(err.value)
    assert "broken.ply" in message and "Traceback" not in message and message.count("\n") <= 1
    assert scene_counts() == before
    with pytest.raises(InputError):
        imp.import_gaussians(bad)
    with pytest.raises(InputError, match="missing.ply"):
        imp.import_gaussians(tmp_path / "missing.ply")
    write_gaussians(tmp_path / "ok.ply", small_gaussians())
    (tmp_path / "cameras.json").write_text('{"frames": [{"transform_matrix": [[1, 0], [0, 1]]}]}')
    with pytest.raises(InputError, match="cameras.json"):
        imp.import_gaussians(tmp_path / "ok.ply")
    with pytest.raises(ConfigError, match="density"):
        imp.import_gaussians(tmp_path / "ok.ply", imp.ImportOptions(density=0.0))
    assert scene_counts() == before


def test_reimport_replaces_only_what_the_earlier_import_of_that_file_made(tmp_path):
    write_gaussians(tmp_path / "a.ply", small_gaussians(seed=1))
    (tmp_path / "cameras.json").write_text(json.dumps(
        {"fl_x": 300, "fl_y": 300, "cx": 159.5, "cy": 119.5, "w": 320, "h": 240,
         "frames": [{"file_path": f"f{i}.png", "transform_matrix": np.eye(4).tolist()} for i in range(2)]}))
    (tmp_path / "other").mkdir()
    write_gaussians(tmp_path / "other" / "b.ply", small_gaussians(seed=2))
    mine = bpy.data.objects.new("mine", None)
    bpy.context.scene.collection.objects.link(mine)
    imp.import_gaussians(tmp_path / "other" / "b.ply")
    imp.import_gaussians(tmp_path / "a.ply")
    first = scene_counts()
    imp.import_gaussians(tmp_path / "a.ply", imp.ImportOptions(density=0.5))
    bpy.ops.cipher.import_gaussians(filepath=str(tmp_path / "a.ply"), density=0.5)
    counts = scene_counts()
    assert {**counts, "materials": 0} == {**first, "materials": 0}
    for ob in (bpy.data.objects["a"], bpy.data.objects["b"]):           # one material per palette entry in use
        entries = np.empty(len(ob.data.vertices), np.int32)
        ob.data.attributes[imp.PALETTE_ATTRIBUTE].data.foreach_get("value", entries)
        mine = [m for m in bpy.data.materials if m.get(imp.SOURCE_KEY) == ob[imp.SOURCE_KEY]]
        assert len(mine) == len(set(entries)) == entries.max() + 1 <= imp.PALETTE_SIZE
    assert counts["materials"] == len([m for m in bpy.data.materials if m.get(imp.SOURCE_KEY)])
    assert sorted(ob.name for ob in bpy.data.objects) == ["a", "b", "f0", "f1", "mine"]
    assert len(bpy.data.objects["a"].data.vertices) == 25 and len(bpy.data.objects["b"].data.vertices) == 50
    assert len([ng for ng in bpy.data.node_groups if ng.name.startswith(imp.NODE_GROUP)]) == 1


def test_the_operator_reports_what_it_imported(tmp_path, capfd):
    write_gaussians(tmp_path / "a.ply", small_gaussians())
    assert bpy.ops.cipher.import_gaussians(filepath=str(tmp_path / "a.ply"), density=0.5) == {"FINISHED"}
    assert "Imported 25 Gaussians (25 left out)" in capfd.readouterr().out


def test_a_given_collection_is_used_and_none_is_made(tmp_path):
    write_gaussians(tmp_path / "a.ply", small_gaussians())
    target = bpy.data.collections.new("mine")
    bpy.context.scene.collection.children.link(target)
    ob = imp.import_gaussians(tmp_path / "a.ply", collection=target).object
    assert [c.name for c in ob.users_collection] == ["mine"] and imp.COLLECTION not in bpy.data.collections


def test_a_degree_3_file_with_extra_fields_survives_whole(tmp_path):
    rng = np.random.default_rng(7)
    g = small_gaussians(n=64, features=5, extra={"semantic_label": rng.integers(0, 9, 64).astype(np.uint8),
                                                 "age": rng.normal(size=64).astype(np.float64)})
    g.sh = rng.normal(size=(64, 16, 3)).astype(np.float32)
    write_gaussians(tmp_path / "sh3.ply", g)
    file = ply.read_points(tmp_path / "sh3.ply")
    ob = imp.import_gaussians(tmp_path / "sh3.ply", imp.ImportOptions(keep_sh=True)).object
    np.testing.assert_array_equal(attribute(ob, "position", 3), np.column_stack([file["x"], file["y"], file["z"]]))
    for c in range(3):
        np.testing.assert_array_equal(attribute(ob, f"f_dc_{c}"), file[f"f_dc_{c}"])
    for k in range(45):                                                  # degree 3: 15 coefficients x 3 colours
        np.testing.assert_array_equal(attribute(ob, f"f_rest_{k}"), file[f"f_rest_{k}"])
    for j in range(5):
        np.testing.assert_array_equal(attribute(ob, f"feature_{j}"), file[f"semantic_{j}"])
    np.testing.assert_array_equal(attribute(ob, "semantic_label"), file["semantic_label"])
    np.testing.assert_allclose(attribute(ob, "age"), file["age"], rtol=1e-7)  # float64 field kept as float32
    np.testing.assert_allclose(attribute(ob, "opacity"), 1 / (1 + np.exp(-file["opacity"].astype(float))), rtol=1e-6)
    np.testing.assert_allclose(attribute(ob, "scale", 3), np.exp(np.column_stack(
        [file[f"scale_{i}"] for i in range(3)]).astype(float)), rtol=1e-6)
    q = np.column_stack([file[f"rot_{i}"] for i in range(4)]).astype(float)
    np.testing.assert_allclose(attribute(ob, "rotation", 4), q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-6)
    assert ob["cipher_sh_degree"] == 3


def test_scene_changing_operators_push_undo_and_the_extension_unregisters_cleanly():
    # Undo itself needs a window (ed.undo's poll fails headless): check that every operator that changes the
    # scene registers an undo step; rendering a dataset only writes files.
    ops = {cls.bl_idname: cls for cls in bpy.types.Operator.__subclasses__() if cls.bl_idname.startswith("cipher.")}
    changing = {"cipher.import_gaussians", "cipher.generate_culvert", "cipher.select_pair", "cipher.reconstruct",
                "cipher.compare_ground_truth"}
    assert changing <= set(ops) and all("UNDO" in ops[name].bl_options for name in changing)
    import cipher
    cipher.unregister()
    try:
        registered = {cls.bl_idname for cls in bpy.types.Operator.__subclasses__()
                      if cls.bl_idname.startswith("cipher.") and getattr(cls, "is_registered", False)}
        assert not registered
        assert not hasattr(bpy.types.Scene, "cipher") and not hasattr(bpy.types, "CIPHER_PT_main")
    finally:
        cipher.register()                                                # the module fixture unregisters last
