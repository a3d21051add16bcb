"""The Blender side of the generator: meshes the exact geometry, lights it, renders it (the only bpy user in
``synth``).

Two scenes share one collection and one camera:
- the *appearance* scene renders what the camera sees (Cycles path tracing by default, or Workbench);
- the *truth* scene renders ground truth with Workbench, anti-aliasing off (one sample at each pixel centre):
  z-depth from the Z pass, and label and instance id from a per-face colour attribute shown in flat light
  (red = label / 255, green and blue = instance id, low and high byte). Both engines thus get the same truth.
Each pass is written as a single-layer float OpenEXR (the truth scene's compositor writes one file a pass) and
read back with OpenCV, so no OpenImageIO Python module is needed: the bpy 4.2 wheel and Linux distributions'
Blender builds have none. What else the build may lack (Cycles, a denoiser, blue-noise sampling) is probed by
``setup_appearance``: a missing denoiser or sampling pattern falls back and says so, a missing mode is a
``BlenderBuildError``.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from .config import SceneConfig
from ..cipher_addon.core.base.errors import CipherError
from ..cipher_addon.core.base.labels import LABEL_ID
from .geometry import Culvert, quads_from_pairs
from .lighting import lamps, world_light

COLLECTION = "CIPHER Culvert"
LABEL_ATTR = "cipher_label"
DENOISERS = ("OPENIMAGEDENOISE", "OPTIX")
"""Cycles' denoisers in the order they are tried: the first this build offers is used (Linux distributions'
Blender builds may have no OpenImageDenoise; OptiX needs an NVIDIA GPU)."""
TRUTH_PASSES = ("Combined", "Depth")
"""The truth scene's passes, each written to its own EXR file: the colour code with alpha, and z-depth."""

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # OpenCV reads EXR files only when this asks it to


class BlenderBuildError(CipherError):
    """This Blender build lacks what the asked mode needs; the message names it and what to use instead."""


@dataclass
class FrameRender:
    """One rendered frame: linear RGB (H, W, 3) float32 (None in the fast mode), z-depth (H, W) float32 m
    (0 = no surface), labels (H, W) uint8, instances (H, W) uint16."""
    rgb: np.ndarray | None
    depth: np.ndarray
    labels: np.ndarray
    instances: np.ndarray


# ------------------------------------------------------------------------------------------------ meshes
def mesh_object(name: str, verts: np.ndarray, faces, labels, instances, collection, material) -> bpy.types.Object:
    """A mesh object from (V, 3) vertices and faces (an (F, k) array or a list of index tuples), with the
    per-face ``labels`` and ``instances`` (scalars or (F,) arrays) stored in the truth colour attribute.
    Triangles that pair into quads with the same label are stored as quads (``geometry.quads_from_pairs``):
    Blender draws the same triangles, and the truth render, whose time goes with the corners, is faster."""
    labels = np.broadcast_to(labels, (len(faces),))
    instances = np.broadcast_to(instances, (len(faces),)).astype(int)
    if isinstance(faces, np.ndarray) and faces.shape[1] == 3:
        flat, sizes, source = quads_from_pairs(faces, labels * 65536 + instances)
        labels, instances = labels[source], instances[source]
    elif isinstance(faces, np.ndarray):
        sizes, flat = np.full(len(faces), faces.shape[1]), faces.ravel()
    else:
        sizes = np.array([len(f) for f in faces])
        flat = np.fromiter((i for f in faces for i in f), dtype=np.int64, count=int(sizes.sum()))
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", np.asarray(verts, np.float32).ravel())
    me.loops.add(len(flat))
    me.loops.foreach_set("vertex_index", flat.astype(np.int32))
    me.polygons.add(len(sizes))
    me.polygons.foreach_set("loop_start", (np.cumsum(sizes) - sizes).astype(np.int32))
    me.update(calc_edges=True)
    code = np.stack([labels / 255, (instances % 256) / 255, (instances // 256) / 255, np.ones(len(sizes))], -1)
    attr = me.color_attributes.new(LABEL_ATTR, "FLOAT_COLOR", "CORNER")
    attr.data.foreach_set("color", np.repeat(code, sizes, axis=0).astype(np.float32).ravel())
    me.color_attributes.active_color = attr
    me.materials.append(material)
    ob = bpy.data.objects.new(name, me)
    collection.objects.link(ob)
    return ob


# --------------------------------------------------------------------------------------------- materials
class _Nodes:
    """Tiny helper for building shader node trees by socket name."""

    def __init__(self, material):
        material.use_nodes = True
        self.tree = material.node_tree
        self.tree.nodes.clear()

    def add(self, kind, **values):
        node = self.tree.nodes.new(kind)
        for key, value in values.items():
            if hasattr(node, key):
                setattr(node, key, value)
            else:
                self.socket(node.inputs, key).default_value = value
        return node

    @staticmethod
    def socket(sockets, name):
        return next(s for s in sockets if s.identifier == name or (s.name == name and s.enabled))

    def link(self, out_node, out_name, in_node, in_name):
        self.tree.links.new(self.socket(out_node.outputs, out_name), self.socket(in_node.inputs, in_name))

    def noise(self, coords, scale, detail=4.0):
        n = self.add("ShaderNodeTexNoise", Scale=scale, Detail=detail)
        self.link(coords, "Object", n, "Vector")
        return n

    def ramp(self, fac_node, fac_out, colours):
        r = self.add("ShaderNodeValToRGB")
        elems = r.color_ramp.elements
        for k, (pos, col) in enumerate(colours):
            e = elems[k] if k < len(elems) else elems.new(pos)
            e.position, e.color = pos, (*col, 1.0)
        self.link(fac_node, fac_out, r, "Fac")
        return r

    def mix(self, fac, a, b, blend="MIX"):
        """Colour mix; each of fac, a, b is (node, output name) or a constant."""
        m = self.add("ShaderNodeMix", data_type="RGBA", blend_type=blend)
        for value, name in ((fac, "Factor_Float"), (a, "A_Color"), (b, "B_Color")):
            if isinstance(value, tuple) and isinstance(value[0], bpy.types.Node):
                self.link(value[0], value[1], m, name)
            else:
                self.socket(m.inputs, name).default_value = value
        return m

    def math(self, op, a, b=0.0, clamp=False):
        m = self.add("ShaderNodeMath", operation=op, use_clamp=clamp)
        for k, value in enumerate((a, b)):
            if isinstance(value, tuple):
                self.tree.links.new(self.socket(value[0].outputs, value[1]), m.inputs[k])
            else:
                m.inputs[k].default_value = value
        return m


def wall_material(config: SceneConfig, culvert: Culvert) -> bpy.types.Material:
    """Concrete or galvanised steel with non-repeating stains, a wet band and water line near the invert,
    fine grain and bump, and rust blended in by the mesh's ``corrosion`` attribute."""
    steel = config.culvert.material == "steel"
    mat = bpy.data.materials.new("CIPHER wall")
    mat.diffuse_color = (0.5, 0.5, 0.48, 1) if steel else (0.42, 0.41, 0.38, 1)
    n = _Nodes(mat)
    coords = n.add("ShaderNodeTexCoord")
    stain = n.noise(coords, 0.7, 3.0)
    palette = ([(0.25, (0.10, 0.11, 0.11)), (0.7, (0.45, 0.46, 0.45))] if steel
               else [(0.25, (0.08, 0.075, 0.06)), (0.75, (0.45, 0.42, 0.37))])
    base = n.ramp(stain, "Fac", palette)
    # Mottling (~10 cm) and grain (~2 cm): texture an inspection camera resolves, enough for features to
    # match, repetitive enough for them to mismatch.
    col = (base, "Color")
    for scale, lo, hi in ((9.0, 0.55, 1.45), (40.0, 0.6, 1.4)):
        noise = n.noise(coords, scale, 2.0)
        gain = n.add("ShaderNodeMapRange", **{"From Min": 0.35, "From Max": 0.65, "To Min": lo, "To Max": hi})
        n.link(noise, "Fac", gain, "Value")
        col = (n.mix(1.0, col, (gain, "Result"), blend="MULTIPLY"), "Result_Color")
    grain = noise
    col = col[0]
    # Wet band: below a wavy water line the wall is darker and glossier.
    xyz = n.add("ShaderNodeSeparateXYZ")
    n.link(coords, "Object", xyz, "Vector")
    wobble = n.noise(coords, 2.0, 2.0)
    line = (config.culvert.invert_depth or 0.0) + 0.12 * culvert.profile.rise
    z_rel = n.math("SUBTRACT", (xyz, "Z"), line)
    z_rel = n.math("SUBTRACT", (z_rel, "Value"), (n.math("MULTIPLY", (wobble, "Fac"), 0.08), "Value"))
    wet = n.add("ShaderNodeMapRange", interpolation_type="SMOOTHSTEP",
                **{"From Min": 0.0, "From Max": -0.04, "To Min": 0.0, "To Max": 1.0})
    n.link(z_rel, "Value", wet, "Value")
    col = n.mix((wet, "Result"), (col, "Result_Color"), (0.35, 0.33, 0.3, 1.0), blend="MULTIPLY")
    # Rust: the corrosion weight, broken up by noise, mixes in a rust palette.
    attr = n.add("ShaderNodeAttribute", attribute_name="corrosion")
    rust_noise = n.noise(coords, 9.0, 3.0)
    rust = n.ramp(rust_noise, "Fac", [(0.3, (0.09, 0.035, 0.015)), (0.55, (0.32, 0.12, 0.035)),
                                      (0.75, (0.55, 0.25, 0.06))])
    rust_fac = n.math("MULTIPLY", (attr, "Fac"), (n.math("ADD", (rust_noise, "Fac"), 0.45), "Value"), clamp=True)
    col = n.mix((rust_fac, "Value"), (col, "Result_Color"), (rust, "Color"))
    bsdf = n.add("ShaderNodeBsdfPrincipled", Metallic=0.6 if steel else 0.0)
    n.link(col, "Result_Color", bsdf, "Base Color")
    rough = n.add("ShaderNodeMapRange", **{"To Min": 0.45 if steel else 0.9, "To Max": 0.25})
    n.link(wet, "Result", rough, "Value")
    rough = n.math("MAXIMUM", (rough, "Result"), (n.math("MULTIPLY", (rust_fac, "Value"), 0.95), "Value"))
    n.link(rough, "Value", bsdf, "Roughness")
    bump = n.add("ShaderNodeBump", Strength=0.25, Distance=0.002)
    n.link(grain, "Fac", bump, "Height")
    n.link(bump, "Normal", bsdf, "Normal")
    out = n.add("ShaderNodeOutputMaterial")
    n.link(bsdf, "BSDF", out, "Surface")
    return mat


def simple_material(name: str, dark, light, scale: float, roughness: float, metallic: float = 0.0):
    """A noisy two-colour principled material (poles, debris, sediment, water)."""
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = (*light, 1.0)
    n = _Nodes(mat)
    coords = n.add("ShaderNodeTexCoord")
    col = n.ramp(n.noise(coords, scale, 3.0), "Fac", [(0.3, dark), (0.7, light)])
    bsdf = n.add("ShaderNodeBsdfPrincipled", Roughness=roughness, Metallic=metallic)
    n.link(col, "Color", bsdf, "Base Color")
    out = n.add("ShaderNodeOutputMaterial")
    n.link(bsdf, "BSDF", out, "Surface")
    return mat


# ------------------------------------------------------------------------------------------------- build
def build_culvert(config: SceneConfig, culvert: Culvert, scene: bpy.types.Scene,
                  collection: bpy.types.Collection, world: bool = True) -> bpy.types.Object:
    """Build the culvert's meshes (with their materials), its camera (made ``scene.camera``) and its lights
    (the headlamps parented to the camera) into ``collection``, and with ``world`` a new world assigned to
    ``scene``; -> the camera object. Touches nothing else: the add-on builds into the user's own scene."""
    build_geometry(config, culvert, collection)
    camera = build_camera(config, scene, collection)
    build_lights(config, culvert, collection, camera)
    if world:
        scene.world = build_world(config)
    return camera


def build_geometry(config: SceneConfig, culvert: Culvert, collection: bpy.types.Collection) -> None:
    """The wall (with its ``corrosion`` attribute), poles, debris and floor meshes."""
    c, cfg = culvert, config
    verts, faces, labels, inst, corrosion = c.wall_mesh()
    wall = mesh_object("wall", verts, faces, labels, inst, collection, wall_material(cfg, c))
    attr = wall.data.attributes.new("corrosion", "FLOAT", "POINT")
    attr.data.foreach_set("value", corrosion.astype(np.float32))
    pole_mat = simple_material("CIPHER pole", (0.12, 0.05, 0.02), (0.45, 0.2, 0.07), 25.0, 0.6, 0.3)
    for d in c.of_kind("pole"):
        v, f = c.pole_mesh(d)
        mesh_object(f"pole_{d.instance}", v, f, LABEL_ID["pole"], d.instance, collection, pole_mat)
    rock_mat = simple_material("CIPHER debris", (0.08, 0.07, 0.06), (0.3, 0.27, 0.22), 18.0, 0.8)
    for d in c.of_kind("debris"):
        v, f = c.debris_mesh(d)
        mesh_object(f"debris_{d.instance}", v, f, LABEL_ID["debris"], d.instance, collection, rock_mat)
    if c.floor_height is not None:
        if c.floor_label == LABEL_ID["water"]:
            mat = simple_material("CIPHER water", (0.02, 0.02, 0.015), (0.05, 0.045, 0.03), 3.0, 0.04)
        else:
            mat = simple_material("CIPHER sediment", (0.08, 0.06, 0.04), (0.28, 0.22, 0.15), 12.0, 0.95)
        v, f = c.floor_mesh()
        mesh_object("floor", v, f, c.floor_label, 0, collection, mat)


def build_camera(config: SceneConfig, scene: bpy.types.Scene, collection: bpy.types.Collection) -> bpy.types.Object:
    """The camera (36 mm sensor, the config's focal length), made ``scene.camera``."""
    cam = config.camera
    data = bpy.data.cameras.new("CIPHER camera")
    data.lens, data.sensor_width, data.sensor_fit = cam.focal_mm, 36.0, "AUTO"
    data.clip_start, data.clip_end = 0.01, 1000.0
    ob = bpy.data.objects.new("CIPHER camera", data)
    collection.objects.link(ob)
    scene.camera = ob
    return ob


def build_lights(config: SceneConfig, culvert: Culvert, collection: bpy.types.Collection,
                 camera: bpy.types.Object) -> list:
    """The lamps of ``lighting.lamps``: spots parented to ``camera``, point lights in the world."""
    made = []
    for k, lamp in enumerate(lamps(config, culvert)):
        data = bpy.data.lights.new(f"CIPHER {lamp.kind} light {k}", lamp.kind.upper())
        data.energy, data.color = lamp.power, lamp.colour
        ob = bpy.data.objects.new(data.name, data)
        collection.objects.link(ob)
        ob.location = lamp.position
        if lamp.kind == "spot":
            data.spot_size, data.spot_blend = np.radians(lamp.spot_deg), lamp.blend
            data.shadow_soft_size = 0.02
            ob.parent = camera
            ob.rotation_euler = (np.radians(lamp.pitch_deg), np.radians(-lamp.yaw_deg), 0.0)
        else:
            data.shadow_soft_size = 0.05
        made.append(ob)
    return made


def build_world(config: SceneConfig) -> bpy.types.World:
    """A new world: daylight beyond open ends, else the ambient level (``lighting.world_light``)."""
    world = bpy.data.worlds.new("CIPHER world")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    colour, strength = world_light(config)
    bg.inputs["Color"].default_value = (*colour, 1.0)
    bg.inputs["Strength"].default_value = strength
    return world


# ------------------------------------------------------------------------------------------------- scene
class CulvertScene:
    """Builds the culvert, its lights and camera in a fresh Blender file (``build_culvert``), and renders
    frames at ``config``'s resolution with Blender's pixel aspect ``pixel_aspect`` (x, y: a pixel's width to
    height; K, the render's camera matrix, has fy = fx * x / y)."""

    def __init__(self, config: SceneConfig, culvert: Culvert, K: np.ndarray, workdir: Path,
                 pixel_aspect: tuple[int, int] = (1, 1)):
        self.config, self.culvert, self.K, self.workdir = config, culvert, K, Path(workdir)
        self.width, self.height = config.resolution_wh
        self.pixel_aspect = pixel_aspect
        # Not read_factory_settings: in a Blender with extensions it also removes every extension's installed
        # wheels (cv2, pycolmap) from the user's shared site-packages, found by the real-Blender driver.
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        self.scene = bpy.context.scene
        self.scene.name = "CIPHER"
        self.collection = bpy.data.collections.new(COLLECTION)
        self.scene.collection.children.link(self.collection)
        self.camera = build_culvert(config, culvert, self.scene, self.collection)
        self._common(self.scene)
        self.rendering = setup_appearance(self.scene, config)
        for note in self.rendering["notes"]:
            print(f"cipher synth: {note}", file=sys.stderr)
        self.truth = self._setup_truth()

    def _common(self, scene):
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = self.width, self.height, 100
        r.pixel_aspect_x, r.pixel_aspect_y = self.pixel_aspect
        r.dither_intensity = 0.0
        scene.view_settings.view_transform = "Standard"
        if self.config.render.threads:
            r.threads_mode, r.threads = "FIXED", self.config.render.threads

    def _setup_truth(self):
        truth = bpy.data.scenes.new("CIPHER truth")
        truth.collection.children.link(self.collection)
        truth.camera = self.camera
        self._common(truth)
        truth.render.engine = "BLENDER_WORKBENCH"
        truth.render.film_transparent = True
        sh = truth.display.shading
        sh.light, sh.color_type = "FLAT", "VERTEX"
        for flag in ("show_specular_highlight", "show_cavity", "show_shadows", "show_xray", "use_dof",
                     "show_object_outline", "show_backface_culling"):
            setattr(sh, flag, False)
        truth.display.render_aa = "OFF"
        truth.view_layers[0].use_pass_z = True
        _write_passes(truth, self.workdir / "truth")
        return truth

    # ------------------------------------------------------------------------------------------ rendering
    def set_pose(self, c2w_gl: np.ndarray) -> np.ndarray:
        """Place the camera; returns the (4, 4) matrix Blender will render with (float32 precision)."""
        from mathutils import Matrix

        self.camera.matrix_world = Matrix(np.asarray(c2w_gl, float).tolist())
        bpy.context.view_layer.update()
        self.pose = np.array(self.camera.matrix_world, dtype=float)
        return self.pose

    def render_truth(self) -> dict[str, np.ndarray]:
        """Render the truth scene at the current pose -> {pass: (H, W, 4) float32 RGBA} for ``TRUTH_PASSES``
        (Depth in its red channel), as Blender computed them."""
        folder = self.workdir / "truth"
        for stale in folder.glob("*.exr"):
            stale.unlink()
        with _quiet():
            bpy.ops.render.render(write_still=False, scene=self.truth.name)
        passes = {}
        for name in TRUTH_PASSES:
            written = sorted(folder.glob(f"{name}*.exr"))
            if len(written) != 1:
                raise BlenderBuildError(f"Blender's compositor wrote {len(written)} files for the truth pass "
                                        f"{name} into {folder}, not one")
            passes[name] = read_exr(written[0])
            written[0].unlink()
        return passes

    def render_frame(self) -> FrameRender:
        """Render the truth and, with Cycles, the picture at the current camera pose (in the fast mode
        ``rgb`` is None: the picture is shaded from the truth by ``lighting.shade``, which needs no Blender)."""
        truth = self.render_truth()
        code, alpha = truth["Combined"][..., :3], truth["Combined"][..., 3]
        valid = alpha > 0.5
        ids = np.rint(code * 255).astype(np.int64)
        labels = np.where(valid, ids[..., 0], LABEL_ID["background"]).astype(np.uint8)
        instances = np.where(valid, ids[..., 1] + 256 * ids[..., 2], 0).astype(np.uint16)
        depth = np.where(valid, truth["Depth"][..., 0], 0.0).astype(np.float32)
        rgb = self.render_picture() if self.config.render.engine != "workbench" else None
        return FrameRender(rgb, depth, labels, instances)

    def render_picture(self) -> np.ndarray:
        """Render the appearance scene at the current pose -> linear RGB (H, W, 3) float32."""
        path = self.workdir / "picture.exr"
        self.scene.render.filepath = str(path)
        with _quiet():
            bpy.ops.render.render(write_still=True, scene=self.scene.name)
        rgb = read_exr(path)[..., :3]
        path.unlink()
        return rgb


# ---------------------------------------------------------------------------------- build features, EXR I/O
def setup_appearance(scene: bpy.types.Scene, config: SceneConfig) -> dict:
    """Set ``scene`` up to render the picture of ``config`` with what this Blender build offers -> the choices,
    as scene.json's ``rendering`` record: ``engine``, and for Cycles ``denoiser`` (None: off, or none offered)
    and ``sampling_pattern``; ``notes``: what fell back, in words. A build without Cycles (for the Cycles mode)
    or without OpenEXR (for both) is a ``BlenderBuildError``."""
    rc, notes = config.render, []
    _exr_format(scene.render.image_settings, "32")
    if rc.engine == "workbench":
        scene.render.engine = "BLENDER_WORKBENCH"
        sh = scene.display.shading
        sh.light, sh.color_type = "STUDIO", "MATERIAL"
        scene.display.render_aa = "FXAA"
        return {"engine": rc.engine, "notes": notes}
    if _first_offered(scene.render, "engine", ("CYCLES",)) is None:
        raise BlenderBuildError("this Blender build has no Cycles: render with --engine workbench (the fast "
                                "mode)")
    cy = scene.cycles
    cy.device = "CPU"
    cy.samples = rc.samples
    cy.use_adaptive_sampling = rc.adaptive_threshold > 0
    cy.adaptive_threshold = max(rc.adaptive_threshold, 1e-4)
    denoiser = _first_offered(cy, "denoiser", DENOISERS) if rc.denoise else None
    if rc.denoise and denoiser != DENOISERS[0]:
        notes.append(f"this Blender build has no OpenImageDenoise: denoising with "
                     f"{'OptiX' if denoiser else 'none (the picture stays noisy: raise --samples)'}")
    cy.use_denoising = denoiser is not None
    if denoiser is not None:
        cy.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        # At a few samples the albedo and normal passes are noisy too (texture, bump): denoising them first
        # ("accurate") keeps the wall texture; the "balanced" networks keep that affordable (OpenImageDenoise).
        cy.denoising_prefilter = "ACCURATE"
        cy.denoising_quality = "BALANCED"
    cy.max_bounces = rc.max_bounces
    cy.diffuse_bounces = cy.glossy_bounces = min(rc.max_bounces, 2)
    cy.transmission_bounces = cy.volume_bounces = 0
    cy.transparent_max_bounces = 2
    cy.caustics_reflective = cy.caustics_refractive = False
    cy.use_light_tree = False  # one or a few lights: the tree only costs time
    # At a few samples per pixel blue noise leaves less error after denoising than Sobol (Blender 4.3+).
    if _first_offered(cy, "sampling_pattern", ("BLUE_NOISE",)) is None:
        notes.append(f"this Blender ({bpy.app.version_string}) has no blue-noise sampling: Cycles samples with "
                     f"its own pattern, {cy.sampling_pattern}")
    scene.render.use_persistent_data = True  # meshes, shaders and their sync are kept between frames
    # Linear RGB needs no 32-bit float on its way to an 8-bit image (the truth scene keeps 32-bit depth).
    scene.render.image_settings.color_depth = "16"
    return {"engine": rc.engine, "denoiser": denoiser, "sampling_pattern": cy.sampling_pattern, "notes": notes}


def rendering_record(config: SceneConfig) -> dict:
    """What this Blender build renders ``config`` with (``setup_appearance``'s record), probed on a scratch
    scene; raises ``BlenderBuildError`` before anything is rendered when it lacks what the mode needs."""
    probe = bpy.data.scenes.new("CIPHER probe")
    try:
        return setup_appearance(probe, config)
    finally:
        bpy.data.scenes.remove(probe)


def _first_offered(settings, name: str, values) -> str | None:
    """Set the enum property ``name`` of ``settings`` to the first of ``values`` this build offers -> that value,
    or None (left as it was) when it offers none of them."""
    for value in values:
        try:
            setattr(settings, name, value)
            return value
        except TypeError:  # "enum ... not found": this build lacks it
            continue
    return None


def _exr_format(settings, depth: str) -> None:
    """Single-layer OpenEXR, ``depth`` "16" (half) or "32" (float) bits, ZIP, into image format ``settings``."""
    if hasattr(settings, "media_type"):  # Blender 5
        settings.media_type = "IMAGE"
    if _first_offered(settings, "file_format", ("OPEN_EXR",)) is None:
        raise BlenderBuildError("this Blender build cannot write OpenEXR files, which the generator's renders "
                                "pass through")
    settings.color_depth, settings.exr_codec = depth, "ZIP"


def _write_passes(scene: bpy.types.Scene, folder: Path) -> None:
    """Make ``scene``'s compositor write ``TRUTH_PASSES`` of its render as 32-bit float RGBA EXRs into
    ``folder``, one file a pass named after it. Depth goes through a Combine Color node into red: a value
    socket written directly is one channel named "V" on Blender 4.2, which OpenCV does not read."""
    if hasattr(scene, "compositing_node_group"):  # Blender 5: the compositor's tree is a node group
        tree = bpy.data.node_groups.new("CIPHER truth passes", "CompositorNodeTree")
        scene.compositing_node_group = tree
    else:
        scene.use_nodes = True
        tree = scene.node_tree
        tree.nodes.clear()
    layers = tree.nodes.new("CompositorNodeRLayers")
    layers.scene = scene
    out = tree.nodes.new("CompositorNodeOutputFile")
    _exr_format(out.format, "32")
    if hasattr(out, "file_output_items"):  # Blender 5
        out.directory, out.file_name = str(folder), ""
        for name in TRUTH_PASSES:
            out.file_output_items.new("RGBA", name)
    else:
        out.base_path = str(folder)
        out.file_slots.clear()
        for name in TRUTH_PASSES:
            out.file_slots.new(name)
    tree.links.new(layers.outputs["Image"], out.inputs["Combined"])
    to_red = tree.nodes.new("CompositorNodeCombineColor")
    tree.links.new(layers.outputs["Depth"], to_red.inputs["Red"])
    tree.links.new(to_red.outputs[0], out.inputs["Depth"])


def read_exr(path: Path) -> np.ndarray:
    """A single-layer OpenEXR file -> (H, W, C) float32, channels in RGB(A) order, values as stored (half
    floats widened exactly)."""
    import cv2

    if not path.is_file():
        raise BlenderBuildError(f"Blender wrote no render at {path}")
    pixels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if pixels is None:
        raise BlenderBuildError(f"OpenCV {cv2.__version__} cannot read the render {path}: it needs an OpenCV "
                                f"with OpenEXR (opencv-python-headless has it) and OPENCV_IO_ENABLE_OPENEXR "
                                f"unset or 1")
    order = [2, 1, 0, 3][:pixels.shape[2]] if pixels.ndim == 3 else [0]
    return np.atleast_3d(pixels)[..., order].astype(np.float32)


class _quiet:
    """Silences Blender's per-render prints on stdout (C-level), so progress bars stay readable."""

    def __enter__(self):
        sys.stdout.flush()
        self.saved = os.dup(1)
        self.null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self.null, 1)

    def __exit__(self, *exc):
        sys.stdout.flush()
        os.dup2(self.saved, 1)
        os.close(self.saved)
        os.close(self.null)
