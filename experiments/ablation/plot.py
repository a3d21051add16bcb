"""``plot.png``: a bar chart per metric of the ablation's rows."""
from __future__ import annotations

import math

import numpy as np

from .definitions import METRICS


COLOURS = {"random": (150, 150, 150), "first-last": (80, 160, 230), "q1-q3": (240, 170, 60),
           "cipher": (40, 170, 80), "colmap-clean": (170, 90, 200), "colmap-realistic": (210, 70, 90)}


def plot(rows: list[dict]) -> np.ndarray:
    """(H, W, 3) uint8 RGB: one bar chart per metric (success rate and the means over successful runs), a bar
    per strategy; rows without the value get no bar ("n/a")."""
    import cv2

    panels = [("success_rate", "success rate", True)] + [(k, lab, hi) for k, lab, hi in METRICS]
    panels = [p for p in panels if any(r.get(p[0]) is not None for r in rows)]
    pw, ph, cols = 330, 250, 4
    n_rows = math.ceil(len(panels) / cols)
    legend_h = 26 * math.ceil(len(rows) / 3) + 34
    img = np.full((n_rows * ph + legend_h, cols * pw, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for p, (key, label, higher) in enumerate(panels):
        x0, y0 = (p % cols) * pw, (p // cols) * ph
        cv2.putText(img, f"{label} ({'higher' if higher else 'lower'} is better)", (x0 + 10, y0 + 20), font, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
        vals = [r.get(key) for r in rows]
        top = max([v for v in vals if v is not None] + [1e-9])
        top = 1.0 if key == "success_rate" else top * 1.15
        base, height = y0 + ph - 30, ph - 70
        cv2.line(img, (x0 + 10, base), (x0 + pw - 10, base), (0, 0, 0), 1)
        bw = (pw - 30) // max(len(rows), 1)
        for i, (r, v) in enumerate(zip(rows, vals)):
            bx = x0 + 15 + i * bw
            colour = COLOURS.get(r["strategy"], (100, 100, 100))
            if v is None:
                cv2.putText(img, "n/a", (bx + 4, base - 5), font, 0.35, (120, 120, 120), 1, cv2.LINE_AA)
                continue
            bh = int(round(height * max(v, 0) / top))
            cv2.rectangle(img, (bx + 3, base - bh), (bx + bw - 3, base), colour, -1)
            cv2.putText(img, f"{v:.3g}", (bx + 2, base - bh - 4), font, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    y = n_rows * ph + 18
    for i, r in enumerate(rows):
        lx, ly = 10 + (i % 3) * 430, y + (i // 3) * 26
        cv2.rectangle(img, (lx, ly - 11), (lx + 16, ly + 3), COLOURS.get(r["strategy"], (100, 100, 100)), -1)
        cv2.putText(img, r["label"], (lx + 22, ly), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "Means over each row's successful runs. COLMAP pose errors: relative poses of consecutive "
                "registered frames (two-view rows: the selected pair).", (10, img.shape[0] - 10), font, 0.42,
                (60, 60, 60), 1, cv2.LINE_AA)
    return img
