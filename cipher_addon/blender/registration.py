"""Registering a module's classes together with a property on the Scene (the settings a module keeps)."""
from __future__ import annotations

import bpy


def with_scene_property(classes: tuple, name: str, group) -> tuple:
    """-> (register, unregister) for ``classes`` plus ``bpy.types.Scene.<name>``, a pointer to ``group``."""
    register_classes, unregister_classes = bpy.utils.register_classes_factory(classes)

    def register():
        register_classes()
        setattr(bpy.types.Scene, name, bpy.props.PointerProperty(type=group))

    def unregister():
        delattr(bpy.types.Scene, name)
        unregister_classes()

    return register, unregister
