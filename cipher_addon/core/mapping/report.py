"""``wall.png`` (the developed wall with the defects marked) and ``report.html`` of a map: one self-contained page
(images embedded, no script, nothing fetched) with the strip, the defect table with a crop of each, and the map's
figures."""
from __future__ import annotations

import html
from pathlib import Path

import cv2
import numpy as np

from ..base import atomic
from ..run.html_report import STYLE, image_tag, html_table
from ..semantics.colours import LABEL_COLOURS
from .wall import Strip, clock_label

WALL_PNG = "wall.png"
REPORT_HTML = "report.html"
MARGIN = 28
"""pixels left of and above the strip for the distance and clock scales"""


def marked_strip(strip: Strip, rows: list[dict], unit: str) -> np.ndarray:
    """The strip with clock ticks above, distance ticks at the left (every metre or baseline unit, at least every
    40 rows) and each defect's box (its extents around its centre, the class colour, its number)."""
    h, w = strip.image.shape[:2]
    canvas = np.full((h + MARGIN, w + MARGIN, 3), 255, np.uint8)
    canvas[MARGIN:, MARGIN:] = strip.image
    for hour in range(12):
        deg = 30.0 * hour
        x = MARGIN + int(strip.column(deg))
        cv2.line(canvas, (x, MARGIN - 6), (x, MARGIN - 1), (0, 0, 0), 1)
        cv2.putText(canvas, clock_label(deg), (x - 6, MARGIN - 10), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 0), 1)
    step = max(1.0, np.ceil(40 * strip.pixel))
    for d in np.arange(np.ceil(strip.start / step) * step, strip.start + h * strip.pixel, step):
        y = MARGIN + int(strip.row(d))
        cv2.line(canvas, (MARGIN - 5, y), (MARGIN - 1, y), (0, 0, 0), 1)
        cv2.putText(canvas, f"{d:g}", (1, y + 4), cv2.FONT_HERSHEY_PLAIN, 0.7, (0, 0, 0), 1)
    for k, row in enumerate(rows):
        y0, y1 = (MARGIN + strip.row(row["distance_along_axis"] + s * row["extent_along_axis"] / 2) for s in (-1, 1))
        centre = strip.column(row["clock_deg"])
        half = row["extent_around_deg"] / 360.0 * w / 2
        colour = tuple(int(c) for c in LABEL_COLOURS[row["label"]])
        for x0, x1 in _wrapped(centre - half, centre + half, w):
            cv2.rectangle(canvas, (MARGIN + int(x0), int(y0) - 1), (MARGIN + int(x1), int(y1) + 1), colour, 1)
        cv2.putText(canvas, str(k), (MARGIN + int(centre % w) + 3, int(y0) - 2), cv2.FONT_HERSHEY_PLAIN, 0.8,
                    colour, 1)
    cv2.putText(canvas, unit[:4], (1, MARGIN - 14), cv2.FONT_HERSHEY_PLAIN, 0.7, (0, 0, 0), 1)
    return canvas


def _wrapped(x0: float, x1: float, w: int) -> list[tuple[float, float]]:
    """The column span [x0, x1] on a strip ``w`` wide that wraps around: one or two spans inside [0, w)."""
    x0, x1 = x0 % w, x0 % w + (x1 - x0)
    return [(x0, min(x1, w - 1))] + ([(0, x1 - w)] if x1 >= w else [])


def write_report(out: Path, record: dict, rows: list[dict], strip_path: Path | None) -> Path:
    """``report.html`` from the map's ``record`` (``map.json``), its defect ``rows`` and the marked strip."""
    units = record["unit"]
    inventory = record.get("defects", {})
    parts = [f"<!doctype html><html><head><meta charset=utf-8><title>cipher map</title><style>{STYLE}</style>"
             f"</head><body><h1>cipher map: {html.escape(str(record['input']))}</h1>"
             f"<p class=note>{len(record['pairs'])} pairs, {len(record['frames'])} frames; "
             f"{html.escape(record['scale_note'])}.</p>"]
    parts += [f"<p class=warn>{html.escape(w)}</p>" for w in record["warnings"]]
    if strip_path is not None:
        parts.append("<h2>The unrolled wall</h2><p class=note>Across: the clock position looking along travel "
                     "(12 = the first camera's up, in the middle); down: the distance from the start "
                     f"({html.escape(units)}). Boxes: the defects, numbered as in the table.</p>"
                     + image_tag(strip_path))
    parts.append("<h2>Defects</h2>")
    if "unavailable" in inventory:
        parts.append(f"<p class=note>No defect list: {html.escape(inventory['unavailable'])}</p>")
    else:
        table = [(k, r["type"], r["distance_along_axis"], r["clock_hours"], r["extent_along_axis"],
                  r["extent_around"], r["confidence"], ", ".join(map(str, r["pairs"])),
                  "" if "crop" not in r else f"@{r['crop']}") for k, r in enumerate(rows)]
        body = html_table(table, ("#", "type", f"distance ({units[:8]})", "clock (h)", "extent along",
                              "extent around", "confidence", "pairs", "crop"))
        for r in rows:
            if "crop" in r:
                body = body.replace(html.escape(f"@{r['crop']}"), image_tag(out / r["crop"], 120), 1)
        parts.append(body)
        truth = inventory.get("against_truth")
        if truth and "unavailable" not in truth:
            parts.append("<h3>Against the truth</h3>" + html_table([
                ("true defects (seen in a chosen frame)", truth["true"]), ("found", truth["found"]),
                ("matched", truth["matched"]), ("recall", truth["recall"]), ("precision", truth["precision"]),
                ("median error along the axis (m)", truth["axis_error_m_median"]),
                ("median clock error (hours)", truth["clock_error_h_median"])]))
    ev = record.get("evaluation")
    if ev:
        parts.append("<h2>Cameras against the truth</h2>" + html_table(
            [(k, v) for k, v in ev.items() if not isinstance(v, (dict, list))]))
    parts.append("</body></html>")
    return atomic.write_bytes(out / REPORT_HTML, "".join(parts).encode())
