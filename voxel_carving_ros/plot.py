"""A per-frame chart drawn with OpenCV (no plotting library is a dependency): `eval --plot`.

Scores (IoU, precision, recall) against the left axis, 0..1; the time per frame in ms against the
right axis, as bars behind them. Frames along x, labelled with their names.
"""
from __future__ import annotations

import cv2
import numpy as np

W, H = 960, 420
LEFT, RIGHT, TOP, BOTTOM = 70, 80, 40, 70
COLOURS = {"iou": (40, 40, 220), "precision": (40, 160, 40), "recall": (200, 120, 20)}  # BGR
BAR = (210, 210, 210)


def _text(img, s, org, scale=0.45, colour=(40, 40, 40), thickness=1):
    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)


def frame_chart(frames: list, scores: dict, ms: list | None, title: str) -> np.ndarray:
    """RGB image: scores (name -> per-frame values in 0..1) as lines, `ms` (per-frame times) as bars."""
    img = np.full((H, W, 3), 255, np.uint8)
    n = len(frames)
    x0, x1, y0, y1 = LEFT, W - RIGHT, TOP, H - BOTTOM

    def x_of(i):
        return int(round(x0 + (i + 0.5) * (x1 - x0) / max(n, 1)))

    def y_of(v):  # score 0..1
        return int(round(y1 - float(np.clip(v, 0.0, 1.0)) * (y1 - y0)))

    if ms:
        top = max(max(ms), 1e-9) * 1.1
        half = max(2, (x1 - x0) // max(n, 1) // 3)
        for i, t in enumerate(ms):
            cv2.rectangle(img, (x_of(i) - half, int(round(y1 - t / top * (y1 - y0)))), (x_of(i) + half, y1), BAR, -1)
        for k in range(5):
            v = top * k / 4
            y = int(round(y1 - k / 4 * (y1 - y0)))
            _text(img, f"{v:.3g}", (x1 + 6, y + 4))
        _text(img, "ms per frame (bars)", (x1 - 60, y0 - 12))
    for k in range(6):
        v = k / 5
        y = y_of(v)
        cv2.line(img, (x0, y), (x1, y), (235, 235, 235), 1)
        _text(img, f"{v:.1f}", (x0 - 34, y + 4))
    cv2.rectangle(img, (x0, y0), (x1, y1), (90, 90, 90), 1)
    for name, values in scores.items():
        colour = COLOURS.get(name, (0, 0, 0))
        pts = np.array([(x_of(i), y_of(v)) for i, v in enumerate(values)], np.int32)
        if len(pts) > 1:
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(int(c) for c in p), 3, colour, -1, cv2.LINE_AA)
    step = max(1, n // 12)  # at most about 12 labels
    for i in range(0, n, step):
        _text(img, str(frames[i]), (x_of(i) - 22, y1 + 18), 0.4)
    legend_x = x0
    for name in scores:
        cv2.line(img, (legend_x, H - 22), (legend_x + 24, H - 22), COLOURS.get(name, (0, 0, 0)), 2)
        _text(img, name, (legend_x + 30, H - 18))
        legend_x += 130
    _text(img, title, (x0, y0 - 14), 0.55, thickness=1)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
