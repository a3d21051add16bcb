"""The culvert as exact geometry (pure numpy, never imports bpy).

The wall is a cross-section profile swept along +Y (conventions in ``cipher_addon/core/base/conventions.py``),
displaced along its outward normal by ``wall_offset(s, y)``: corrugation, joint grooves, corrosion
(material loss with pits: the surface moves outward) and dents (inward). ``s`` is the arc length around the
profile in metres, 0 at the crown, increasing clockwise when looking along +Y (toward +X first).
Poles are cylinders entering through the wall, debris are ellipsoids on the floor, and sediment or water is a
horizontal surface over the invert. The Blender layer meshes exactly these functions, the tests check
rendered depth against them, and ``sample_surface`` writes them as ``gt_points.ply``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..cipher_addon.core.base.conventions import clock_deg_from_xz, clock_hours
from ..cipher_addon.core.base.errors import ConfigError
from ..cipher_addon.core.base.labels import DEFECT_CLASSES, LABEL_ID
from .config import SceneConfig, _rng, forward_speed



# ----------------------------------------------------------------------------------------------- profiles
class CircularProfile:
    """Circle of radius ``r`` centred at (0, r) in the (x, z) cross-section plane."""

    def __init__(self, diameter: float):
        self.r = diameter / 2
        self.perimeter = 2 * np.pi * self.r
        self.rise, self.span = diameter, diameter
        self.corners = np.zeros(0)
        self.pieces = [(0.0, self.perimeter, self.r)]
        """(start, end, radius of curvature or inf) of each smooth piece of the profile, in arc length."""

    def point(self, s):
        """(N,) arc length -> ((N, 2) points (x, z), (N, 2) outward unit normals)."""
        a = np.asarray(s, float) / self.r
        n = np.stack([np.sin(a), np.cos(a)], -1)
        return n * self.r + [0.0, self.r], n

    def closest(self, xz):
        """(N, 2) points -> ((N,) arc length of the closest profile point, (N,) signed distance, + outside)."""
        d = xz - [0.0, self.r]
        a = np.arctan2(d[:, 0], d[:, 1]) % (2 * np.pi)
        return a * self.r, np.hypot(d[:, 0], d[:, 1]) - self.r

    def half_chord(self, z):
        return np.sqrt(np.maximum(self.r ** 2 - (z - self.r) ** 2, 0.0))


class BoxProfile:
    """Rectangle ``width`` x ``height`` (invert at z = 0) with corner fillets of radius ``haunch``."""

    def __init__(self, width: float, height: float, haunch: float):
        self.a, self.b, self.c = width / 2, height / 2, haunch
        self.rise, self.span = height, width
        a, b, c = self.a, self.b, self.c
        # Segments walked clockwise from the crown: (kind, length, data)
        # line: (start (x, z), direction); arc: (centre, start angle from +z, clockwise).
        ex, ez = a - c, b - c
        self.segments = [
            ("line", ex, ((0.0, b), (1.0, 0.0))),
            ("arc", np.pi / 2 * c, ((ex, ez), 0.0)),
            ("line", 2 * ez, ((a, ez), (0.0, -1.0))),
            ("arc", np.pi / 2 * c, ((ex, -ez), np.pi / 2)),
            ("line", 2 * ex, ((ex, -b), (-1.0, 0.0))),
            ("arc", np.pi / 2 * c, ((-ex, -ez), np.pi)),
            ("line", 2 * ez, ((-a, -ez), (0.0, 1.0))),
            ("arc", np.pi / 2 * c, ((-ex, ez), 1.5 * np.pi)),
            ("line", ex, ((-ex, b), (1.0, 0.0))),
        ]
        self.starts = np.concatenate([[0.0], np.cumsum([seg[1] for seg in self.segments])])
        self.perimeter = self.starts[-1]
        self.corners = self.starts[1:-1]
        self.pieces = [(self.starts[k], self.starts[k + 1], c if seg[0] == "arc" else np.inf)
                       for k, seg in enumerate(self.segments) if seg[1] > 0]

    def point(self, s):
        s = np.asarray(s, float) % self.perimeter
        idx = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.segments) - 1)
        pts, nrm = np.zeros((len(s), 2)), np.zeros((len(s), 2))
        for k, (kind, length, data) in enumerate(self.segments):
            m = idx == k
            u = s[m] - self.starts[k]
            if kind == "line":
                p0, d = np.array(data[0]), np.array(data[1])
                pts[m] = p0 + u[:, None] * d
                nrm[m] = [-d[1], d[0]]  # outward normal of a clockwise walk
            else:
                centre, a0 = np.array(data[0]), data[1]
                ang = a0 + (u / self.c if self.c > 0 else 0.0)
                n = np.stack([np.sin(ang), np.cos(ang)], -1)
                pts[m], nrm[m] = centre + self.c * n, n
        return pts + [0.0, self.b], nrm

    def closest(self, xz):
        p = xz - [0.0, self.b]
        best_d, best_s = np.full(len(p), np.inf), np.zeros(len(p))
        for k, (kind, length, data) in enumerate(self.segments):
            if kind == "line":
                p0, d = np.array(data[0]), np.array(data[1])
                u = np.clip((p - p0) @ d, 0, length)
                dist = np.linalg.norm(p - (p0 + u[:, None] * d), axis=1)
            else:
                centre, a0 = np.array(data[0]), data[1]
                q = p - centre
                ang = (np.arctan2(q[:, 0], q[:, 1]) - a0) % (2 * np.pi)
                ang = np.where(ang > np.pi / 2 + (2 * np.pi - np.pi / 2) / 2, 0.0, np.minimum(ang, np.pi / 2))
                n = np.stack([np.sin(a0 + ang), np.cos(a0 + ang)], -1)
                dist = np.linalg.norm(q - self.c * n, axis=1)
                u = ang * self.c
            better = dist < best_d
            best_d, best_s = np.where(better, dist, best_d), np.where(better, self.starts[k] + u, best_s)
        q = np.abs(p) - [self.a - self.c, self.b - self.c]
        sdf = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(np.max(q, axis=1), 0) - self.c
        return best_s % self.perimeter, sdf

    def half_chord(self, z):
        zc = np.abs(np.asarray(z, float) - self.b) - (self.b - self.c)
        return (self.a - self.c) + np.sqrt(np.maximum(self.c ** 2 - np.maximum(zc, 0) ** 2, 0.0))


# ------------------------------------------------------------------------------------------------ defects
@dataclass
class Defect:
    """One defect, fully specified (written to scene.json as is).

    kind: corrosion | pole | deformation | debris. ``s``/``y``: its place on the wall (arc length, axis);
    debris uses ``x``/``y`` on the floor. Sizes in metres, angles in degrees."""
    kind: str
    instance: int
    y: float
    s: float = 0.0
    x: float = 0.0
    size_s: float = 0.0   # corrosion/deformation: half extent around the wall
    size_y: float = 0.0   # corrosion/deformation: half extent along the axis
    depth: float = 0.0    # corrosion: deepest loss; deformation: deepest dent
    length: float = 0.0   # pole: protrusion into the culvert
    diameter: float = 0.0  # pole
    angle_deg: float = 0.0  # pole: tilt of its axis from the wall normal toward +Y; debris: yaw
    side_deg: float = 0.0  # pole: tilt around the wall (clockwise)
    axes: tuple = (0.0, 0.0, 0.0)  # debris semi-axes
    shape: tuple = ()     # corrosion: outline harmonics (amplitude, phase) pairs; pits: (s, y, sigma, depth)*
    pits: tuple = ()

    def to_dict(self) -> dict:
        from dataclasses import asdict
        d = asdict(self)
        d["axes"], d["shape"], d["pits"] = list(self.axes), [list(v) for v in self.shape], [list(v) for v in self.pits]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Defect":
        d = dict(d)
        if d.get("kind") not in DEFECT_CLASSES:
            raise ConfigError(f"defects.items: kind must be one of {', '.join(DEFECT_CLASSES)}, got {d.get('kind')!r}")
        d["axes"] = tuple(d.get("axes", (0, 0, 0)))
        d["shape"] = tuple(tuple(v) for v in d.get("shape", ()))
        d["pits"] = tuple(tuple(v) for v in d.get("pits", ()))
        try:
            return cls(**d)
        except TypeError as e:
            raise ConfigError(f"defects.items: {e}") from None


def _steps(lo: float, hi: float, step: float) -> np.ndarray:
    """Evenly spaced values from lo to hi (both included), at most ``step`` apart."""
    return np.linspace(lo, hi, max(int(np.ceil((hi - lo) / step)), 1) + 1)


def _dedupe(values: np.ndarray, tolerance: float = 1e-3) -> np.ndarray:
    """Sorted unique values, dropping those within ``tolerance`` of the previous one (no sliver faces)."""
    g = np.unique(values)
    return g[np.concatenate([[True], np.diff(g) > tolerance])]


def _nearest(grid: np.ndarray, values: np.ndarray, period: float | None = None) -> np.ndarray:
    """Index of the value of sorted ``grid`` nearest each of ``values`` (on a circle of ``period`` if given)."""
    ext = np.append(grid, grid[0] + period) if period else grid
    i = np.clip(np.searchsorted(ext, values), 1, len(ext) - 1)
    i = np.where(values - ext[i - 1] < ext[i] - values, i - 1, i)
    return i % len(grid) if period else i


class _Zone(NamedTuple):
    """A patch of fine wall detail in the mesh's sample grids: its arc (start and length, m), its arc samples
    (indices), its rows (a mask over the row grid) and the first and last of them."""
    start: float
    length: float
    arcs: np.ndarray
    rows: np.ndarray
    lo: int
    hi: int


def _zip_cell(sa, sb, ja: int, jb: int, ext: np.ndarray, left, right) -> list:
    """Triangles of one column cell, as ((arc index, row index) * 3) clockwise in (s, y): between row ``ja``
    sampled at arc indices ``sa`` and row ``jb`` at ``sb`` (both running from the column's left side to its
    right), each step advancing the row whose next sample comes first. Rows ``left`` / ``right`` (ascending)
    end on the cell's left / right side and split the triangle on that side into a fan."""
    a, b = [(i, ja) for i in sa], [(i, jb) for i in sb]
    tris, i, j = [], 0, 0
    while i < len(a) - 1 or j < len(b) - 1:
        if j == len(b) - 1 or (i < len(a) - 1 and ext[sa[i + 1]] <= ext[sb[j + 1]]):
            tris.append((a[i], b[j], a[i + 1]))
            i += 1
        else:
            tris.append((a[i], b[j], b[j + 1]))
            j += 1
    first = _fan(tris[0], a[0], b[0], [(sa[0], r) for r in left])
    last = _fan(tris[-1], b[-1], a[-1], [(sa[-1], r) for r in right[::-1]])
    return first + tris[1:-1] + last


def _fan(tri: tuple, p, q, between: list) -> list:
    """Split triangle ``tri`` (corners in winding order, with the edge p -> q) at the points ``between`` on
    that edge (ordered from p to q) -> triangles winding as ``tri`` does."""
    k = next(k for k in range(3) if tri[k] == p and tri[(k + 1) % 3] == q)
    chain = [p, *between, q]
    return [(chain[m], chain[m + 1], tri[(k + 2) % 3]) for m in range(len(chain) - 1)]


def quads_from_pairs(faces: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fewer corners for the same triangles: (F, 3) triangles and (F,) keys -> polygons as (flat corner vertex
    indices, (P,) corner counts, (P,) index of each polygon's first source triangle).

    A triangle (p, q, r) and one (p, r, s) with the same key become the quad (p, q, r, s): split along its
    first diagonal p-r, as Blender splits a convex quad, it is those two triangles again. A triangle that could
    join two others stays one; every other triangle stays as it is."""
    faces = np.asarray(faces, np.int64)
    n = int(faces.max()) + 1 if len(faces) else 0
    first = faces[:, 0] * n + faces[:, 1]          # edge p -> q of each triangle
    closing = faces[:, 0] * n + faces[:, 2]        # p -> r: the first edge its partner would start with
    order = np.argsort(first)
    at = np.minimum(np.searchsorted(first[order], closing), len(faces) - 1)
    partner = order[at]
    i = np.flatnonzero((first[partner] == closing) & (keys[partner] == keys))
    j = partner[i]
    chained = np.isin(i, j) | np.isin(j, i)
    i, j = i[~chained], j[~chained]
    single = np.setdiff1d(np.arange(len(faces)), np.concatenate([i, j]))
    quads = np.concatenate([faces[i], faces[j, 2:]], axis=1)
    flat = np.concatenate([quads.ravel(), faces[single].ravel()])
    sizes = np.concatenate([np.full(len(i), 4), np.full(len(single), 3)])
    return flat, sizes, np.concatenate([i, single])


def _wrap(ds, period):
    return (ds + period / 2) % period - period / 2


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0, 1)
    return t * t * (3 - 2 * t)


# ------------------------------------------------------------------------------------------------ culvert
class Culvert:
    """The exact scene geometry of a resolved ``SceneConfig``."""

    def __init__(self, config: SceneConfig):
        self.config = config
        cv = config.culvert
        self.profile = (CircularProfile(cv.diameter) if cv.shape == "circular"
                        else BoxProfile(cv.width, cv.height, cv.haunch))
        self.length = cv.length
        self.floor_height = cv.invert_depth if cv.invert != "none" else None
        self.floor_label = LABEL_ID["sediment" if cv.invert == "sediment" else "water"]
        self.corrugated = cv.material == "steel" and cv.corrugation_depth > 0
        self.joints = np.arange(cv.segment_length, cv.length, cv.segment_length)
        items = config.defects.items
        self.defects = ([Defect.from_dict(d) for d in items] if items is not None else self._draw_defects())
        self.floor_bumps = _rng(config.seed, "floor_bumps").uniform(0, 2 * np.pi, (4, 3))

    # ------------------------------------------------------------------------------------- random defects
    def _draw_defects(self) -> list[Defect]:
        cfg, P = self.config, self.profile.perimeter
        cam = cfg.camera
        if cam.trajectory == "inspection":
            # Everything lies along the run, where the crawler stops before it; far enough from the start that
            # the head can look at it from there within its pitch limit.
            end = cam.start + cam.run_distance
            y_hi = max(end - 0.2, cam.start + 0.1)
            y_lo = min(cam.start + 1.0 + self.profile.rise, y_hi)
            pole_lo, pole_hi = y_lo, y_hi
        else:
            travel = forward_speed(cam) * (cam.frames - 1) / cam.fps
            y_lo, y_hi = cam.start + 1.0, min(cam.start + travel + 4.0, self.length - 0.5)
            end = cam.start + travel
            pole_lo, pole_hi = end + 0.6, min(end + 3.0, self.length - 0.3)
            if cfg.defects.poles and pole_hi < pole_lo:
                raise ConfigError(f"no room for the poles: they stand 0.6-3 m ahead of where the camera stops "
                                  f"({end:.2f} m), past the culvert's end less 0.3 m ({self.length - 0.3:.2f} m); "
                                  f"make culvert.length at least {end + 0.9:.2f} m, the run shorter, or defects.poles 0")
        out, inst = [], 1
        # Upper part of the wall (8 to 4 o'clock through 12), away from sediment and water.
        upper = lambda rng: float(rng.uniform(-P / 3, P / 3) % P)
        rng = _rng(cfg.seed, "corrosion")
        for _ in range(cfg.defects.corrosion_patches):
            size_s, size_y = rng.uniform(0.15, 0.4), rng.uniform(0.2, 0.5)
            s0, y0 = float(rng.uniform(0, P)), float(rng.uniform(y_lo, y_hi))
            n_pits = int(rng.integers(8, 20))
            pits = tuple((float(s0 + rng.uniform(-0.8, 0.8) * size_s), float(y0 + rng.uniform(-0.8, 0.8) * size_y),
                          float(rng.uniform(0.035, 0.06)), float(rng.uniform(0.3, 1.0))) for _ in range(n_pits))
            shape = tuple((float(rng.uniform(0, 0.06)), float(rng.uniform(0, 2 * np.pi))) for _ in range(4))
            out.append(Defect("corrosion", inst, y0, s=s0, size_s=float(size_s), size_y=float(size_y),
                              depth=cfg.defects.corrosion_loss, shape=shape, pits=pits))
            inst += 1
        # Poles stand ahead of the path's end: in view for the whole video, and a target for the tilt (an
        # inspection run passes them instead).
        rng = _rng(cfg.seed, "poles")
        for _ in range(cfg.defects.poles):
            y_pole = float(rng.uniform(pole_lo, pole_hi))
            out.append(Defect("pole", inst, y_pole, s=upper(rng),
                              length=float(rng.uniform(0.15, 0.35) * self.profile.rise),
                              diameter=float(rng.uniform(0.02, 0.06)), angle_deg=float(rng.uniform(-30, 30)),
                              side_deg=float(rng.uniform(-15, 15))))
            inst += 1
        rng = _rng(cfg.seed, "dents")
        for _ in range(cfg.defects.dents):
            out.append(Defect("deformation", inst, float(rng.uniform(y_lo, y_hi)), s=upper(rng),
                              size_s=float(rng.uniform(0.15, 0.3)), size_y=float(rng.uniform(0.2, 0.4)),
                              depth=float(rng.uniform(0.03, 0.06))))
            inst += 1
        rng = _rng(cfg.seed, "debris")
        floor = self.floor_height or 0.0
        half = float(self.profile.half_chord(floor + 0.05)) if self.floor_height else 0.25 * self.profile.span
        for _ in range(cfg.defects.debris):
            axes = (float(rng.uniform(0.04, 0.12)), float(rng.uniform(0.04, 0.12)), float(rng.uniform(0.03, 0.07)))
            out.append(Defect("debris", inst, float(rng.uniform(y_lo, y_hi)),
                              x=float(rng.uniform(-0.5, 0.5) * half), axes=axes,
                              angle_deg=float(rng.uniform(0, 180))))
            inst += 1
        return out

    def of_kind(self, kind: str) -> list[Defect]:
        return [d for d in self.defects if d.kind == kind]

    # ------------------------------------------------------------------------------------------ the wall
    def _corrosion_mask(self, d: Defect, s, y):
        """Patch ``d`` at (N,) points -> (indices of the points it may reach, their mask in [0, 1]); the mask
        is 0 everywhere else. Its radius is at most 1 + sum |a| in units of the patch's size."""
        P = self.profile.perimeter
        reach = 1 + sum(abs(a) for a, _ in d.shape)
        u, v = _wrap(s - d.s, P) / d.size_s, (y - d.y) / d.size_y
        near = np.flatnonzero((np.abs(u) < reach) & (np.abs(v) < reach))
        u, v = u[near], v[near]
        r, ang = np.hypot(u, v), np.arctan2(v, u)
        r = r / (1 + sum(a * np.sin((k + 2) * ang + ph) for k, (a, ph) in enumerate(d.shape)))
        return near, _smoothstep(1.0, 0.7, r)

    def _pit_field(self, d: Defect, s, y):
        P = self.profile.perimeter
        total = np.zeros_like(s)
        for ps, py, sigma, w in d.pits:
            total += w * np.exp(-(_wrap(s - ps, P) ** 2 + (y - py) ** 2) / (2 * sigma ** 2))
        return np.minimum(total, 1.0)

    def _dent(self, d: Defect, s, y):
        P = self.profile.perimeter
        return np.exp(-0.5 * ((_wrap(s - d.s, P) / d.size_s) ** 2 + ((y - d.y) / d.size_y) ** 2))

    def joint_weight(self, y):
        """(N,) in [0, 1]: raised-cosine groove profile at each joint."""
        w = self.config.culvert.joint_width
        if len(self.joints) == 0 or w <= 0:
            return np.zeros_like(y)
        # The joints are sorted: the nearest is one of the two around y.
        y = np.asarray(y, float)
        k, last = np.searchsorted(self.joints, y), len(self.joints) - 1
        dy = np.minimum(np.abs(y - self.joints[np.clip(k - 1, 0, last)]), np.abs(y - self.joints[np.clip(k, 0, last)]))
        return np.where(dy < w / 2, 0.5 * (1 + np.cos(2 * np.pi * dy / w)), 0.0)

    def corrosion_weight(self, s, y):
        """(N,) in [0, 1]: how corroded the wall is (the material blends with it)."""
        s, y = np.broadcast_arrays(np.asarray(s, float), np.asarray(y, float))
        m = np.zeros_like(s)
        for d in self.of_kind("corrosion"):
            near, mask = self._corrosion_mask(d, s, y)
            m[near] = np.maximum(m[near], mask)
        return m

    def wall_offset(self, s, y):
        """(N,) arc length and axis position, m -> (N,) outward displacement of the wall, m."""
        s, y = np.broadcast_arrays(np.asarray(s, float), np.asarray(y, float))
        cv = self.config.culvert
        h = cv.joint_depth * self.joint_weight(y)
        if self.corrugated:
            h = h + cv.corrugation_depth / 2 * np.sin(2 * np.pi * y / cv.corrugation_pitch)
        h = np.broadcast_to(h, s.shape).copy()
        for d in self.of_kind("corrosion"):
            near, mask = self._corrosion_mask(d, s, y)
            h[near] = h[near] + d.depth * mask * (0.35 + 0.65 * self._pit_field(d, s[near], y[near]))
        for d in self.of_kind("deformation"):
            h = h - d.depth * self._dent(d, s, y)
        return h

    def wall_labels(self, s, y):
        """(N,) -> ((N,) label ids, (N,) instance ids) of the wall at (s, y)."""
        s, y = np.broadcast_arrays(np.asarray(s, float), np.asarray(y, float))
        label = np.full(s.shape, LABEL_ID["wall"])
        inst = np.zeros(s.shape, int)
        label[self.joint_weight(y) > 0] = LABEL_ID["joint"]
        for d in self.of_kind("deformation"):
            m = self._dent(d, s, y) > 0.3
            label[m], inst[m] = LABEL_ID["deformation"], d.instance
        for d in self.of_kind("corrosion"):
            near, mask = self._corrosion_mask(d, s, y)
            m = near[mask > 0.5]
            label[m], inst[m] = LABEL_ID["corrosion"], d.instance
        return label, inst

    def wall_point(self, s, y):
        """(N,), (N,) -> ((N, 3) world points of the displaced wall, (N, 3) outward profile normals)."""
        xz, n = self.profile.point(s)
        h = self.wall_offset(s, y)
        p = xz + n * h[:, None]
        return (np.stack([p[:, 0], np.broadcast_to(y, p[:, 0].shape), p[:, 1]], -1),
                np.stack([n[:, 0], np.zeros(len(n)), n[:, 1]], -1))

    def _wall_samples(self):
        """Where the wall mesh samples the wall -> (arcs (NS,) sorted arc lengths in [0, P), rows (NY,) sorted
        axis positions, edges (B,) indices into ``arcs`` of the coarse columns' sides (the first is 0),
        common (NY,) bool: the rows every column has, zones: the patches of fine detail as ``_Zone``).

        ``mesh_spacing`` applies where the wall has fine detail: corrosion zones and joint grooves. Dents are
        smooth and get a few centimetres out to 3 sigma. Elsewhere the columns are 4x coarser around the wall (and
        fine enough for the profile's curvature) and, along a wall that does not change along the axis, rows are
        25x coarser. A zone's rows exist only in the columns it touches. The mesh then stays within about 1 mm
        of the exact surface (typically 0.1 mm; see tests/synth/test_geometry.py)."""
        cv, P = self.config.culvert, self.profile.perimeter
        fine = cv.mesh_spacing
        zones = [(d, 1.3, fine) if d.kind == "corrosion" else (d, 3.0, max(fine, min(4 * fine, 0.04)))
                 for d in self.defects if d.kind in ("corrosion", "deformation")]
        # Around the wall: chords within 0.25 mm of curved pieces (sagitta r * theta^2 / 8).
        base = np.concatenate([_steps(a, b, min(4 * fine, np.sqrt(0.002 * r))) for a, b, r in self.profile.pieces])
        zone_s = [_steps(d.s - k * d.size_s, d.s + k * d.size_s, step) % P for d, k, step in zones]
        zone_y = [_steps(d.y - k * d.size_y, d.y + k * d.size_y, step) for d, k, step in zones]
        along = cv.corrugation_pitch / 14 if self.corrugated else 25 * fine
        common = [_steps(0.0, self.length, along)]
        # A joint groove is narrow and curved: 12 samples across its width.
        common += [j + np.linspace(-0.6, 0.6, 15) * cv.joint_width for j in self.joints if cv.joint_width > 0]
        arcs = _dedupe(np.concatenate([base % P, *zone_s]))
        arcs = arcs[arcs < P - 1e-3]
        rows = _dedupe(np.concatenate(common + zone_y))
        rows = rows[(rows >= 0) & (rows <= self.length)]

        def row_mask(values):
            mask = np.zeros(len(rows), bool)
            mask[_nearest(rows, values[(values >= 0) & (values <= self.length)])] = True
            return mask

        patches = []
        for (d, k, _), zs, zy in zip(zones, zone_s, zone_y):
            mask = row_mask(zy)
            if mask.any():
                ids = np.flatnonzero(mask)
                patches.append(_Zone((d.s - k * d.size_s) % P, 2 * k * d.size_s,
                                     np.unique(_nearest(arcs, zs, P)), mask, ids[0], ids[-1]))
        return arcs, rows, np.unique(_nearest(arcs, base % P, P)), row_mask(np.concatenate(common)), patches

    def _wall_triangles(self, arcs, rows, edges, common, zones) -> np.ndarray:
        """The wall's triangles over the sample grids of ``_wall_samples`` -> (T, 3, 2) int (arc index, row
        index) corners, clockwise in (s, y) so that normals point into the culvert; arc index ``len(arcs)`` is
        the seam again (s = P).

        Column c runs between arc samples ``edges[c]`` and the next edge; its rows are the common rows and those
        of the zones it touches. Each cell between two of its rows is zipped from the samples the zones put
        inside the column on those rows; where a neighbouring column has rows this one lacks, they end on the
        cell's side and split its side triangle into a fan, so no vertex lies on another face's edge."""
        P, ns = self.profile.perimeter, len(arcs)
        ext = np.append(arcs, P)
        sides = np.append(edges, ns)
        n_cols = len(edges)
        col_zones, col_rows = [], []
        for c in range(n_cols):
            a, b = ext[sides[c]], ext[sides[c + 1]]
            touching = [z for z in zones if (a - z.start) % P < z.length or (z.start - a) % P < b - a]
            mask = common.copy()
            for z in touching:
                mask |= z.rows
            col_zones.append(touching)
            col_rows.append(np.flatnonzero(mask))
        tris = []
        for c in range(n_cols):
            lo, hi, rows_c = sides[c], sides[c + 1], col_rows[c]
            inner = [(z.arcs[(z.arcs > lo) & (z.arcs < hi)], z.lo, z.hi) for z in col_zones[c]]
            inner = [(ids, zlo, zhi) for ids, zlo, zhi in inner if len(ids)]
            plain = np.ones(len(rows_c), bool)
            for _, zlo, zhi in inner:
                plain &= (rows_c < zlo) | (rows_c > zhi)
            j0, j1 = rows_c[:-1], rows_c[1:]
            left, right = col_rows[c - 1], col_rows[(c + 1) % n_cols]
            hanging = ((np.searchsorted(left, j1) > np.searchsorted(left, j0, side="right"))
                       | (np.searchsorted(right, j1) > np.searchsorted(right, j0, side="right")))
            simple = plain[:-1] & plain[1:] & ~hanging
            k = np.flatnonzero(simple)
            a0, b0 = np.stack([np.full(len(k), lo), j0[k]], -1), np.stack([np.full(len(k), lo), j1[k]], -1)
            a1, b1 = np.stack([np.full(len(k), hi), j0[k]], -1), np.stack([np.full(len(k), hi), j1[k]], -1)
            tris += [np.stack([a0, b0, b1], 1), np.stack([a0, b1, a1], 1)]

            def samples(j):
                return np.unique(np.concatenate([[lo, hi]] + [ids for ids, zlo, zhi in inner if zlo <= j <= zhi]))

            for k in np.flatnonzero(~simple):
                ja, jb = j0[k], j1[k]
                cell = _zip_cell(samples(ja), samples(jb), ja, jb, ext,
                                 left[(left > ja) & (left < jb)], right[(right > ja) & (right < jb)])
                tris.append(np.array(cell, dtype=np.int64).reshape(-1, 3, 2))
        return np.concatenate(tris).astype(np.int64)

    def wall_mesh(self):
        """Triangles of the wall: ((V, 3) vertices, (F, 3) vertex indices, (F,) labels, (F,) instances,
        (V,) corrosion weight). Faces wind so their normals point into the culvert."""
        arcs, rows, edges, common, zones = self._wall_samples()
        tris = self._wall_triangles(arcs, rows, edges, common, zones)
        ns, ny, P = len(arcs), len(rows), self.profile.perimeter
        used, faces = np.unique((tris[..., 0] % ns) * ny + tris[..., 1], return_inverse=True)
        ss, yy = arcs[used // ny], rows[used % ny]
        verts, _ = self.wall_point(ss, yy)
        # Label each face at its centroid in (s, y).
        centre_s = np.append(arcs, P)[tris[..., 0]].mean(axis=1) % P
        labels, inst = self.wall_labels(centre_s, rows[tris[..., 1]].mean(axis=1))
        return verts, faces.reshape(-1, 3), labels, inst, self.corrosion_weight(ss, yy)

    # ----------------------------------------------------------------------------------------------- poles
    def pole_axis(self, d: Defect):
        """Pole ``d`` -> (base point on the undisplaced wall (3,), unit direction into the culvert (3,))."""
        xz, n = self.profile.point(np.array([d.s]))
        base = np.array([xz[0, 0], d.y, xz[0, 1]])
        inward = -np.array([n[0, 0], 0.0, n[0, 1]])
        along = np.array([0.0, 1.0, 0.0])
        around = np.cross(along, inward)
        a, b = np.radians(d.angle_deg), np.radians(d.side_deg)
        direction = np.cos(a) * np.cos(b) * inward + np.sin(a) * along + np.cos(a) * np.sin(b) * around
        return base, direction / np.linalg.norm(direction)

    def pole_mesh(self, d: Defect, sides: int = 48):
        """Closed cylinder from 0.2 m behind the wall to ``length`` inside: ((V, 3), list of faces)."""
        base, axis = self.pole_axis(d)
        u = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        ang = np.arange(sides) * 2 * np.pi / sides
        ring = d.diameter / 2 / np.cos(np.pi / sides) * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
        # Circumscribed polygon: the flat faces touch the true cylinder at their middles.
        start, tip = base - 0.2 * axis, base + d.length * axis
        verts = np.concatenate([start + ring, tip + ring, [tip]])
        faces = [(k, (k + 1) % sides, sides + (k + 1) % sides, sides + k) for k in range(sides)]
        faces += [(sides + k, sides + (k + 1) % sides, 2 * sides) for k in range(sides)]
        return verts, faces

    # ---------------------------------------------------------------------------------------------- debris
    def debris_frame(self, d: Defect):
        """Debris ``d`` -> (centre (3,), rotation (3, 3) whose columns are its axes)."""
        floor = self.floor_height if self.floor_height is not None else self._invert_z(d.x)
        yaw = np.radians(d.angle_deg)
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        return np.array([d.x, d.y, floor + 0.5 * d.axes[2]]), R

    def _invert_z(self, x):
        """Height of the undisplaced wall bottom at lateral position x."""
        if isinstance(self.profile, CircularProfile):
            r = self.profile.r
            return r - np.sqrt(max(r ** 2 - x ** 2, 0.0))
        return 0.0

    def debris_mesh(self, d: Defect, rings: int = 32, segments: int = 64):
        c, R = self.debris_frame(d)
        th = np.linspace(0, np.pi, rings + 1)[1:-1]
        ph = np.arange(segments) * 2 * np.pi / segments
        # Circumscribed in both directions so every face lies within a fraction of a mm of the ellipsoid.
        k = 1 / (np.cos(np.pi / rings) * np.cos(np.pi / segments))
        unit = np.stack([np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)),
                         np.outer(np.cos(th), np.ones_like(ph))], -1).reshape(-1, 3) * k
        unit = np.concatenate([[[0, 0, k]], unit, [[0, 0, -k]]])
        verts = c + (unit * d.axes) @ R.T
        faces = [(0, 1 + (q + 1) % segments, 1 + q) for q in range(segments)]
        for r in range(rings - 2):
            for q in range(segments):
                a, b = 1 + r * segments + q, 1 + r * segments + (q + 1) % segments
                faces.append((a, b, b + segments, a + segments))
        last = len(verts) - 1
        faces += [(last, 1 + (rings - 2) * segments + q, 1 + (rings - 2) * segments + (q + 1) % segments)
                  for q in range(segments)]
        return verts, faces

    # ----------------------------------------------------------------------------------------------- floor
    def floor_z(self, x, y):
        """(N,), (N,) -> (N,) height of the sediment or water surface, m."""
        h = np.full(np.shape(x), float(self.floor_height))
        if self.floor_label == LABEL_ID["sediment"]:
            # Wavenumbers 3-5 rad/m across and 1.6-3.6 along (wavelengths of 1.2 m or more).
            for fx, fy, ph in self.floor_bumps / [2 * np.pi, 2 * np.pi, 1.0]:
                h = h + 0.004 * np.sin((1.5 + fx) * 2 * x + ph) * np.sin((0.8 + fy) * 2 * y + 2 * ph)
        return h

    def floor_mesh(self):
        """Grid over the floor, reaching 5 cm into the wall on both sides: ((V, 3), (F, 4)). Sediment bumps are
        smooth (wavelengths of a metre or more), so a 5 cm grid stays within 0.2 mm of them; water is flat,
        one quad."""
        half = float(self.profile.half_chord(self.floor_height)) + 0.05
        step = 0.05 if self.floor_label == LABEL_ID["sediment"] else np.inf
        x, y = _steps(-half, half, step), _steps(0.0, self.length, step)
        xx, yy = np.meshgrid(x, y)
        verts = np.stack([xx.ravel(), yy.ravel(), self.floor_z(xx.ravel(), yy.ravel())], -1)
        nx = len(x)
        i, j = np.meshgrid(np.arange(nx - 1), np.arange(len(y) - 1))
        a = (j * nx + i).ravel()
        return verts, np.stack([a, a + 1, a + nx + 1, a + nx], 1)

    # ---------------------------------------------------------------------------------------- ground truth
    def surface_distance(self, points, labels, instances):
        """Distance (N,) in metres from each point to the true surface its label names (NaN for background)."""
        out = np.full(len(points), np.nan)
        wall = np.isin(labels, [LABEL_ID[k] for k in ("wall", "joint", "corrosion", "deformation")])
        if wall.any():
            p = points[wall]
            s, sd = self.profile.closest(p[:, [0, 2]])
            out[wall] = np.abs(sd - self.wall_offset(s, p[:, 1]))
        for d in self.of_kind("pole"):
            m = (labels == LABEL_ID["pole"]) & (instances == d.instance)
            base, axis = self.pole_axis(d)
            q = points[m] - base
            t = q @ axis
            radial = np.linalg.norm(q - t[:, None] * axis, axis=1)
            side = np.abs(radial - d.diameter / 2)
            cap = np.where(radial <= d.diameter / 2, np.abs(t - d.length), np.inf)
            out[m] = np.where(t < d.length, np.minimum(side, cap), np.hypot(np.maximum(radial - d.diameter / 2, 0),
                                                                             t - d.length))
        for d in self.of_kind("debris"):
            m = (labels == LABEL_ID["debris"]) & (instances == d.instance)
            c, R = self.debris_frame(d)
            q = (points[m] - c) @ R / d.axes
            out[m] = np.abs(np.linalg.norm(q, axis=1) - 1) * min(d.axes)
        fl = np.isin(labels, [LABEL_ID["sediment"], LABEL_ID["water"]])
        if fl.any() and self.floor_height is not None:
            out[fl] = np.abs(points[fl, 2] - self.floor_z(points[fl, 0], points[fl, 1]))
        return out

    def sample_surface(self, spacing: float = 0.01):
        """Dense samples of every visible true surface: (N, 3) points, (N, 3) normals pointing into the
        culvert, (N,) labels, (N,) instances. Wall under the floor is left out."""
        P = self.profile.perimeter
        s = np.arange(0, P, spacing)
        y = np.arange(0, self.length, spacing)
        ss, yy = [a.ravel() for a in np.meshgrid(s, y)]
        pts, _ = self.wall_point(ss, yy)
        eps = 1e-4
        ds = self.wall_point(ss + eps, yy)[0] - self.wall_point(ss - eps, yy)[0]
        dy = self.wall_point(ss, yy + eps)[0] - self.wall_point(ss, yy - eps)[0]
        nrm = np.cross(dy, ds)  # into the culvert
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        lab, inst = self.wall_labels(ss, yy)
        keep = np.ones(len(pts), bool)
        if self.floor_height is not None:
            keep = pts[:, 2] > self.floor_z(pts[:, 0], pts[:, 1])
        parts = [(pts[keep], nrm[keep], lab[keep], inst[keep])]
        if self.floor_height is not None:
            half = float(self.profile.half_chord(self.floor_height))
            xx, yy = [a.ravel() for a in np.meshgrid(np.arange(-half, half, spacing), y)]
            p = np.stack([xx, yy, self.floor_z(xx, yy)], -1)
            parts.append((p, np.tile([0.0, 0.0, 1.0], (len(p), 1)), np.full(len(p), self.floor_label),
                          np.zeros(len(p), int)))
        for d in self.of_kind("pole"):
            base, axis = self.pole_axis(d)
            u = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
            u /= np.linalg.norm(u)
            v = np.cross(axis, u)
            r = d.diameter / 2
            ang, t = np.meshgrid(np.arange(0, 2 * np.pi, spacing / r), np.arange(-0.1, d.length, spacing))
            radial = np.cos(ang.ravel())[:, None] * u + np.sin(ang.ravel())[:, None] * v
            p = base + t.ravel()[:, None] * axis + r * radial
            inside = self.surface_inside(p)
            parts.append((p[inside], radial[inside], np.full(inside.sum(), LABEL_ID["pole"]),
                          np.full(inside.sum(), d.instance)))
        for d in self.of_kind("debris"):
            c, R = self.debris_frame(d)
            n = max(int(4 * np.pi * max(d.axes) ** 2 / spacing ** 2), 50)
            g = np.random.default_rng(d.instance).normal(size=(n, 3))
            unit = g / np.linalg.norm(g, axis=1, keepdims=True)
            p = c + (unit * d.axes) @ R.T
            normal = (unit / d.axes) @ R.T
            normal /= np.linalg.norm(normal, axis=1, keepdims=True)
            keep = p[:, 2] > (self.floor_z(p[:, 0], p[:, 1]) if self.floor_height is not None else -1)
            parts.append((p[keep], normal[keep], np.full(keep.sum(), LABEL_ID["debris"]),
                          np.full(keep.sum(), d.instance)))
        return tuple(np.concatenate(v) for v in zip(*parts))

    def surface_inside(self, points):
        """(N, 3) -> (N,) bool: inside the wall (the air side)."""
        s, sd = self.profile.closest(points[:, [0, 2]])
        return sd < self.wall_offset(s, points[:, 1])

    # -------------------------------------------------------------------------------------------- metadata
    def defect_records(self) -> list[dict]:
        """Each defect with its 3D position, extent and culvert location, for scene.json."""
        out = []
        centre_z = self.profile.rise / 2
        for d in self.defects:
            rec = d.to_dict()
            if d.kind == "pole":
                base, axis = self.pole_axis(d)
                pos = base + axis * d.length / 2
                extent = [d.diameter, d.length]
                rec.update(tip=(base + axis * d.length).tolist(), axis=axis.tolist())
            elif d.kind == "debris":
                pos, _ = self.debris_frame(d)
                extent = [2 * a for a in d.axes]
            else:
                pos = self.wall_point(np.array([d.s]), np.array([d.y]))[0][0]
                extent = [2 * d.size_s, 2 * d.size_y]
            rec.update(label=d.kind, position=np.round(pos, 6).tolist(), extent_m=extent,
                       distance_along_axis_m=round(float(pos[1]), 6),
                       clock_deg=round(float(clock_deg_from_xz(pos[0], pos[2] - centre_z)), 3))
            rec["clock_hours"] = round(clock_hours(rec["clock_deg"]), 2)
            out.append(rec)
        return out
