"""The Blender layer of CIPHER: imports bpy, translates between Blender and the pure core (``..core``).

Modules, registered in this order by the extension's ``register()`` (and unregistered in reverse):
- ``settings``: the settings ``CIPHER_PG_settings`` (``scene.cipher``), which the others read, and ``abspath``;
- ``generate``: ``cipher.generate_culvert`` and ``cipher.render_dataset``;
- ``analysis``: ``cipher.select_pair``, ``cipher.reconstruct`` and ``cipher.compare_ground_truth``;
- ``defects``: ``scene.cipher_defects``, ``cipher.load_defects``, ``cipher.frame_defect`` and the defect list;
- ``operators``: ``CIPHER_OT_import_gaussians`` (``cipher.import_gaussians``) and ``CIPHER_OT_export_gaussians``
  (``cipher.export_gaussians``), with their File > Import and File > Export entries, and the whole culvert's
  ``cipher.map_culvert`` and ``cipher.open_map_report``;
- ``ui``: the ``CIPHER_PT_main`` sidebar panel.
Not registered (no classes): ``import_gaussians``, the Gaussian/camera import behind the operator (and the
lookup of what an import made); ``export_gaussians``, the 3DGS PLY export of imported Gaussians;
``distance_colours``, Compare's colouring of the Gaussians by their distance to the true surface; ``jobs``, the
threaded / child-process job runner of the long operators; ``registration``.
Imports point one way: ``import_gaussians`` < ``export_gaussians``, ``distance_colours`` < ``settings`` < the
registered modules after it (``jobs`` and ``registration`` import no other module of this layer).
"""
from . import analysis, defects, generate, operators, settings, ui

modules = (settings, generate, analysis, defects, operators, ui)
