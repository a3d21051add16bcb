"""The map's axis, defect merging and unrolled wall on constructed inputs: a known cylinder with a painted patch
lands at its place in the strip, pairs' defects merge where they overlap (across the strip's seam too) and stay
apart otherwise, distance and clock are measured from the first camera."""
import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.cipher_addon.core.geometry.align import Sim3
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.cipher_addon.core.mapping.inventory import PairDefect, describe, merge
from cipher.cipher_addon.core.mapping.report import marked_strip
from cipher.cipher_addon.core.mapping.wall import CulvertAxis, fit_axis, pair_axis_in_map, unroll

RADIUS = 0.7


def _axis() -> CulvertAxis:
    """Along +Y from the origin, up +Z, right +X (the map's first camera's frame), radius 0.7."""
    return CulvertAxis(np.zeros(3), np.array([0.0, 1, 0]), np.array([0.0, 0, 1]), np.array([1.0, 0, 0]),
                       "cylinder", RADIUS, 0.0, 0.0)


def _wall_points(along: np.ndarray, clock_deg: np.ndarray, radius: float = RADIUS) -> np.ndarray:
    a = np.radians(clock_deg)
    return np.stack([radius * np.sin(a), along, radius * np.cos(a)], 1)


def test_a_painted_patch_lands_at_its_distance_and_clock_in_the_strip():
    rng = np.random.default_rng(0)
    along, clock = rng.uniform(0, 5, 400_000), rng.uniform(0, 360, 400_000)
    points = _wall_points(along, clock, RADIUS * rng.uniform(0.97, 1.03, len(along)))
    colours = np.full((len(points), 3), 0.5)
    patch = (np.abs(along - 2.2) < 0.2) & (np.abs(clock - 90) < 15)      # 3 o'clock, 2.0-2.4 m
    colours[patch] = (1.0, 0.0, 0.0)
    inside = np.stack([np.zeros(1000), rng.uniform(0, 5, 1000), np.zeros(1000)], 1)   # on the axis: not the wall
    strip = unroll(_axis(), np.concatenate([points, inside]), np.concatenate([colours, np.ones((1000, 3))]),
                   np.ones(len(points) + 1000), 0.0, 5.0)
    assert strip.image.shape[1] == 360 and abs(strip.pixel - 2 * np.pi * RADIUS / 360) < 1e-12
    red = (strip.image[..., 0] > 200) & (strip.image[..., 1] < 50)
    rows, cols = np.nonzero(red)
    assert abs(rows.mean() * strip.pixel - 2.2) < 0.02                    # the distance along
    assert abs((cols.mean() + 0.5) - strip.column(90.0)) < 1.0            # 3 o'clock: three quarters across
    assert abs(strip.column(90.0) - 270) < 1e-9 and abs(strip.column(0.0) - 180) < 1e-9   # 12 in the middle
    assert abs(red.sum() - 0.4 / strip.pixel * 30) / (0.4 / strip.pixel * 30) < 0.1
    assert strip.covered > 0.99 and not (strip.image == 255).all(-1).any()
    marked = marked_strip(strip, [], "m")
    assert marked.shape[0] > strip.image.shape[0]


def test_the_box_wall_is_its_perimeter():
    box = CulvertAxis(np.zeros(3), np.array([0.0, 1, 0]), np.array([0.0, 0, 1]), np.array([1.0, 0, 0]), "box",
                      0.5, 1.0, 0.5)
    assert np.allclose(box.wall_distance(np.array([0.0, 90.0, 180.0, 270.0])), [0.5, 1.0, 0.5, 1.0])
    assert np.isclose(box.wall_distance(np.array([45.0]))[0], 0.5 * np.sqrt(2))
    assert box.perimeter() == 6.0


def test_the_axis_goes_through_the_pairs_pipe_axes_from_the_first_camera():
    """Cameras low in a pipe whose axis is 0.3 above them; the pairs' axes given in their own frames, rotated
    and scaled into the map; one pair without a fit."""
    centres = np.stack([np.full(6, 0.2), np.linspace(0, 5, 6), np.zeros(6)], 1)
    cameras = np.tile(np.eye(4), (6, 1, 1))
    cameras[:, :3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]               # looking +Y, up +Z
    cameras[:, :3, 3] = centres
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])                     # the pair's frame turned by 90 deg
    to_map = Sim3(2.0, R, np.array([0.0, 1.0, 0.3]))
    own_point = R.T @ (np.array([0.0, 1.0, 0.3]) - to_map.t) / 2.0         # (0, 0, 0) in its own frame
    own_dir = R.T @ np.array([0.0, 1, 0])
    axes = [pair_axis_in_map((own_point, own_dir), to_map), None,
            pair_axis_in_map((own_point + 0.5 * own_dir, -own_dir), to_map)]
    pipe = {"shape": "cylinder", "radius": 0.35}
    axis = fit_axis(axes, cameras, [pipe, None, pipe], [2.0, 1.0, 2.0], np.zeros((1, 3)))
    assert np.allclose(axis.direction, [0, 1, 0]) and np.allclose(axis.up, [0, 0, 1])
    assert np.allclose(axis.origin, [0.0, 0.0, 0.3]) and np.isclose(axis.radius, 0.7)
    along, clock, dist = axis.locate(np.array([[0.7, 3.0, 0.3], [0.0, 1.0, -0.4]]))
    assert np.allclose(along, [3, 1]) and np.allclose(clock, [90, 180]) and np.allclose(dist, 0.7)


def _defect(pair: int, kind: str, along: float, clock: float, n: int = 50, spread=(0.1, 8.0)) -> PairDefect:
    rng = np.random.default_rng(pair * 100 + int(along * 10))
    points = _wall_points(along + rng.uniform(-spread[0], spread[0], n), clock + rng.uniform(-spread[1],
                                                                                              spread[1], n))
    row = {"type": kind, "label": 3, "gaussians": n, "confidence": 0.8, "verified_gaussians": n // 2,
           "centroid": _wall_points(np.array([along]), np.array([clock]))[0].tolist()}
    return PairDefect(row, pair, points, pair, np.zeros((n, 2)))


def test_defects_two_pairs_see_merge_and_others_stay_apart():
    axis = _axis()
    found = [_defect(0, "crack", 2.0, 90), _defect(1, "crack", 2.15, 95),        # one crack, seen twice
             _defect(1, "corrosion", 2.0, 90),                                   # same place, another type
             _defect(1, "crack", 3.0, 90),                                       # farther along
             _defect(0, "crack", 2.0, 200),                                      # around the wall
             _defect(0, "debris", 4.0, 176), _defect(1, "debris", 4.05, 184)]    # across 6 o'clock (the seam)
    groups = merge(found, axis, 0.1 * RADIUS)
    sizes = sorted(len(g) for g in groups)
    assert sizes == [1, 1, 1, 2, 2]
    crack = describe(next(g for g in groups if len(g) == 2 and g[0].row["type"] == "crack"), axis, "m")
    assert abs(crack["distance_along_axis"] - 2.075) < 1e-9 and abs(crack["clock_hours"] - 3.08) < 0.02
    assert crack["pairs"] == [0, 1] and crack["gaussians"] == 100 and crack["units"] == "m"
    assert 0.25 < crack["extent_along_axis"] < 0.36
    debris = describe(next(g for g in groups if g[0].row["type"] == "debris"), axis, "m")
    assert abs(debris["clock_hours"] - 6.0) < 0.05 and 16 < debris["extent_around_deg"] < 25
    assert [g[0].row["type"] for g in groups][0] in ("crack", "corrosion")      # in order of distance
    assert len(merge(found, axis, 0.0)) == len(groups)                          # touching spans need no gap
    assert len(merge(found[:2], axis, -1.0)) == 2


def test_a_bad_merge_gap_is_refused():
    with pytest.raises(ConfigError, match="merge_gap"):
        MapConfig(merge_gap=-1).validate()
