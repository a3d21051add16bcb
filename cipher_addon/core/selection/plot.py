"""A picture of a selection: the score of every candidate pair, the chosen one marked (OpenCV drawing only)."""
from __future__ import annotations

import cv2
import numpy as np

from .pairs import Selection


def score_map(selection: Selection, cell: int = 6) -> np.ndarray:
    """uint8 RGB image: row = first frame, column = second frame of each candidate pair; colour = score
    (turbo colour map), grey = measured but rejected, black = not a candidate; a white ring marks the choice."""
    frames = sorted({c.a for c in selection.candidates} | {c.b for c in selection.candidates}
                    | set(selection.pair or ()))
    pos = {f: k for k, f in enumerate(frames)}
    n = len(frames)
    margin = 40
    img = np.zeros((margin + n * cell + 30, margin + n * cell, 3), np.uint8)
    scores = [c.score for c in selection.candidates if c.score is not None]
    lo, hi = (min(scores), max(scores)) if scores else (0.0, 1.0)
    for c in selection.candidates:
        y, x = margin + pos[c.a] * cell, margin + pos[c.b] * cell
        if c.score is None:
            colour = (70, 70, 70)
        else:
            level = np.uint8(255 * (c.score - lo) / max(hi - lo, 1e-9))
            colour = tuple(int(v) for v in cv2.applyColorMap(np.array([[level]]), cv2.COLORMAP_TURBO)[0, 0, ::-1])
        img[y:y + cell, x:x + cell] = colour
    a, b = selection.pair or (None, None)
    if a in pos and b in pos:
        centre = (margin + pos[b] * cell + cell // 2, margin + pos[a] * cell + cell // 2)
        cv2.circle(img, centre, max(cell, 6), (255, 255, 255), 2)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, "second frame ->", (margin, 15), font, 0.4, (220, 220, 220), 1)
    cv2.putText(img, "first", (2, margin + 10), font, 0.35, (220, 220, 220), 1)
    for f in frames[:: max(1, n // 8)]:
        cv2.putText(img, str(f), (margin + pos[f] * cell, 32), font, 0.3, (200, 200, 200), 1)
        cv2.putText(img, str(f), (2, margin + pos[f] * cell + cell), font, 0.3, (200, 200, 200), 1)
    label = ("no pair reconstructed" if selection.pair is None else f"pair {a}-{b}  score {selection.score:.3f}"
             if selection.score is not None else f"pair {a}-{b}")
    cv2.putText(img, f"{label}  (score {lo:.2f}..{hi:.2f}; grey = rejected)", (4, img.shape[0] - 10), font, 0.4,
                (255, 255, 255), 1)
    return img
