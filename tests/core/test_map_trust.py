"""What the map does not trust: a link few of its common points agree with beside a pair whose direction of travel
is uncertain, and the pipe fits of pairs that verified few pixels (outvoted in the metric scale)."""
from types import SimpleNamespace

import numpy as np

from cipher.cipher_addon.core.geometry.align import Sim3
from cipher.cipher_addon.core.mapping.config import MapConfig
from cipher.cipher_addon.core.mapping.job import _nominal_scale, _untrusted_links, weighted_percentiles
from cipher.cipher_addon.core.mapping.link import LINK_MIN_AGREEING_SHARE, Link, untrusted
from cipher.cipher_addon.core.splats.reconstruct import POSE_WARNING_DEG

IDENTITY = Sim3(1.0, np.eye(3), np.zeros(3))


def _rec(direction_deg=1.0, verified=0.2, radius=None):
    pipe = None if radius is None else {"shape": "cylinder", "radius": radius}
    return SimpleNamespace(info=SimpleNamespace(pose_rms_direction_deg=direction_deg, pipe=pipe,
                                                verified_fraction=(verified, verified)))


def _link(inliers, common):
    return Link(IDENTITY, common, inliers, 0.01, None)


def test_a_link_few_points_agree_with_beside_an_uncertain_pair_is_not_trusted():
    few = _link(int(0.8 * LINK_MIN_AGREEING_SHARE * 1000), 1000)
    enough = _link(int(1.2 * LINK_MIN_AGREEING_SHARE * 1000), 1000)
    sure, unsure = _rec(), _rec(2 * POSE_WARNING_DEG)
    assert untrusted(few, sure, sure) is None                          # few agree, but both poses are sure
    assert untrusted(enough, unsure, unsure) is None                   # uncertain poses, but the join agrees
    which, why = untrusted(few, sure, unsure)
    assert which == "later" and "4.0 %" in why and "+-10 degrees" in why
    assert untrusted(few, unsure, sure)[0] == "earlier"
    assert untrusted(few, unsure, unsure)[0] == "later"                # the later pair is refused first


def test_the_map_warns_of_each_untrusted_link():
    pairs = [SimpleNamespace(frames=(0, 10), rec=_rec(2 * POSE_WARNING_DEG), link=None),
             SimpleNamespace(frames=(10, 30), rec=_rec(), link=_link(20, 1000)),
             SimpleNamespace(frames=(30, 50), rec=_rec(), link=_link(20, 1000))]   # sure on both sides
    warnings = _untrusted_links(SimpleNamespace(pairs=pairs))
    assert len(warnings) == 1 and "frames 10-30 to frames 0-10" in warnings[0] and "broken" in warnings[0]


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
