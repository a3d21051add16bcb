"""The sidebar panel's text at the sidebar's default width, and the seeded generator parameters' Auto toggles.

A headless Blender has no window to draw a panel into (a UILayout cannot be made from Python), so the sections'
draw functions draw into a recorder of the labels, properties and operators they ask for; text widths are
measured with Blender's own font module (blf), as the panel draws them."""
import json

import blf
import bpy
import numpy as np
import pytest

from cipher.cipher_addon.blender import analysis, distance_colours, ui
from cipher.cipher_addon.blender import generate as gen
from cipher.cipher_addon.core.semantics.defect_file import write_defects

ICON = 20
"""Pixels an icon takes before a label's text."""


class Recorder:
    """Records the labels (text, icon), properties (data, name, text) and operators a draw function asks for."""

    def __init__(self, log):
        self.log = log

    def label(self, text="", icon="NONE", **_):
        self.log.append(("label", text, icon))

    def prop(self, data, name, text=None, **kwargs):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name, text))

    def operator(self, idname, text=None, **_):
        getattr(bpy.ops.cipher, idname.split(".")[1]).get_rna_type()
        self.log.append(("operator", idname, text))
        return type("Properties", (), {})()

    def __getattr__(self, name):  # layouts (row, column, split, box), templates
        def call(*args, **kwargs):
            return Recorder(self.log)
        return call


def text_width(text: str) -> float:
    blf.size(0, 11)
    return blf.dimensions(0, text)[0]


def drawn():
    log = []
    for _, draw in ui.SECTIONS:
        draw(Recorder(log), bpy.context)
    return log


def load_defects(folder):
    """A reconstruction's defects.json with one defect in baseline units, loaded into the panel's list."""
    row = {"type": "longitudinal_crack", "distance_along_axis": 1.25, "clock_hours": 3.5, "extent_along_axis": 0.4,
           "extent_around": 0.2, "confidence": 0.91, "gaussians": 120, "centroid": [0.5, 1.0, -0.25],
           "units": "baseline"}
    write_defects(folder / "defects.json", [row], {"units": "baseline", "scale_m_per_unit": None})
    assert bpy.ops.cipher.load_defects(folder=str(folder)) == {"FINISHED"}


def test_every_label_fits_the_sidebars_default_width(tmp_path):
    s = bpy.context.scene.cipher
    s.selection_info = "cipher, score 0.912, 1,234 inliers over 48 frames, baseline 0.41 m, parallax 7.2 degrees"
    s.metrics_json = json.dumps({"psnr": 21.5, "fscore": 0.8, "lpips": None, "frames": [0, 16]})
    analysis.load_frame_image("A", 3, np.zeros((36, 64, 3), np.uint8))
    distance_colours.distance_material()
    load_defects(tmp_path)
    labels = []
    for shape in ("circular", "box"):
        for config_path in ("", str(tmp_path / "config.json")):
            s.shape, s.config_path = shape, config_path
            labels += [(text, icon) for kind, text, icon in drawn() if kind == "label"]
    assert any(text.startswith("Pair 0, 0: cipher") for text, _ in labels)  # the long selection, wrapped
    too_wide = {text for text, icon in labels
                if text_width(text) + (ICON if icon != "NONE" else 0) > ui.LABEL_WIDTH}
    assert any(text.startswith("Type, distance") for text, _ in labels)  # the defect list's header
    assert ("A (3)", "NONE") in labels                                   # a frame's name, in half the width
    assert not too_wide


def test_long_text_is_wrapped_at_spaces_into_lines_that_fit():
    text = "No refinement: Blender's Python has no torch, so the two frames' Gaussians are kept as placed"
    lines = ui.text_lines(text, 120)
    assert len(lines) > 2 and " ".join(lines) == text
    assert all(text_width(line) <= 120 for line in lines)
    assert ui.text_lines("Supercalifragilisticexpialidocious word", 40)[0] == "Supercalifragilisticexpialidocious"
    assert ui.text_lines("", 100) == []


@pytest.mark.parametrize("name, kind", [("diameter", float), ("corrosion_patches", int), ("poles", int)])
def test_a_seeded_parameter_reads_auto_and_its_value_only_when_auto_is_off(name, kind):
    s = bpy.context.scene.cipher
    assert getattr(s, f"auto_{name}")                                    # Auto by default: drawn from the seed
    config = gen.scene_config(s)
    section = {"diameter": config.culvert, "corrosion_patches": config.defects, "poles": config.defects}[name]
    assert getattr(section, name) is None
    log = drawn()
    assert ("prop", f"auto_{name}", None) in log and ("prop", name, None) not in log
    assert ("label", s.bl_rna.properties[name].name, "NONE") in log    # the name, no 0 m or -1
    setattr(s, f"auto_{name}", False)
    setattr(s, name, kind(2))
    config = gen.scene_config(s)
    section = {"diameter": config.culvert, "corrosion_patches": config.defects, "poles": config.defects}[name]
    assert getattr(section, name) == kind(2)
    assert ("prop", name, None) in drawn()


def test_a_value_set_by_a_script_turns_its_auto_off():
    s = bpy.context.scene.cipher
    s.diameter, s.poles = 1.5, 0                                         # as a script sets a culvert's size
    assert not s.auto_diameter and not s.auto_poles and s.auto_corrosion_patches
    config = gen.scene_config(s)
    assert (config.culvert.diameter, config.defects.poles, config.defects.corrosion_patches) == (1.5, 0, None)


def test_a_box_culverts_sizes_have_their_own_auto():
    s = bpy.context.scene.cipher
    s.shape, s.auto_width, s.width = "box", False, 2.5
    config = gen.scene_config(s)
    assert (config.culvert.diameter, config.culvert.width, config.culvert.height) == (None, 2.5, None)
    log = drawn()
    assert ("prop", "width", None) in log and ("label", "Height", "NONE") in log


def test_the_gaussians_section_offers_import_and_export():
    log = drawn()
    assert ("operator", "cipher.import_gaussians", "Import Gaussians") in log
    assert ("operator", "cipher.export_gaussians", "Export Gaussians") in log


def test_compare_rows_and_defect_rows_fit_their_share_of_the_width():
    """A metric row is a name and a value side by side, a defect row its type beside its numbers (0.4 : 0.6):
    each fits its share of the labels' width, for every main metric and for the longest defect type."""
    from cipher.cipher_addon.blender.defects import defect_numbers
    from cipher.cipher_addon.core.evaluation.summary import MAIN_LABELS, MAIN_METRICS
    from cipher.cipher_addon.core.base.labels import DEFECT_CLASSES

    s = bpy.context.scene.cipher
    metrics = {k: 0.123456 for k in MAIN_METRICS} | {"depth_verified_fraction_all": 0.5, "count_pred": 75515}
    s.metrics_json = json.dumps(metrics)
    labels = [text for kind, text, _ in drawn() if kind == "label"]
    assert all(MAIN_LABELS[k] in labels for k in MAIN_METRICS) and "depth_verified_fraction_all" not in labels
    assert any(text.startswith("2 more") for text in labels)
    assert max(text_width(MAIN_LABELS[k]) for k in MAIN_METRICS) <= ui.LABEL_WIDTH / 2
    longest = max(DEFECT_CLASSES, key=lambda name: text_width(name.replace("_", " ")))
    assert text_width(longest.replace("_", " ")) <= 0.4 * ui.LABEL_WIDTH
    assert defect_numbers(123.45, "baseline", 11.5, 0.99) == "123.5 bl 11:30 0.99"
    assert defect_numbers(1.0, "m", 11.999, float("nan")) == "1.0 m 12:00 ?"
    assert text_width(defect_numbers(123.45, "baseline", 11.5, 0.99)) <= 0.6 * ui.LABEL_WIDTH
