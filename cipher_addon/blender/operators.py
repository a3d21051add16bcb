"""Operators of the CIPHER add-on: each turns its properties into an options dataclass, calls one function of
the Blender layer and maps CIPHER's known failures (``CipherError``) to one ``self.report``."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..core.base.errors import CipherError
from .import_gaussians import ImportOptions, import_gaussians

_DEFAULTS = ImportOptions()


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
        name="Keep SH Coefficients", default=_DEFAULTS.keep_sh,
        description="Also store the spherical-harmonic coefficients exactly (f_dc_*, f_rest_* attributes)")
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


def menu_import(self, context):
    self.layout.operator(CIPHER_OT_import_gaussians.bl_idname, text="CIPHER Gaussians (.ply)")


classes = (CIPHER_OT_import_gaussians,)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    _unregister_classes()
