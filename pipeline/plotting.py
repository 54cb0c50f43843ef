"""Every picture with axes, ticks or a colour bar: matplotlib figures on the Agg canvas.

Figures are built on `matplotlib.figure.Figure` with a `FigureCanvasAgg` of their own, never
through pyplot, so no global state or display is touched. Each picture has a function that
returns its Figure (so tests can read its axes and texts) and one that writes or rasterises it.

Depth has one convention everywhere (`DEPTH_CMAP`): depth itself (not inverse depth), linear,
through the reversed magma map, so near is bright and far is dark as in the field's usual
pictures, unknown pixels grey; every depth picture carries a colour bar naming its unit and
which end is near. Prediction and ground truth shown together share one `Normalize`.

- `depth_limits`, `colour_depth`, `depth_picture`: depth maps coloured pixel for pixel, with
  a colour bar beside them (per-frame pictures, videos, preview tiles);
- `depth_strip_figure` / `depth_strip`: RGB | prediction | ground truth, one scale, rows >= 288 px;
- `motion_figure` / `plot_motion`: motion against frame interval per dataset (`prism-data stats`);
- `trajectory_figure` / `trajectory_image`: estimated paths against the ground truth, in 3-D, mm.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from prism.core.errors import InputError, ShapeError

__all__ = [
    "BAR_WIDTH", "DEPTH_CMAP", "DPI", "MIN_ROW_PX", "UNKNOWN_RGB", "colour_bar_figure", "colour_bar_image", "colour_depth",
    "depth_label", "depth_limits", "depth_picture", "depth_strip", "depth_strip_figure", "figure", "motion_figure",
    "plot_motion", "png_path", "save_png", "to_rgb", "trajectory_figure", "trajectory_image",
]

#: Depth colour map: reversed magma, perceptually uniform; near = bright, far = dark.
DEPTH_CMAP = "magma_r"
#: Pixels without depth (0, non-finite, outside the valid mask); grey is in no part of the map.
UNKNOWN_RGB = (128, 128, 128)
DPI = 100
#: Depth strips: the shortest row (panel height) in pixels, so structure can be seen.
MIN_ROW_PX = 288
#: Width of the colour bar beside a per-frame depth picture, pixels.
BAR_WIDTH = 84
#: Okabe-Ito colours (colour-blind friendly), for datasets and estimates.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
GT_COLOUR = "#7f7f7f"


# --- figures ---------------------------------------------------------------------------------------


def figure(width_px: int, height_px: int) -> Figure:
    """A white `width_px` x `height_px` Figure on its own Agg canvas (DPI dots per inch)."""
    fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def to_rgb(fig: Figure) -> np.ndarray:
    """The figure rasterised: (H, W, 3) uint8 RGB."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def png_path(path: str | Path) -> Path:
    """`path` as a Path, checked to name a PNG (InputError naming it otherwise), so a caller can
    refuse a wrong name before any work."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(path, "the plot is written as PNG; give a .png file name")
    return path


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write the figure as PNG at `path` (its folder created); InputError naming the file otherwise."""
    path = png_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, format="png", dpi=DPI)
    except OSError as exc:
        raise InputError(path, f"cannot be written ({exc.strerror or exc})") from None
    return path


# --- depth ------------------------------------------------------------------------------------------


def depth_label(unit: str = "mm") -> str:
    """The colour bar's label: the quantity and its unit."""
    return f"depth ({unit})"


def _known(depth: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        known = np.isfinite(depth) & (depth > 0)
    if valid is not None:
        known &= np.asarray(valid) > 0
    return known


def depth_limits(
    *depths: np.ndarray | None, valid: np.ndarray | None = None, percentiles: tuple[float, float] = (2.0, 98.0)
) -> tuple[float, float] | None:
    """One colour scale (low, high) for several depth maps: percentiles of their pooled known pixels.

    Pooling prediction and ground truth keeps both readable: a prediction of small spread is
    not flattened onto the ground truth's full range, nor the other way round.

    Args:
        depths: (..., H, W) depth maps in one unit (0 or non-finite = unknown); None ignored.
        valid: optional (H, W) mask applied to each.
        percentiles: the low and high percentiles of the pooled known depths.
    Returns:
        (low, high) with high > low, or None when no pixel is known.
    """
    pooled = [np.asarray(d, np.float64)[_known(np.asarray(d, np.float64), valid)] for d in depths if d is not None]
    pooled = np.concatenate(pooled) if pooled else np.zeros(0)
    if pooled.size == 0:
        return None
    lo, hi = (float(v) for v in np.percentile(pooled, percentiles))
    if not hi > lo:  # a flat map: a small window around its value
        lo, hi = lo - max(abs(lo) * 0.05, 1e-6), hi + max(abs(hi) * 0.05, 1e-6)
    return lo, hi


def colour_depth(depth: np.ndarray, limits: tuple[float, float] | None, valid: np.ndarray | None = None) -> np.ndarray:
    """(..., H, W) depth -> (..., H, W, 3) uint8 RGB through `DEPTH_CMAP`, exactly as matplotlib
    colours it (`cmap(Normalize(*limits)(d), bytes=True)`); values beyond the limits take the
    ends, unknown pixels (0, non-finite, outside `valid`) `UNKNOWN_RGB`. limits None: all unknown."""
    depth = np.asarray(depth, dtype=np.float64)
    known = _known(depth, valid)
    out = np.empty((*depth.shape, 3), np.uint8)
    out[...] = UNKNOWN_RGB
    if limits is None:
        return out
    cmap = matplotlib.colormaps[DEPTH_CMAP]
    out[known] = cmap(Normalize(*limits, clip=True)(depth[known]), bytes=True)[..., :3]
    return out


def colour_bar_figure(
    limits: tuple[float, float], label: str, width_px: int, height_px: int, vertical: bool = True
) -> Figure:
    """A figure holding only a colour bar of `DEPTH_CMAP` over `limits`, labelled `label`,
    with "near" and "far" at its ends."""
    fig = figure(width_px, height_px)
    size = float(np.clip(min(width_px, height_px) / (9 if vertical else 5), 6.0, 10.0))
    if vertical:
        axes = fig.add_axes((0.08, 0.14, 0.14, 0.72))
    else:  # room for "near" and "far" beside the bar, ticks and label under it
        margin = min(50.0, 0.2 * width_px) / width_px  # "near" at 10 pt is ~30 px wide
        axes = fig.add_axes((margin, 1.0 - 22.0 / height_px, 1.0 - 2 * margin, 12.0 / height_px))
    mappable = ScalarMappable(Normalize(*limits), matplotlib.colormaps[DEPTH_CMAP])
    axes.set_label("<colorbar>")  # the name matplotlib gives the colour bars it places itself
    bar = fig.colorbar(mappable, cax=axes, orientation="vertical" if vertical else "horizontal")
    bar.set_label(label, fontsize=size)
    bar.ax.tick_params(labelsize=size)
    if vertical:  # small depths at the bottom
        axes.text(0.5, -0.03, "near", transform=axes.transAxes, ha="center", va="top", fontsize=size)
        axes.text(0.5, 1.03, "far", transform=axes.transAxes, ha="center", va="bottom", fontsize=size)
    else:
        axes.text(-0.02, 0.5, "near", transform=axes.transAxes, ha="right", va="center", fontsize=size)
        axes.text(1.02, 0.5, "far", transform=axes.transAxes, ha="left", va="center", fontsize=size)
    return fig


@functools.lru_cache(maxsize=32)
def colour_bar_image(
    limits: tuple[float, float], label: str, width_px: int, height_px: int, vertical: bool = True
) -> np.ndarray:
    """`colour_bar_figure` rasterised, (height_px, width_px, 3) uint8 RGB; cached, since a clip's
    frames share one scale. Do not modify the returned array."""
    image = to_rgb(colour_bar_figure(limits, label, width_px, height_px, vertical))
    image.setflags(write=False)
    return image


def depth_picture(
    depth: np.ndarray, limits: tuple[float, float] | None, valid: np.ndarray | None = None, unit: str = "mm",
    bar_width: int = BAR_WIDTH,
) -> np.ndarray:
    """A depth map coloured pixel for pixel (`colour_depth`) with its colour bar on the right.

    Args:
        depth: (H, W) depth in `unit`. limits: the scale (None: the map's own `depth_limits`).
        valid: optional (H, W) mask. unit: named on the colour bar. bar_width: its width, px.
    Returns:
        (H, W + bar_width, 3) uint8 RGB; columns [0, W) are the coloured map itself.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ShapeError("depth", "(H, W)", depth.shape)
    limits = limits if limits is not None else depth_limits(depth, valid=valid)
    coloured = colour_depth(depth, limits, valid)
    if limits is None:
        return np.hstack([coloured, np.full((depth.shape[0], bar_width, 3), 255, np.uint8)])
    bar = colour_bar_image((float(limits[0]), float(limits[1])), depth_label(unit), bar_width, depth.shape[0])
    return np.hstack([coloured, bar])


def depth_strip_figure(
    rgb: np.ndarray,
    pred: np.ndarray,
    gt: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    captions: Sequence[str] = ("RGB", "prediction", "ground truth"),
    unit: str = "mm",
    row_px: int = MIN_ROW_PX,
) -> Figure:
    """RGB | predicted depth | ground-truth depth on ONE scale, with one colour bar.

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        pred: (H, W) predicted depth, already on the ground truth's scale where there is one
            (e.g. median-scaled, as the evaluation protocol does).
        gt: (H, W) ground truth (0 = unknown), or None for RGB | prediction.
        valid: (H, W) scene mask.
        captions: titles of the panels. unit: the depth unit on the colour bar.
        row_px: panel height in pixels (at least MIN_ROW_PX; frames are enlarged, nearest pixel).
    Returns:
        The Figure: RGB, prediction and ground truth share one Normalize, from
        `depth_limits(pred, gt)`. When the prediction spans less than a third of that scale,
        a fourth panel shows it on its own scale (`depth_limits(pred)`) with its own colour
        bar, so the structure of a low-contrast prediction still shows.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ShapeError("rgb", "(H, W, 3)", rgb.shape)
    height, width = rgb.shape[:2]
    for name, array in (("pred", pred), ("gt", gt)):
        if array is not None and np.shape(array) != (height, width):
            raise ShapeError(name, f"({height}, {width})", np.shape(array))
    limits = depth_limits(pred, gt, valid=valid) or (0.0, 1.0)
    own = depth_limits(pred, valid=valid)
    # A prediction of small spread (short training) keeps its structure visible in one more
    # panel on its own scale; the shared scale stays the one to compare with the ground truth.
    zoom = gt is not None and own is not None and (own[1] - own[0]) < (limits[1] - limits[0]) / 3
    cmap = matplotlib.colormaps[DEPTH_CMAP].with_extremes(bad=np.array(UNKNOWN_RGB) / 255.0)
    row_px = max(int(row_px), MIN_ROW_PX)
    panel_w = max(1, int(round(row_px * width / height)))
    top, bottom, side, gap, bar_w = 30, 6, 6, 6, 110
    shared = [rgb.astype(np.uint8), pred] + ([gt] if gt is not None else [])
    n_panels = len(shared) + zoom
    fig_w = side + n_panels * panel_w + (len(shared) - 1) * gap + (1 + zoom) * bar_w
    fig_h = top + row_px + bottom
    fig = figure(fig_w, fig_h)

    def panel(x: float, data: np.ndarray, caption: str, norm: Normalize | None) -> Any:
        axes = fig.add_axes((x / fig_w, bottom / fig_h, panel_w / fig_w, row_px / fig_h))
        axes.set_axis_off()
        axes.set_title(caption, fontsize=10)
        if norm is None:
            return axes.imshow(data, interpolation="nearest", aspect="auto")
        depth = np.asarray(data, dtype=np.float64)
        masked = np.ma.masked_array(depth, mask=~_known(depth, valid))
        return axes.imshow(masked, cmap=cmap, norm=norm, interpolation="nearest", aspect="auto")

    def colour_bar(x: float, image: Any, label: str) -> None:
        cax = fig.add_axes(((x + 12) / fig_w, bottom / fig_h + 0.08, 14 / fig_w, row_px / fig_h - 0.16))
        cax.set_label("<colorbar>")
        fig.colorbar(image, cax=cax).set_label(label, fontsize=9)
        cax.text(0.5, -0.02, "near", transform=cax.transAxes, ha="center", va="top", fontsize=8)
        cax.text(0.5, 1.02, "far", transform=cax.transAxes, ha="center", va="bottom", fontsize=8)

    norm = Normalize(*limits)
    x = side
    for i, (data, caption) in enumerate(zip(shared, captions)):
        image = panel(x, data, caption, None if i == 0 else norm)
        x += panel_w + (gap if i < len(shared) - 1 else 0)
    colour_bar(x, image, f"{depth_label(unit)}; grey = no depth")
    if zoom:
        x += bar_w
        image = panel(x, pred, f"{captions[1]}, own scale", Normalize(*own))
        colour_bar(x + panel_w, image, f"{depth_label(unit)}, prediction only")
    return fig


def depth_strip(rgb: np.ndarray, pred: np.ndarray, gt: np.ndarray | None = None, **options: Any) -> np.ndarray:
    """`depth_strip_figure(rgb, pred, gt, **options)` rasterised: (> MIN_ROW_PX, width, 3) uint8 RGB."""
    return to_rgb(depth_strip_figure(rgb, pred, gt, **options))


# --- motion against interval -------------------------------------------------------------------------


def motion_figure(
    summary: Mapping[str, Mapping[int, Mapping[str, Any]]], target: float | None = None, size: tuple[int, int] = (900, 540)
) -> Figure:
    """Motion against frame interval per dataset (from `dataset_motion`).

    One line per dataset through the median over its clips, whiskers from the 25th to the 75th
    percentile over clips; filled markers where the flow was reliable, hollow where it was not
    (a lower bound); intervals whose tracked pixels left the view ("lost", no median) as hollow
    triangles at the top edge, joined by a dotted line. x: interval (log scale), y: pixels of
    the stored image. `target`: a dashed line. Raises InputError when nothing was measured.
    """
    points = [(int(k), s) for per_k in summary.values() for k, s in per_k.items()]
    if not points:
        raise InputError("stats", "nothing to plot: no clip has motion statistics")
    fig = figure(*size)
    axes = fig.add_axes((0.09, 0.12, 0.62, 0.78))
    values = [float(s[key]) for _, s in points for key in ("median", "p75") if s.get(key) is not None]
    values += [float(target)] if target is not None else []
    y_top = 1.15 * max([v for v in values if math.isfinite(v)] or [1.0])
    lost_y = 0.95 * y_top
    for i, (dataset, per_k) in enumerate(sorted(summary.items())):
        colour = PALETTE[i % len(PALETTE)]
        series = sorted((int(k), s) for k, s in per_k.items())
        ys = [lost_y if s.get("median") is None else float(s["median"]) for _, s in series]
        ks = [k for k, _ in series]
        lost = [s.get("median") is None for _, s in series]
        known = [(k, y) for k, y, gone in zip(ks, ys, lost) if not gone]
        label = dataset  # on the first artist drawn for this dataset
        if known:
            axes.plot(*zip(*known), "-", color=colour, linewidth=2, label=label)
            label = None
        for j in range(len(ks) - 1):  # into and along the lost intervals
            if lost[j] or lost[j + 1]:
                axes.plot(ks[j:j + 2], ys[j:j + 2], ":", color=colour, linewidth=1.5, label=label)
                label = None
        for (k, s), y, gone in zip(series, ys, lost):
            if not gone and s.get("p25") is not None and s.get("p75") is not None:
                axes.plot([k, k], [float(s["p25"]), min(float(s["p75"]), y_top)], "-", color=colour, linewidth=1)
            hollow = gone or not s.get("reliable", True)
            axes.plot([k], [y], "^" if gone else "o", markersize=9 if gone else 7, color=colour, label=label,
                      markerfacecolor="none" if hollow else colour, markeredgewidth=1.8, gid="lost" if gone else None)
            label = None
    if target is not None:
        axes.axhline(float(target), linestyle="--", color="#c0392b", linewidth=1.2, label=f"target {target:g} px")
    ks = sorted({k for k, _ in points})
    axes.set_xscale("log")
    axes.set_xticks(ks, [str(k) for k in ks])
    axes.minorticks_off()
    axes.set_xlim(ks[0] / 1.15, ks[-1] * 1.15)
    axes.set_ylim(0.0, y_top)
    axes.grid(True, color="#dddddd")
    axes.set_xlabel("frame interval k (log scale)")
    axes.set_ylabel("median motion (px of the stored image)")
    axes.set_title("Inter-frame motion per dataset: median over clips, whiskers 25th-75th percentile")
    handles, labels = axes.get_legend_handles_labels()
    kinds = [Line2D([], [], marker="o", color="#444444", linestyle="none", label="flow reliable"),
             Line2D([], [], marker="o", color="#444444", markerfacecolor="none", linestyle="none",
                    label="hollow: flow unreliable\n(a lower bound)"),
             Line2D([], [], marker="^", color="#444444", markerfacecolor="none", linestyle="none",
                    label="hollow ▲ at the top: lost\n(pixels left the view;\nmotion above the scale)")]
    axes.legend(handles + kinds, labels + [h.get_label() for h in kinds], loc="upper left",
                bbox_to_anchor=(1.02, 1.0), fontsize=9, frameon=False)
    return fig


def plot_motion(
    summary: Mapping[str, Mapping[int, Mapping[str, Any]]], path: str | Path, target: float | None = None,
    size: tuple[int, int] = (900, 540),
) -> Path:
    """`motion_figure` written to the PNG `path` (its folder created); returns the path.
    InputError when the name is not .png, nothing was measured or writing fails."""
    path = png_path(path)
    if not any(per_k for per_k in summary.values()):
        raise InputError(path, "nothing to plot: no clip has motion statistics")
    return save_png(motion_figure(summary, target, size), path)


# --- trajectories ------------------------------------------------------------------------------------


def _positions(name: str, array: np.ndarray) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or len(array) < 1:
        raise ShapeError(name, "(N, 3) with N >= 1", array.shape)
    return array


def trajectory_figure(
    series: np.ndarray | Sequence[tuple[str, np.ndarray]],
    gt: np.ndarray | None = None,
    *,
    title: str = "",
    unit: str = "mm",
    fps: float | None = None,
    size: tuple[int, int] = (720, 540),
    elevation_deg: float = 30.0,
    azimuth_deg: float = 20.0,
) -> Figure:
    """Camera paths in 3-D, one scale on the three axes (labelled in `unit`), with a legend.

    Args:
        series: the estimates, as [(label, (N_i, 3) positions), ...] (e.g. untrained, stage 2,
            stage 3), or one (N, 3) array labelled "estimate"; each already aligned as wanted.
        gt: (M, 3) ground-truth positions, or None; drawn wide and grey under the estimates.
        title: the figure's title. unit: the positions' length unit.
        fps: frames per second, to state the paths' duration (None: in frames).
        size: (width, height) in pixels.
        elevation_deg, azimuth_deg: the view's tilt, and its turn away from looking square at
            the ground truth's (else the first estimate's) start-to-end direction; the world
            axis along which the paths spread least is drawn upright.
    Returns:
        The Figure: a 3-D axes with a line per series (gid "series"), start (o) and end (s) markers.
    """
    if isinstance(series, np.ndarray):
        series = [("estimate", series)]
    series = [(str(label), _positions(f"series {label!r}", p)) for label, p in series]
    gt = None if gt is None else _positions("gt", gt)
    fig = figure(*size)
    axes = fig.add_axes((0.0, 0.0, 1.0, 0.92), projection="3d")
    if gt is not None:
        # Wider than the estimates, so a path that matches the ground truth still shows it.
        axes.plot(*gt.T, color=GT_COLOUR, linewidth=5, alpha=0.6, label="ground truth", gid="gt")
        axes.plot(*gt[:1].T, "o", color=GT_COLOUR, markersize=6)
    for i, (label, points) in enumerate(series):
        colour = PALETTE[i % len(PALETTE)]
        axes.plot(*points.T, color=colour, linewidth=1.8, label=label, gid="series")
        axes.plot(*points[:1].T, "o", color=colour, markersize=6)
        axes.plot(*points[-1:].T, "s", color=colour, markerfacecolor="none", markersize=7)
    everything = np.concatenate([p for _, p in series] + ([gt] if gt is not None else []))
    lo, hi = everything.min(0), everything.max(0)
    span = float(np.max(hi - lo)) or 1.0
    spans = np.maximum(hi - lo, 0.25 * span)  # a flat path keeps a readable third axis
    centre = 0.5 * (lo + hi)
    for setter, c, s in zip((axes.set_xlim, axes.set_ylim, axes.set_zlim), centre, spans):
        setter(c - 0.55 * s, c + 0.55 * s)
    # The axis of least spread stands upright, so the path spreads across the picture; the
    # view looks square at the path's start-to-end direction, then turns by azimuth_deg.
    vertical = int(np.argmin(hi - lo))
    a, b = (vertical + 1) % 3, (vertical + 2) % 3  # matplotlib's horizontal axes for that vertical
    axes.set_box_aspect((spans[a], spans[b], spans[vertical]), zoom=0.9)  # in the view's axis order
    reference = gt if gt is not None else series[0][1]
    direction = reference[-1] - reference[0]
    heading = math.degrees(math.atan2(direction[b], direction[a])) if np.hypot(direction[a], direction[b]) > 0 else 0.0
    axes.view_init(elev=elevation_deg, azim=heading - 90.0 + azimuth_deg, vertical_axis="xyz"[vertical])
    for axis in (axes.xaxis, axes.yaxis, axes.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    for name, set_label in zip("xyz", (axes.set_xlabel, axes.set_ylabel, axes.set_zlabel)):
        set_label(f"{name} ({unit})")
    axes.tick_params(labelsize=8)
    n = max(len(p) for _, p in series)
    duration = f"{(n - 1) / fps:.3g} s" if fps else f"{n - 1} frames"
    axes.legend(loc="upper left", bbox_to_anchor=(0.01, 1.0), fontsize=9, title=f"o start, □ end ({duration})",
                title_fontsize=8, framealpha=0.8)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def trajectory_image(series: Any, gt: np.ndarray | None = None, **options: Any) -> np.ndarray:
    """`trajectory_figure(series, gt, **options)` rasterised: (height, width, 3) uint8 RGB."""
    return to_rgb(trajectory_figure(series, gt, **options))
