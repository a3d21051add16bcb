"""The on-screen display (OSD) a CCTV survey system burns into its video: a running distance counter, the date
and time, and the "From MH ... To MH ..." line, in a stroke font (OpenCV's Hershey simplex, as the character
generators of such systems draw) in white or yellow with a black edge or on a dark box, laid out as in
archived sewer surveys (counter and clock along the top, the manholes along the bottom).

The text is burnt in after the camera (it is not seen by the auto exposure) on the sRGB picture of the 4:3
sensor, so it bleeds and stretches with the rest of the frame (``degrade.deliver``). Pure numpy + cv2.
"""
from __future__ import annotations

from datetime import datetime, timedelta

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
CAP_HEIGHT = 0.045
"""Height of a capital letter, as a fraction of the picture's height."""
MARGIN = 0.05
"""Distance of the text from the picture's left and right edges, fraction of its width."""
BASELINES = (0.10, 0.95)
"""Baselines of the top line (counter, clock) and the bottom line (manholes), fractions of the height."""
COLOURS = {"white": (0.93, 0.93, 0.93), "yellow": (0.95, 0.9, 0.35)}
"""sRGB text colours in [0, 1]."""
BOX_DARKNESS = 0.7
"""Fraction of the picture a ``box`` OSD's dark box takes away behind its text."""
FEET_PER_METRE = 1 / 0.3048


def counter_text(distance_m: float, units: str) -> str:
    """The distance counter: ``0012.6'`` (feet, to 0.1) or ``012.34m`` (metres, to 0.01)."""
    if units == "ft":
        return f"{distance_m * FEET_PER_METRE:06.1f}'"
    return f"{distance_m:06.2f}m"


def lines(distance_m: float, time_s: float, cfg) -> list[str]:
    """The OSD's three texts for a frame: the counter at ``distance_m`` (the camera's distance along the axis
    from the start manhole, metres), the date and time ``time_s`` seconds after ``cfg.osd_start``, the manholes."""
    clock = datetime.fromisoformat(cfg.osd_start) + timedelta(seconds=time_s)
    return [counter_text(distance_m, cfg.osd_units), clock.strftime("%m/%d/%y %H:%M:%S"),
            f"From MH: {cfg.osd_from} To MH: {cfg.osd_to}"]


def _scale_and_thickness(height: int) -> tuple[float, int]:
    cap = cv2.getTextSize("H", FONT, 1.0, 1)[0][1]
    scale = CAP_HEIGHT * height / cap
    return scale, max(1, round(scale))


def _origins(texts: list[str], width: int, height: int) -> list[tuple[int, int]]:
    """Bottom-left corners of the counter (top left), the clock (top right) and the manholes (bottom left)."""
    scale, thickness = _scale_and_thickness(height)
    clock_width = cv2.getTextSize(texts[1], FONT, scale, thickness)[0][0]
    left, right = round(MARGIN * width), round((1 - MARGIN) * width) - clock_width
    top, bottom = (round(b * height) for b in BASELINES)
    return [(left, top), (right, top), (left, bottom)]


def layers(texts: list[str], width: int, height: int, style: str) -> tuple[np.ndarray, np.ndarray]:
    """float32 (H, W) coverages in [0, 1] of the text and of what darkens behind it (its black edge, or its box
    for ``style`` "box"), anti-aliased."""
    scale, thickness = _scale_and_thickness(height)
    text, back = np.zeros((height, width), np.uint8), np.zeros((height, width), np.uint8)
    for s, origin in zip(texts, _origins(texts, width, height)):
        if style == "box":
            (tw, th), base = cv2.getTextSize(s, FONT, scale, thickness)
            pad = max(1, th // 3)
            cv2.rectangle(back, (origin[0] - pad, origin[1] - th - pad), (origin[0] + tw + pad, origin[1] + base),
                          255, cv2.FILLED)
        else:
            cv2.putText(back, s, origin, FONT, scale, 255, thickness + 2, cv2.LINE_AA)
        cv2.putText(text, s, origin, FONT, scale, 255, thickness, cv2.LINE_AA)
    return text.astype(np.float32) / 255, back.astype(np.float32) / 255


def burn(srgb: np.ndarray, texts: list[str], cfg) -> np.ndarray:
    """float32 (H, W, 3) sRGB picture in [0, 1] with ``texts`` (``lines``) burnt in, in ``cfg.osd`` style and
    ``cfg.osd_colour``."""
    h, w = srgb.shape[:2]
    text, back = layers(texts, w, h, cfg.osd)
    darken = BOX_DARKNESS if cfg.osd == "box" else 1.0
    out = srgb * (1 - darken * back)[..., None]
    return out * (1 - text)[..., None] + np.float32(COLOURS[cfg.osd_colour]) * text[..., None]
