"""Every parameter of a generated culvert dataset, with its default, its range and its random draw.

A field whose default is ``None`` is drawn from the seed when the config is resolved (each field from its
own random stream, so adding a field never changes the others), or follows from other fields (an inspection
run's frames from the planned run); every other default is fixed. Whatever the user sets wins. ``resolve``
returns a config without ``None`` (defect items, drawn in ``synth.geometry``, aside), which is written to
``scene.json`` exactly, and ``SceneConfig.from_dict`` reads it back to the same scene.
"""
from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..cipher_addon.core.base.errors import ConfigError
from . import degrade


def _f(default, help: str, choices: tuple | None = None, lo: float | None = None, hi: float | None = None,
       path: str | None = None):
    """A documented field: ``help`` doubles as CLI help; ``lo``/``hi`` bound numbers (inclusive); ``path``: the
    one camera path it acts on (recorded only for that path, see ``record``)."""
    return field(default=default, metadata={"help": help, "choices": choices, "lo": lo, "hi": hi, "path": path})


DEFAULT_FRAMES = 60
"""Frames of a dolly, pan or tilt path when ``camera.frames`` is unset (an inspection run has as many as it lasts)."""


@dataclass
class CulvertConfig:
    shape: str = _f("circular", "cross-section", choices=("circular", "box"))
    diameter: float | None = _f(None, "inner diameter of a circular culvert, m (random 0.9-2.4)", lo=0.3, hi=5.0)
    width: float | None = _f(None, "inner width of a box culvert, m (random 1.2-3.0)", lo=0.3, hi=6.0)
    height: float | None = _f(None, "inner height of a box culvert, m (random 0.9-2.4)", lo=0.3, hi=5.0)
    haunch: float = _f(0.1, "corner fillet radius of a box culvert, m", lo=0.0, hi=1.0)
    length: float = _f(24.0, "length along the axis, m", lo=2.0, hi=200.0)
    material: str | None = _f(None, "wall material (random; steel is corrugated)", choices=("concrete", "steel"))
    segment_length: float | None = _f(None, "distance between joints, m (concrete 2.4, steel 6.0)", lo=0.5, hi=50.0)
    joint_width: float = _f(0.03, "width of a joint groove, m", lo=0.0, hi=0.2)
    joint_depth: float = _f(0.012, "depth of a joint groove, m", lo=0.0, hi=0.1)
    corrugation_pitch: float = _f(0.125, "corrugation wavelength of steel walls, m", lo=0.02, hi=0.5)
    corrugation_depth: float = _f(0.025, "corrugation peak-to-trough depth of steel walls, m", lo=0.0, hi=0.1)
    invert: str | None = _f(None, "what lies on the invert (random)", choices=("none", "sediment", "water"))
    invert_depth: float | None = _f(None, "height of sediment or water above the invert, m (random 5-15% of the rise)",
                                    lo=0.01, hi=1.0)
    ends: str = _f("dark", "dark ends (the lamp is the only light) or open ends (daylight beyond)",
                   choices=("dark", "open"))
    mesh_spacing: float = _f(0.012, "wall mesh spacing where the wall has detail (defects, joints), m; "
                                   "coarser elsewhere", lo=0.003, hi=0.1)
    gt_spacing: float = _f(0.02, "spacing of the true-surface samples in gt_points.ply, m", lo=0.002, hi=0.5)


@dataclass
class DefectConfig:
    corrosion_patches: int | None = _f(None, "number of corrosion patches (random 1-3)", lo=0, hi=50)
    corrosion_loss: float = _f(0.015, "deepest material loss in a corrosion patch, m", lo=0.0, hi=0.1)
    poles: int | None = _f(None, "number of poles protruding through the wall (random 1-2)", lo=0, hi=50)
    dents: int | None = _f(None, "number of deformations (inward dents) (random 0-1)", lo=0, hi=50)
    debris: int | None = _f(None, "number of debris rocks on the invert (random 0-3)", lo=0, hi=100)
    items: list | None = _f(None, "explicit defect list (see scene.json); drawn from the counts when unset")


@dataclass
class CameraConfig:
    trajectory: str = _f("dolly", "camera path: dolly, pan, tilt, or inspection: a CCTV crawler's run (drives at "
                                  "varying speed, stops at joints and defects, turns its head toward them, reverses, "
                                  "jolts)", choices=("dolly", "pan", "tilt", "inspection"))
    frames: int | None = _f(None, f"number of frames ({DEFAULT_FRAMES}; inspection: the whole run, or its first N "
                                  "frames)", lo=1, hi=100000)
    fps: float = _f(10.0, "frames per second of the video", lo=0.1, hi=240.0)
    resolution: str = _f("256x144", "image size WxH (landscape)")
    fov_deg: float = _f(80.0, "horizontal field of view, degrees (ignored when focal_mm is set)", lo=10.0, hi=150.0)
    focal_mm: float | None = _f(None, "focal length on a 36 mm wide sensor, mm (from fov_deg when unset)",
                                lo=1.0, hi=500.0)
    start: float = _f(1.5, "distance along the axis of the first frame, m", lo=0.0, hi=200.0)
    speed: float = _f(0.3, "forward speed of the vehicle, m/s (pan: it creeps at half of it; inspection: the "
                           "fastest cruise)", lo=0.0, hi=5.0)
    camera_height: float | None = _f(None, "camera height above the invert, m (random 40-55% of the rise)",
                                     lo=0.05, hi=5.0)
    lateral_offset: float | None = _f(None, "camera offset from the centreline, m (random within 5% of the span)",
                                      lo=-2.0, hi=2.0)
    pitch_deg: float | None = _f(None, "camera pitch, degrees up (random -4..4)", lo=-45.0, hi=45.0)
    pan_deg: float = _f(70.0, "pan: total horizontal sweep, degrees", lo=0.0, hi=180.0)
    tilt_deg: float = _f(35.0, "tilt: how far the view turns toward the first defect ahead, degrees",
                         lo=0.0, hi=90.0)
    jitter_m: float = _f(0.004, "vehicle jitter: position amplitude, m", lo=0.0, hi=0.2)
    jitter_deg: float = _f(0.6, "vehicle jitter: rotation amplitude, degrees", lo=0.0, hi=20.0)
    # An inspection run's own parameters (``path="inspection"``: recorded for that path only).
    run_distance: float | None = _f(None, "inspection: how far the crawler drives from start, m (to 0.5 m before "
                                          "the far end)", lo=0.5, hi=200.0, path="inspection")
    min_speed: float = _f(0.05, "inspection: slowest cruising speed, m/s (speed is the fastest)", lo=0.01,
                          hi=5.0, path="inspection")
    accel: float = _f(0.15, "inspection: the crawler's acceleration when it starts, stops or changes speed, m/s^2 "
                            "(it peaks at 1.5 times this)", lo=0.01, hi=5.0, path="inspection")
    stop_min_s: float = _f(1.0, "inspection: shortest stop at a joint, a defect or after a reverse, s", lo=0.3,
                           hi=600.0, path="inspection")
    stop_max_s: float = _f(10.0, "inspection: longest stop, s (unless its head turns need longer even at "
                                 "turn_rate_max)", lo=0.3, hi=600.0, path="inspection")
    joint_stops: float = _f(0.5, "inspection: chance of stopping at each joint", lo=0.0, hi=1.0,
                            path="inspection")
    head_yaw_deg: float = _f(90.0, "inspection: the pan-tilt head's yaw limit, +-degrees from straight ahead",
                             lo=0.0, hi=90.0, path="inspection")
    head_pitch_deg: float = _f(45.0, "inspection: the pan-tilt head's pitch limit, +-degrees from horizontal",
                               lo=0.0, hi=60.0, path="inspection")
    turn_rate_min: float = _f(10.0, "inspection: slowest head turn, degrees/s (of yaw and pitch together)",
                              lo=1.0, hi=360.0, path="inspection")
    turn_rate_max: float = _f(30.0, "inspection: fastest head turn, degrees/s", lo=1.0, hi=360.0,
                              path="inspection")
    reverses: float = _f(0.15, "inspection: chance of a short reverse (0.2-0.6 m) after each stop", lo=0.0,
                         hi=1.0, path="inspection")
    jolt_deg: float = _f(2.5, "inspection: largest pitch bump of a jolt over debris or sediment, degrees",
                         lo=0.0, hi=20.0, path="inspection")
    jolt_m: float = _f(0.015, "inspection: largest height bump of a jolt, m", lo=0.0, hi=0.2, path="inspection")
    sediment_jolts: float = _f(0.4, "inspection: jolts per metre driven over sediment (debris: one per rock)",
                               lo=0.0, hi=20.0, path="inspection")


@dataclass
class LightingConfig:
    lamp_power: float = _f(40.0, "headlamp power, W", lo=0.0, hi=1e5)
    lamp_spot_deg: float = _f(100.0, "headlamp cone angle, degrees", lo=1.0, hi=180.0)
    lamp_blend: float = _f(0.5, "headlamp edge softness (0 hard, 1 soft)", lo=0.0, hi=1.0)
    lamp_offset: str = _f("0,0.06,0.02", "headlamp position in camera axes x,y,z (OpenGL: y up), m")
    uneven: float = _f(0.0, "uneven lighting 0..1: lamp aimed off-axis plus a weaker second lamp", lo=0.0, hi=1.0)
    extra_lights: int = _f(0, "number of dim point lights hung along the culvert", lo=0, hi=100)
    ambient: float = _f(0.0, "world light strength inside the culvert (0 = dark)", lo=0.0, hi=10.0)


@dataclass
class RenderConfig:
    engine: str = _f("cycles", "renderer: Cycles (CPU, path traced), or workbench: fast, only the truth is "
                               "rendered (Workbench) and the picture is shaded from it (direct lamp light, "
                               "flat albedo with procedural stains)",
                     choices=("cycles", "workbench"))
    samples: int = _f(4, "Cycles samples per pixel (adaptive sampling stops earlier)", lo=1, hi=100000)
    adaptive_threshold: float = _f(0.05, "Cycles adaptive sampling noise threshold (0 = off)", lo=0.0, hi=1.0)
    denoise: bool = _f(True, "Cycles OpenImageDenoise")
    max_bounces: int = _f(2, "Cycles light bounces", lo=0, hi=128)
    threads: int = _f(0, "render threads (0 = all cores)", lo=0, hi=1024)


@dataclass
class SceneConfig:
    seed: int = _f(0, "random seed: the same seed and settings give the same scene, poses and pixels", lo=0,
                   hi=2**31 - 1)
    culvert: CulvertConfig = field(default_factory=CulvertConfig)
    defects: DefectConfig = field(default_factory=DefectConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    degrade: str = _f("realistic", "camera realism preset", choices=tuple(degrade.PRESETS))
    camera_model: dict = _f(None, "camera realism overrides on top of the preset (see synth/degrade.py)")

    SECTIONS = ("culvert", "defects", "camera", "lighting", "render")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def record(self) -> dict:
        """``to_dict()`` as a dataset records it (scene.json, its folder's marker): without the parameters of
        another camera path than its own, which do nothing here (so a path's records stay as they were before
        another path's parameters existed). ``from_dict`` reads it back to the same scene."""
        data = self.to_dict()
        for section in self.SECTIONS:
            for f in fields({f.name: f for f in fields(SceneConfig)}[section].default_factory):
                if f.metadata.get("path") not in (None, self.camera.trajectory):
                    del data[section][f.name]
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "SceneConfig":
        """Inverse of ``to_dict``; unknown keys raise ``ConfigError``."""
        data = dict(data)
        kwargs = {}
        for name in cls.SECTIONS:
            section_cls = {f.name: f for f in fields(cls)}[name].default_factory
            part = data.pop(name, {}) or {}
            known = {f.name for f in fields(section_cls)}
            unknown = set(part) - known
            if unknown:
                raise ConfigError(f"unknown parameter {name}.{sorted(unknown)[0]}")
            kwargs[name] = section_cls(**part)
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ConfigError(f"unknown parameter {sorted(unknown)[0]}")
        return cls(**kwargs, **data)

    @property
    def resolution_wh(self) -> tuple[int, int]:
        return parse_resolution(self.camera.resolution)

    def camera_realism(self) -> degrade.DegradeConfig:
        return degrade.preset(self.degrade, **(self.camera_model or {}))


PAN_CREEP = 0.5
"""While panning, the vehicle creeps forward at this fraction of its speed (a pan without any translation could
not be reconstructed from any pair)."""


def forward_speed(camera: CameraConfig) -> float:
    """Forward speed along the culvert, m/s."""
    return camera.speed * (PAN_CREEP if camera.trajectory == "pan" else 1.0)


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ConfigError(f"camera.resolution must look like 256x144, got {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192) or w < h:
        raise ConfigError(f"camera.resolution must be landscape, 16..8192 px a side, got {text!r}")
    return w, h


def parse_vector(text: str, name: str, n: int = 3) -> np.ndarray:
    try:
        v = np.array([float(x) for x in str(text).split(",")])
    except ValueError:
        v = np.array([])
    if v.shape != (n,):
        raise ConfigError(f"{name} must be {n} comma-separated numbers, got {text!r}")
    return v


def validate(config: SceneConfig) -> None:
    """Check every set field against its documented type, choices and bounds; raise ``ConfigError``."""
    def check(obj, prefix):
        for f in fields(obj):
            value, meta = getattr(obj, f.name), f.metadata
            name = f"{prefix}{f.name}"
            if value is None or not meta:
                continue
            if meta.get("choices") and value not in meta["choices"]:
                raise ConfigError(f"{name} must be one of {', '.join(meta['choices'])}, got {value!r}")
            if meta.get("lo") is not None:
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                    raise ConfigError(f"{name} must be a number, got {value!r}")
                if "int" in str(f.type) and "float" not in str(f.type) and int(value) != value:
                    raise ConfigError(f"{name} must be a whole number, got {value!r}")
                if not meta["lo"] <= value <= meta["hi"]:
                    raise ConfigError(f"{name} must be in [{meta['lo']}, {meta['hi']}], got {value!r}")
    check(config, "")
    for name in SceneConfig.SECTIONS:
        check(getattr(config, name), f"{name}.")
    parse_resolution(config.camera.resolution)
    parse_vector(config.lighting.lamp_offset, "lighting.lamp_offset")
    if config.defects.items is not None and not isinstance(config.defects.items, list):
        raise ConfigError("defects.items must be a list of defects")
    realism = config.camera_realism()
    realism.validate()
    w, h = config.resolution_wh
    if realism.anamorphic and (w % 16 or 9 * w != 16 * h):
        raise ConfigError(f"camera.resolution must be 16:9 with a width divisible by 16 for an anamorphic camera "
                          f"(degrade.anamorphic: a 4:3 sensor 3/4 as wide), e.g. 256x144 or 1024x576, got "
                          f"{config.camera.resolution!r}")


def _rng(seed: int, name: str) -> np.random.Generator:
    """An independent random stream per field name."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def resolve(config: SceneConfig) -> SceneConfig:
    """Validate, then fill every ``None`` from the seed. Defect items are drawn in ``synth.geometry``."""
    validate(config)
    c = SceneConfig.from_dict(config.to_dict())
    s = c.seed
    cv, cam, d = c.culvert, c.camera, c.defects
    if cv.shape == "circular":
        cv.diameter = cv.diameter or round(float(_rng(s, "diameter").uniform(0.9, 2.4)), 3)
        cv.width = cv.height = None
        rise, span = cv.diameter, cv.diameter
    else:
        cv.width = cv.width or round(float(_rng(s, "width").uniform(1.2, 3.0)), 3)
        cv.height = cv.height or round(float(_rng(s, "height").uniform(0.9, 2.4)), 3)
        cv.diameter = None
        rise, span = cv.height, cv.width
        if 2 * cv.haunch >= min(cv.width, cv.height):
            raise ConfigError("culvert.haunch must be less than half the smaller of width and height")
    cv.material = cv.material or str(_rng(s, "material").choice(["concrete", "concrete", "steel"]))
    cv.segment_length = cv.segment_length or (2.4 if cv.material == "concrete" else 6.0)
    cv.invert = cv.invert or str(_rng(s, "invert").choice(["none", "sediment", "water"]))
    cv.invert_depth = cv.invert_depth or round(float(_rng(s, "invert_depth").uniform(0.05, 0.15)) * rise, 3)
    if cv.invert_depth > 0.3 * rise:
        raise ConfigError(f"culvert.invert_depth must be at most 30% of the rise ({0.3 * rise:.2f} m)")
    cam.camera_height = cam.camera_height or round(float(_rng(s, "camera_height").uniform(0.40, 0.55)) * rise, 3)
    floor = cv.invert_depth if cv.invert != "none" else 0.0
    if not floor + 0.05 < cam.camera_height < rise - 0.05:
        raise ConfigError(f"camera.camera_height must be between the floor ({floor:.2f} m) and the crown "
                          f"({rise:.2f} m) with 5 cm to spare, got {cam.camera_height}")
    if cam.lateral_offset is None:
        cam.lateral_offset = round(float(_rng(s, "lateral_offset").uniform(-0.05, 0.05)) * span, 3)
    if abs(cam.lateral_offset) > 0.3 * span:
        raise ConfigError(f"camera.lateral_offset must be within 30% of the span ({0.3 * span:.2f} m)")
    if cam.pitch_deg is None:
        cam.pitch_deg = round(float(_rng(s, "pitch_deg").uniform(-4, 4)), 2)
    if cam.focal_mm is None:
        cam.focal_mm = round(18.0 / np.tan(np.radians(cam.fov_deg) / 2), 4)
    if cam.trajectory == "inspection":
        _resolve_run_distance(cam, cv.length)
    else:
        if cam.frames is None:
            cam.frames = DEFAULT_FRAMES
        travel = forward_speed(cam) * (cam.frames - 1) / cam.fps
        if cam.start + travel > cv.length - 0.5:
            raise ConfigError(f"camera path ends at {cam.start + travel:.1f} m, past the culvert's length "
                              f"({cv.length} m, less 0.5 m): fewer frames, a lower speed or a longer culvert")
    for name, lo, hi in (("corrosion_patches", 1, 3), ("poles", 1, 2), ("dents", 0, 1), ("debris", 0, 3)):
        if getattr(d, name) is None:
            setattr(d, name, int(_rng(s, name).integers(lo, hi + 1)))
    if cam.trajectory == "inspection":
        _resolve_run_frames(c)
    return c


def _resolve_run_distance(cam: CameraConfig, length: float) -> None:
    """An inspection run's own checks, and its distance (to 0.5 m before the far end when unset)."""
    for low, high in (("min_speed", "speed"), ("stop_min_s", "stop_max_s"), ("turn_rate_min", "turn_rate_max")):
        if getattr(cam, low) > getattr(cam, high):
            raise ConfigError(f"camera.{low} must be at most camera.{high} ({getattr(cam, high)}), "
                              f"got {getattr(cam, low)}")
    room = round(length - 0.5 - cam.start, 3)
    if cam.run_distance is None:
        if room < 0.5:
            raise ConfigError(f"camera.start must leave at least 1 m before the culvert's far end ({length} m) "
                              f"for an inspection run, got {cam.start}")
        cam.run_distance = room
    elif cam.run_distance > room:
        raise ConfigError(f"camera.run_distance must end 0.5 m before the culvert's far end: at most {room} m "
                          f"from camera.start {cam.start}, got {cam.run_distance}")


def _resolve_run_frames(c: SceneConfig) -> None:
    """Plan the inspection run (its defects drawn from ``c`` as the dataset will draw them) -> ``camera.frames``:
    the whole run when unset; a larger number than the run lasts is an error."""
    from .geometry import Culvert
    from .trajectory import plan_run

    cam = c.camera
    run = plan_run(c, Culvert(c))
    whole = run.frame_count(cam.fps)
    if cam.frames is None:
        cam.frames = whole
    elif cam.frames > whole:
        raise ConfigError(f"camera.frames must be at most {whole}: the inspection run lasts {run.duration:.1f} s "
                          f"({whole} frames at {cam.fps:g} fps), got {cam.frames}; drive farther "
                          f"(camera.run_distance, culvert.length) or ask for fewer frames")


def flat_fields() -> list[tuple[str, str, dataclasses.Field]]:
    """(section, name, field) of every scalar parameter, for building command-line flags."""
    out = [("", f.name, f) for f in fields(SceneConfig) if f.name not in SceneConfig.SECTIONS
           and f.name not in ("camera_model",)]
    for name in SceneConfig.SECTIONS:
        section_cls = {f.name: f for f in fields(SceneConfig)}[name].default_factory
        out += [(name, f.name, f) for f in fields(section_cls) if f.name != "items"]
    return out


def with_overrides(config: SceneConfig, overrides: dict[str, Any]) -> SceneConfig:
    """A copy of ``config`` with flat ``{field_name: value}`` overrides (None values are ignored)."""
    data = config.to_dict()
    index = {name: section for section, name, _ in flat_fields()}
    for name, value in overrides.items():
        if value is None:
            continue
        if name not in index:
            raise ConfigError(f"unknown parameter {name}")
        (data[index[name]] if index[name] else data)[name] = value
    return SceneConfig.from_dict(data)
