"""What the map does not trust: a link few of its common points agree with beside a pair whose direction of travel
is uncertain, a pair far faster than the pairs before it, and the pipe fits of pairs that verified few pixels
(outvoted in the metric scale)."""
from types import SimpleNamespace

import numpy as np

from cipher.cipher_addon.core.geometry.align import Sim3
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.cipher_addon.core.mapping.chain import ChainPair, too_fast
from cipher.cipher_addon.core.mapping.job import _nominal_scale, weighted_percentiles
from cipher.cipher_addon.core.mapping.link import (LINK_MIN_AGREEING_SHARE, MAX_SPEED_CHANGE, MAX_SPEED_OVER_MEDIAN,
                                                   SPEED_MEDIAN_MIN_PAIRS, Link, untrusted)
from cipher.cipher_addon.core.geometry.two_view import HALVES_WARNING_DEG
from cipher.cipher_addon.core.splats.reconstruct import POSE_WARNING_DEG, pose_warning

IDENTITY = Sim3(1.0, np.eye(3), np.zeros(3))


def _rec(direction_deg=1.0, verified=0.2, radius=None, halves_deg=0.0):
    """A pair whose direction of travel is uncertain by ``direction_deg`` (RMS) and ``halves_deg`` (halves' fits)."""
    pipe = None if radius is None else {"shape": "cylinder", "radius": radius}
    return SimpleNamespace(info=SimpleNamespace(pose_rms_direction_deg=direction_deg, pose_halves_direction_deg=halves_deg,
                                                direction_warning=pose_warning(direction_deg, halves_deg), pipe=pipe,
                                                verified_fraction=(verified, verified)))


def _link(inliers, common):
    return Link(IDENTITY, common, inliers, 0.01, None)


def test_a_link_few_points_agree_with_beside_an_uncertain_pair_is_not_trusted():
    few = _link(int(0.8 * LINK_MIN_AGREEING_SHARE * 1000), 1000)
    enough = _link(int(1.2 * LINK_MIN_AGREEING_SHARE * 1000), 1000)
    sure, unsure = ((0, 10), _rec()), ((10, 20), _rec(2 * POSE_WARNING_DEG))
    assert untrusted(few, sure, sure) is None                          # few agree, but both poses are sure
    assert untrusted(enough, unsure, unsure) is None                   # uncertain poses, but the join agrees
    which, why = untrusted(few, sure, unsure)
    assert which == "later" and "4.0 %" in why and "+-10 degrees" in why
    assert untrusted(few, unsure, sure)[0] == "earlier"
    assert untrusted(few, unsure, unsure)[0] == "later"                # the later pair is refused first
    valley = ((10, 20), _rec(1.0, halves_deg=1.1 * HALVES_WARNING_DEG))  # a tight RMS, its halves' fits spread
    which, why = untrusted(few, sure, valley)
    assert which == "later" and "turn it by 10 or more" in why


def test_a_link_that_changes_the_cameras_speed_many_times_over_is_not_trusted():
    # 10 frames per pair unit in the earlier pair; the later pair spans 5 frames of one of its units.
    def link(scale):
        return Link(Sim3(scale, np.eye(3), np.zeros(3)), 1000, 500, 0.01, None)

    earlier, later = ((0, 10), _rec()), ((10, 15), _rec())
    assert untrusted(link(0.5), earlier, later) is None                  # the same speed
    assert untrusted(link(0.5 * 0.9 * MAX_SPEED_CHANGE), earlier, later) is None
    which, why = untrusted(link(0.5 * 1.1 * MAX_SPEED_CHANGE), earlier, later)
    assert which == "later" and "22 times as far per frame" in why
    assert untrusted(link(0.5 / (1.1 * MAX_SPEED_CHANGE)), earlier, later)[0] == "later"


def test_weighted_percentiles():
    rng = np.random.default_rng(1)
    values = rng.normal(size=101)
    assert np.isclose(weighted_percentiles(values, np.ones(101), [50])[0], np.median(values))
    assert weighted_percentiles(np.array([1.0, 2.0, 30.0]), np.array([1.0, 1.0, 0.01]), [50])[0] < 2.0
    # A value of weight 3 counts as three of weight 1.
    assert np.isclose(weighted_percentiles(np.array([1.0, 5.0, 9.0]), np.array([1.0, 3.0, 1.0]), [50])[0],
                      np.median([1.0, 5.0, 5.0, 5.0, 9.0]))


def test_pipe_fits_of_pairs_that_verified_few_pixels_are_outvoted_in_the_scale():
    # Map unit 0.25 m (true radius 0.75 m = 3 units). Two well-verified pairs fit it; three short pairs that verified
    # 1-2 % of their pixels fit 2.2, 2.5 and 9 units (a floor taken for a wall): the plain median would be 2.5.
    radii_verified = [(3.0, 0.2), (3.03, 0.15), (2.2, 0.01), (2.5, 0.02), (9.0, 0.01)]
    chain = SimpleNamespace(pairs=[SimpleNamespace(rec=_rec(verified=v, radius=r)) for r, v in radii_verified])
    metres, measured = _nominal_scale(MapConfig(diameter=1.5), chain, [IDENTITY] * 5)
    assert measured["estimates"] == 5
    assert abs(metres / 0.25 - 1) < 0.01


def test_a_bundle_adjustment_that_leaves_the_pipe_fits_disagreeing_is_undone():
    from cipher.cipher_addon.core.mapping.job import SCALE_SPREAD_WARNING_PCT, _bundle_adjustment_undone

    def measured(low, high):
        return {"nominal": "diameter 1.5 m", "estimates": 9, "metres_per_unit": 0.2, "quartiles_pct": [low, high]}

    wide = 2 * SCALE_SPREAD_WARNING_PCT
    assert "undone" in _bundle_adjustment_undone(measured(-wide, 1.0), measured(-5.0, 5.0))
    assert _bundle_adjustment_undone(measured(-wide, 1.0), measured(-wide / 2, wide / 2)) is None  # no better
    assert _bundle_adjustment_undone(measured(-5.0, 5.0), measured(-1.0, 1.0)) is None    # agreeing well enough
    assert _bundle_adjustment_undone({"nominal": None, "estimates": 0}, measured(-1.0, 1.0)) is None


def _chain_pair(frames, to_first, baseline=1.0):
    """A chain pair whose own cameras lie ``baseline`` apart along +Y, placed by ``to_first``."""
    c2w = np.tile(np.eye(4), (2, 1, 1))
    c2w[1, 1, 3] = baseline
    return ChainPair(frames, frames, 1.0, SimpleNamespace(c2w_gl=c2w), None, to_first, [])


def test_the_chain_refuses_a_pair_far_faster_than_the_median_pair_so_far():
    # Three pairs of 10 frames at 0.1 unit a frame along +Y, each starting where the previous one ends.
    accepted = [_chain_pair((10 * k, 10 * k + 10), Sim3(1.0, np.eye(3), np.array([0.0, float(k), 0.0])))
                for k in range(3)]
    at_30 = Sim3(1.0, np.eye(3), np.array([0.0, 3.0, 0.0]))
    fast = 0.9 * MAX_SPEED_OVER_MEDIAN                                   # per-frame speed over the median
    assert too_fast(accepted, _chain_pair((30, 40), at_30, fast)) is None
    assert "times as far per frame" in too_fast(accepted, _chain_pair((30, 40), at_30, 1.1 * MAX_SPEED_OVER_MEDIAN))
    assert too_fast(accepted[:SPEED_MEDIAN_MIN_PAIRS - 1], _chain_pair((20, 30), Sim3(1.0, np.eye(3), np.array(
        [0.0, 2.0, 0.0])), 1.1 * MAX_SPEED_OVER_MEDIAN)) is None          # too few pairs to compare with
    # An ordinary step of its own, but the join moved frame 30 (which the previous pair holds) 30 units aside: from
    # frame 30 as the map holds it, frame 40 lies 30 units off in 10 frames (crawler scene 10 of share 1/3).
    moved = Sim3(1.0, np.eye(3), np.array([30.0, 3.0, 0.0]))
    which = too_fast(accepted, _chain_pair((30, 40), moved))
    assert which is not None and which.startswith("it has the camera travel 30 times")
    assert too_fast(accepted, _chain_pair((31, 40), moved)) is None      # frame 31 is the pair's own: its own step


def test_a_pair_far_faster_than_the_median_pair_in_the_map_is_flagged():
    from cipher.cipher_addon.core.mapping.job import _speed_jumps

    frames = [0, 10, 20, 30, 40, 50]
    pairs = [SimpleNamespace(frames=(a, b)) for a, b in zip(frames, frames[1:])]
    along = np.array([0.0, 1.0, 2.1, 3.0, 3.0 + 0.9 * MAX_SPEED_OVER_MEDIAN, 4.0 + 0.9 * MAX_SPEED_OVER_MEDIAN])
    cameras = np.tile(np.eye(4), (6, 1, 1))
    cameras[:, 1, 3] = along
    position = {f: i for i, f in enumerate(frames)}
    assert _speed_jumps(SimpleNamespace(pairs=pairs), position, cameras) == []
    cameras[4:, 1, 3] += 0.2 * MAX_SPEED_OVER_MEDIAN                    # frames 30-40 now 8.8 times the median
    warnings = _speed_jumps(SimpleNamespace(pairs=pairs), position, cameras)
    assert len(warnings) == 1 and warnings[0].startswith("frames 30 and 40 lie 9 times")
