"""Gaussians coloured by their distance to the true surface (what Compare shows), and the colour scale's legend.

The distances are a ``distance`` point attribute (FLOAT, metres) of the Gaussians' mesh. A ``CIPHER Distance``
Geometry Nodes modifier after the display's gives the displayed Gaussians (instances or points) the shared
material ``CIPHER Distance``: the attribute (the instancer's for ellipsoids, the geometry's for points) mapped from
0 to the top of the scale (``scene.cipher.distance_max``) onto ``DISTANCE_COLOURS``, emitted. The material and
the node group are made once per file (found again by their ``cipher_tag``); toggle the modifier to see the
Gaussians' own colours.
"""
from __future__ import annotations

import bpy
import numpy as np

from .import_gaussians import TAG_KEY

DISTANCE_ATTRIBUTE = "distance"
DISTANCE_MODIFIER = "CIPHER Distance"
DISTANCE_MATERIAL = "CIPHER Distance"
DISTANCE_GROUP = "CIPHER Distance"
DISTANCE_TAG = "distance-colours/1"
DISTANCE_COLOURS = ((0.0, (0.05, 0.05, 0.6)), (0.25, (0.0, 0.5, 1.0)), (0.5, (0.1, 0.9, 0.2)),
                    (0.75, (1.0, 0.8, 0.0)), (1.0, (0.9, 0.05, 0.02)))
"""The colour scale (linear RGB), blue (on the surface) to red (``distance_max`` and beyond)."""
FAR = 1e9
"""Metres stored for a Gaussian without a finite distance: the colour of the top of the scale."""


def distance_material() -> bpy.types.Material:
    """The material that colours Gaussians by their ``distance`` attribute (shared; made once per file)."""
    for mat in bpy.data.materials:
        if mat.get(TAG_KEY) == DISTANCE_TAG:
            return mat
    mat = bpy.data.materials.new(DISTANCE_MATERIAL)
    mat[TAG_KEY] = DISTANCE_TAG
    if mat.node_tree is None:  # Blender 4.x
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    # Ellipsoids read the instancer's attribute, the point cloud its own: a missing one reads 0.
    inst = nodes.new("ShaderNodeAttribute")
    inst.attribute_type, inst.attribute_name = "INSTANCER", DISTANCE_ATTRIBUTE
    geom = nodes.new("ShaderNodeAttribute")
    geom.attribute_type, geom.attribute_name = "GEOMETRY", DISTANCE_ATTRIBUTE
    both = nodes.new("ShaderNodeMath")
    both.operation = "MAXIMUM"
    scale = nodes.new("ShaderNodeMapRange")
    scale.name = scale.label = "Distance Range"
    scale.clamp = True
    scale.inputs["From Min"].default_value = 0.0
    scale.inputs["From Max"].default_value = 0.05
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.name = ramp.label = "Distance Colours"
    elements = ramp.color_ramp.elements
    for k, (pos, colour) in enumerate(DISTANCE_COLOURS):
        e = elements[k] if k < len(elements) else elements.new(pos)
        e.position, e.color = pos, (*colour, 1.0)
    emit = nodes.new("ShaderNodeEmission")
    out = nodes.new("ShaderNodeOutputMaterial")
    links.new(inst.outputs["Fac"], both.inputs[0])
    links.new(geom.outputs["Fac"], both.inputs[1])
    links.new(both.outputs["Value"], scale.inputs["Value"])
    links.new(scale.outputs["Result"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], emit.inputs["Color"])
    links.new(emit.outputs["Emission"], out.inputs["Surface"])
    for x, node in enumerate((inst, both, scale, ramp, emit, out)):
        node.location = (-900 + 250 * x, 0)
    geom.location = (-900, -200)
    return mat


def distance_ramp():
    """The colour ramp node of the distance material (for the panel's legend), or None."""
    for mat in bpy.data.materials:
        if mat.get(TAG_KEY) == DISTANCE_TAG and mat.node_tree is not None:
            return mat.node_tree.nodes.get("Distance Colours")
    return None


def update_distance_range(top: float) -> None:
    """Set the top of the colour scale (metres) in the distance material."""
    for mat in bpy.data.materials:
        if mat.get(TAG_KEY) == DISTANCE_TAG and mat.node_tree is not None:
            node = mat.node_tree.nodes.get("Distance Range")
            if node is not None:
                node.inputs["From Max"].default_value = float(top)


def distance_node_group() -> bpy.types.NodeTree:
    """Geometry Nodes: the displayed Gaussians (instances or points) with the distance material."""
    for ng in bpy.data.node_groups:
        if ng.get(TAG_KEY) == DISTANCE_TAG:
            return ng
    ng = bpy.data.node_groups.new(DISTANCE_GROUP, "GeometryNodeTree")
    ng[TAG_KEY] = DISTANCE_TAG
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    setmat = ng.nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = distance_material()
    ng.links.new(gin.outputs["Geometry"], setmat.inputs["Geometry"])
    ng.links.new(setmat.outputs["Geometry"], gout.inputs["Geometry"])
    gin.location, setmat.location, gout.location = (-300, 0), (0, 0), (300, 0)
    return ng


def colour_by_distance(ob: bpy.types.Object, distances: np.ndarray, top: float) -> None:
    """Store the (M,) ``distances`` (metres, one per vertex of ``ob``'s mesh; NaN and inf stored as ``FAR``) as
    its ``distance`` attribute and show them: the ``CIPHER Distance`` modifier (made, or shown again) with the
    scale from 0 to ``top`` metres."""
    mesh = ob.data
    old = mesh.attributes.get(DISTANCE_ATTRIBUTE)
    if old is not None:
        mesh.attributes.remove(old)
    attr = mesh.attributes.new(DISTANCE_ATTRIBUTE, "FLOAT", "POINT")
    values = np.nan_to_num(np.asarray(distances, np.float64), nan=FAR, posinf=FAR)
    attr.data.foreach_set("value", np.ascontiguousarray(values, np.float32))
    mesh.update()
    modifier = ob.modifiers.get(DISTANCE_MODIFIER) or ob.modifiers.new(DISTANCE_MODIFIER, "NODES")
    modifier.node_group = distance_node_group()
    modifier.show_viewport = modifier.show_render = True
    update_distance_range(top)
