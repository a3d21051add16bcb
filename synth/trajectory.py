"""Camera paths of an inspection vehicle: dolly, pan, tilt and a CCTV crawler's inspection run, with vehicle
jitter (pure numpy).

Poses are (4, 4) camera-to-world matrices with Blender/OpenGL camera axes (``c2w_gl``, see
``cipher_addon/core/base/conventions.py``), one per frame at time ``i / fps``.

An inspection run (``plan_run``) is planned in continuous time as events that tile it: the crawler drives
(rest to rest, cruising at speeds between ``min_speed`` and ``speed``, every change of speed a smoothstep of
its velocity, so position, velocity and acceleration never jump), stops before joints and defects, where the
pan-tilt head turns toward each defect, holds and turns back (its yaw and pitch eased in the same way), now
and then reverses a little, and jolts (fast pitch and height bumps) where it passes debris or drives over
sediment. The frames sample it at ``i / fps``; ``Run.records`` is the truth written to ``scene.json``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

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
    if cam.trajectory == "inspection":
        return _inspection_poses(config, culvert)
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
    return _assemble(pos, yaw, pitch, shake)


def _assemble(pos: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, shake: np.ndarray) -> np.ndarray:
    """(N, 3) positions, (N,) view yaw and pitch (degrees, as ``_direction``), (N, 3) shake (yaw, pitch, roll;
    degrees) -> (N, 4, 4) c2w_gl poses."""
    poses = np.tile(np.eye(4), (len(pos), 1, 1))
    for i in range(len(pos)):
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


# ------------------------------------------------------------------------------------------ inspection runs
HEAD_RAMP_S = 0.2
"""The pan-tilt head speeds up to its turning rate, and slows to rest, in this time, s."""
MIN_RAMP_S = 0.5
"""The crawler's shortest change of speed, s: small changes are eased over this long (bounded jerk)."""
MIN_DRIVE_M = 0.5
"""Stops closer together than this along the axis are one stop (at the first)."""
MIN_EVENT_S = 0.3
"""Pauses shorter than this are folded into a neighbour, and jolts keep this far from others and from the ends of
their drive: every event lasts at least this long (and so holds a frame at 3.4 fps and more)."""
LOOK_S = (0.5, 2.0)
"""How long the head holds on a defect, s."""
JOINT_BACK_M = (0.5, 1.5)
"""The crawler stops this far before a joint (its ring ahead in view), m."""
DEFECT_BACK_M = (0.8, 2.0)
"""... and this far before a defect, m; farther when the head could not pitch to it from there."""
REVERSE_M = (0.2, 0.6)
"""Length of a reverse, m."""
JOLT_S = (0.3, 0.5)
"""Length of a jolt, s."""
EVENT_KINDS = ("drive", "stop", "turn_toward", "look", "turn_back", "reverse", "jolt")


class _Motion:
    """A 1-D motion x(t) from rest, as phases in which the velocity eases from v0 to v1 by a smoothstep: x, its
    velocity and its acceleration are continuous; the jerk is at most 6 |v1 - v0| / duration**2."""

    def __init__(self, x0: float = 0.0):
        self.t0, self.T, self.v0, self.v1, self.x0 = [], [], [], [], []
        self.end_t, self.end_x, self.end_v = 0.0, float(x0), 0.0

    def add(self, duration: float, v1: float) -> None:
        """Append a phase of ``duration`` s ending at velocity ``v1`` (units/s); zero-length phases are dropped."""
        if duration <= 1e-9:
            return
        self.t0.append(self.end_t)
        self.T.append(duration)
        self.v0.append(self.end_v)
        self.v1.append(v1)
        self.x0.append(self.end_x)
        self.end_x += duration * (self.end_v + v1) / 2
        self.end_t += duration
        self.end_v = v1

    def _at(self, t):
        if not self.t0:
            z = np.zeros(np.shape(t))
            return z, z, z, z, z + self.end_x
        t = np.asarray(t, float)
        i = np.clip(np.searchsorted(self.t0, t, side="right") - 1, 0, len(self.t0) - 1)
        T, v0, v1 = (np.asarray(a)[i] for a in (self.T, self.v0, self.v1))
        u = np.clip((t - np.asarray(self.t0)[i]) / T, 0.0, 1.0)
        return u, T, v0, v1, np.asarray(self.x0)[i]

    def x(self, t) -> np.ndarray:
        """(T,) s -> (T,) position (constant before the first phase and after the last)."""
        u, T, v0, v1, x0 = self._at(t)
        return x0 + T * (v0 * u + (v1 - v0) * (u ** 3 - u ** 4 / 2))

    def v(self, t) -> np.ndarray:
        """(T,) s -> (T,) velocity."""
        u, _, v0, v1, _ = self._at(t)
        return v0 + (v1 - v0) * u * u * (3 - 2 * u)


def _turn_arc(theta: float, rate: float) -> _Motion:
    """The head's progress (degrees along its turn, 0 -> ``theta``) at ``rate`` deg/s, eased over HEAD_RAMP_S;
    a turn too short to reach ``rate`` peaks at theta / HEAD_RAMP_S."""
    rate = min(rate, theta / HEAD_RAMP_S)
    arc = _Motion()
    arc.add(HEAD_RAMP_S, rate)
    arc.add(theta / rate - HEAD_RAMP_S, rate)
    arc.add(HEAD_RAMP_S, 0.0)
    return arc


def _turn_seconds(theta: float, rate: float) -> float:
    """How long ``_turn_arc(theta, rate)`` takes, s."""
    return theta / min(rate, theta / HEAD_RAMP_S) + HEAD_RAMP_S


def _move_phases(distance: float, speeds, weights, accel: float) -> tuple[list, list]:
    """A rest-to-rest move of ``distance`` > 0 m cruising at ``speeds`` (m/s) in turn, the cruise distances in
    proportion to ``weights`` -> ([(duration s, velocity at its end m/s)], the cruise speeds used). Each change of
    speed takes max(|dv| / accel, MIN_RAMP_S); sections are dropped from the end while the ramps alone would
    overshoot, and a move too short for one is driven at the fastest speed that fits."""
    for k in range(len(speeds), 0, -1):
        v, w = list(speeds[:k]), np.asarray(weights[:k], float)
        levels = [0.0, *v, 0.0]
        ramps = [max(abs(b - a) / accel, MIN_RAMP_S) for a, b in zip(levels, levels[1:])]
        rest = distance - sum(r * (a + b) / 2 for r, a, b in zip(ramps, levels, levels[1:]))
        if rest >= 0:
            phases = []
            for i in range(k):
                phases += [(ramps[i], v[i]), (w[i] / w.sum() * rest / v[i], v[i])]
            return phases + [(ramps[-1], 0.0)], v
    fits = np.sqrt(accel * distance) if np.sqrt(distance / accel) >= MIN_RAMP_S else distance / MIN_RAMP_S
    v = min(float(speeds[0]), float(fits))
    ramp = max(v / accel, MIN_RAMP_S)
    return [(ramp, v), (distance / v - ramp, v), (ramp, 0.0)], [v]


@dataclass
class _Event:
    """One part of a run, [t0, t1) seconds. ``info``: what scene.json records beside the kind, times, frames and
    distances. ``head``: () at rest, (view,) held, or (from, to, arc) turning, views (yaw, pitch) in degrees.
    ``jolt``: () or (pitch amplitude deg, height amplitude m)."""
    kind: str
    t0: float
    t1: float
    info: dict = field(default_factory=dict)
    head: tuple = ()
    jolt: tuple = ()


@dataclass
class _Stop:
    """A planned stop: where (m along the axis), why (joint, defect, end), for how long (s, before its turns are
    fitted in), and the defects to look at there: (instance, (3,) position m, rate deg/s, look s)."""
    y: float
    at: list
    duration: float
    joints: list = field(default_factory=list)
    targets: list = field(default_factory=list)
    split: float = 0.5


@dataclass
class Run:
    """A planned inspection run: events tiling [0, duration) s, the crawler's motion along the axis (m) and the
    head's rest pitch (degrees)."""
    events: list
    motion: _Motion
    rest_pitch: float
    duration: float

    def frame_count(self, fps: float) -> int:
        """How many frames the whole run holds: those at ``i / fps`` < duration."""
        n = max(int(np.ceil(self.duration * fps)), 1)
        while n > 1 and (n - 1) / fps >= self.duration:
            n -= 1
        while n / fps < self.duration:
            n += 1
        return n

    def _event_index(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted([e.t0 for e in self.events], t, side="right") - 1, 0, len(self.events) - 1)

    def sample(self, t) -> dict:
        """(T,) s -> (T,) arrays: ``y`` (m along the axis), ``v`` (m/s), ``yaw`` and ``pitch`` (the head's view,
        degrees, as ``_direction``), ``jolt_pitch`` (degrees) and ``jolt_height`` (m)."""
        t = np.asarray(t, float)
        out = {"y": self.motion.x(t), "v": self.motion.v(t), "yaw": np.zeros(len(t)),
               "pitch": np.full(len(t), float(self.rest_pitch)), "jolt_pitch": np.zeros(len(t)),
               "jolt_height": np.zeros(len(t))}
        index = self._event_index(t)
        for k in np.unique(index):
            e, m = self.events[k], index == k
            if len(e.head) == 1:
                out["yaw"][m], out["pitch"][m] = e.head[0]
            elif e.head:
                a, b, arc = e.head
                f = arc.x(t[m] - e.t0) / arc.end_x
                out["yaw"][m] = a[0] + (b[0] - a[0]) * f
                out["pitch"][m] = a[1] + (b[1] - a[1]) * f
            if e.jolt:
                x = np.pi * np.clip((t[m] - e.t0) / (e.t1 - e.t0), 0, 1)
                # Nose up as the front climbs, down as it drops (peak = amplitude), and up and down again.
                out["jolt_pitch"][m] = e.jolt[0] * np.sin(x) ** 3 * np.cos(x) / (3 ** 1.5 / 16)
                out["jolt_height"][m] = e.jolt[1] * np.sin(x) ** 2
        return out

    def records(self, fps: float, frames: int) -> list[dict]:
        """The events of the run's first ``frames`` frames, for scene.json: ``kind``, frames [start_frame,
        end_frame) (those at ``i / fps`` in the event), ``start_s`` / ``end_s``, ``y_m`` (distance along the axis
        at its start and end) and the event's own fields. They tile the frames; the last ends with them."""
        t = np.arange(frames) / fps
        first = np.searchsorted(t, [e.t0 for e in self.events], side="left")
        kept = [k for k in range(len(self.events)) if k == 0 or first[k] < frames]
        out = []
        for j, k in enumerate(kept):
            e = self.events[k]
            end_frame = int(first[kept[j + 1]]) if j + 1 < len(kept) else frames
            end_s = e.t1 if j + 1 < len(kept) else min(e.t1, frames / fps)
            y = self.motion.x(np.array([e.t0, end_s]))
            out.append({"kind": e.kind, "start_frame": int(first[k]), "end_frame": end_frame,
                        "start_s": round(e.t0, 4), "end_s": round(end_s, 4), "y_m": [round(float(v), 6) for v in y],
                        **e.info})
        return out


def _view(position: np.ndarray, target: np.ndarray, cam) -> tuple[tuple[float, float], bool]:
    """The head's (yaw, pitch) in degrees aiming from ``position`` at ``target`` (both (3,), m), within its
    limits -> (view, whether a limit cut it)."""
    d = np.asarray(target, float) - position
    yaw = float(np.degrees(np.arctan2(d[0], d[1])))
    pitch = float(np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1]))))
    view = (float(np.clip(yaw, -cam.head_yaw_deg, cam.head_yaw_deg)),
            float(np.clip(pitch, -cam.head_pitch_deg, cam.head_pitch_deg)))
    return view, view != (yaw, pitch)


def _stops(config: SceneConfig, culvert: Culvert, y0: float, y_end: float) -> list[_Stop]:
    """Where the crawler stops between ``y0`` and ``y_end`` (m), in order; the last is the run's end. Every draw
    is per joint or per defect (its own stream), so a setting that drops one stop leaves the others alone."""
    cam, seed = config.camera, config.seed
    stops = []
    n = len(culvert.joints)
    rng = _rng(seed, "inspection_joints")
    chance, back, wait = rng.uniform(size=n), rng.uniform(*JOINT_BACK_M, n), rng.uniform(size=n)
    for j, jy in enumerate(culvert.joints):
        if chance[j] < cam.joint_stops and y0 < jy and jy - back[j] <= y_end:
            stops.append(_Stop(max(float(jy - back[j]), y0), ["joint"],
                               cam.stop_min_s + wait[j] * (cam.stop_max_s - cam.stop_min_s), joints=[float(jy)]))
    records = {r["instance"]: r for r in culvert.defect_records()}
    m = len(culvert.defects)
    rng = _rng(seed, "inspection_defects")
    back, wait, rate, look, split = (rng.uniform(*DEFECT_BACK_M, m), rng.uniform(size=m), rng.uniform(size=m),
                                     rng.uniform(*LOOK_S, m), rng.uniform(0.2, 0.8, m))
    # Near enough below the pitch limit that the head need not be cut by it.
    tan_limit = np.tan(np.radians(max(cam.head_pitch_deg - 2.0, 1.0)))
    for k, d in enumerate(culvert.defects):
        p = np.array(records[d.instance]["position"], float)
        dx, dz = p[0] - cam.lateral_offset, p[2] - cam.camera_height
        need = np.sqrt(max((abs(dz) / tan_limit) ** 2 - dx ** 2, 0.0))
        y = float(p[1] - max(back[k], need))
        if p[1] <= y0 + 0.1 or y > y_end:
            continue
        turn_rate = cam.turn_rate_min + rate[k] * (cam.turn_rate_max - cam.turn_rate_min)
        stops.append(_Stop(max(y, y0), ["defect"], cam.stop_min_s + wait[k] * (cam.stop_max_s - cam.stop_min_s),
                           targets=[(d.instance, p, float(turn_rate), float(look[k]))], split=float(split[k])))
    stops.sort(key=lambda st: st.y)
    end_wait = _rng(seed, "inspection_end").uniform()
    stops.append(_Stop(y_end, ["end"], cam.stop_min_s + end_wait * (cam.stop_max_s - cam.stop_min_s)))
    merged: list[_Stop] = []
    for st in stops:
        if not merged and st.y - y0 < MIN_DRIVE_M:
            st.y = y0
        if merged and st.y - merged[-1].y < MIN_DRIVE_M:
            prev = merged[-1]
            prev.at += [a for a in st.at if a not in prev.at]
            prev.joints += st.joints
            prev.targets += st.targets
            prev.duration = max(prev.duration, st.duration)
            continue
        merged.append(st)
    return merged


def _stop_events(stop: _Stop, t0: float, cam) -> tuple[list[_Event], float]:
    """The events of ``stop`` from time ``t0`` (the crawler at rest throughout) -> (events, their end, s). The
    stop lasts its drawn duration, or as long as its turns need (their rates raised toward turn_rate_max when
    they would not fit in stop_max_s); the time left is a pause before the first turn and one after the last."""
    position = np.array([cam.lateral_offset, stop.y, cam.camera_height])
    rest = (0.0, float(cam.pitch_deg))
    turns = []
    for instance, target, rate, look in stop.targets:
        view, clipped = _view(position, target, cam)
        theta = float(np.hypot(view[0] - rest[0], view[1] - rest[1]))
        if theta >= cam.turn_rate_min * HEAD_RAMP_S:   # a smaller turn could not reach turn_rate_min
            turns.append(dict(instance=instance, target=target, view=view, clipped=clipped, theta=theta, rate=rate,
                              look=look))

    def need() -> float:
        return sum(2 * _turn_seconds(u["theta"], u["rate"]) + u["look"] for u in turns)

    while turns and need() > cam.stop_max_s and any(u["rate"] < cam.turn_rate_max for u in turns):
        for u in turns:
            u["rate"] = min(u["rate"] * 1.05, cam.turn_rate_max)
    info = {"at": stop.at, "joints_y_m": [round(j, 6) for j in stop.joints],
            "instances": [int(target[0]) for target in stop.targets]}
    duration = max(stop.duration, need())
    if not turns:
        return [_Event("stop", t0, t0 + duration, info)], t0 + duration
    pre = (duration - need()) * stop.split
    post = duration - need() - pre
    if pre < MIN_EVENT_S:
        turns[0]["look"] += pre
        pre = 0.0
    if post < MIN_EVENT_S:
        turns[-1]["look"] += post
        post = 0.0
    events, t = [], t0
    if pre > 0:
        events.append(_Event("stop", t, t + pre, info))
        t += pre
    for u in turns:
        target = {"instance": int(u["instance"]), "target_m": [round(float(v), 6) for v in u["target"]]}
        rate = min(u["rate"], u["theta"] / HEAD_RAMP_S)
        turn = _turn_seconds(u["theta"], u["rate"])
        arc = _turn_arc(u["theta"], u["rate"])
        view = tuple(round(v, 6) for v in u["view"])
        events.append(_Event("turn_toward", t, t + turn, {**target, "from_deg": list(rest), "to_deg": list(view),
                                                          "rate_deg_s": round(rate, 6)}, head=(rest, view, arc)))
        t += turn
        events.append(_Event("look", t, t + u["look"], {**target, "view_deg": list(view), "clipped": u["clipped"]},
                             head=(view,)))
        t += u["look"]
        events.append(_Event("turn_back", t, t + turn, {**target, "from_deg": list(view), "to_deg": list(rest),
                                                        "rate_deg_s": round(rate, 6)}, head=(view, rest, arc)))
        t += turn
    if post > 0:
        events.append(_Event("stop", t, t + post, info))
        t += post
    return events, t


def _move(motion: _Motion, distance: float, speeds, weights, cam, kind: str) -> _Event:
    """Drive ``distance`` m (negative: reverse) from rest to rest; appends to ``motion`` -> the event."""
    phases, cruise = _move_phases(abs(distance), speeds, weights, cam.accel)
    sign = 1.0 if distance > 0 else -1.0
    t0 = motion.end_t
    for duration, v in phases:
        motion.add(duration, sign * v)
    return _Event(kind, t0, motion.end_t, {"cruise_m_s": [round(sign * v, 6) for v in cruise]})


def _jolt_places(config: SceneConfig, culvert: Culvert, y0: float, y_end: float) -> list[tuple]:
    """Where the crawler jolts: each debris rock and random places on sediment -> [(y m, cause, instance or None,
    pitch amplitude deg, height amplitude m, duration s)]."""
    cam, seed = config.camera, config.seed
    out = []
    debris = culvert.of_kind("debris")
    rng = _rng(seed, "inspection_debris_jolts")
    size, dur = rng.uniform(0.6, 1.0, (len(debris), 2)), rng.uniform(*JOLT_S, len(debris))
    for k, d in enumerate(debris):
        if y0 < d.y < y_end:
            out.append((float(d.y), "debris", d.instance, cam.jolt_deg * size[k, 0], cam.jolt_m * size[k, 1],
                        float(dur[k])))
    if config.culvert.invert == "sediment" and cam.sediment_jolts > 0:
        rng = _rng(seed, "inspection_sediment_jolts")
        y = y0
        while True:
            gap, a, b, duration = rng.exponential(1 / cam.sediment_jolts), *rng.uniform(0.2, 0.6, 2), \
                rng.uniform(*JOLT_S)
            y += gap
            if y >= y_end:
                break
            if all(abs(y - d.y) > 0.5 for d in debris):               # a rock's jolt is never crowded out
                out.append((float(y), "sediment", None, cam.jolt_deg * a, cam.jolt_m * b, float(duration)))
    return sorted(out, key=lambda j: j[0])


def _with_jolts(events: list[_Event], motion: _Motion, places: list[tuple]) -> list[_Event]:
    """Split each drive and reverse where it passes a jolt place into drive, jolt, drive ... (in time order)."""
    out = []
    for e in events:
        if e.kind not in ("drive", "reverse"):
            out.append(e)
            continue
        ts = np.linspace(e.t0, e.t1, 4001)
        ys = motion.x(ts)
        lo, hi = min(ys[0], ys[-1]), max(ys[0], ys[-1])
        passes = []
        for y, cause, instance, pitch, height, duration in places:
            if lo < y < hi:
                order = slice(None) if ys[-1] > ys[0] else slice(None, None, -1)
                passes.append((float(np.interp(y, ys[order], ts[order])), cause, instance, pitch, height, duration))
        cursor = e.t0
        for tj, cause, instance, pitch, height, duration in sorted(passes, key=lambda p: p[0]):
            a = min(max(tj - duration / 2, e.t0), e.t1 - duration)
            if a < cursor - 1e-9:
                continue                                      # it would overlap the jolt before
            if a - cursor < MIN_EVENT_S:
                a = cursor
            b = a + duration
            if b > e.t1 + 1e-9:
                continue
            if e.t1 - b < MIN_EVENT_S:
                b = e.t1
            if a > cursor:
                out.append(_Event(e.kind, cursor, a, e.info))
            out.append(_Event("jolt", a, b, {"cause": cause, "instance": instance, "pitch_deg": round(pitch, 6),
                                             "height_m": round(height, 6), "during": e.kind},
                              jolt=(pitch, height)))
            cursor = b
        if e.t1 > cursor + 1e-9:
            out.append(_Event(e.kind, cursor, e.t1, e.info))
    return out


def plan_run(config: SceneConfig, culvert: Culvert) -> Run:
    """The inspection run of the resolved ``config`` through ``culvert`` (its joints and defects), from
    camera.start over camera.run_distance; the same config gives the same run, whatever camera.frames says."""
    cam, seed = config.camera, config.seed
    y0, y_end = float(cam.start), float(cam.start + cam.run_distance)
    motion = _Motion(y0)
    speeds, reverses = _rng(seed, "inspection_speeds"), _rng(seed, "inspection_reverses")
    events: list[_Event] = []

    def drive(distance: float, kind: str) -> None:
        lengths = [speeds.uniform(1.0, 4.0)]
        while sum(lengths) < abs(distance):
            lengths.append(speeds.uniform(1.0, 4.0))
        cruise = cam.min_speed + speeds.uniform(size=len(lengths)) * (cam.speed - cam.min_speed)
        events.append(_move(motion, distance, cruise, lengths, cam, kind))

    y = y0
    for stop in _stops(config, culvert, y0, y_end):
        if stop.y - y > 1e-9:
            drive(stop.y - y, "drive")
        y = stop.y
        stop_events, t = _stop_events(stop, motion.end_t, cam)
        events += stop_events
        motion.add(t - motion.end_t, 0.0)
        chance, length, wait = reverses.uniform(), reverses.uniform(*REVERSE_M), reverses.uniform()
        back = min(length, y - y0)
        if "end" not in stop.at and chance < cam.reverses and back >= 0.1:
            drive(-back, "reverse")
            y -= back
            pause = cam.stop_min_s + wait * (cam.stop_max_s - cam.stop_min_s)
            events.append(_Event("stop", motion.end_t, motion.end_t + pause,
                                 {"at": ["reverse"], "joints_y_m": [], "instances": []}))
            motion.add(pause, 0.0)
    events = _with_jolts(events, motion, _jolt_places(config, culvert, y0, y_end))
    return Run(events, motion, float(cam.pitch_deg), motion.end_t)


def _inspection_poses(config: SceneConfig, culvert: Culvert) -> np.ndarray:
    """(camera.frames, 4, 4) c2w_gl poses of the inspection run: the head's view on the crawler, jolts, and the
    vehicle's shake in proportion to its speed (none at rest)."""
    cam = config.camera
    t = np.arange(cam.frames) / cam.fps
    run = plan_run(config, culvert).sample(t)
    moving = np.clip(np.abs(run["v"]) / cam.speed, 0.0, 1.0)[:, None]
    rng = _rng(config.seed, "jitter")
    n = len(t)
    pos = np.stack([np.full(n, cam.lateral_offset), run["y"], cam.camera_height + run["jolt_height"]], -1)
    pos = pos + moving * _jitter(rng, t, cam.jitter_m, 3)
    shake = moving * _jitter(rng, t, cam.jitter_deg, 3)
    return _assemble(pos, run["yaw"], run["pitch"] + run["jolt_pitch"], shake)
