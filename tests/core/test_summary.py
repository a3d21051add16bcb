"""The metrics as display rows: which, in which order, how formatted."""
from cipher.cipher_addon.core.evaluation.summary import MAIN_METRICS, format_value, metric_rows


def test_the_main_metrics_come_first_then_the_other_numbers_in_their_order():
    metrics = {"gaussians": 12345, "fscore": 0.81234, "frames": [0, 16], "psnr": 21.5, "per_label": {"wall": 1.0},
               "lpips": None, "semantics": "oracle", "aligned": True, "scale": 0.049999}
    rows = metric_rows(metrics)
    assert [name for name, _ in rows] == ["psnr", "lpips", "fscore", "scale", "gaussians", "aligned"]
    main = [name for name, _ in rows if name in MAIN_METRICS]
    assert main == sorted(main, key=MAIN_METRICS.index)
    assert dict(rows) == {"psnr": "21.5", "lpips": "n/a", "fscore": "0.8123", "scale": "0.05",
                          "gaussians": "12,345", "aligned": "True"}


def test_no_metrics_no_rows():
    assert metric_rows({}) == [] and metric_rows({"frames": [1, 2], "note": "x"}) == []


def test_one_format_for_the_panel_and_the_report():
    values = (None, True, 1234567, 0.0123456, float("nan"), "wall")
    assert [format_value(v) for v in values] == ["n/a", "True", "1,234,567", "0.01235", "nan", "wall"]
    assert [format_value(v, thousands=False) for v in values] == ["n/a", "True", "1234567", "0.01235", "nan", "wall"]
