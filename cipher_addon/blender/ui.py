"""The CIPHER sidebar panel (View3D > Sidebar > CIPHER).

The panel draws the sections of ``SECTIONS`` in order, each a titled box: a feature adds its section with one
``(title, draw(layout, context))`` entry here (or ``SECTIONS.append`` from its own module), no new panel.
"""
from __future__ import annotations

import bpy


def draw_gaussians(layout, context) -> None:
    layout.operator("cipher.import_gaussians", text="Import Gaussians", icon="IMPORT")


SECTIONS: list = [
    ("Gaussians", draw_gaussians),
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


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
