"""The add-on's settings and results, per scene: ``CIPHER_PG_settings`` (``scene.cipher``), and ``abspath`` for
its path properties.

The settings hold the generator's main parameters (defaults: ``synth.config.SceneConfig``'s; each parameter the
seed can draw has an ``auto_<name>`` toggle, on by default, that means "drawn from the seed", as ``None`` does in
the config; setting a value turns its Auto off), the paths that the select, reconstruct
and compare operators (``analysis``) read, and the results they store (chosen pair, metrics). Registered first:
the operators and the panel of the other modules read it. Changing ``distance_max`` updates the distance colours
(``distance_colours``).
"""
from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from ..core.mapping.config import MapConfig
from .distance_colours import update_distance_range
from .registration import with_scene_property


def _distance_range_changed(self, context):
    update_distance_range(self.distance_max)


def _given(name: str):
    """The update of a parameter the seed can draw: a value set (by a script: the panel shows it only with Auto
    off) turns its Auto off, so that it is used."""
    def update(self, context):
        setattr(self, f"auto_{name}", False)
    return update


class CIPHER_PG_settings(bpy.types.PropertyGroup):
    """CIPHER's settings and results, per scene (``scene.cipher``)."""

    # -- generator (defaults: synth.config.SceneConfig)
    shape: EnumProperty(name="Shape", default="circular", description="Cross-section of the culvert",
                        items=(("circular", "Circular", "A round pipe"), ("box", "Box", "A box culvert")))
    diameter: FloatProperty(name="Diameter", default=1.2, min=0.3, max=5.0, unit="LENGTH", update=_given("diameter"),
                            description="Inner diameter of a circular culvert, m")
    auto_diameter: BoolProperty(name="Auto", default=True, description="Draw the diameter from the seed (0.9-2.4 m)")
    width: FloatProperty(name="Width", default=2.0, min=0.3, max=6.0, unit="LENGTH", update=_given("width"),
                         description="Inner width of a box culvert, m")
    auto_width: BoolProperty(name="Auto", default=True, description="Draw the width from the seed (1.2-3.0 m)")
    height: FloatProperty(name="Height", default=1.5, min=0.3, max=5.0, unit="LENGTH", update=_given("height"),
                          description="Inner height of a box culvert, m")
    auto_height: BoolProperty(name="Auto", default=True, description="Draw the height from the seed (0.9-2.4 m)")
    length: FloatProperty(name="Length", default=24.0, min=2.0, max=200.0, unit="LENGTH",
                          description="Length along the axis, m")
    corrosion_patches: IntProperty(name="Corrosion Patches", default=2, min=0, max=50,
                                   update=_given("corrosion_patches"), description="Number of corrosion patches")
    auto_corrosion_patches: BoolProperty(name="Auto", default=True,
                                         description="Draw the number of corrosion patches from the seed (1-3)")
    poles: IntProperty(name="Poles", default=1, min=0, max=50, update=_given("poles"),
                       description="Number of poles through the wall")
    auto_poles: BoolProperty(name="Auto", default=True, description="Draw the number of poles from the seed (1-2)")
    lamp_power: FloatProperty(name="Lamp Power", default=40.0, min=0.0, max=1e5, unit="POWER",
                              description="Headlamp power, W")
    uneven: FloatProperty(name="Uneven Lighting", default=0.0, min=0.0, max=1.0, subtype="FACTOR",
                          description="Lamp aimed off-axis plus a weaker second lamp")
    extra_lights: IntProperty(name="Extra Lights", default=0, min=0, max=100,
                              description="Dim point lights hung along the culvert")
    trajectory: EnumProperty(name="Trajectory", default="dolly", description="Camera path",
                             items=(("dolly", "Dolly", "Straight ahead along the axis"),
                                    ("pan", "Pan", "A horizontal sweep while creeping forward"),
                                    ("tilt", "Tilt", "Turns toward the first defect ahead"),
                                    ("inspection", "Inspection", "A crawler's run: drives at varying speed, stops "
                                     "at joints and defects and turns its head toward them (Frames: its first "
                                     "frames)")))
    frames: IntProperty(name="Frames", default=0, min=0, max=100000,
                        description="Number of frames (0: the path's own: 60 for dolly, pan and tilt, an inspection "
                                    "run's whole length)")
    fps: FloatProperty(name="FPS", default=10.0, min=0.1, max=240.0, description="Frames per second")
    resolution_x: IntProperty(name="Resolution X", default=256, min=16, max=8192, subtype="PIXEL",
                              description="Image width (landscape)")
    resolution_y: IntProperty(name="Resolution Y", default=144, min=16, max=8192, subtype="PIXEL",
                              description="Image height")
    seed: IntProperty(name="Seed", default=0, min=0, max=2**31 - 1,
                      description="The same seed and settings give the same scene, poses and pixels")
    engine: EnumProperty(name="Engine", default="cycles", description="Renderer of the dataset",
                         items=(("cycles", "Cycles", "Path traced on the CPU"),
                                ("workbench", "Workbench", "Fast: only the truth is rendered and the picture "
                                                           "is shaded from it")))
    degrade: EnumProperty(name="Camera", default="realistic", description="Camera realism preset",
                          items=(("clean", "Clean", "A perfect camera (auto exposure only)"),
                                 ("realistic", "Realistic", "A consumer inspection camera"),
                                 ("harsh", "Harsh", "An old CCTV sewer crawler"),
                                 ("cctv", "CCTV", "A sewer CCTV survey's video: 4:3 stretched to 16:9, low bitrate, "
                                                  "lagging auto gain, the distance and date burnt in")))

    # -- paths
    dataset_path: StringProperty(name="Dataset Folder", subtype="DIR_PATH", default="",
                                 description="Folder the rendered dataset is written to")
    overwrite: BoolProperty(name="Overwrite", default=False,
                            description="Replace a dataset of other settings in the folder (same settings resume)")
    input_path: StringProperty(name="Input", subtype="FILE_PATH", default="",
                               description="Video file, image folder or CIPHER dataset folder to select frames from")
    recon_path: StringProperty(name="Reconstruction Folder", subtype="DIR_PATH", default="",
                               description="Folder the reconstruction is written to (its files are replaced)")
    compare_path: StringProperty(name="Ground Truth", subtype="DIR_PATH", default="",
                                 description="Dataset to compare the reconstruction with (empty: the input, "
                                             "when it is a dataset)")

    # -- selection and reconstruction
    selection_method: EnumProperty(name="Method", default="cipher", description="How the pair is chosen",
                                   items=(("cipher", "Informative", "The informative pair (CIPHER)"),
                                          ("random", "Random", "A seeded random pair"),
                                          ("first-last", "First and Last", "The first and the last usable frame"),
                                          ("q1-q3", "Quartiles", "The usable frames at the first and third quartile")))
    frame_a: IntProperty(name="Frame A", default=0, min=0, description="First frame of the pair (0-based)")
    frame_b: IntProperty(name="Frame B", default=0, min=0, description="Second frame of the pair (0-based)")
    selection_score: FloatProperty(name="Score", default=0.0)
    selection_info: StringProperty(name="Selection", default="", description="What the last selection found")
    refine_steps: IntProperty(name="Refine Steps", default=5, min=0, max=10000,
                              description="Refinement steps against the two frames (needs torch; 0: none)")
    config_path: StringProperty(name="Settings File", subtype="FILE_PATH", default="",
                                description="A settings file CIPHER wrote (a run's config.json, a selection's JSON, "
                                            "a reconstruction.json): Select Pair and Reconstruct then take all their "
                                            "settings from it, method and refinement steps included")

    # -- the whole culvert (core.mapping)
    map_path: StringProperty(name="Map Folder", subtype="DIR_PATH", default="",
                             description="Folder the whole culvert's map is written to (an earlier map there is "
                                         "replaced)")
    map_shape: EnumProperty(name="Culvert Shape", default="circular", description="Cross-section of the mapped "
                            "culvert (which nominal size is given)",
                            items=(("circular", "Circular", "A round pipe: its diameter"),
                                   ("box", "Box", "A box culvert: its width and height")))
    map_diameter: FloatProperty(name="Diameter", default=1.0, min=0.1, max=20.0, unit="LENGTH",
                                update=_given("map_diameter"),
                                description="Nominal inner diameter: the map is scaled to metres by it")
    auto_map_diameter: BoolProperty(name="Auto", default=True,
                                    description="No nominal size: the map's unit is its first pair's baseline")
    map_width: FloatProperty(name="Width", default=1.5, min=0.1, max=20.0, unit="LENGTH", update=_given("map_width"),
                             description="Nominal inner width of the box (with its height)")
    auto_map_width: BoolProperty(name="Auto", default=True,
                                 description="No nominal size: the map's unit is its first pair's baseline")
    map_height: FloatProperty(name="Height", default=1.0, min=0.1, max=20.0, unit="LENGTH",
                              update=_given("map_height"), description="Nominal inner height of the box (with its "
                                                                        "width)")
    auto_map_height: BoolProperty(name="Auto", default=True,
                                  description="No nominal size: the map's unit is its first pair's baseline")
    map_stretch_frames: IntProperty(name="Stretch Frames", default=MapConfig.stretch_frames, min=3,
                                    max=MapConfig.max_stretch_frames,
                                    description="Frames per stretch: one informative pair is chosen in each")

    # -- comparison
    compare_target: EnumProperty(name="Compare", default="reconstruction", description="What Compare measures",
                                 items=(("reconstruction", "Pair", "The Reconstruction Folder's pair"),
                                        ("map", "Whole Culvert", "The Map Folder's map")))
    distance_max: FloatProperty(name="Range", default=0.05, min=1e-4, soft_max=0.5, unit="LENGTH",
                                update=_distance_range_changed,
                                description="Distance shown at the top of the colour scale, m")
    metrics_json: StringProperty(name="Metrics", default="", description="The last comparison's metrics (JSON)")

    # -- what the generator made
    culvert_collection: PointerProperty(name="Culvert", type=bpy.types.Collection)


def abspath(text: str) -> Path | None:
    """A path property (``//`` relative to the .blend file) as an absolute path; None when empty."""
    text = text.strip()
    return Path(bpy.path.abspath(text)).expanduser().resolve() if text else None


classes = (CIPHER_PG_settings,)

register, unregister = with_scene_property(classes, "cipher", CIPHER_PG_settings)
