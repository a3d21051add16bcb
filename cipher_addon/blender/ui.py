"""The CIPHER sidebar panel (View3D > Sidebar > CIPHER).

The panel draws the sections of ``SECTIONS`` in order, each a titled box: a feature adds its section with one
``(title, draw(layout, context))`` entry here (or ``SECTIONS.append`` from its own module), no new panel.
Sections: Generate (the generator's parameters, Generate Culvert, Render Dataset), Select (input, Select Pair,
the pair), Reconstruct (folder, refinement, Reconstruct), Whole culvert (map folder, nominal size, stretch frames,
Map Culvert, Open Report; the Select section's input), Compare (pair or map, ground truth, Compare, metrics and
the colour legend), Gaussians (import), Defects (``defects.draw_defects``: load a run's defects.json, the list,
frame one).
"""
from __future__ import annotations

import bpy

LABEL_WIDTH = 180
"""Pixels (at UI scale 1, Blender's 11 px UI font) of text a section's label shows uncut at the sidebar's default
width; Blender cuts a longer label in its middle ("No torch in Blen...on: no refinement" in Blender 4.3)."""


def _settings(context):
    return getattr(context.scene, "cipher", None)


def text_lines(text: str, width: float = LABEL_WIDTH) -> list[str]:
    """``text`` broken at spaces into lines of at most ``width`` px in Blender's UI font (a longer word stays
    whole on its own line)."""
    import blf

    blf.size(0, 11)
    lines: list[str] = []
    for word in text.split():
        if lines and blf.dimensions(0, f"{lines[-1]} {word}")[0] <= width:
            lines[-1] = f"{lines[-1]} {word}"
        else:
            lines.append(word)
    return lines


def wrapped_label(layout, text: str, icon: str = "NONE") -> None:
    """``text`` as labels of lines that fit ``LABEL_WIDTH`` (the icon before the first, the others indented)."""
    col = layout.column(align=True)
    for k, line in enumerate(text_lines(text, LABEL_WIDTH - (20 if icon != "NONE" else 0))):
        col.label(text=line, icon=icon if k == 0 else ("BLANK1" if icon != "NONE" else "NONE"))


def _seeded(layout, s, name: str) -> None:
    """A parameter the seed can draw: its value, or its name alone while its Auto toggle is on."""
    split = layout.split(factor=0.75, align=True)
    if getattr(s, f"auto_{name}"):
        split.label(text=s.bl_rna.properties[name].name)
    else:
        split.prop(s, name)
    split.prop(s, f"auto_{name}", toggle=True)


def draw_generate(layout, context) -> None:
    s = _settings(context)
    col = layout.column(align=True)
    col.prop(s, "shape", text="")
    for name in ("diameter",) if s.shape == "circular" else ("width", "height"):
        _seeded(col, s, name)
    col.prop(s, "length")
    col = layout.column(align=True)
    _seeded(col, s, "corrosion_patches")
    _seeded(col, s, "poles")
    col = layout.column(align=True)
    col.prop(s, "lamp_power")
    col.prop(s, "uneven")
    col.prop(s, "extra_lights")
    col = layout.column(align=True)
    col.prop(s, "trajectory", text="")
    col.prop(s, "frames")
    col.prop(s, "fps")
    row = col.row(align=True)
    row.prop(s, "resolution_x", text="X")
    row.prop(s, "resolution_y", text="Y")
    col.prop(s, "seed")
    col = layout.column(align=True)
    col.prop(s, "engine", text="")
    col.prop(s, "degrade", text="")
    layout.operator("cipher.generate_culvert", icon="MESH_CYLINDER")
    col = layout.column(align=True)
    col.prop(s, "dataset_path", text="")
    col.prop(s, "overwrite")
    col.operator("cipher.render_dataset", icon="RENDER_ANIMATION")


def draw_select(layout, context) -> None:
    from .analysis import frame_images

    s = _settings(context)
    layout.prop(s, "input_path", text="")
    layout.prop(s, "config_path", text="Settings")
    row = layout.row()
    row.enabled = not s.config_path
    row.prop(s, "selection_method", text="")
    layout.operator("cipher.select_pair", icon="IMAGE_REFERENCE")
    row = layout.row(align=True)
    row.prop(s, "frame_a", text="A")
    row.prop(s, "frame_b", text="B")
    if s.selection_info:
        wrapped_label(layout, f"Pair {s.frame_a}, {s.frame_b}: {s.selection_info}")
    images = frame_images()
    if images:
        row = layout.row()
        for slot in ("A", "B"):
            image = images.get(slot)
            if image is None:
                continue
            col = row.column()
            if image.preview is not None:
                col.template_icon(icon_value=image.preview.icon_id, scale=4.0)
            col.label(text=image.name.removeprefix("CIPHER frame "))  # "A (12)": half the width


def draw_reconstruct(layout, context) -> None:
    from ..core.base.optional import torch_available

    s = _settings(context)
    layout.prop(s, "recon_path", text="")
    row = layout.row()
    row.enabled = torch_available() and not s.config_path
    row.prop(s, "refine_steps")
    if not torch_available():
        wrapped_label(layout, "No refinement: Blender's Python has no torch", icon="INFO")
    elif s.config_path:
        wrapped_label(layout, "Settings from the settings file", icon="INFO")
    layout.operator("cipher.reconstruct", icon="POINTCLOUD_DATA")


def draw_map(layout, context) -> None:
    s = _settings(context)
    wrapped_label(layout, "Input: the Select section's", icon="INFO")
    layout.prop(s, "map_path", text="")
    col = layout.column(align=True)
    col.prop(s, "map_shape", text="")
    for name in ("map_diameter",) if s.map_shape == "circular" else ("map_width", "map_height"):
        _seeded(col, s, name)
    layout.prop(s, "map_stretch_frames")
    layout.operator("cipher.map_culvert", icon="CURVE_PATH")
    layout.operator("cipher.open_map_report", icon="URL")


def draw_compare(layout, context) -> None:
    from ..core.evaluation.summary import main_rows, metric_rows
    from .analysis import metrics
    from .distance_colours import distance_ramp

    s = _settings(context)
    layout.prop(s, "compare_target", expand=True)
    layout.prop(s, "compare_path", text="")
    layout.operator("cipher.compare_ground_truth", icon="DRIVER_DISTANCE")
    found = metrics(context.scene)
    if found:
        col = layout.column(align=True)
        rows = main_rows(found)
        for name, value in rows:
            row = col.row()
            row.label(text=name)
            row.label(text=value)
        more = len(metric_rows(found)) - len(rows)
        if more:
            wrapped_label(layout, f"{more} more in the comparison's metrics (scene.cipher.metrics_json)")
    ramp = distance_ramp()
    if ramp is not None:
        layout.label(text="Distance to the true surface")
        layout.template_color_ramp(ramp, "color_ramp", expand=False)
        row = layout.row()
        row.label(text="0 cm")
        row.label(text=f"{s.distance_max * 100:.3g} cm and more")
        layout.prop(s, "distance_max")


def draw_gaussians(layout, context) -> None:
    layout.operator("cipher.import_gaussians", text="Import Gaussians", icon="IMPORT")
    layout.operator("cipher.export_gaussians", text="Export Gaussians", icon="EXPORT")


def draw_defects(layout, context) -> None:
    from .defects import draw_defects as draw

    draw(layout, context)


SECTIONS: list = [
    ("Generate", draw_generate),
    ("Select", draw_select),
    ("Reconstruct", draw_reconstruct),
    ("Whole culvert", draw_map),
    ("Compare", draw_compare),
    ("Gaussians", draw_gaussians),
    ("Defects", draw_defects),
]
"""(title, draw function) in display order."""


class CIPHER_PT_main(bpy.types.Panel):
    bl_idname = "CIPHER_PT_main"
    bl_label = "CIPHER"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "CIPHER"

    def draw(self, context):
        for title, draw in SECTIONS:
            box = self.layout.box()
            box.label(text=title)
            draw(box.column(align=True), context)


classes = (CIPHER_PT_main,)

register, unregister = bpy.utils.register_classes_factory(classes)
