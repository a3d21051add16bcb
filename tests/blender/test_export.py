"""The Gaussian splat export (headless bpy): import, edit in Blender, export; the file read back without the
Gaussian conventions (``ply.read_vertices``) against the source file's own rows."""
from pathlib import Path

import bmesh
import bpy
import numpy as np
import pytest
from mathutils import Matrix, Quaternion

from cipher.cipher_addon.blender import export_gaussians as exp
from cipher.cipher_addon.blender import import_gaussians as imp
from cipher.cipher_addon.core.base.errors import ConfigError, InputError
from cipher.cipher_addon.core.io import ply
from cipher.cipher_addon.core.io.gaussians import Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians

ROOT = Path(__file__).resolve().parents[2]
DONUT = ROOT.parent / "shared" / "data" / "real" / "gaussians_sh0" / "donut_fused.ply"


def table(path):
    return ply.read_vertices(path)[0]


def assert_bit_identical(got, want, names):
    for name in names:
        assert got.dtype[name] == want.dtype[name], name
        np.testing.assert_array_equal(np.ascontiguousarray(got[name]).view(np.uint8),
                                      np.ascontiguousarray(want[name]).view(np.uint8), err_msg=name)


def sh3_file(path, n=300, seed=3):
    """A degree-3 splat PLY with features, normals, a uint8 label, an int32 field named like a display attribute
    (``id``: shown as ``ply_id``) and a float32 field, unnormalised rotations (written by CIPHER's writer)."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4)) * rng.uniform(0.2, 3.0, (n, 1))
    g = Gaussians(means=rng.normal(size=(n, 3)).astype(np.float32),
                  scales=rng.uniform(0.001, 0.2, (n, 3)).astype(np.float32), rotations=q.astype(np.float32),
                  opacities=rng.uniform(0.001, 0.999, n).astype(np.float32),
                  sh=rng.normal(size=(n, 16, 3)).astype(np.float32),
                  features=rng.normal(size=(n, 4)).astype(np.float32),
                  extra={"nx": rng.normal(size=n).astype(np.float32), "ny": rng.normal(size=n).astype(np.float32),
                         "nz": rng.normal(size=n).astype(np.float32),
                         "semantic_label": rng.integers(0, 9, n).astype(np.uint8),
                         "id": rng.integers(-10**6, 10**6, n).astype(np.int32),
                         "confidence": rng.uniform(0, 1, n).astype(np.float32)})
    write_gaussians(path, g)
    return path


def delete_vertices(ob, doomed):
    """Delete the vertices ``doomed`` (indices) in Edit Mode with bmesh, as a user does; stays in Edit Mode."""
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(ob.data)
    bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[i] for i in doomed], context="VERTS")
    bmesh.update_edit_mesh(ob.data)


def covariances(scales, q):
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    r = np.array([np.array(Quaternion(v).to_matrix()) for v in q.astype(np.float64)])
    return r @ (np.asarray(scales, np.float64)[:, :, None] ** 2 * np.transpose(r, (0, 2, 1)))


# ------------------------------------------------------------------------------------------------ exact
def test_another_tools_file_survives_import_and_export_whole(tmp_path):
    ob = imp.import_gaussians(DONUT, imp.ImportOptions(keep_sh=True)).object
    result = exp.export_gaussians(ob, tmp_path / "out.ply")
    src, out = table(DONUT), table(tmp_path / "out.ply")
    assert result.count == len(src) == len(out) and result.warnings == []
    assert_bit_identical(out, src, src.dtype.names)                       # every property of the trained file
    assert set(out.dtype.names) - set(src.dtype.names) == {"nx", "ny", "nz"}  # the standard layout's normals
    assert all(not out[name].any() for name in ("nx", "ny", "nz"))


def test_deleted_gaussians_are_gone_and_the_rest_are_bit_identical(tmp_path):
    src_path = sh3_file(tmp_path / "sh3.ply")
    ob = imp.import_gaussians(src_path, imp.ImportOptions(keep_sh=True)).object
    doomed = np.arange(0, 300, 3)
    delete_vertices(ob, doomed)
    assert bpy.ops.cipher.export_gaussians(filepath=str(tmp_path / "cropped.ply")) == {"FINISHED"}  # in Edit Mode
    src, out = table(src_path), table(tmp_path / "cropped.ply")
    kept = np.setdiff1d(np.arange(300), doomed)
    assert len(out) == len(kept) == 200
    assert set(out.dtype.names) == set(src.dtype.names)
    assert_bit_identical(out, src[kept], src.dtype.names)                 # 45 f_rest, uint8 label, normals ...
    assert "ply_id" in ob.data.attributes and "id" in out.dtype.names      # back under the file's own name


def test_a_moved_point_is_exported_where_it_is_now(tmp_path):
    src_path = sh3_file(tmp_path / "sh3.ply", n=20)
    ob = imp.import_gaussians(src_path, imp.ImportOptions(keep_sh=True)).object
    ob.data.vertices[4].co = (7.0, 8.0, 9.0)
    exp.export_gaussians(ob, tmp_path / "out.ply")
    out, src = table(tmp_path / "out.ply"), table(src_path)
    assert (out["x"][4], out["y"][4], out["z"][4]) == (7.0, 8.0, 9.0)
    assert_bit_identical(out[np.arange(20) != 4], src[np.arange(20) != 4], ("x", "y", "z"))
    assert_bit_identical(out, src, [n for n in src.dtype.names if n not in "xyz"])


# ---------------------------------------------------------------------------------------------- display
def test_without_the_files_values_the_display_is_written_at_degree_0_with_a_warning(tmp_path):
    src_path = sh3_file(tmp_path / "sh3.ply", n=200)
    ob = imp.import_gaussians(src_path, imp.ImportOptions(colour_by="FEATURES")).object
    result = exp.export_gaussians(ob, tmp_path / "out.ply")
    src, out = table(src_path), table(tmp_path / "out.ply")
    assert result.sh_degree == 0 and "SH degree 3" in result.warnings[0]
    assert not any(name.startswith("f_rest") for name in out.dtype.names)
    colour = 0.5 + 0.28209479177387814 * np.column_stack([src[f"f_dc_{c}"] for c in range(3)])
    inside = ((colour > 0.01) & (colour < 0.99)).all(axis=1)             # the base colour (colour_rgb), unclipped
    assert inside.sum() > 20
    for c in range(3):
        np.testing.assert_allclose(out[f"f_dc_{c}"][inside], src[f"f_dc_{c}"][inside], atol=2e-5)
    p = lambda x: 1 / (1 + np.exp(-x.astype(np.float64)))  # noqa: E731
    np.testing.assert_allclose(p(out["opacity"]), p(src["opacity"]), rtol=1e-6)
    for i in range(3):
        np.testing.assert_allclose(out[f"scale_{i}"], src[f"scale_{i}"], atol=1e-6)
    q = np.column_stack([src[f"rot_{i}"] for i in range(4)]).astype(np.float64)
    np.testing.assert_allclose(np.column_stack([out[f"rot_{i}"] for i in range(4)]),
                               q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-6)
    assert_bit_identical(out, src, ["x", "y", "z", "nx", "semantic_0", "semantic_3", "semantic_label", "id",
                                    "confidence"])


def test_the_operator_reports_what_the_file_does_not_hold_exactly(tmp_path, capfd):
    imp.import_gaussians(sh3_file(tmp_path / "sh3.ply", n=20))
    assert bpy.ops.cipher.export_gaussians(filepath=str(tmp_path / "out.ply")) == {"FINISHED"}
    out = capfd.readouterr()
    text = out.out + out.err
    assert "imported without Keep File Values" in text and "Exported 20 Gaussians (SH degree 0)" in text


# -------------------------------------------------------------------------------------------- transform
def test_apply_transform_moves_rotates_and_scales_the_gaussians(tmp_path):
    g_path = tmp_path / "sh0.ply"
    rng = np.random.default_rng(5)
    q = rng.normal(size=(40, 4))
    write_gaussians(g_path, Gaussians(means=rng.normal(size=(40, 3)).astype(np.float32),
                                      scales=rng.uniform(0.01, 0.3, (40, 3)).astype(np.float32),
                                      rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                                      opacities=rng.uniform(0.1, 0.9, 40).astype(np.float32),
                                      sh=rng.normal(size=(40, 1, 3)).astype(np.float32)))
    ob = imp.import_gaussians(g_path, imp.ImportOptions(keep_sh=True)).object
    ob.matrix_world = Matrix.LocRotScale((1.0, -2.0, 0.5), Quaternion((0.3, 0.2, -0.8, 0.4)).normalized(),
                                         (2.5, 2.5, 2.5))
    m = np.array(ob.matrix_world)
    exp.export_gaussians(ob, tmp_path / "world.ply", exp.ExportOptions(apply_transform=True))
    exp.export_gaussians(ob, tmp_path / "local.ply")
    src, world, local = table(g_path), table(tmp_path / "world.ply"), table(tmp_path / "local.ply")
    assert_bit_identical(local, src, src.dtype.names)                     # without the option: the file's own
    xyz = lambda t: np.column_stack([t[c] for c in "xyz"]).astype(np.float64)  # noqa: E731
    np.testing.assert_allclose(xyz(world), xyz(src) @ m[:3, :3].T + m[:3, 3], atol=1e-5)
    def cov(t):
        return covariances(np.exp(np.column_stack([t[f"scale_{i}"] for i in range(3)]).astype(np.float64)),
                           np.column_stack([t[f"rot_{i}"] for i in range(4)]))

    a = m[:3, :3]
    np.testing.assert_allclose(cov(world), a @ cov(src) @ a.T, atol=1e-6)  # the world covariance A S A^T
    assert_bit_identical(world, src, ["opacity", "f_dc_0", "f_dc_1", "f_dc_2"])


def test_transforms_gaussians_cannot_follow_are_refused_and_the_file_is_untouched(tmp_path):
    src_path = sh3_file(tmp_path / "sh3.ply", n=30)
    ob = imp.import_gaussians(src_path, imp.ImportOptions(keep_sh=True)).object
    target = tmp_path / "out.ply"
    target.write_bytes(b"earlier export")
    ob.rotation_euler = (0.0, 0.0, 0.3)
    with pytest.raises(ConfigError, match="SH degree 3"):
        exp.export_gaussians(ob, target, exp.ExportOptions(apply_transform=True))
    ob.rotation_euler = (0.0, 0.0, 0.0)
    ob.scale = (1.0, 2.0, 1.0)
    with pytest.raises(ConfigError, match="non-uniform scale"):
        exp.export_gaussians(ob, target, exp.ExportOptions(apply_transform=True))
    with pytest.raises(RuntimeError, match="non-uniform scale"):         # the operator's error report
        bpy.ops.cipher.export_gaussians(filepath=str(target), apply_transform=True)
    assert target.read_bytes() == b"earlier export"
    ob.scale, ob.location = (3.0, 3.0, 3.0), (0.0, 1.0, 0.0)            # no rotation: fine at any SH degree
    exp.export_gaussians(ob, target, exp.ExportOptions(apply_transform=True))
    out, src = table(target), table(src_path)
    np.testing.assert_allclose(out["y"], src["y"] * 3.0 + 1.0, rtol=1e-6)
    np.testing.assert_allclose(out["scale_0"], src["scale_0"] + np.log(3.0), atol=1e-6)
    assert_bit_identical(out, src, ["f_rest_0", "f_rest_44", "opacity"])


# ----------------------------------------------------------------------------------------------- errors
def test_an_object_without_gaussians_is_one_clean_error(tmp_path):
    mesh = bpy.data.meshes.new("plain")
    ob = bpy.data.objects.new("plain", mesh)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    assert not bpy.ops.cipher.export_gaussians.poll()
    with pytest.raises(InputError, match="plain holds no imported Gaussians"):
        exp.export_gaussians(ob, tmp_path / "x.ply")
    assert not (tmp_path / "x.ply").exists()


def test_the_export_menu_entry_is_registered():
    from cipher.cipher_addon.blender import operators

    assert operators.menu_export in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
    assert bpy.ops.cipher.export_gaussians.get_rna_type().identifier == "CIPHER_OT_export_gaussians"
