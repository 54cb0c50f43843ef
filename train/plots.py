"""Pictures of evaluation results, drawn with OpenCV only (no matplotlib dependency).

- `colour_inverse_depth`: a depth map as Monodepth2's look: inverse depth normalised from
  its minimum to its 95th percentile, through the magma colour map (near = bright).
- `depth_strip`: RGB | prediction | ground truth side by side, prediction and ground truth
  on one colour scale (the ground truth's), so their colours compare.
- `trajectory_image`: camera paths in an oblique view (orthographic, the path's principal
  plane turned and tilted so its third direction shows), the estimate coloured by time, the
  ground truth in grey, with the world axes drawn and labelled, a scale bar and a time
  colour bar.

Every function returns RGB uint8 images (convert with `rgb_to_bgr` before cv2.imwrite).
"""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from prism.core.errors import ShapeError

__all__ = [
    "DEPTH_COLOURMAP",
    "TIME_COLOURMAP",
    "inverse_depth_limits",
    "colour_inverse_depth",
    "depth_strip",
    "label_bar",
    "trajectory_image",
    "rgb_to_bgr",
]

DEPTH_COLOURMAP = cv2.COLORMAP_MAGMA
TIME_COLOURMAP = cv2.COLORMAP_VIRIDIS
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_GT_GREY = (150, 150, 150)
_TEXT = (30, 30, 30)


def rgb_to_bgr(image: np.ndarray) -> np.ndarray:
    """RGB (H, W, 3) -> BGR for OpenCV's writers (a contiguous copy)."""
    return np.ascontiguousarray(image[..., ::-1])


def _known(depth: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        known = np.isfinite(depth) & (depth > 0)
    if valid is not None:
        known &= np.asarray(valid) > 0
    return known


def inverse_depth_limits(depth: np.ndarray, valid: np.ndarray | None = None) -> tuple[float, float] | None:
    """(low, high) of 1 / depth for colouring: its minimum and 95th percentile (Monodepth2's).

    Args:
        depth: (H, W) depth, any unit, 0 or non-finite = unknown.
        valid: optional (H, W) mask; only pixels where it is non-zero count.
    Returns:
        The limits, or None when no pixel is known.
    """
    depth = np.asarray(depth, dtype=np.float64)
    known = _known(depth, valid)
    if not known.any():
        return None
    inverse = 1.0 / depth[known]
    return float(inverse.min()), float(np.percentile(inverse, 95))


def colour_inverse_depth(
    depth: np.ndarray, valid: np.ndarray | None = None, limits: tuple[float, float] | None = None
) -> np.ndarray:
    """A depth map coloured by inverse depth (magma), black where unknown or outside `valid`.

    Args:
        depth: (H, W) depth, any unit (0 or non-finite = unknown).
        valid: optional (H, W) mask.
        limits: inverse-depth (low, high) mapped to the colour map's ends; default
            `inverse_depth_limits(depth, valid)`. Pass the ground truth's limits to put a
            prediction on the same scale.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ShapeError("depth", "(H, W)", depth.shape)
    known = _known(depth, valid)
    out = np.zeros((*depth.shape, 3), np.uint8)
    limits = limits if limits is not None else inverse_depth_limits(depth, valid)
    if limits is None:
        return out
    lo, hi = limits
    inverse = np.zeros_like(depth)
    inverse[known] = 1.0 / depth[known]
    scaled = np.clip((inverse - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    grey = np.round(scaled * 255.0).astype(np.uint8)
    out = cv2.applyColorMap(grey, DEPTH_COLOURMAP)[..., ::-1].copy()
    out[~known] = 0
    return out


def label_bar(width: int, text: str, height: int | None = None) -> np.ndarray:
    """A white (height, width, 3) RGB bar with `text` in dark grey (panel captions)."""
    height = height or max(12, min(28, width // 12))
    bar = np.full((height, width, 3), 255, np.uint8)
    scale = height / 32.0
    cv2.putText(bar, text, (3, int(height * 0.75)), _FONT, scale, _TEXT, 1, cv2.LINE_AA)
    return bar


def depth_strip(
    rgb: np.ndarray,
    pred: np.ndarray,
    gt: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    captions: Sequence[str] = ("RGB", "prediction", "ground truth"),
) -> np.ndarray:
    """RGB | predicted depth | ground-truth depth, captioned.

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        pred: (H, W) predicted depth (scale it to the ground truth's first, e.g. by the
            median ratio, for the colours to compare).
        gt: (H, W) ground truth (0 = unknown), or None for RGB | prediction only.
        valid: (H, W) mask of the scene.
    Returns:
        (H + caption, 2 W or 3 W, 3) uint8 RGB.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ShapeError("rgb", "(H, W, 3)", rgb.shape)
    height, width = rgb.shape[:2]
    for name, array in (("pred", pred), ("gt", gt)):
        if array is not None and np.shape(array) != (height, width):
            raise ShapeError(name, f"({height}, {width})", np.shape(array))
    limits = inverse_depth_limits(gt, valid) if gt is not None else None
    limits = limits or inverse_depth_limits(pred, valid)
    panels = [rgb.astype(np.uint8), colour_inverse_depth(pred, valid, limits)]
    if gt is not None:
        panels.append(colour_inverse_depth(gt, valid, limits))
    captioned = [np.vstack([label_bar(width, caption), panel]) for caption, panel in zip(captions, panels)]
    return np.hstack(captioned)


# --- trajectories --------------------------------------------------------------------------------


def _view_axes(points: np.ndarray, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """(2, 3): the screen's right and up directions in world coordinates.

    The view starts from the path's principal axes (e1: the largest spread, pointing from the
    first position to the last, so time runs left to right; e3 = e1 x e2), so a path along any
    world direction fills the picture; it is then turned by the azimuth about e2 and tilted by
    the elevation about the screen's right, so that the third direction shows obliquely.
    """
    centred = points - points.mean(0)
    if len(points) >= 2 and np.linalg.matrix_rank(centred, tol=1e-9) >= 1:
        _, _, vt = np.linalg.svd(centred, full_matrices=True)
        e1, e2 = vt[0], vt[1]
        if np.dot(points[-1] - points[0], e1) < 0:
            e1 = -e1
        if e2[np.argmax(np.abs(e2))] < 0:
            e2 = -e2
    else:
        e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    e3 = np.cross(e1, e2)
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    right = math.cos(a) * e1 + math.sin(a) * e3
    depth = -math.sin(a) * e1 + math.cos(a) * e3
    up = math.cos(e) * e2 + math.sin(e) * depth
    return np.stack([right, up])


def _nice_length(extent: float) -> float:
    """A round length (1, 2 or 5 x 10^k) near a fifth of `extent`, for the scale bar."""
    if not extent > 0:
        return 1.0
    target = extent / 5.0
    power = 10.0 ** math.floor(math.log10(target))
    for step in (1.0, 2.0, 5.0, 10.0):
        if step * power >= target:
            return step * power
    return 10.0 * power


def _fmt_length(value: float) -> str:
    return f"{value:g}"


def trajectory_image(
    est: np.ndarray,
    gt: np.ndarray | None = None,
    *,
    title: str = "",
    unit: str = "mm",
    fps: float | None = None,
    size: tuple[int, int] = (720, 540),
    azimuth_deg: float = 25.0,
    elevation_deg: float = 30.0,
) -> np.ndarray:
    """The camera paths in an oblique view.

    Args:
        est: (N, 3) estimated camera positions (already aligned to `gt` if wanted).
        gt: (N, 3) ground-truth positions, or None.
        title: text at the top.
        unit: length unit of the positions (axis labels, scale bar).
        fps: frames per second, for the time colour bar (None: frame numbers).
        size: (width, height) of the image, pixels.
        azimuth_deg, elevation_deg: the turn and tilt of the view away from the path's
            principal plane (see `_view_axes`).
    Returns:
        (height, width, 3) uint8 RGB.
    """
    est = np.asarray(est, dtype=np.float64)
    if est.ndim != 2 or est.shape[1] != 3 or len(est) < 1:
        raise ShapeError("est", "(N, 3) with N >= 1", est.shape)
    if gt is not None:
        gt = np.asarray(gt, dtype=np.float64)
        if gt.shape != est.shape:
            raise ShapeError("gt", str(est.shape), gt.shape)
    width, height = size
    image = np.full((height, width, 3), 255, np.uint8)
    clouds = [est] + ([gt] if gt is not None else [])
    axes = _view_axes(clouds[-1], azimuth_deg, elevation_deg)
    everything = np.concatenate(clouds)
    centre = 0.5 * (everything.min(0) + everything.max(0))
    extent = float(np.max(everything.max(0) - everything.min(0)))
    flat = [(c - centre) @ axes.T for c in clouds]
    both = np.concatenate(flat)
    span = np.maximum(both.max(0) - both.min(0), 1e-9)
    left, right, top, bottom = 70, 90, 50, 70  # margins: axes triad left, colour bar right
    scale = min((width - left - right) / span[0], (height - top - bottom) / span[1])
    if not math.isfinite(scale) or scale <= 0 or extent == 0:
        scale = 1.0
    mid = 0.5 * (both.min(0) + both.max(0))
    origin = np.array([left + (width - left - right) / 2.0, top + (height - top - bottom) / 2.0])

    def to_px(points2d: np.ndarray) -> np.ndarray:
        uv = (points2d - mid) * scale
        return np.round(np.c_[origin[0] + uv[:, 0], origin[1] - uv[:, 1]]).astype(np.int32)

    if gt is not None:
        # Wider than the estimate, so a path that matches the ground truth still shows it.
        cv2.polylines(image, [to_px(flat[1]).reshape(-1, 1, 2)], False, _GT_GREY, 5, cv2.LINE_AA)
        cv2.circle(image, tuple(int(v) for v in to_px(flat[1][:1])[0]), 4, _GT_GREY, -1, cv2.LINE_AA)
    n = len(est)
    times = np.linspace(0.0, 1.0, max(n, 2))[:n]
    colours = cv2.applyColorMap(np.round(times * 255).astype(np.uint8).reshape(-1, 1), TIME_COLOURMAP)[:, 0, ::-1]
    est_px = to_px(flat[0])
    for i in range(n - 1):
        colour = tuple(int(c) for c in colours[i + 1])
        cv2.line(image, tuple(int(v) for v in est_px[i]), tuple(int(v) for v in est_px[i + 1]), colour, 2, cv2.LINE_AA)
    # Start (filled) and end (ring) markers in the first and last time colours.
    cv2.circle(image, tuple(int(v) for v in est_px[0]), 5, tuple(int(c) for c in colours[0]), -1)
    cv2.circle(image, tuple(int(v) for v in est_px[-1]), 5, tuple(int(c) for c in colours[-1]), 2)

    # Axes triad (world x, y, z as seen in this view) with a round length, bottom left.
    length = _nice_length(extent)
    anchor = np.array([left - 25.0, height - bottom + 25.0])
    triad_px = 40.0
    for k, name in enumerate(("x", "y", "z")):
        direction = axes[:, k]
        tip = anchor + triad_px * np.array([direction[0], -direction[1]])
        a = tuple(int(round(v)) for v in anchor)
        b = tuple(int(round(v)) for v in tip)
        cv2.arrowedLine(image, a, b, _TEXT, 1, cv2.LINE_AA, tipLength=0.2)
        cv2.putText(image, name, (b[0] + 3, b[1] + 4), _FONT, 0.45, _TEXT, 1, cv2.LINE_AA)
    # Scale bar: `length` in the plot's scale, bottom centre.
    bar_px = int(round(length * scale))
    x0 = int(origin[0] - bar_px / 2)
    y0 = height - 25
    cv2.line(image, (x0, y0), (x0 + bar_px, y0), _TEXT, 2)
    for x in (x0, x0 + bar_px):
        cv2.line(image, (x, y0 - 4), (x, y0 + 4), _TEXT, 1)
    cv2.putText(image, f"{_fmt_length(length)} {unit}", (x0, y0 - 8), _FONT, 0.45, _TEXT, 1, cv2.LINE_AA)

    # Time colour bar, right.
    bar_top, bar_bottom = top, height - bottom
    bar_x = width - right + 30
    ramp = np.linspace(0, 255, max(bar_bottom - bar_top, 2)).round().astype(np.uint8).reshape(-1, 1)
    ramp_rgb = cv2.applyColorMap(ramp, TIME_COLOURMAP)[:, 0, ::-1]
    image[bar_top:bar_top + len(ramp_rgb), bar_x:bar_x + 12] = ramp_rgb[:, None, :]
    last = (n - 1) / fps if fps else n - 1
    unit_t = "s" if fps else "frame"
    cv2.putText(image, f"0 {unit_t}", (bar_x - 5, bar_top - 6), _FONT, 0.4, _TEXT, 1, cv2.LINE_AA)
    cv2.putText(image, f"{last:.3g} {unit_t}", (bar_x - 20, bar_bottom + 16), _FONT, 0.4, _TEXT, 1, cv2.LINE_AA)

    # Title and legend.
    if title:
        cv2.putText(image, title, (10, 22), _FONT, 0.55, _TEXT, 1, cv2.LINE_AA)
    legend_y = 42
    mid_colour = tuple(int(c) for c in colours[n // 2])
    cv2.line(image, (10, legend_y - 4), (34, legend_y - 4), mid_colour, 2, cv2.LINE_AA)
    cv2.putText(image, "estimate (colour = time)", (40, legend_y), _FONT, 0.4, _TEXT, 1, cv2.LINE_AA)
    if gt is not None:
        cv2.line(image, (220, legend_y - 4), (244, legend_y - 4), _GT_GREY, 2, cv2.LINE_AA)
        cv2.putText(image, "ground truth", (250, legend_y), _FONT, 0.4, _TEXT, 1, cv2.LINE_AA)
    return image
