"""Operators of the CIPHER add-on: each turns its properties into an options dataclass, calls one function of
the Blender layer and maps CIPHER's known failures (``CipherError``, and ``OSError`` for a file not written) to
one ``self.report``.

- ``CIPHER_OT_import_gaussians`` (``cipher.import_gaussians``, File > Import > CIPHER Gaussians (.ply));
- ``CIPHER_OT_export_gaussians`` (``cipher.export_gaussians``, File > Export > CIPHER Gaussians (.ply)): the
  active object's Gaussians as a standard 3DGS PLY;
- ``CIPHER_OT_map_culvert`` (``cipher.map_culvert``): ``mapping.job.run_map`` on the panel's input into the Map
  Folder as a background job (``jobs``; refused up front without pycolmap, which the extension bundles for some
  platforms only), with the panel's nominal size (none while its Auto is on: the unit is then the first pair's
  baseline), stretch frames, selection method and refinement steps (0 without torch); then
  imports ``map.ply`` as one Gaussian object with the cameras of its ``cameras.json``, loads its ``defects.json``
  (``defects.load_defects``: empties parented to that object) and sets Compare to the map;
- ``CIPHER_OT_open_map_report`` (``cipher.open_map_report``): opens the Map Folder's ``report.html``.
"""
from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..core.base.errors import CipherError, ConfigError, InputError
from ..core.base.optional import torch_available
from .analysis import _input, run_config
from .defects import load_defects
from .export_gaussians import REQUIRED, ExportOptions, export_gaussians
from .import_gaussians import ImportOptions, import_gaussians
from .jobs import JobOperator, ThreadJob
from .settings import abspath

_DEFAULTS = ImportOptions()
_EXPORT_DEFAULTS = ExportOptions()


class CIPHER_OT_import_gaussians(bpy.types.Operator, ImportHelper):
    """Import a 3D Gaussian splat PLY (and the cameras of a cameras.json beside it)"""
    bl_idname = "cipher.import_gaussians"
    bl_label = "Import Gaussians"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".ply"
    filter_glob: StringProperty(default="*.ply", options={"HIDDEN"})

    opacity_threshold: FloatProperty(
        name="Opacity Threshold", min=0.0, max=1.0, default=_DEFAULTS.opacity_threshold,
        description="Leave out the Gaussians whose opacity is below this")
    density: FloatProperty(
        name="Density", min=0.001, max=1.0, default=_DEFAULTS.density, subtype="FACTOR",
        description="Fraction of the Gaussians to import (a fixed random subsample)")
    display: EnumProperty(
        name="Display", default=_DEFAULTS.display,
        items=(("ELLIPSOIDS", "Ellipsoids", "One low-poly ellipsoid per Gaussian, rotated and scaled"),
               ("POINTS", "Points", "A point cloud, radius from each Gaussian's mean scale")))
    scale_factor: FloatProperty(
        name="Scale Factor", min=0.01, soft_max=5.0, default=_DEFAULTS.scale_factor,
        description="Displayed radius in standard deviations")
    import_cameras: BoolProperty(
        name="Import Cameras", default=_DEFAULTS.import_cameras,
        description="Also create the cameras of a cameras.json next to the PLY")
    keep_sh: BoolProperty(
        name="Keep File Values", default=_DEFAULTS.keep_sh,
        description="Also store the file's values exactly (the spherical-harmonic coefficients as f_dc_*, f_rest_*, "
                    "the stored opacity, scales and rotations as ply_*), so that an export writes them back bit "
                    "for bit")
    colour_by: EnumProperty(
        name="Colour By", default=_DEFAULTS.colour_by,
        items=(("RGB", "RGB", "The Gaussians' own base colour"),
               ("LABEL", "Label", "The colour of each Gaussian's most likely class (needs the 9 class "
                                  "probabilities of a semantic reconstruction)"),
               ("FEATURES", "Features", "The per-Gaussian features projected on 3 principal components "
                                        "(the base colour is kept as colour_rgb)")))

    def import_options(self) -> ImportOptions:
        return ImportOptions(opacity_threshold=self.opacity_threshold, density=self.density,
                             display=self.display, scale_factor=self.scale_factor,
                             import_cameras=self.import_cameras, keep_sh=self.keep_sh, colour_by=self.colour_by)

    def execute(self, context):
        try:
            result = import_gaussians(self.filepath, self.import_options())
        except CipherError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        cameras = f", {len(result.cameras)} cameras" if result.cameras else ""
        skipped = f" ({result.skipped:,} left out)" if result.skipped else ""
        self.report({"INFO"}, f"Imported {result.count:,} Gaussians{skipped}{cameras}")
        return {"FINISHED"}


def has_gaussians(ob) -> bool:
    """Whether ``ob`` holds Gaussians an import made (a mesh with their display attributes)."""
    return ob is not None and ob.type == "MESH" and all(name in ob.data.attributes for name in REQUIRED)


class CIPHER_OT_export_gaussians(bpy.types.Operator, ExportHelper):
    """Write the active object's Gaussians (as edited: deleted points are left out) as a standard 3D Gaussian
    splat PLY"""
    bl_idname = "cipher.export_gaussians"
    bl_label = "Export Gaussians"
    bl_options = {"REGISTER"}

    filename_ext = ".ply"
    filter_glob: StringProperty(default="*.ply", options={"HIDDEN"})

    apply_transform: BoolProperty(
        name="Apply Transform", default=_EXPORT_DEFAULTS.apply_transform,
        description="Write world positions: the object's rotation, uniform scale and location applied to the "
                    "Gaussians' positions, rotations and scales")

    @classmethod
    def poll(cls, context):
        if not has_gaussians(context.active_object):
            cls.poll_message_set("Select Gaussians a CIPHER import made")
            return False
        return True

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = bpy.path.ensure_ext(bpy.path.clean_name(context.active_object.name), self.filename_ext)
        return super().invoke(context, event)

    def execute(self, context):
        try:
            result = export_gaussians(context.active_object, self.filepath,
                                      ExportOptions(apply_transform=self.apply_transform))
        except (CipherError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for warning in result.warnings:
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, f"Exported {result.count:,} Gaussians (SH degree {result.sh_degree}) to {self.filepath}")
        return {"FINISHED"}


def map_folder(s) -> Path:
    """The Map Folder (absolute); ``ConfigError`` when it is not set."""
    path = abspath(s.map_path)
    if path is None:
        raise ConfigError("set the map folder first")
    return path


def pycolmap_available() -> bool:
    """Whether COLMAP's Python module (the map's bundle adjuster; the extension bundles it for Python 3.11 and 3.13 on
    Linux x64, Windows x64 and macOS arm64) is installed."""
    import importlib.util

    return importlib.util.find_spec("pycolmap") is not None


def map_config(s):
    """The ``MapConfig`` of the panel's settings (the Settings File's selection and reconstruction when one is
    set), checked; refinement off without torch."""
    from ..core.mapping.config import MapConfig

    run = run_config(s)
    if not torch_available():
        run.reconstruction.refine_steps = 0
    def metres(value: float) -> float:  # Blender keeps float32: 1.4 comes back as 1.39999998
        return round(value, 6)

    if s.map_shape == "circular":
        nominal = {"diameter": None if s.auto_map_diameter else metres(s.map_diameter)}
    elif s.auto_map_width or s.auto_map_height:
        nominal = {}
    else:
        nominal = {"width": metres(s.map_width), "height": metres(s.map_height)}
    cfg = MapConfig(selection=run.selection, reconstruction=run.reconstruction,
                    stretch_frames=int(s.map_stretch_frames), **nominal)
    cfg.validate()
    return cfg


class CIPHER_OT_map_culvert(JobOperator, bpy.types.Operator):
    """Map the whole culvert from the input: a chain of informative pairs joined into one map (in the Map Folder),
    imported as one Gaussian object with its cameras and defects"""
    bl_idname = "cipher.map_culvert"
    bl_label = "Map Culvert"
    bl_options = {"REGISTER", "UNDO"}

    def make_job(self, context):
        import sys

        s = context.scene.cipher
        path, out, cfg = _input(s), map_folder(s), map_config(s)
        if not pycolmap_available():
            raise ConfigError("Map Culvert refines its cameras with COLMAP's bundle adjuster (pycolmap), which the "
                              "extension bundles only for Python 3.11 and 3.13 on Linux x64, Windows x64 and macOS "
                              f"arm64: install it ({sys.executable} -m pip install pycolmap==4.2.1)")

        def work(progress):
            from ..core.mapping.job import run_map

            return run_map(path, out, cfg, overwrite=True, progress=progress)

        return ThreadJob(work, label="Map")

    def finish(self, context, result):
        s, r = context.scene.cipher, result.record
        imported = import_gaussians(result.out / "map.ply", ImportOptions())
        defects = []
        if (result.out / "defects.json").is_file():
            defects, _, _ = load_defects(result.out, context.scene)
        s.compare_target = "map"
        self.report({"INFO"}, f"Mapped {len(r['pairs'])} pairs, {len(imported.cameras)} cameras, "
                              f"{imported.count:,} Gaussians, {len(defects)} defects into {result.out}; "
                              f"unit: {r['unit']}")
        for warning in result.warnings:
            self.report({"WARNING"}, warning[0].upper() + warning[1:])
        return {"FINISHED"}


class CIPHER_OT_open_map_report(bpy.types.Operator):
    """Open the map's report (report.html: the unrolled wall and the defect table) in the web browser"""
    bl_idname = "cipher.open_map_report"
    bl_label = "Open Report"
    bl_options = {"REGISTER"}

    def execute(self, context):
        try:
            report = map_folder(context.scene.cipher) / "report.html"
            if not report.is_file():
                raise InputError(f"{report}: missing (map the culvert first)")
        except CipherError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        bpy.ops.wm.url_open(url=report.as_uri())
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(CIPHER_OT_import_gaussians.bl_idname, text="CIPHER Gaussians (.ply)")


def menu_export(self, context):
    self.layout.operator(CIPHER_OT_export_gaussians.bl_idname, text="CIPHER Gaussians (.ply)")


classes = (CIPHER_OT_import_gaussians, CIPHER_OT_export_gaussians, CIPHER_OT_map_culvert, CIPHER_OT_open_map_report)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)
    bpy.types.TOPBAR_MT_file_export.append(menu_export)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    _unregister_classes()
