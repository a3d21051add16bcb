"""CIPHER Blender extension.

Nothing heavy happens at import: pytest and the ``cipher`` package import this file without Blender. The
Blender layer (``cipher_addon.blender``, which imports bpy) is imported inside ``register()``.
"""


def _modules():
    from .cipher_addon import blender

    return blender.modules


def register():
    for module in _modules():
        module.register()


def unregister():
    for module in reversed(_modules()):
        module.unregister()
