"""A PNG of motion against interval per dataset, drawn with OpenCV (no plotting dependency).

One line per dataset: the median over its clips of the clip medians, a whisker from the
25th to the 75th percentile over clips, filled markers where the flow was reliable and
hollow ones where it was not (the motion there is a lower bound). The x axis is
logarithmic (intervals 1 .. 30), the y axis linear in pixels of the stored image. An
optional dashed line marks the target motion, so the interval each dataset needs can be
read off where its line crosses it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np

from prism.core.errors import InputError

# BGR, colour-blind-friendly (Okabe-Ito).
_PALETTE = [(178, 114, 0), (0, 94, 213), (115, 158, 0), (167, 121, 204), (233, 180, 86), (66, 228, 240), (0, 0, 0)]
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_GREY = (200, 200, 200)
_INK = (40, 40, 40)


def _nice_step(span: float, ticks: int = 5) -> float:
    raw = span / max(ticks, 1)
    power = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    for mult in (1, 2, 2.5, 5, 10):
        if mult * power >= raw:
            return mult * power
    return 10 * power


def _label(value: float) -> str:
    return f"{value:g}"


def plot_motion(
    summary: Mapping[str, Mapping[int, Mapping[str, Any]]],
    path: str | Path,
    target: float | None = None,
    size: tuple[int, int] = (900, 540),
) -> Path:
    """Draw `summary` (from `dataset_motion`: dataset -> interval -> stats) to a PNG at `path`.

    Args:
        summary: per dataset and interval {"median", "p25", "p75", "reliable"} in pixels.
        path: the .png to write (its folder is created).
        target: optional target motion (pixels) drawn as a dashed line.
        size: (width, height) in pixels.
    Returns:
        The path written. Raises InputError when there is nothing to plot or writing fails.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(path, "the plot is written as PNG; give a .png file name")
    # Intervals where the tracked pixels left the view have no median: nothing to draw there.
    summary = {d: {k: s for k, s in per_k.items() if s.get("median") is not None} for d, per_k in summary.items()}
    points = [(k, s) for per_k in summary.values() for k, s in per_k.items()]
    if not points:
        raise InputError(path, "nothing to plot: no clip has motion statistics")
    width, height = size
    left, right, top, bottom = 80, 190, 50, 70
    plot_w, plot_h = width - left - right, height - top - bottom
    image = np.full((height, width, 3), 255, np.uint8)

    ks = sorted({int(k) for k, _ in points})
    lo, hi = math.log(ks[0]), math.log(ks[-1])
    y_max = max(max(float(s.get("p75") or s["median"]), float(s["median"])) for _, s in points)
    if target is not None:
        y_max = max(y_max, float(target))
    step = _nice_step(max(y_max, 1e-3))
    y_top = step * math.ceil(max(y_max, 1e-3) / step)

    def px(k: float, v: float) -> tuple[int, int]:
        u = 0.5 if hi == lo else (math.log(k) - lo) / (hi - lo)
        return int(round(left + u * plot_w)), int(round(top + plot_h * (1 - v / y_top)))

    # Grid, ticks and labels.
    v = 0.0
    while v <= y_top + 1e-9:
        x0, y = px(ks[0], v)
        cv2.line(image, (left, y), (left + plot_w, y), _GREY, 1, cv2.LINE_AA)
        text = _label(v)
        (tw, th), _ = cv2.getTextSize(text, _FONT, 0.45, 1)
        cv2.putText(image, text, (left - 8 - tw, y + th // 2), _FONT, 0.45, _INK, 1, cv2.LINE_AA)
        v += step
    for k in ks:
        x, _ = px(k, 0)
        cv2.line(image, (x, top), (x, top + plot_h), _GREY, 1, cv2.LINE_AA)
        text = str(k)
        (tw, th), _ = cv2.getTextSize(text, _FONT, 0.45, 1)
        cv2.putText(image, text, (x - tw // 2, top + plot_h + 8 + th), _FONT, 0.45, _INK, 1, cv2.LINE_AA)
    cv2.rectangle(image, (left, top), (left + plot_w, top + plot_h), _INK, 1)
    cv2.putText(image, "frame interval k (log scale)", (left + plot_w // 2 - 110, height - 22), _FONT, 0.5, _INK, 1, cv2.LINE_AA)
    cv2.putText(image, "median motion (px of the stored image)", (left - 60, top - 28), _FONT, 0.5, _INK, 1, cv2.LINE_AA)
    cv2.putText(image, "hollow: flow unreliable (a lower bound)", (left + 250, top - 28), _FONT, 0.4, _INK, 1, cv2.LINE_AA)

    if target is not None:
        _, y = px(ks[0], float(target))
        for x in range(left, left + plot_w, 12):
            cv2.line(image, (x, y), (min(x + 6, left + plot_w), y), (60, 60, 200), 1, cv2.LINE_AA)
        cv2.putText(image, f"target {target:g} px", (left + 6, y - 6), _FONT, 0.4, (60, 60, 200), 1, cv2.LINE_AA)

    for i, (dataset, per_k) in enumerate(sorted(summary.items())):
        colour = _PALETTE[i % len(_PALETTE)]
        series = sorted((int(k), s) for k, s in per_k.items())
        pts = [px(k, float(s["median"])) for k, s in series]
        for a, b in zip(pts, pts[1:]):
            cv2.line(image, a, b, colour, 2, cv2.LINE_AA)
        for (k, s), p in zip(series, pts):
            if s.get("p25") is not None and s.get("p75") is not None:
                cv2.line(image, px(k, float(s["p25"])), px(k, float(s["p75"])), colour, 1, cv2.LINE_AA)
            cv2.circle(image, p, 5, colour, -1 if s.get("reliable", True) else 2, cv2.LINE_AA)
        ly = top + 10 + 22 * i
        lx = left + plot_w + 20
        cv2.line(image, (lx, ly), (lx + 24, ly), colour, 3, cv2.LINE_AA)
        cv2.putText(image, dataset, (lx + 32, ly + 5), _FONT, 0.5, _INK, 1, cv2.LINE_AA)

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(path, f"its folder cannot be created ({exc.strerror or exc})") from None
    if not cv2.imwrite(str(path), image):
        raise InputError(path, "could not be written")
    return path
