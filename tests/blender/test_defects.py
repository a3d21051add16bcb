"""Colour modes of the Gaussian import and the defects of a run in the scene and the panel (headless bpy)."""

import bpy
import numpy as np
import pytest
from mathutils import Matrix, Vector

from cipher.cipher_addon.blender import defects as dfx
from cipher.cipher_addon.blender import import_gaussians as imp
from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.cipher_addon.core.io.gaussians import Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians
from cipher.cipher_addon.core.semantics.colours import LABEL_COLOURS, feature_colours
from cipher.cipher_addon.core.semantics.defect_file import write_defects
from cipher.cipher_addon.core.splats.display import srgb_to_linear

from blender_helpers import attribute

N_LABELS = 9



def scene_counts():
    return {kind: len(getattr(bpy.data, kind)) for kind in
            ("objects", "meshes", "cameras", "collections", "node_groups", "materials")}


def semantic_gaussians(n=60, seed=3, features=17):
    """Gaussians whose first 9 features are one-hot labels (every label used), then ``features - 9`` random ones."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    labels = np.arange(n) % N_LABELS
    f = np.zeros((n, features), np.float32)
    if features >= N_LABELS:
        f[np.arange(n), labels] = 1.0
        f[:, N_LABELS:] = rng.normal(size=(n, features - N_LABELS)) * np.linspace(3, 0.5, features - N_LABELS)
    g = Gaussians(means=rng.normal(size=(n, 3)).astype(np.float32),
                  scales=rng.uniform(0.01, 0.1, (n, 3)).astype(np.float32),
                  rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                  opacities=rng.uniform(0.05, 0.95, n).astype(np.float32),
                  sh=rng.normal(size=(n, 1, 3)).astype(np.float32),
                  features=f if features else None)
    return g, labels


@pytest.fixture
def run_folder(tmp_path):
    g, labels = semantic_gaussians()
    write_gaussians(tmp_path / "gaussians.ply", g)
    return tmp_path, g, labels


DEFECTS = [
    {"type": "corrosion", "distance_along_axis": 1.25, "clock_hours": 3.5, "extent_along_axis": 0.4,
     "extent_around": 0.2, "confidence": 0.91, "gaussians": 120, "centroid": [0.5, 1.0, -0.25], "units": "m"},
    {"type": "pole", "distance_along_axis": 2.5, "clock_hours": 12.0, "extent_along_axis": 0.1,
     "extent_around": 0.05, "confidence": 0.75, "gaussians": 40, "centroid": [-0.3, 2.0, 0.4], "units": "m"},
]


def write_defects_json(folder, rows=DEFECTS, scale=None):
    return write_defects(folder / "defects.json", rows, {"units": "m", "scale_m_per_unit": scale})


def defect_empties():
    return sorted((ob for ob in bpy.data.objects if ob.get(dfx.DEFECT_KEY) is not None),
                  key=lambda ob: ob["cipher_defect_index"])


# ---------------------------------------------------------------------------------------------- colour modes
def test_label_mode_colours_each_gaussian_by_its_label(run_folder):
    folder, g, labels = run_folder
    ob = imp.import_gaussians(folder / "gaussians.ply", imp.ImportOptions(colour_by="LABEL")).object
    colour = attribute(ob, "colour", 4)
    expected = srgb_to_linear(LABEL_COLOURS[labels] / 255.0)  # sRGB table -> linear, as the RGB path converts
    np.testing.assert_allclose(colour[:, :3], expected, atol=1e-6)
    np.testing.assert_allclose(colour[:, 3], 1.0)
    # the base colour is kept, and is what an RGB import stores as colour
    np.testing.assert_allclose(attribute(ob, "colour_rgb", 4)[:, :3], srgb_to_linear(g.colours), atol=1e-6)
    assert ob.data.color_attributes.active_color.name == "colour"
    assert attribute(ob, "feature_16").shape == (len(labels),)


def test_rgb_mode_is_unchanged_and_has_no_extra_colour(run_folder):
    folder, g, _ = run_folder
    ob = imp.import_gaussians(folder / "gaussians.ply", imp.ImportOptions()).object
    np.testing.assert_allclose(attribute(ob, "colour", 4)[:, :3], srgb_to_linear(g.colours), atol=1e-6)
    assert "colour_rgb" not in ob.data.attributes


def test_features_mode_is_a_normalised_pca_of_the_features_after_the_labels(run_folder):
    folder, g, _ = run_folder
    ob = imp.import_gaussians(folder / "gaussians.ply", imp.ImportOptions(colour_by="FEATURES")).object
    colour = attribute(ob, "colour", 4)[:, :3]
    assert colour.min() >= 0.0 and colour.max() <= 1.0
    first = colour[:, 0]  # linear of the display value: 0 and 1 map to themselves
    assert first.min() == pytest.approx(0.0, abs=1e-6) and first.max() == pytest.approx(1.0, abs=1e-6)
    # the first channel follows the first principal component of semantic_9..16 (up to its sign)
    x = g.features[:, N_LABELS:].astype(np.float64)
    x -= x.mean(0)
    pc1 = x @ np.linalg.svd(x, full_matrices=False)[2][0]
    display = feature_colours(g.features, "FEATURES")
    assert abs(np.corrcoef(display[:, 0], pc1)[0, 1]) > 0.9999
    np.testing.assert_allclose(colour, srgb_to_linear(display), atol=1e-6)
    assert "colour_rgb" in ob.data.attributes


def test_label_mode_on_a_file_without_features_is_a_clean_config_error(tmp_path):
    g, _ = semantic_gaussians(features=0)
    write_gaussians(tmp_path / "gaussians.ply", g)
    before = scene_counts()
    with pytest.raises(ConfigError, match="9 class probabilities.*0 features"):
        imp.import_gaussians(tmp_path / "gaussians.ply", imp.ImportOptions(colour_by="LABEL"))
    assert scene_counts() == before
    with pytest.raises(ConfigError, match="colour_by"):
        imp.ImportOptions(colour_by="NOPE").validate()


def test_the_import_operator_takes_the_colour_mode(run_folder):
    folder, _, labels = run_folder
    bpy.ops.cipher.import_gaussians(filepath=str(folder / "gaussians.ply"), colour_by="LABEL")
    ob = next(ob for ob in bpy.data.objects if ob.get(imp.KIND_KEY) == "gaussians")
    np.testing.assert_allclose(attribute(ob, "colour", 4)[:, :3],
                               srgb_to_linear(LABEL_COLOURS[labels] / 255.0), atol=1e-6)


# ---------------------------------------------------------------------------------------------------- defects
def test_load_defects_makes_one_empty_per_defect_parented_to_the_gaussians(run_folder):
    folder, _, _ = run_folder
    write_defects_json(folder)
    gaussians = imp.import_gaussians(folder / "gaussians.ply", imp.ImportOptions(display="POINTS")).object
    gaussians.matrix_world = Matrix.Translation((1.0, -2.0, 3.0)) @ Matrix.Rotation(0.7, 4, "Z") @ Matrix.Scale(2.0, 4)
    bpy.context.view_layer.update()

    assert bpy.ops.cipher.load_defects(folder=str(folder)) == {"FINISHED"}
    empties = defect_empties()
    assert [ob.name for ob in empties] == ["CIPHER defect 0: corrosion", "CIPHER defect 1: pole"]
    bpy.context.view_layer.update()
    for ob, d in zip(empties, DEFECTS):
        assert ob.type == "EMPTY" and ob.empty_display_type == "SPHERE"
        assert ob.parent == gaussians
        assert [c.name for c in ob.users_collection] == [dfx.COLLECTION]
        np.testing.assert_allclose(ob.location, d["centroid"], atol=1e-6)  # the reconstruction's world
        np.testing.assert_allclose(ob.matrix_world.translation, gaussians.matrix_world @ Vector(d["centroid"]),
                                   atol=1e-5)
        assert ob.empty_display_size == pytest.approx(max(d["extent_along_axis"], d["extent_around"]) / 2)

    state = bpy.context.scene.cipher_defects
    assert [(i.name, i.distance, i.clock, i.units) for i in state.items] == [
        (d["type"], pytest.approx(d["distance_along_axis"]), pytest.approx(d["clock_hours"]), "m") for d in DEFECTS]
    assert [i.confidence for i in state.items] == [pytest.approx(d["confidence"]) for d in DEFECTS]
    assert [i.object for i in state.items] == empties
    np.testing.assert_allclose(state.items[1].centroid, DEFECTS[1]["centroid"], atol=1e-6)

    # a new alignment of the Gaussians carries the defects along
    gaussians.matrix_world = Matrix.Translation((0.0, 5.0, 0.0))
    bpy.context.view_layer.update()
    np.testing.assert_allclose(empties[0].matrix_world.translation, np.add(DEFECTS[0]["centroid"], [0, 5, 0]),
                               atol=1e-5)


def test_load_defects_again_replaces_only_its_empties_and_finds_the_parent_folder(run_folder):
    folder, _, _ = run_folder
    write_defects_json(folder, scale=0.5)
    sub = folder / "recon"
    sub.mkdir()
    other = bpy.data.objects.new("user empty", None)
    bpy.context.scene.collection.objects.link(other)
    bpy.ops.cipher.load_defects(folder=str(folder))
    bpy.ops.cipher.load_defects(folder=str(sub))  # defects.json found in the parent
    empties = defect_empties()
    assert len(empties) == len(DEFECTS) and bpy.data.objects.get("user empty") is other
    assert len(bpy.context.scene.cipher_defects.items) == len(DEFECTS)
    assert all(ob.parent is None for ob in empties)  # no Gaussians imported
    np.testing.assert_allclose(empties[1].matrix_world.translation, DEFECTS[1]["centroid"], atol=1e-6)
    assert empties[0].empty_display_size == pytest.approx(0.4 / 0.5 / 2)  # metres -> reconstruction units


def test_a_malformed_defects_json_is_one_error_and_no_scene_change(tmp_path):
    # the reader's messages: tests/core/test_defect_file.py; here the first defect is fine, the second is not
    write_defects_json(tmp_path, rows=[DEFECTS[0], {"type": "pole", "centroid": [0, 1]}])
    before = scene_counts()
    with pytest.raises(RuntimeError, match="defect 1: centroid must be 3 finite numbers"):
        bpy.ops.cipher.load_defects(folder=str(tmp_path))
    assert scene_counts() == before and not defect_empties()
    assert len(bpy.context.scene.cipher_defects.items) == 0


def test_a_missing_defects_json_is_an_error(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    before = scene_counts()
    with pytest.raises(RuntimeError, match="No defects.json"):
        bpy.ops.cipher.load_defects(folder=str(tmp_path / "a" / "b"))
    assert scene_counts() == before


def test_a_malformed_reload_keeps_the_earlier_defects(tmp_path):
    write_defects_json(tmp_path)
    bpy.ops.cipher.load_defects(folder=str(tmp_path))
    (tmp_path / "defects.json").write_text("[1, 2]")
    with pytest.raises(RuntimeError, match="defect 0 is not an object"):
        bpy.ops.cipher.load_defects(folder=str(tmp_path))
    assert len(defect_empties()) == len(DEFECTS) == len(bpy.context.scene.cipher_defects.items)


def test_frame_defect_selects_and_activates_its_empty(tmp_path):
    write_defects_json(tmp_path)
    other = bpy.data.objects.new("other", None)
    bpy.context.scene.collection.objects.link(other)
    other.select_set(True)
    bpy.ops.cipher.load_defects(folder=str(tmp_path))
    assert bpy.ops.cipher.frame_defect(index=1) == {"FINISHED"}
    empties = defect_empties()
    layer = bpy.context.view_layer
    assert layer.objects.active == empties[1]
    assert [ob.name for ob in layer.objects if ob.select_get()] == [empties[1].name]
    assert bpy.context.scene.cipher_defects.active_index == 1
    with pytest.raises(RuntimeError, match="No defect 5"):
        bpy.ops.cipher.frame_defect(index=5)


def test_the_panel_lists_the_defects(tmp_path):
    from cipher.cipher_addon.blender import ui

    assert ("Defects", ui.draw_defects) in ui.SECTIONS
    assert hasattr(bpy.types, "CIPHER_UL_defects")
    assert bpy.ops.cipher.load_defects.get_rna_type().identifier == "CIPHER_OT_load_defects"
    assert bpy.ops.cipher.frame_defect.get_rna_type().identifier == "CIPHER_OT_frame_defect"
    write_defects_json(tmp_path)
    bpy.ops.cipher.load_defects(folder=str(tmp_path))

    class Recorder:
        """A layout stand-in recording the labels and lists drawn."""

        def __init__(self, log):
            self.log = log

        def label(self, text="", **_):
            self.log.append(text)

        def template_list(self, *args, **_):
            self.log.append(("list", args[2], args[3]))

        def row(self, **_):
            return self

        column = split = row

        def prop(self, *_, **__):
            pass

        def operator(self, *_, **__):
            return type("Op", (), {})()

    log = []
    dfx.draw_defects(Recorder(log), bpy.context)
    state = bpy.context.scene.cipher_defects
    assert ("list", state, "items") in log
    rows = []
    for k, item in enumerate(state.items):
        row_log = []
        dfx.CIPHER_UL_defects.draw_item(None, bpy.context, Recorder(row_log), state, item, 0, state, "active_index",
                                        k)
        rows.append(row_log)
    assert rows[0] == ["corrosion", "1.2 m 3:30 0.91"]
    assert rows[1] == ["pole", "2.5 m 12:00 0.75"]
