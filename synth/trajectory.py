"""Camera paths of an inspection vehicle: dolly, pan and tilt, with vehicle jitter (pure numpy).

Poses are (4, 4) camera-to-world matrices with Blender/OpenGL camera axes (``c2w_gl``, see
``cipher_addon/core/base/conventions.py``), one per frame at time ``i / fps``.
"""
from __future__ import annotations

import numpy as np

from .config import SceneConfig, _rng, forward_speed
from .geometry import Culvert


def look_rotation(forward: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(3,) viewing direction -> (3, 3) rotation whose columns are the camera's x (right), y (up), z (back)."""
    f = forward / np.linalg.norm(forward)
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(x, f), -f], axis=1)


def axis_angle(axis, deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def _direction(yaw_deg, pitch_deg) -> np.ndarray:
    """Unit vector: yaw from +Y toward +X (clockwise seen from above), pitch up from horizontal."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    return np.array([np.sin(y) * np.cos(p), np.cos(y) * np.cos(p), np.sin(p)])


def _jitter(rng: np.random.Generator, t: np.ndarray, amplitude: float, dims: int) -> np.ndarray:
    """Smooth vehicle shake: per axis a sum of three sinusoids (0.3-3 Hz) of random phase, (T, dims)."""
    freqs = rng.uniform(0.3, 3.0, (dims, 3))
    phases = rng.uniform(0, 2 * np.pi, (dims, 3))
    weights = rng.uniform(0.5, 1.0, (dims, 3))
    w = weights / weights.sum(axis=1, keepdims=True)
    return amplitude * np.einsum("dk,tdk->td", w, np.sin(2 * np.pi * freqs * t[:, None, None] + phases))


def camera_poses(config: SceneConfig, culvert: Culvert) -> np.ndarray:
    """(N, 4, 4) c2w_gl poses of the resolved ``config``'s trajectory."""
    cam = config.camera
    n = cam.frames
    t = np.arange(n) / cam.fps
    progress = t / t[-1] if n > 1 else np.zeros(1)
    speed = forward_speed(cam)
    pos = np.stack([np.full(n, cam.lateral_offset), cam.start + speed * t, np.full(n, cam.camera_height)], -1)
    yaw = np.zeros(n)
    pitch = np.full(n, cam.pitch_deg)
    if cam.trajectory == "pan":
        yaw = cam.pan_deg * (progress - 0.5)
    elif cam.trajectory == "tilt":
        target = _tilt_target(culvert, pos[-1])
        d = target - pos[0]
        goal_yaw = np.degrees(np.arctan2(d[0], d[1]))
        goal_pitch = np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1])))
        # Turn diagonally toward the defect by at most tilt_deg, smoothly (ease in and out).
        turn = np.hypot(goal_yaw, goal_pitch - cam.pitch_deg)
        frac = min(1.0, cam.tilt_deg / turn) if turn > 0 else 0.0
        ease = 0.5 - 0.5 * np.cos(np.pi * progress)
        yaw = frac * goal_yaw * ease
        pitch = cam.pitch_deg + frac * (goal_pitch - cam.pitch_deg) * ease
    rng = _rng(config.seed, "jitter")
    pos = pos + _jitter(rng, t, cam.jitter_m, 3)
    shake = _jitter(rng, t, cam.jitter_deg, 3)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        R = look_rotation(_direction(yaw[i] + shake[i, 0], pitch[i] + shake[i, 1]))
        poses[i, :3, :3] = R @ axis_angle([0, 0, 1], shake[i, 2])  # roll about the optical axis
        poses[i, :3, 3] = pos[i]
    return poses


def _tilt_target(culvert: Culvert, end: np.ndarray) -> np.ndarray:
    """The first pole (else any defect) ahead of the path's end, else a point on the upper right wall."""
    ahead = [d for d in culvert.defects if d.y > end[1] + 0.3]
    ahead.sort(key=lambda d: (d.kind != "pole", d.y))
    if ahead:
        rec = {r["instance"]: r for r in culvert.defect_records()}[ahead[0].instance]
        return np.array(rec["position"])
    xz, _ = culvert.profile.point(np.array([culvert.profile.perimeter / 6]))
    return np.array([xz[0, 0], end[1] + 2.0, xz[0, 1]])
