"""Import a 3D Gaussian splat PLY (and the cameras beside it) into Blender.

One mesh object holds the Gaussians as vertices (a vertex-only mesh is filled from numpy in bulk and works from
Blender 4.2 on; a point-cloud datablock cannot be resized from Python), with these point attributes (computed by
the core: ``splats.display.point_attributes``, the Label and Features colours by ``semantics.colours``):

- ``colour`` FLOAT_COLOR: the 3DGS base colour ``clip(0.5 + SH_C0 * f_dc, 0, 1)`` is a display (sRGB-encoded)
  value, since 3DGS is trained against sRGB images and draws its colours straight to the screen; it is stored
  converted to linear (Blender colour attributes are scene-linear), alpha 1. With the view transform
  *Standard* a render then shows the splat's own colour; AgX/Filmic tone-map it as any emitter.
  ``ImportOptions.colour_by`` picks what ``colour`` shows: ``RGB`` (that base colour), ``LABEL`` (the colour
  of each Gaussian's most likely class, ``semantics.colours.LABEL_COLOURS``, from the argmax of its first 9
  features, the class probabilities in ``base.labels.CLASS_NAMES`` order) or ``FEATURES`` (the features after
  those 9, or all of them when there are fewer than 10, projected on their first 3 principal components, each
  channel min-max normalised to [0, 1] over the imported Gaussians). Both are display colours, converted to linear
  as the base colour is; the base colour is then kept as ``colour_rgb`` (FLOAT_COLOR, linear).
- ``opacity`` FLOAT in [0, 1] (the sigmoid of the file's logit). Not wired to alpha: a million overlapping
  ellipsoids drawn with alpha blending cost EEVEE sorting and Cycles transparent bounces, and a splat's opacity
  is the peak of a Gaussian, not the alpha of a surface at 2 std devs. Use the import's opacity threshold, or
  wire the attribute into a material.
- ``scale`` FLOAT_VECTOR: standard deviations along the local axes, metres (linear, not log).
- ``rotation`` QUATERNION (w, x, y, z), local to world; Blender versions without quaternion attributes get a
  FLOAT_VECTOR XYZ Euler angle (radians) instead.
- ``feature_0..F-1`` FLOAT (per-Gaussian features, the file's ``semantic_*``) and every other field of the file
  as FLOAT with its PLY name (``ply_<name>`` where the name is taken: ``colour``, ``position``, ...).
- The higher SH coefficients (``f_rest_*``) are not kept: Blender's materials have no view-dependent colour,
  and at degree 3 they are 45 floats a Gaussian (180 MB for a million). The file stays the source.
- With ``ImportOptions.keep_sh`` the file's own values are kept exactly: the SH coefficients as ``f_dc_*`` and
  ``f_rest_*`` (named and ordered as in the PLY), and the file's stored ``opacity``, ``scale_i`` and ``rot_i``
  (logit, log scales, unnormalised quaternion; float32 files only, not a compressed PLY) as ``ply_opacity``,
  ``ply_scale_0..2`` and ``ply_rot_0..3``, so that ``export_gaussians`` writes every kept Gaussian back bit for bit.
  The object's custom property ``cipher_ply_fields`` maps the attributes of the file's other fields to their PLY
  names and numpy dtypes ({attribute: [name, dtype]}), for the export.

A Geometry Nodes modifier (node group ``CIPHER Gaussians``, one for every import, reused while its version tag
matches) displays them: ELLIPSOIDS instances a 20-face ico sphere on each point, rotated by ``rotation`` and scaled
by ``scale * scale_factor``; POINTS converts the points to point clouds with radius ``mean(scale) *
scale_factor``. Both inputs stay on the modifier (``Points``, ``Scale Factor``) to change later.

Colour in every shading: Workbench (Solid shading, and its colour type *Material* is the default) draws one
colour per material, its Viewport Display colour (``diffuse_color``); it cannot read a per-instance or per-point
attribute (its *Attribute* colour reads a mesh's own colour attribute only; measured in Blender 4.5 and 5.0). So
the import quantises the shown colours to a palette of at most ``PALETTE_SIZE`` (``splats.display.colour_palette``: k-means in
Oklab over a histogram of the colours; on the real donut splat a mean Oklab error of 0.031, about three
just-noticeable differences, against 0.074 for the 64 colours of a 4x4x4 sRGB grid) and makes one material per
entry (``palette_materials``, tagged with the PLY's path: a re-import recolours them, another file gets its own).
Each Gaussian's entry is the hidden INT attribute ``.cipher_palette``; the modifier's closed panel *Solid Colours*
holds the materials; ellipsoids pick the ico sphere of their entry's material (Pick Instance), points make one
point cloud per entry. Every palette material's node tree emits the exact ``colour`` (an Attribute node, the
instancer's for ellipsoids plus the geometry's for points: the other reads 0) as radiance, so EEVEE (Material
Preview, Rendered) and Cycles show each Gaussian's own colour; Solid shows its entry's (lit by Solid's studio
light, as any material). The views' shading is left as the user set it (earlier imports switched Solid views to
Material Preview, the only place the colours showed then). The mesh's active colour attribute is ``colour``.

The Gaussians become the active object, selected with the cameras, everything else deselected, as Blender's own
importers leave it.

Cameras: a ``cameras.json`` beside the PLY (nerfstudio ``transforms.json`` layout: top-level ``fl_x fl_y cx cy
w h``, ``frames`` with ``file_path`` and a camera-to-world ``transform_matrix`` in Blender/OpenGL axes,
per-frame intrinsics overriding) gives one camera object per frame with ``matrix_world = transform_matrix`` and
lens, sensor and shift from ``conventions.blender_camera_from_intrinsics``; the scene's resolution and pixel
aspect are set from the first frame.

Everything made is tagged with the custom property ``cipher_source`` (the PLY's absolute path); importing the
same file again removes what the earlier import made first. The file (and ``cameras.json``) is read and checked
before the scene is touched: a known failure raises ``InputError`` / ``ConfigError`` and changes nothing.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

from ..core.base.conventions import blender_camera_from_intrinsics
from ..core.base.errors import ConfigError
from ..core.io import ply
from ..core.io.cameras import CameraFrame, read_cameras
from ..core.io.gaussians_ply import read_gaussians
from ..core.splats.display import PALETTE_SIZE, colour_palette, point_attributes, select_gaussians

COLLECTION = "CIPHER Gaussians"
SOURCE_KEY = "cipher_source"
"""Custom property on every object an import makes: the absolute path of the PLY it came from."""
KIND_KEY = "cipher_kind"
FIELDS_KEY = "cipher_ply_fields"
"""Custom property of an imported Gaussians object: {attribute name: [PLY property name, numpy dtype]} of the
file's fields other than the standard 3DGS ones (``extra``)."""
CAMERAS_JSON = "cameras.json"
DISPLAYS = ("ELLIPSOIDS", "POINTS")
COLOUR_MODES = ("RGB", "LABEL", "FEATURES")

NODE_GROUP = "CIPHER Gaussians"
NODE_GROUP_VERSION = 2
"""Bump when the node group or its materials change: older groups in a file are then left alone, not reused."""
TAG_KEY = "cipher_tag"
INPUT_POINTS = "Points"
INPUT_SCALE = "Scale Factor"
PALETTE_PANEL = "Solid Colours"
PALETTE_ATTRIBUTE = ".cipher_palette"
"""INT point attribute: each Gaussian's palette entry (hidden: a display detail, not the file's data)."""
PALETTE_KEY = "cipher_palette_entry"
"""Custom property of a palette material: its entry."""


# ------------------------------------------------------------------------------------------------- options
@dataclass
class ImportOptions:
    opacity_threshold: float = 0.0
    """Gaussians with an opacity below this are not imported, [0, 1]."""
    density: float = 1.0
    """Fraction of the (remaining) Gaussians kept, (0, 1]: a seeded, deterministic random subsample."""
    display: str = "ELLIPSOIDS"
    """ELLIPSOIDS (an ico sphere instanced per Gaussian) or POINTS (a point cloud)."""
    scale_factor: float = 2.0
    """Displayed radius in standard deviations (ellipsoid semi-axes, or the point radius over the mean)."""
    import_cameras: bool = True
    """Also create the cameras of a ``cameras.json`` beside the PLY."""
    keep_sh: bool = False
    """Also keep the file's values exactly: the spherical-harmonic coefficients (FLOAT attributes ``f_dc_*`` and
    ``f_rest_*``, named and ordered as in the PLY, channel-major) and the stored opacity, scales and rotation
    (``ply_*``), for scripts and for an export that writes the Gaussians back bit for bit (Blender's materials show
    only the base colour)."""
    colour_by: str = "RGB"
    """What the ``colour`` attribute shows: RGB (the base colour), LABEL (the most likely class's colour, needs
    at least 9 features) or FEATURES (a PCA of the features); see the module docstring."""

    def validate(self) -> None:
        if not 0.0 <= self.opacity_threshold <= 1.0:
            raise ConfigError(f"opacity_threshold must be in [0, 1], got {self.opacity_threshold}")
        if not 0.0 < self.density <= 1.0:
            raise ConfigError(f"density must be in (0, 1], got {self.density}")
        if self.display not in DISPLAYS:
            raise ConfigError(f"display must be one of {', '.join(DISPLAYS)}, got {self.display!r}")
        if not self.scale_factor > 0.0:
            raise ConfigError(f"scale_factor must be > 0, got {self.scale_factor}")
        if self.colour_by not in COLOUR_MODES:
            raise ConfigError(f"colour_by must be one of {', '.join(COLOUR_MODES)}, got {self.colour_by!r}")


@dataclass
class ImportResult:
    object: bpy.types.Object
    """The mesh object holding the Gaussians."""
    cameras: list = field(default_factory=list)
    """The camera objects made from ``cameras.json`` (in frame order)."""
    count: int = 0
    """Gaussians imported."""
    skipped: int = 0
    """Gaussians of the file left out (opacity threshold, density)."""


# ------------------------------------------------------------------------------------------------- import
VALUE_KEY = {"FLOAT": "value", "FLOAT_VECTOR": "vector", "FLOAT_COLOR": "color", "QUATERNION": "value", "INT": "value"}


def supports_quaternion_attributes() -> bool:
    """Whether this Blender has QUATERNION attributes (4.2 LTS and later do)."""
    return "QUATERNION" in bpy.types.Attribute.bl_rna.properties["data_type"].enum_items.keys()


def import_gaussians(path: str | os.PathLike, options: ImportOptions | None = None,
                     collection: bpy.types.Collection | None = None) -> ImportResult:
    """Import the Gaussian splat PLY at ``path`` (and its ``cameras.json``) into the current scene; see the
    module docstring. ``collection`` defaults to ``CIPHER Gaussians`` (made and linked to the scene if
    missing). Raises ``InputError`` (missing or malformed file) or ``ConfigError`` (bad options) before
    anything in the scene changes."""
    options = options or ImportOptions()
    options.validate()
    path = Path(bpy.path.abspath(str(path))).resolve()
    g = read_gaussians(path)
    cameras_json = path.parent / CAMERAS_JSON
    frames = read_cameras(cameras_json) if options.import_cameras and cameras_json.is_file() else []
    index = select_gaussians(g.opacities, options.opacity_threshold, options.density)
    shown = None
    if options.colour_by != "RGB":
        from ..core.semantics.colours import feature_colours  # imports OpenCV: not at registration

        shown = feature_colours(None if g.features is None else g.features[index], options.colour_by)
    attrs = point_attributes(g, index, supports_quaternion_attributes(), options.keep_sh, shown)
    fields = dict(zip((name for name, _, _ in attrs[len(attrs) - len(g.extra):]),  # the extras come last
                      ([name, np.asarray(v).dtype.str] for name, v in g.extra.items())))
    if options.keep_sh:
        attrs += _stored_values(path, index)
    palette, entries = colour_palette(g.colours[index] if shown is None else shown)
    attrs.append((PALETTE_ATTRIBUTE, "INT", entries))

    source = str(path)
    remove_imported(source)
    collection = collection or scene_collection(COLLECTION, bpy.context.scene)

    mesh = bpy.data.meshes.new(path.stem)
    mesh.vertices.add(len(index))
    mesh.vertices.foreach_set("co", np.ascontiguousarray(g.means[index], np.float32).ravel())
    for name, kind, values in attrs:
        attr = mesh.attributes.new(name, kind, "POINT")
        attr.data.foreach_set(VALUE_KEY[kind], values.ravel())
    mesh.color_attributes.active_color = mesh.color_attributes["colour"]
    mesh.update()
    ob = bpy.data.objects.new(path.stem, mesh)
    ob[SOURCE_KEY], ob[KIND_KEY] = source, "gaussians"
    ob["cipher_sh_degree"] = g.sh_degree
    ob[FIELDS_KEY] = fields
    collection.objects.link(ob)
    modifier = ob.modifiers.new(NODE_GROUP, "NODES")
    group = display_node_group()
    modifier.node_group = group
    modifier[group.interface.items_tree[INPUT_POINTS].identifier] = options.display == "POINTS"
    modifier[group.interface.items_tree[INPUT_SCALE].identifier] = float(options.scale_factor)
    for k, mat in enumerate(palette_materials(source, palette)):
        modifier[group.interface.items_tree[palette_input(k)].identifier] = mat

    made = [_camera(frame, source, collection) for frame in frames]
    if made:
        _render_settings(bpy.context.scene, frames[0])
        if bpy.context.scene.camera is None:
            bpy.context.scene.camera = made[0]
    _select([ob, *made])
    return ImportResult(ob, made, len(index), len(g) - len(index))


STORED = ("opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")
"""The file properties kept as ``ply_<name>`` with ``keep_sh``: stored converted (logit, log, unnormalised) in
the file, so their display attributes cannot give them back exactly."""


def _stored_values(path: Path, index: np.ndarray) -> list:
    """[(``ply_<name>``, FLOAT, (M,) float32)] of the file's own ``STORED`` values of the Gaussians ``index``, when
    the file holds them all as float32; else none."""
    data, _ = ply.read_vertices(path)
    names = data.dtype.names or ()
    if not all(name in names and data.dtype[name] == np.float32 for name in STORED):
        return []
    return [(f"ply_{name}", "FLOAT", np.ascontiguousarray(data[name][index])) for name in STORED]


def _select(obs: list) -> None:
    """Make ``obs`` the selection of the view layer and the first of them its active object."""
    for other in bpy.data.objects:  # not view_layer.objects: it is stale (and crashes) after a re-import's removal
        if other.select_get():
            other.select_set(False)
    for ob in obs:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = obs[0]


def remove_imported(source: str) -> int:
    """Remove the objects an earlier import of ``source`` made (and their data when nothing else uses it);
    returns how many objects went."""
    obs = [ob for ob in bpy.data.objects if ob.get(SOURCE_KEY) == source]
    for ob in obs:
        data = ob.data
        bpy.data.objects.remove(ob)
        if data is not None and data.users == 0:
            (bpy.data.meshes if isinstance(data, bpy.types.Mesh) else bpy.data.cameras).remove(data)
    return len(obs)


def imported_objects(ply: str | os.PathLike, kind: str) -> list[bpy.types.Object]:
    """The objects of ``kind`` ('gaussians' or 'camera') that an import of the PLY at ``ply`` made."""
    source = str(Path(ply).resolve())
    return [ob for ob in bpy.data.objects if ob.get(SOURCE_KEY) == source and ob.get(KIND_KEY) == kind]


def scene_collection(name: str, scene: bpy.types.Scene) -> bpy.types.Collection:
    """The collection ``name`` (made when missing), linked to ``scene``'s top collection unless it is in the
    scene already."""
    collection = bpy.data.collections.get(name) or bpy.data.collections.new(name)
    if collection not in scene.collection.children_recursive:
        scene.collection.children.link(collection)
    return collection


def camera_object(name: str, frame: CameraFrame, collection: bpy.types.Collection) -> bpy.types.Object:
    """A camera object ``name`` in ``collection``: ``matrix_world`` the frame's c2w (Blender/OpenGL axes), lens,
    sensor and shift from its intrinsics (``conventions.blender_camera_from_intrinsics``)."""
    from mathutils import Matrix

    settings = blender_camera_from_intrinsics(frame.fl_x, frame.fl_y, frame.cx, frame.cy, frame.w, frame.h)
    data = bpy.data.cameras.new(name)
    for key in ("lens", "sensor_width", "sensor_fit", "shift_x", "shift_y"):
        setattr(data, key, settings[key])
    ob = bpy.data.objects.new(name, data)
    ob.matrix_world = Matrix(frame.c2w.tolist())
    collection.objects.link(ob)
    return ob


def _camera(frame: CameraFrame, source: str, collection) -> bpy.types.Object:
    ob = camera_object(frame.name, frame, collection)
    ob[SOURCE_KEY], ob[KIND_KEY] = source, "camera"
    return ob


def _render_settings(scene, frame: CameraFrame) -> None:
    settings = blender_camera_from_intrinsics(frame.fl_x, frame.fl_y, frame.cx, frame.cy, frame.w, frame.h)
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = settings["resolution_x"], settings["resolution_y"], 100
    r.pixel_aspect_x, r.pixel_aspect_y = settings["pixel_aspect_x"], settings["pixel_aspect_y"]


# -------------------------------------------------------------------------------------- display node group
def display_node_group() -> bpy.types.NodeTree:
    """The Geometry Nodes group that displays imported Gaussians: the one in the file with CIPHER's name and
    the current version tag, else a new one."""
    quaternions = supports_quaternion_attributes()
    tag = _tag(quaternions)
    for ng in bpy.data.node_groups:
        if ng.name.startswith(NODE_GROUP) and ng.get(TAG_KEY) == tag:
            return ng
    return _build_node_group(quaternions)


def _tag(quaternions: bool) -> str:
    """The version tag of the node group and its materials (which rotation attribute the group reads)."""
    return f"gaussians-display/{NODE_GROUP_VERSION}/{'quaternion' if quaternions else 'euler'}"


def palette_input(k: int) -> str:
    """The name of the node group's material input of palette entry ``k``."""
    return f"Colour {k:02d}"


def palette_materials(source: str, palette: np.ndarray) -> list[bpy.types.Material]:
    """One material per (P, 3) linear ``palette`` colour for the import of ``source``: the ones an earlier import
    of it made (recoloured), else new; those of an earlier, larger palette go when nothing uses them."""
    tag = _tag(supports_quaternion_attributes())
    earlier = {mat[PALETTE_KEY]: mat for mat in bpy.data.materials
               if mat.get(SOURCE_KEY) == source and mat.get(TAG_KEY) == tag}
    made = []
    for k, colour in enumerate(palette):
        mat = earlier.pop(k, None) or _material(f"{Path(source).stem} {palette_input(k).lower()}", source, k, tag)
        mat.diffuse_color = (*colour.tolist(), 1.0)
        made.append(mat)
    for mat in earlier.values():
        if mat.users == 0:
            bpy.data.materials.remove(mat)
    return made


def _material(name: str, source: str, k: int, tag: str) -> bpy.types.Material:
    """A palette material: its Viewport Display colour is Solid shading's; its node tree emits the exact
    ``colour`` attribute (EEVEE, Cycles), read from the instancer (ellipsoids) plus the geometry (points): the
    other of the two reads nothing, 0."""
    mat = bpy.data.materials.new(name)
    mat[TAG_KEY], mat[SOURCE_KEY], mat[PALETTE_KEY] = tag, source, k
    if mat.node_tree is None:  # Blender 4.x; 5.0 gives every new material a node tree (use_nodes is deprecated)
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    reads = []
    for i, attribute_type in enumerate(("INSTANCER", "GEOMETRY")):
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_type, attr.attribute_name, attr.location = attribute_type, "colour", (-650, 150 - 300 * i)
        reads.append(attr.outputs["Color"])
    both = nodes.new("ShaderNodeVectorMath")
    both.operation, both.location = "ADD", (-400, 0)
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    out = nodes.new("ShaderNodeOutputMaterial")
    links.new(reads[0], both.inputs[0])
    links.new(reads[1], both.inputs[1])
    links.new(both.outputs["Vector"], emit.inputs["Color"])
    links.new(emit.outputs["Emission"], out.inputs["Surface"])
    emit.location, out.location = (-150, 0), (100, 0)
    return mat


def _build_node_group(quaternions: bool) -> bpy.types.NodeTree:
    tag = _tag(quaternions)
    ng = bpy.data.node_groups.new(NODE_GROUP, "GeometryNodeTree")
    ng[TAG_KEY] = tag
    iface = ng.interface
    iface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    points = iface.new_socket(INPUT_POINTS, in_out="INPUT", socket_type="NodeSocketBool")
    points.description = "Show a point cloud instead of one ellipsoid per Gaussian"
    scale = iface.new_socket(INPUT_SCALE, in_out="INPUT", socket_type="NodeSocketFloat")
    scale.default_value, scale.min_value = 2.0, 0.0
    scale.description = "Displayed radius in standard deviations"
    panel = iface.new_panel(PALETTE_PANEL, default_closed=True)
    for k in range(PALETTE_SIZE):
        socket = iface.new_socket(palette_input(k), in_out="INPUT", socket_type="NodeSocketMaterial", parent=panel)
        socket.description = (f"The material of the Gaussians of palette entry {k} (attribute {PALETTE_ATTRIBUTE}): "
                              "its Viewport Display colour shows in Solid shading")
    iface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")

    nodes, links = ng.nodes, ng.links

    def node(kind, x, y, **settings):
        n = nodes.new(kind)
        n.location = (x, y)
        for key, value in settings.items():
            setattr(n, key, value)
        return n

    def named(name, data_type, x, y):
        n = node("GeometryNodeInputNamedAttribute", x, y, data_type=data_type)
        n.inputs["Name"].default_value = name
        return n

    gin = node("NodeGroupInput", -1100, 0)
    gout = node("NodeGroupOutput", 900, 0)
    scale_attr = named("scale", "FLOAT_VECTOR", -1100, -250)
    entry = named(PALETTE_ATTRIBUTE, "INT", -1100, -450)

    # Ellipsoids: a unit ico sphere per point, of its palette entry's material, rotated, scaled by scale * factor.
    ico = node("GeometryNodeMeshIcoSphere", -800, 450)
    ico.inputs["Radius"].default_value, ico.inputs["Subdivisions"].default_value = 1.0, 1
    spheres = node("GeometryNodeGeometryToInstance", -400, 450)
    for k in range(PALETTE_SIZE):
        links.new(ico.outputs["Mesh"], node("GeometryNodeSetMaterial", -600, 450 - 40 * k).inputs["Geometry"])
        links.new(nodes[-1].outputs["Geometry"], spheres.inputs["Geometry"])
    # Instance k is the k-th of the multi-input's links as it lists them: its material is entry k's.
    for k, link in enumerate(spheres.inputs["Geometry"].links):
        links.new(gin.outputs[palette_input(k)], link.from_node.inputs["Material"])
    rot = named("rotation", "QUATERNION" if quaternions else "FLOAT_VECTOR", -800, -50)
    semi_axes = node("ShaderNodeVectorMath", -800, -250, operation="SCALE")
    inst = node("GeometryNodeInstanceOnPoints", -150, 150)
    inst.inputs["Pick Instance"].default_value = True
    links.new(gin.outputs["Geometry"], inst.inputs["Points"])
    links.new(spheres.outputs["Instances"], inst.inputs["Instance"])
    links.new(entry.outputs["Attribute"], inst.inputs["Instance Index"])
    links.new(rot.outputs["Attribute"], inst.inputs["Rotation"])
    links.new(scale_attr.outputs["Attribute"], semi_axes.inputs[0])
    links.new(gin.outputs[INPUT_SCALE], semi_axes.inputs["Scale"])
    links.new(semi_axes.outputs["Vector"], inst.inputs["Scale"])

    # Points: one point cloud per palette entry, of its material; radius = mean std dev * factor.
    mean = node("ShaderNodeVectorMath", -800, -650, operation="DOT_PRODUCT")
    mean.inputs[1].default_value = (1 / 3, 1 / 3, 1 / 3)
    radius = node("ShaderNodeMath", -600, -650, operation="MULTIPLY")
    links.new(scale_attr.outputs["Attribute"], mean.inputs[0])
    links.new(mean.outputs["Value"], radius.inputs[0])
    links.new(gin.outputs[INPUT_SCALE], radius.inputs[1])
    clouds = node("GeometryNodeGeometryToInstance", 400, -650)
    for k in range(PALETTE_SIZE):
        y = -800 - 120 * k
        is_k = node("FunctionNodeCompare", -400, y, data_type="INT", operation="EQUAL")
        is_k.inputs[3].default_value = k  # inputs 2 and 3: the INT operands
        to_points = node("GeometryNodeMeshToPoints", -150, y)
        set_mat = node("GeometryNodeSetMaterial", 150, y)
        links.new(entry.outputs["Attribute"], is_k.inputs[2])
        links.new(gin.outputs["Geometry"], to_points.inputs["Mesh"])
        links.new(is_k.outputs["Result"], to_points.inputs["Selection"])
        links.new(radius.outputs["Value"], to_points.inputs["Radius"])
        links.new(to_points.outputs["Points"], set_mat.inputs["Geometry"])
        links.new(gin.outputs[palette_input(k)], set_mat.inputs["Material"])
        links.new(set_mat.outputs["Geometry"], clouds.inputs["Geometry"])

    switch = node("GeometryNodeSwitch", 650, 0, input_type="GEOMETRY")
    links.new(gin.outputs[INPUT_POINTS], switch.inputs["Switch"])
    links.new(inst.outputs["Instances"], switch.inputs["False"])
    links.new(clouds.outputs["Instances"], switch.inputs["True"])
    links.new(switch.outputs[0], gout.inputs["Geometry"])
    return ng
