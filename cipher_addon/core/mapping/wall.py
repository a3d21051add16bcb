"""The culvert's axis in the map, and its wall developed into a flat strip (``wall.png``).

The axis (``CulvertAxis``) is one straight line fitted through the pairs' pipe axes (each pair's axis point
nearest its cameras, carried into the map): distance along it is measured from the first camera's foot on it, in
the direction of travel; the clock position looks along travel, 12 = the first camera's up, 3 = its right. A culvert
that bends is developed around the one straight line (``straightness`` says how far the pairs' axes stray from it).

The strip: rows are the distance along (the first row at the start), columns the clock position, from 6 o'clock
through 9, 12 (the middle) and 3 back to 6; each pixel is the opacity-weighted mean colour of the fused Gaussians
that fall in it within ``SHELL`` of the wall (the cylinder of the fitted radius, or the box's perimeter), small holes
filled from their neighbours, the rest left ``HOLE_COLOUR``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..base.errors import InputError
from ..geometry.align import Sim3

STRIP_COLUMNS = 360
"""columns of the strip, once around the wall (1 degree each); rows are as tall as a column is wide on the wall"""
SHELL = 0.25
"""a Gaussian is on the wall when its distance from the axis is within this fraction of the wall's there"""
FILL_PX = 2
"""holes up to about this many pixels from a filled pixel are filled from their neighbours"""
HOLE_COLOUR = (40, 40, 40)
"""colour of the strip where no Gaussian lies on the wall (uint8 RGB)"""
MAX_ROWS = 20000
"""a strip longer than this many rows is refused (a wrong scale, not a culvert)"""


@dataclass
class CulvertAxis:
    """A straight axis in the map (module docstring): ``origin`` (3,) the first camera's foot on it, ``direction``
    (3,) unit, along travel, ``up`` and ``right`` (3,) unit, across it; the wall: ``shape`` 'cylinder' with
    ``radius``, or 'box' with ``half_right`` and ``half_up`` (half sides along ``right`` and ``up``), map units;
    ``straightness``: the RMS distance of the pairs' axis points from the line over the radius (None: one pair)."""
    origin: np.ndarray
    direction: np.ndarray
    up: np.ndarray
    right: np.ndarray
    shape: str
    radius: float
    half_right: float
    half_up: float
    straightness: float | None = None

    def locate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) map points -> (distance along (N,), clock angle in degrees [0, 360) (N,), distance from the axis
        (N,)), map units."""
        r = np.asarray(points, float) - self.origin
        along = r @ self.direction
        across = r - np.outer(along, self.direction)
        clock = np.degrees(np.arctan2(across @ self.right, across @ self.up)) % 360.0
        return along, clock, np.linalg.norm(across, axis=1)

    def wall_distance(self, clock_deg: np.ndarray) -> np.ndarray:
        """(N,) distance from the axis to the wall at these clock angles (degrees), map units."""
        if self.shape == "cylinder":
            return np.full(np.shape(clock_deg), self.radius)
        a = np.radians(clock_deg)
        with np.errstate(divide="ignore"):
            return np.minimum(self.half_right / np.abs(np.sin(a)), self.half_up / np.abs(np.cos(a)))

    def perimeter(self) -> float:
        """The wall's length once around, map units."""
        return 2 * np.pi * self.radius if self.shape == "cylinder" else 4 * (self.half_right + self.half_up)


def fit_axis(pair_axes: list[tuple[np.ndarray, np.ndarray] | None], cameras: np.ndarray, pipes: list[dict | None],
             scales: list[float], means: np.ndarray) -> CulvertAxis:
    """The map's axis from each pair's pipe axis ((point (3,), unit direction (3,)) in the map, or None when the
    pair fitted no pipe), the chosen cameras (N, 4, 4) c2w_gl in order, each pair's pipe fit (``info.pipe``, its
    lengths times ``scales``: the pair's map units per its own) and the fused Gaussians' means (M, 3) (the radius
    when no pair fitted a pipe). Without any pipe the axis is the line through the cameras."""
    centres = cameras[:, :3, 3]
    travel = centres[-1] - centres[0]
    fitted = [(a, p, s) for a, p, s in zip(pair_axes, pipes, scales) if a is not None and p is not None]
    anchors = []
    for (point, d), _, _ in fitted:
        nearest = centres[np.argmin(np.linalg.norm(np.cross(centres - point, d), axis=1))]
        anchors.append(point + ((nearest - point) @ d) * d)
    anchors = np.array(anchors) if len(anchors) >= 2 else centres
    middle = anchors.mean(0)
    if len(anchors) >= 2 and np.ptp(anchors, axis=0).max() > 0:
        direction = np.linalg.svd(anchors - middle)[2][0]
    elif fitted:
        direction = fitted[0][0][1]
    elif np.linalg.norm(travel) > 0:
        direction = travel
    else:
        raise InputError("the map's cameras do not move and no pipe was fitted: there is no axis to unroll")
    direction = direction / np.linalg.norm(direction)
    ahead = travel if np.linalg.norm(travel) > 0 else -cameras[0, :3, 2]  # travel, or where a still camera looks
    if direction @ ahead < 0:
        direction = -direction
    up = cameras[0, :3, 1] - (cameras[0, :3, 1] @ direction) * direction
    up /= np.linalg.norm(up)
    right = np.cross(direction, up)
    origin = middle + ((centres[0] - middle) @ direction) * direction
    off = anchors - middle
    residual = np.linalg.norm(off - np.outer(off @ direction, direction), axis=1)
    cylinders = [p["radius"] * s for _, p, s in fitted if p["shape"] == "cylinder"]
    boxes = [(p, s) for _, p, s in fitted if p["shape"] == "box"]
    half_right = half_up = 0.0
    if len(boxes) > len(cylinders):
        shape, sides = "box", []
        for p, s in boxes:
            across = np.asarray(p["across"], float)
            wide = abs(across @ right) >= abs(across @ up)       # the box's 'across' side lies along the right
            hw, hh = p["half_width"] * s, p["half_height"] * s
            sides.append((hw, hh) if wide else (hh, hw))
        half_right, half_up = np.median(np.array(sides), axis=0)
        radius = float(min(half_right, half_up))
    elif cylinders:
        shape, radius = "cylinder", float(np.median(cylinders))
    else:
        shape = "cylinder"
        r = means - origin
        radius = float(np.median(np.linalg.norm(r - np.outer(r @ direction, direction), axis=1)))
    straightness = float(np.sqrt(np.mean(residual ** 2)) / radius) if len(fitted) >= 2 else None
    return CulvertAxis(origin, direction, up, right, shape, radius, float(half_right), float(half_up), straightness)


def pair_axis_in_map(pipe_axis: tuple[np.ndarray, np.ndarray] | None, sim3: Sim3):
    """A pair's pipe axis (point, unit direction) carried into the map by ``sim3``, or None."""
    if pipe_axis is None:
        return None
    point, d = pipe_axis
    return sim3.apply(np.asarray(point, float)[None])[0], sim3.R @ np.asarray(d, float)


@dataclass
class Strip:
    """The developed wall: ``image`` (rows, STRIP_COLUMNS, 3) uint8 RGB, ``pixel`` the size of one pixel on the
    wall (map units), ``start`` the distance along of row 0 (map units), ``covered`` the fraction of pixels
    filled."""
    image: np.ndarray
    pixel: float
    start: float
    covered: float

    def row(self, distance: np.ndarray) -> np.ndarray:
        return (np.asarray(distance, float) - self.start) / self.pixel

    def column(self, clock_deg: np.ndarray) -> np.ndarray:
        return ((np.asarray(clock_deg, float) - 180.0) % 360.0) / 360.0 * self.image.shape[1]


def unroll(axis: CulvertAxis, means: np.ndarray, colours: np.ndarray, opacities: np.ndarray,
           start: float, end: float, columns: int = STRIP_COLUMNS) -> Strip:
    """The wall between distances ``start`` and ``end`` along ``axis`` (map units) as a strip (module docstring),
    from Gaussians' means (N, 3), colours (N, 3) in [0, 1] and opacities (N,)."""
    pixel = axis.perimeter() / columns
    rows = int(np.ceil((end - start) / pixel))
    if rows < 1:
        raise InputError(f"nothing to unroll between distances {start} and {end}")
    if rows > MAX_ROWS:
        raise InputError(f"the wall would be {rows} rows long (over {MAX_ROWS}): the map's scale is wrong")
    along, clock, dist = axis.locate(means)
    on_wall = np.abs(dist / axis.wall_distance(clock) - 1) <= SHELL
    strip = Strip(np.zeros((rows, columns, 3), np.uint8), pixel, start, 0.0)
    r = np.floor(strip.row(along[on_wall])).astype(np.int64)
    c = np.minimum(np.floor(strip.column(clock[on_wall])).astype(np.int64), columns - 1)
    inside = (r >= 0) & (r < rows)
    cell = r[inside] * columns + c[inside]
    w = np.asarray(opacities, float).ravel()[on_wall][inside]
    weight = np.bincount(cell, w, rows * columns).reshape(rows, columns)
    total = np.stack([np.bincount(cell, w * colours[on_wall][inside][:, k], rows * columns) for k in range(3)],
                     -1).reshape(rows, columns, 3)
    filled = weight > 0
    size = 2 * FILL_PX + 1
    near_w = cv2.blur(weight.astype(np.float32), (size, size), borderType=cv2.BORDER_REFLECT)
    near_c = cv2.blur(total.astype(np.float32), (size, size), borderType=cv2.BORDER_REFLECT)
    fill = ~filled & (near_w > 0)
    image = np.zeros((rows, columns, 3), float)
    image[filled] = total[filled] / weight[filled, None]
    image[fill] = near_c[fill] / near_w[fill, None]
    image = np.clip(np.round(image * 255), 0, 255).astype(np.uint8)
    image[~(filled | fill)] = HOLE_COLOUR
    strip.image, strip.covered = image, float((filled | fill).mean())
    return strip


def clock_label(column_deg: float) -> str:
    """'12', '3', ... for a clock angle in degrees that falls on an hour."""
    hours = round(column_deg / 30.0) % 12
    return str(12 if hours == 0 else hours)
