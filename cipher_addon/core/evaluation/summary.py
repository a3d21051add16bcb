"""The metrics of an evaluation as short rows for a display (the add-on's Compare section)."""
from __future__ import annotations

MAIN_METRICS = ("psnr", "ssim", "lpips", "depth_abs_rel", "rotation_error_deg", "translation_error_deg",
                "camera_b_position_error_m", "chamfer", "accuracy", "completeness", "fscore", "scale")
"""Metrics listed first, in this order (then any other number of the metrics)."""
MAIN_LABELS = {"psnr": "PSNR (dB)", "ssim": "SSIM", "lpips": "LPIPS", "depth_abs_rel": "Depth AbsRel",
               "rotation_error_deg": "Rotation err (°)", "translation_error_deg": "Direction err (°)",
               "camera_b_position_error_m": "Camera B err (m)", "chamfer": "Chamfer (m)",
               "accuracy": "Accuracy (m)", "completeness": "Complete (m)", "fscore": "F-score",
               "scale": "Scale"}
"""Short names of the ``MAIN_METRICS`` for a narrow display (the add-on's sidebar)."""


def format_value(value, thousands: bool = True) -> str:
    """A metric's value as shown (the panel's rows, the run's report): 'n/a' for None, 'True' / 'False' for a
    bool, an int with thousands separators (none when not ``thousands``), a float to 4 significant digits,
    anything else as ``str``."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return f"{value:,}" if thousands else str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def main_rows(metrics: dict) -> list[tuple[str, str]]:
    """(short name, formatted value) of the ``MAIN_METRICS`` an evaluation's ``metrics`` hold, in that order."""
    return [(MAIN_LABELS[k], format_value(metrics[k])) for k in MAIN_METRICS if k in metrics]


def metric_rows(metrics: dict) -> list[tuple[str, str]]:
    """(name, formatted value) of the scalar metrics (numbers and None; lists and dicts left out), the
    ``MAIN_METRICS`` first."""
    def scalar(v) -> bool:
        return v is None or isinstance(v, (int, float))

    names = [k for k in MAIN_METRICS if k in metrics]
    names += [k for k, v in metrics.items() if k not in names and scalar(v)]
    return [(k, format_value(metrics[k])) for k in names if scalar(metrics[k])]
