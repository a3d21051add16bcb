"""The defects a semantic run found, in the scene and in the panel.

- ``CIPHER_PG_defects`` (``scene.cipher_defects``): the loaded list (``items``, one ``CIPHER_PG_defect`` each:
  type, distance along the axis, clock hours, confidence, extents, centroid, its empty), the list's active
  row, the folder it came from and its units.
- ``CIPHER_OT_load_defects`` (``cipher.load_defects``): reads ``defects.json`` (``semantics.defect_file``)
  from a run or reconstruction folder (``folder``, default the Reconstruct section's folder), or from that
  folder's parent, and makes one Empty per defect (display SPHERE, named ``CIPHER defect <k>: <type>``) in the
  ``CIPHER Defects`` collection at its centroid (the reconstruction's world). When the Gaussians of that
  reconstruction are imported (the object whose ``cipher_source`` is the absolute path of ``gaussians.ply``, or
  a map's ``map.ply``, in the folder or beside ``defects.json``) the empties are parented to it, the centroid
  then being their location in its space, so an alignment (Compare sets the object's ``matrix_world``) carries them along. The
  sphere's radius is ``defect_file.display_size``: half the larger extent, in reconstruction units (a metric
  extent is divided by the file's ``scale_m_per_unit``), at least ``defect_file.MIN_SIZE``. Loading again
  replaces the empties of the earlier load (tagged with the custom property ``cipher_defect``), nothing else. A
  missing or malformed file is one error report and changes nothing.
- ``CIPHER_OT_frame_defect`` (``cipher.frame_defect``): selects the empty of row ``index``, makes it active and,
  with a 3D viewport (not in background mode), frames it.
- ``CIPHER_UL_defects``: the panel's list (type, distance and units, clock hours, confidence) and
  ``draw_defects``, the ``Defects`` section of ``ui.SECTIONS``.
"""
from __future__ import annotations

import math
from pathlib import Path

import bpy
from bpy.props import (CollectionProperty, FloatProperty, FloatVectorProperty, IntProperty, PointerProperty,
                       StringProperty)

from ..core.base.errors import InputError
from ..core.semantics.defect_file import display_size, find_defects_json, read_defects
from . import import_gaussians as imp
from .registration import with_scene_property
from .settings import abspath

GAUSSIANS_PLY = ("gaussians.ply", "map.ply")
"""The Gaussians a defects.json may belong to: a reconstruction's, or a whole culvert's map (``cipher map``)."""
COLLECTION = "CIPHER Defects"
DEFECT_KEY = "cipher_defect"
"""Custom property on every empty ``load_defects`` made: the absolute path of the ``defects.json`` it came from."""


def _fmt(value: float, spec: str) -> str:
    return "?" if not math.isfinite(value) else format(value, spec)


# ------------------------------------------------------------------------------------------------ Blender
class CIPHER_PG_defect(bpy.types.PropertyGroup):
    """One defect of a loaded ``defects.json`` (``name``: its type)."""
    distance: FloatProperty(name="Distance", default=math.nan, description="Distance along the culvert axis")
    clock: FloatProperty(name="Clock", default=math.nan, description="Clock position, hours (12 = up)")
    confidence: FloatProperty(name="Confidence", default=math.nan, description="Mean probability of its class")
    extent_along: FloatProperty(name="Extent Along", default=0.0)
    extent_around: FloatProperty(name="Extent Around", default=0.0)
    gaussians: IntProperty(name="Gaussians", default=0)
    centroid: FloatVectorProperty(name="Centroid", size=3, default=(0.0, 0.0, 0.0),
                                  description="Centroid in the reconstruction's world")
    units: StringProperty(name="Units", default="")
    object: PointerProperty(name="Empty", type=bpy.types.Object)


class CIPHER_PG_defects(bpy.types.PropertyGroup):
    """The loaded defects (``scene.cipher_defects``)."""
    items: CollectionProperty(type=CIPHER_PG_defect)
    active_index: IntProperty(name="Defect", default=0, min=0)
    source: StringProperty(name="Defects File", default="", description="The defects.json last loaded")


def remove_defect_empties() -> int:
    obs = [ob for ob in bpy.data.objects if ob.get(DEFECT_KEY) is not None]
    for ob in obs:
        bpy.data.objects.remove(ob)
    return len(obs)


def load_defects(folder: Path, scene=None) -> tuple[list, bpy.types.Object | None, Path]:
    """Load the ``defects.json`` of ``folder`` (or its parent) into ``scene`` (see the module docstring) ->
    (the empties, the Gaussians object they are parented to or None, the file). ``InputError`` before anything
    changes when the file is missing or malformed."""
    from mathutils import Matrix

    scene = scene or bpy.context.scene
    folder = Path(folder).resolve()
    path = find_defects_json(folder).resolve()
    rows, meta = read_defects(path)
    parent = next((ob for where in (folder, path.parent) for name in GAUSSIANS_PLY
                   for ob in imp.imported_objects(where / name, "gaussians")), None)

    remove_defect_empties()
    collection = imp.scene_collection(COLLECTION, scene)
    state = scene.cipher_defects
    state.items.clear()
    state.active_index, state.source = 0, str(path)
    made = []
    for k, d in enumerate(rows):
        ob = bpy.data.objects.new(f"CIPHER defect {k}: {d['type']}", None)
        ob.empty_display_type = "SPHERE"
        ob.empty_display_size = display_size(d, meta)
        ob[DEFECT_KEY], ob["cipher_defect_index"] = str(path), k
        collection.objects.link(ob)
        if parent is not None:
            ob.parent = parent
            ob.matrix_parent_inverse = Matrix.Identity(4)
        ob.location = d["centroid"]
        item = state.items.add()
        item.name = d["type"]
        for key in ("distance", "clock", "confidence", "extent_along", "extent_around", "gaussians", "centroid",
                    "units"):
            setattr(item, key, d[key])
        item.object = ob
        made.append(ob)
    return made, parent, path


def _view3d_override(context) -> dict | None:
    window = context.window
    screens = [window.screen] if window is not None and window.screen is not None else []
    for screen in screens:
        for area in screen.areas:
            if area.type == "VIEW_3D":
                region = next((r for r in area.regions if r.type == "WINDOW"), None)
                if region is not None:
                    return {"window": window, "screen": screen, "area": area, "region": region}
    return None


class CIPHER_OT_load_defects(bpy.types.Operator):
    """Load the defects.json of a run or reconstruction folder: one sphere empty per defect and the panel's list"""
    bl_idname = "cipher.load_defects"
    bl_label = "Load Defects"
    bl_options = {"REGISTER", "UNDO"}

    folder: StringProperty(name="Folder", subtype="DIR_PATH", default="",
                           description="Run or reconstruction folder (empty: the Reconstruction Folder); "
                                       "defects.json is looked for there and in its parent")

    def execute(self, context):
        text = self.folder or getattr(getattr(context.scene, "cipher", None), "recon_path", "")
        folder = abspath(text)
        if folder is None:
            self.report({"ERROR"}, "Choose a run or reconstruction folder (the Reconstruction Folder is empty)")
            return {"CANCELLED"}
        try:
            made, parent, path = load_defects(folder, context.scene)
        except InputError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        on = f", parented to {parent.name}" if parent is not None else ""
        self.report({"INFO"}, f"Loaded {len(made)} defect{'' if len(made) == 1 else 's'} from {path}{on}")
        return {"FINISHED"}


class CIPHER_OT_frame_defect(bpy.types.Operator):
    """Select the defect's empty and frame it in the 3D viewport"""
    bl_idname = "cipher.frame_defect"
    bl_label = "Frame Defect"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Index", default=0, min=0, description="Row of the defect list")

    def execute(self, context):
        state = context.scene.cipher_defects
        if not 0 <= self.index < len(state.items):
            self.report({"ERROR"}, f"No defect {self.index} (the list has {len(state.items)}; load defects first)")
            return {"CANCELLED"}
        ob = state.items[self.index].object
        if ob is None or context.view_layer.objects.get(ob.name) is None:
            self.report({"ERROR"}, f"The empty of defect {self.index} is gone: load the defects again")
            return {"CANCELLED"}
        for other in context.view_layer.objects:
            if other.select_get():
                other.select_set(False)
        ob.hide_set(False)
        ob.select_set(True)
        context.view_layer.objects.active = ob
        state.active_index = self.index
        if not bpy.app.background:
            override = _view3d_override(context)
            if override is not None:
                with context.temp_override(**override):
                    bpy.ops.view3d.view_selected()
        return {"FINISHED"}


class CIPHER_UL_defects(bpy.types.UIList):
    bl_idname = "CIPHER_UL_defects"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        row = layout.row(align=True)
        split = row.split(factor=0.4, align=True)    # the type, then its numbers in one label: no cut text
        split.label(text=item.name.replace("_", " "))
        split.label(text=defect_numbers(item.distance, item.units, item.clock, item.confidence))
        op = row.operator("cipher.frame_defect", text="", icon="ZOOM_SELECTED", emboss=False)
        op.index = index


def defect_numbers(distance, units: str, clock, confidence) -> str:
    """A defect's distance (with its units: m, or bl for baselines), clock position (H:MM) and confidence as one
    short label, e.g. '1.2 m 3:30 0.91'."""
    unit = {"baseline": " bl"}.get(units, f" {units}" if units else "")
    if not math.isfinite(clock):
        position = "?"
    else:
        minutes = round(clock * 60) % 720
        position = f"{minutes // 60 or 12}:{minutes % 60:02d}"
    return f"{_fmt(distance, '.1f')}{unit} {position} {_fmt(confidence, '.2f')}"


def draw_defects(layout, context) -> None:
    s = getattr(context.scene, "cipher", None)
    state = getattr(context.scene, "cipher_defects", None)
    if s is not None:
        layout.prop(s, "recon_path", text="")
    layout.operator("cipher.load_defects", icon="VIEWZOOM")
    if state is None or not len(state.items):
        return
    layout.label(text="Type, distance, clock, confidence")  # each row gives its units and hours
    layout.template_list("CIPHER_UL_defects", "", state, "items", state, "active_index", rows=4)


classes = (CIPHER_PG_defect, CIPHER_PG_defects, CIPHER_OT_load_defects, CIPHER_OT_frame_defect, CIPHER_UL_defects)
register, unregister = with_scene_property(classes, "cipher_defects", CIPHER_PG_defects)
