"""Export imported (and edited) Gaussians as a standard 3DGS PLY (``core.io.gaussians_ply.write_gaussians``).

The Gaussians are the vertices of the object's mesh as it is now (points deleted in Edit Mode are gone, moved
ones are where they were moved to), read back from the point attributes the import made (``import_gaussians``):

- positions: the vertices; with ``ExportOptions.apply_transform`` the object's transform is applied to them,
  the rotations and the scales (rotation, uniform scale and translation only: a non-uniform scale, a shear or a
  mirror has no exact 3D Gaussian equivalent here and is refused). View-dependent colour cannot follow a rotation
  yet (the SH coefficients would need rotating, band by band): a transform that rotates Gaussians with SH
  degree > 0 is refused, a translation and a uniform scale are not.
- imported with ``keep_sh`` (the file's values kept): the SH coefficients and the file's own opacity, scale and
  rotation values (``f_dc_*``, ``f_rest_*``, ``ply_*``) are written back as they are, bit for bit (scale and
  rotation from the display attributes when a transform is applied). Otherwise the opacity, scale and rotation
  come from their display attributes (float32 rounding) and the colour from the base colour (``colour_rgb``
  where a Label or Features colouring took ``colour``), SH degree 0, clipped to [0, 1]: a warning says so.
- ``feature_*`` as ``semantic_*``, and the file's other fields under their own names and dtypes
  (``cipher_ply_fields``; a float64 field comes back to float32 precision).
Attributes the import did not make (``distance`` ...) are not written.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core.base.errors import ConfigError, InputError
from ..core.io.gaussians import SH_C0, Gaussians, quaternions_from_matrices
from ..core.io.gaussians_ply import write_gaussians
from .import_gaussians import FIELDS_KEY, STORED, VALUE_KEY

REQUIRED = ("opacity", "scale", "rotation", "colour")
"""The display attributes an object must have to be exported."""


@dataclass
class ExportOptions:
    apply_transform: bool = False
    """Write positions in world space: the object's transform (rotation, uniform scale, translation) applied to
    the Gaussians' means, rotations and scales."""


@dataclass
class ExportResult:
    count: int
    """Gaussians written."""
    sh_degree: int
    """SH degree of the file written."""
    warnings: list = field(default_factory=list)
    """What the file does not hold exactly as imported."""


def export_gaussians(ob: bpy.types.Object, path: str | os.PathLike,
                     options: ExportOptions | None = None) -> ExportResult:
    """Write the Gaussians of ``ob`` (see the module docstring) to the PLY ``path``, atomically. Raises
    ``InputError`` when ``ob`` holds no imported Gaussians, ``ConfigError`` for a transform that cannot be applied,
    ``OSError`` when the file cannot be written (an existing file is then left as it was)."""
    options = options or ExportOptions()
    g, file_values, warnings = object_gaussians(ob)
    if options.apply_transform:
        bpy.context.view_layer.update()  # matrix_world after a script's changes to location, rotation, scale
        matrix = np.array(ob.matrix_world, np.float64)
        if not np.array_equal(matrix, np.eye(4)):
            g = transformed(g, matrix, ob.name)
            file_values = {name: v for name, v in file_values.items() if not name.startswith(("scale_", "rot_"))}
    write_gaussians(path, g, file_values)
    return ExportResult(len(g), g.sh_degree, warnings)


def object_gaussians(ob: bpy.types.Object) -> tuple[Gaussians, dict, list]:
    """-> (the Gaussians of ``ob``'s mesh as it is now, in its local space, {PLY property name: (N,) float32} of
    the file values it kept, warnings). ``InputError`` when it holds no imported Gaussians."""
    if ob is None or ob.type != "MESH" or ob.mode != "EDIT":
        return _mesh_gaussians(ob, None if ob is None or ob.type != "MESH" else ob.data)
    ob.update_from_editmode()
    mesh = ob.data.copy()  # Edit Mode hides the attributes' values: read a copy of the mesh as edited
    try:
        return _mesh_gaussians(ob, mesh)
    finally:
        bpy.data.meshes.remove(mesh)


def _mesh_gaussians(ob, mesh) -> tuple[Gaussians, dict, list]:
    attrs = None if mesh is None else mesh.attributes
    missing = [name for name in REQUIRED if attrs is None or name not in attrs]
    if missing:
        raise InputError(f"{ob.name if ob else 'nothing'} holds no imported Gaussians (no {' '.join(missing)} "
                         "attributes): select the object a CIPHER Gaussians import made")
    if attrs["rotation"].data_type != "QUATERNION":
        raise InputError(f"{ob.name}: its rotations are Euler angles (an import in a Blender without quaternion "
                         "attributes): import it again in Blender 4.2 or later to export it")
    n = len(mesh.vertices)
    rest = _numbered(attrs, "f_rest")
    sh_kept = all(f"f_dc_{c}" in attrs for c in range(3))
    file_values = {name: _read(attrs[name], n) for name in ([f"f_dc_{c}" for c in range(3)] + rest if sh_kept else [])}
    file_values.update({name: _read(attrs[f"ply_{name}"], n) for name in STORED if f"ply_{name}" in attrs})
    sh = np.zeros((n, len(rest) // 3 + 1, 3), np.float32)
    warnings = []
    if not sh_kept:
        colour = attrs["colour_rgb" if "colour_rgb" in attrs else "colour"]
        sh[:, 0] = (linear_to_srgb(_read(colour, n, 4)[:, :3]) - 0.5) / SH_C0
        warnings.append(f"{ob.name} was imported without Keep File Values: written from its display, the SH degree "
                        f"{ob.get('cipher_sh_degree', 0)} colours as degree 0 from the base colour (clipped to "
                        "[0, 1]), opacity, scales and rotations to float32 rounding")
    elif not all(f"ply_{name}" in attrs for name in STORED):
        warnings.append(f"{ob.name}: opacity, scales and rotations written from the display, to float32 rounding "
                        "(the file did not store them as plain float32)")
    extra = {}
    for attr_name, (ply_name, dtype) in (ob.get(FIELDS_KEY) or {}).items():
        if attr_name in attrs:
            values = _read(attrs[attr_name], n)
            extra[ply_name] = np.rint(values).astype(dtype) if np.dtype(dtype).kind in "iub" else values.astype(dtype)
    features = _numbered(attrs, "feature")
    means = np.empty(n * 3, np.float32)
    mesh.vertices.foreach_get("co", means)
    g = Gaussians(means=means.reshape(n, 3), scales=_read(attrs["scale"], n, 3),
                  rotations=_read(attrs["rotation"], n, 4), opacities=_read(attrs["opacity"], n), sh=sh,
                  features=np.stack([_read(attrs[name], n) for name in features], 1) if features else None,
                  extra=extra)
    return g, file_values, warnings


def transformed(g: Gaussians, matrix: np.ndarray, name: str = "the object") -> Gaussians:
    """``g`` moved by the (4, 4) ``matrix`` (rotation R, uniform scale s > 0, translation t): means R s x + t,
    rotations R q, scales s * scales. ``ConfigError`` for any other matrix, and for a rotation when ``g`` has
    view-dependent colour (SH degree > 0)."""
    a, t = matrix[:3, :3], matrix[:3, 3]
    s = np.cbrt(np.linalg.det(a))
    r = a / s if s > 0 else a
    if not s > 0 or not np.allclose(r.T @ r, np.eye(3), atol=1e-6):
        raise ConfigError(f"{name}'s transform has a non-uniform scale, a shear or a mirror, which Gaussians cannot "
                          "follow exactly: apply the scale (Ctrl A) or export without Apply Transform")
    rotates = not np.allclose(r, np.eye(3), atol=1e-9)
    if rotates and g.sh_degree > 0:
        raise ConfigError(f"{name} is rotated and its Gaussians have view-dependent colour (SH degree "
                          f"{g.sh_degree}), which cannot be rotated yet: clear the rotation or export without "
                          "Apply Transform")
    q = quaternions_from_matrices(r[None])[0].astype(np.float64)
    return Gaussians(means=(g.means.astype(np.float64) @ a.T + t).astype(np.float32),
                     scales=(g.scales.astype(np.float64) * s).astype(np.float32),
                     rotations=quaternion_product(q, g.rotations.astype(np.float64)).astype(np.float32),
                     opacities=g.opacities, sh=g.sh, features=g.features, extra=g.extra)


def quaternion_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(4,) ``p`` times each of the (N, 4) quaternions ``q`` (w, x, y, z): the rotation q, then p."""
    w, v = p[0], p[1:]
    out = np.empty_like(q)
    out[:, 0] = w * q[:, 0] - q[:, 1:] @ v
    out[:, 1:] = w * q[:, 1:] + q[:, :1] * v + np.cross(v, q[:, 1:])
    return out


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear values -> sRGB-encoded in [0, 1] (the inverse of ``splats.display.srgb_to_linear``), float32."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def _numbered(attrs, prefix: str) -> list:
    """The attribute names ``prefix_0``, ``prefix_1`` ... of ``attrs`` in index order."""
    found = [name for name in attrs.keys() if re.fullmatch(rf"{prefix}_\d+", name)]
    return sorted(found, key=lambda name: int(name.rsplit("_", 1)[1]))


def _read(attr, n: int, width: int = 1) -> np.ndarray:
    """A point attribute -> (n,) or (n, width) float32."""
    out = np.empty(n * width, np.float32)
    attr.data.foreach_get(VALUE_KEY[attr.data_type], out)
    return out.reshape(n, width) if width > 1 else out
