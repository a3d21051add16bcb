"""The map's metric scale is flagged when the pairs' pipe fits disagree or too few give one."""
from cipher.cipher_addon.core.mapping.job import SCALE_SPREAD_WARNING_PCT, _scale_warning


def test_disagreeing_or_few_pipe_fits_flag_the_scale_and_agreeing_ones_do_not():
    agree = {"nominal": "diameter 1.5 m", "estimates": 20, "metres_per_unit": 0.3, "quartiles_pct": [-1.7, 1.3]}
    assert _scale_warning(agree) is None
    spread = dict(agree, quartiles_pct=[-64.8, 3.4])                    # a crawler run with 86 % scale error
    assert "disagree" in _scale_warning(spread) and "-65 %" in _scale_warning(spread)
    edge = dict(agree, quartiles_pct=[-SCALE_SPREAD_WARNING_PCT / 2, SCALE_SPREAD_WARNING_PCT / 2 - 0.1])
    assert _scale_warning(edge) is None
    assert "2 pipe fit(s) only" in _scale_warning(dict(agree, estimates=2, quartiles_pct=[-5.0, 5.0]))
    assert _scale_warning({"nominal": None, "estimates": 0}) is None     # no size given: nothing to flag
