"""The culvert's lights (pure numpy): one definition used by the Blender scene, and the fast mode's shading.

The fast mode (``--engine workbench``) renders only the truth with Blender (Workbench, flat); its picture is
shaded here from that truth: Lambertian albedo per label with procedural stains, lit directly by the same
lamps as in Cycles (spot cone, inverse-square falloff, no shadows, no bounce light).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cipher_addon.core.base.conventions import unproject
from ..cipher_addon.core.base.labels import LABEL_ID
from .config import SceneConfig, parse_vector
from .geometry import Culvert

LAMP_COLOUR = (1.0, 0.96, 0.9)
HANGING_COLOUR = (1.0, 0.85, 0.6)
DAYLIGHT = (0.75, 0.82, 0.95)


@dataclass(frozen=True)
class Lamp:
    """A spot fixed to the camera (``position`` in OpenGL camera axes, aimed ``yaw_deg`` right and
    ``pitch_deg`` up of the view direction) or a point light hanging in the world (``position`` in world
    coordinates). Power in watts, as Blender's ``energy``."""
    kind: str
    power: float
    position: tuple
    colour: tuple
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    spot_deg: float = 180.0
    blend: float = 0.0

    @property
    def local_rotation(self) -> np.ndarray:
        """(3, 3) rotation of a camera-fixed spot in camera axes; Blender Euler XYZ (pitch, -yaw, 0)."""
        p, y = np.radians(self.pitch_deg), np.radians(-self.yaw_deg)
        rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
        ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
        return ry @ rx


def lamps(config: SceneConfig, culvert: Culvert) -> list[Lamp]:
    """The headlamp (and its uneven companion) and the hanging lights of ``config``."""
    li = config.lighting
    offset = parse_vector(li.lamp_offset, "lighting.lamp_offset")
    spot = dict(spot_deg=li.lamp_spot_deg, blend=li.lamp_blend, colour=LAMP_COLOUR)
    out = [Lamp("spot", li.lamp_power, tuple(offset), yaw_deg=li.uneven * 18.0, pitch_deg=-li.uneven * 10.0, **spot)]
    if li.uneven > 0:
        out.append(Lamp("spot", li.lamp_power * 0.35 * li.uneven, tuple(offset * [-1, 1, 1] + [-0.08, 0, 0]),
                        yaw_deg=-li.uneven * 25.0, pitch_deg=li.uneven * 12.0, **spot))
    for k in range(li.extra_lights):
        y = culvert.length * (k + 1) / (li.extra_lights + 1)
        out.append(Lamp("point", 6.0, (0.0, y, 0.85 * culvert.profile.rise), HANGING_COLOUR))
    return out


def world_light(config: SceneConfig) -> tuple[tuple, float]:
    """(colour, strength) of the world: daylight beyond open ends, else the ambient level."""
    if config.culvert.ends == "open":
        return DAYLIGHT, 2.0
    return (1.0, 1.0, 1.0), config.lighting.ambient


# Linear albedo per label for the fast mode.
ALBEDO = {"wall": (0.30, 0.29, 0.26), "joint": (0.18, 0.17, 0.15), "corrosion": (0.30, 0.12, 0.04),
          "pole": (0.32, 0.15, 0.06), "sediment": (0.20, 0.16, 0.11), "water": (0.04, 0.04, 0.03),
          "deformation": (0.30, 0.29, 0.26), "debris": (0.22, 0.20, 0.17), "background": (0.0, 0.0, 0.0)}
STEEL_WALL = (0.36, 0.37, 0.36)


def _value_noise(points: np.ndarray, cell: float, seed: int) -> np.ndarray:
    """(N, 3) world points -> (N,) smooth value noise in [0, 1) with features of ``cell`` metres: random
    values at the corners of a cubic lattice (hashed from the seed), interpolated with smoothstep weights."""
    q = points / cell
    base = np.floor(q).astype(np.int64)
    f = q - base
    f = f * f * (3 - 2 * f)
    # Per-axis hash terms of the lower and upper lattice planes; a corner's hash XORs one of each.
    terms = [(base[:, a] * m, (base[:, a] + 1) * m) for a, m in enumerate((73856093, 19349663, 83492791))]
    salt = seed * 2654435761

    def value(i, j, k):
        h = terms[0][i] ^ terms[1][j] ^ terms[2][k] ^ salt
        h = (h ^ (h >> 13)) * 1274126177
        return ((h ^ (h >> 16)) & 0xFFFF) / 65536.0

    def lerp(a, b, t):
        return a + (b - a) * t

    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    return lerp(*(lerp(*(lerp(value(0, j, k), value(1, j, k), fx) for j in (0, 1)), fy) for k in (0, 1)), fz)


def _stains(points: np.ndarray, seed: int) -> np.ndarray:
    """(N, 3) world points -> (N,) albedo multiplier in about [0.1, 3], mean about 1: large stains, mottling
    and grain (value noise at 40, 8 and 2 cm, multiplied), non-repeating."""
    big, mid, grain = (_value_noise(points, cell, seed + k) for k, cell in enumerate((0.4, 0.08, 0.02)))
    return (0.3 + 1.2 * big) * (0.55 + 0.9 * mid) * (0.6 + 0.8 * grain)


def shade(depth: np.ndarray, labels: np.ndarray, K: np.ndarray, c2w_gl: np.ndarray, config: SceneConfig,
          culvert: Culvert) -> np.ndarray:
    """Fast-mode picture: (H, W) z-depth (0 = none) and labels -> (H, W, 3) float32 linear radiance."""
    h, w = depth.shape
    pts = unproject(depth, K, c2w_gl).reshape(h, w, 3)
    valid = depth > 0
    du, dv = np.gradient(pts, axis=1), np.gradient(pts, axis=0)
    normal = np.cross(du, dv)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    to_camera = c2w_gl[:3, 3] - pts
    normal *= np.where(np.sum(normal * to_camera, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    palette = np.zeros((256, 3))
    for name, colour in ALBEDO.items():
        steel_wall = name in ("wall", "deformation") and config.culvert.material == "steel"
        palette[LABEL_ID[name]] = STEEL_WALL if steel_wall else colour
    albedo = palette[labels]
    albedo[valid] *= _stains(pts[valid], config.seed)[:, None]
    radiance = np.zeros((h, w, 3))
    for lamp in lamps(config, culvert):
        if lamp.kind == "spot":
            pos = (c2w_gl @ [*lamp.position, 1.0])[:3]
            axis = c2w_gl[:3, :3] @ lamp.local_rotation @ [0.0, 0.0, -1.0]
        else:
            pos, axis = np.asarray(lamp.position, float), None
        d = pts - pos
        r2 = np.maximum(np.sum(d * d, axis=-1), 1e-6)
        d /= np.sqrt(r2)[..., None]
        cos_in = np.clip(-np.sum(normal * d, axis=-1), 0, None)
        cone = np.ones((h, w))
        if axis is not None:
            cos_half = np.cos(np.radians(lamp.spot_deg) / 2)
            t = (d @ axis - cos_half) / max(lamp.blend * (1 - cos_half), 1e-6)
            cone = np.clip(t, 0, 1) ** 2 * (3 - 2 * np.clip(t, 0, 1))
        intensity = lamp.power / (4 * np.pi)  # W/sr, as Blender's point and spot lights
        radiance += (intensity * cone * cos_in / r2)[..., None] * np.asarray(lamp.colour) * albedo / np.pi
    sky, strength = world_light(config)
    radiance += albedo * strength * 0.05 * np.asarray(sky)  # a little world light reaches the walls
    radiance[~valid] = np.asarray(sky) * strength
    return radiance.astype(np.float32)
