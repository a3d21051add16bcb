"""The Blender layer of CIPHER: imports bpy, translates between Blender and the pure core (``..core``).

Modules, registered in this order by the extension's ``register()`` (and unregistered in reverse):
- ``operators``: ``CIPHER_OT_import_gaussians`` (``cipher.import_gaussians``) and its File > Import entry;
- ``ui``: the ``CIPHER_PT_main`` sidebar panel.
Not registered (no classes): ``import_gaussians``, the Gaussian/camera import behind the operator.
"""
from . import operators, ui

modules = (operators, ui)
