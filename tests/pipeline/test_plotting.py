"""prism.pipeline.plotting: one depth convention with colour bars in mm, strips on one scale,
motion plots that draw lost intervals, trajectory plots of several estimates."""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pytest
from matplotlib.colors import Normalize

from prism.pipeline import plotting
from prism.core.errors import InputError, ShapeError


def cmap_rgb(value: float, limits: tuple[float, float]) -> np.ndarray:
    """The colour matplotlib's DEPTH_CMAP gives `value` on `limits`, as uint8 RGB."""
    return np.asarray(matplotlib.colormaps["magma_r"](Normalize(*limits, clip=True)(value), bytes=True)[:3])


def colour_bars(fig) -> list:
    return [a for a in fig.axes if a.get_label() == "<colorbar>"]


def figure_texts(fig) -> str:
    return " ".join(t.get_text() for a in fig.axes for t in a.texts)


# --- depth ------------------------------------------------------------------------------------------


def test_depth_limits_pool_the_percentiles_of_all_maps_and_ignore_unknown_pixels():
    a = np.linspace(10.0, 20.0, 100).reshape(10, 10)
    b = np.linspace(30.0, 90.0, 100).reshape(10, 10)
    b[0] = 0.0  # unknown
    lo, hi = plotting.depth_limits(a, b)
    pooled = np.concatenate([a.ravel(), b[1:].ravel()])
    assert (lo, hi) == pytest.approx(tuple(np.percentile(pooled, [2, 98])))
    assert plotting.depth_limits(np.zeros((4, 4))) is None
    flat_lo, flat_hi = plotting.depth_limits(np.full((3, 3), 50.0))
    assert flat_lo < 50.0 < flat_hi


def test_a_known_depth_gets_the_colour_maps_colour_near_is_bright_and_unknown_is_grey():
    depth = np.array([[10.0, 55.0], [0.0, 100.0]])
    valid = np.array([[1, 1], [1, 0]])
    image = plotting.colour_depth(depth, (10.0, 100.0), valid)
    np.testing.assert_array_equal(image[0, 1], cmap_rgb(55.0, (10.0, 100.0)))
    np.testing.assert_array_equal(image[1, 0], plotting.UNKNOWN_RGB)  # depth 0
    np.testing.assert_array_equal(image[1, 1], plotting.UNKNOWN_RGB)  # outside the valid mask
    near, far = image[0, 0].astype(int), cmap_rgb(100.0, (10.0, 100.0)).astype(int)
    assert near.sum() > 500 and far.sum() < 60  # reversed magma: near bright, far dark


def test_colour_bar_is_labelled_in_mm_and_names_near_and_far():
    fig = plotting.colour_bar_figure((12.0, 80.0), plotting.depth_label("mm"), 84, 200)
    (bar,) = colour_bars(fig)
    assert "mm" in bar.get_ylabel()
    assert bar.get_ylim() == pytest.approx((12.0, 80.0))
    assert "near" in figure_texts(fig) and "far" in figure_texts(fig)


def test_depth_picture_keeps_the_frames_pixels_and_adds_its_colour_bar():
    depth = np.linspace(10.0, 60.0, 96 * 128).reshape(96, 128)
    picture = plotting.depth_picture(depth, (10.0, 60.0), bar_width=84)
    assert picture.shape == (96, 128 + 84, 3)
    np.testing.assert_array_equal(picture[:, :128], plotting.colour_depth(depth, (10.0, 60.0)))
    bar = picture[:, 128:]
    assert (bar < 100).all(axis=-1).sum() > 20  # tick labels and the dark end of the bar are drawn
    with pytest.raises(ShapeError):
        plotting.depth_picture(depth[None], None)


# --- depth strips ----------------------------------------------------------------------------------


def strip_inputs(height: int = 48, width: int = 64):
    rgb = np.full((height, width, 3), 90, np.uint8)
    gt = np.full((height, width), 40.0)
    gt[:, : width // 2] = 15.0  # two flat halves: colours that can be read back exactly
    pred = gt * 1.1
    return rgb, pred, gt


def test_strip_puts_prediction_and_ground_truth_on_one_norm_with_a_colour_bar_in_mm():
    rgb, pred, gt = strip_inputs()
    fig = plotting.depth_strip_figure(rgb, pred, gt)
    images = [a.images[0] for a in fig.axes if a.images]
    assert len(images) == 3
    norms = [im.norm for im in images[1:]]
    assert norms[0].vmin == norms[1].vmin and norms[0].vmax == norms[1].vmax
    assert (norms[0].vmin, norms[0].vmax) == pytest.approx(plotting.depth_limits(pred, gt))
    (bar,) = colour_bars(fig)
    assert "mm" in bar.get_ylabel()
    assert [a.get_title() for a in fig.axes if a.images] == ["RGB", "prediction", "ground truth"]


def test_strip_rows_are_at_least_288_px_and_a_known_depth_shows_the_colour_maps_colour():
    rgb, pred, gt = strip_inputs()
    strip = plotting.depth_strip(rgb, pred, gt)
    assert strip.shape[0] >= plotting.MIN_ROW_PX + 20
    fig = plotting.depth_strip_figure(rgb, pred, gt)
    limits = plotting.depth_limits(pred, gt)
    gt_axes = [a for a in fig.axes if a.images][2]
    x0, y0, x1, y1 = gt_axes.get_window_extent().extents
    assert y1 - y0 >= plotting.MIN_ROW_PX - 1
    row = int(strip.shape[0] - (y0 + y1) / 2)  # display y runs upwards
    for depth, x in ((15.0, x0 + 0.25 * (x1 - x0)), (40.0, x0 + 0.75 * (x1 - x0))):
        np.testing.assert_allclose(strip[row, int(x)], cmap_rgb(depth, limits), atol=2)


def test_strip_of_a_low_contrast_prediction_adds_it_on_its_own_scale_so_its_structure_shows():
    rgb, _, gt = strip_inputs()
    gt = np.linspace(5.0, 95.0, gt.size).reshape(gt.shape)
    pred = 50.0 + 0.05 * (gt - 50.0)  # spread 4.5 mm against 90 for the ground truth
    lo, hi = plotting.depth_limits(pred, gt)
    assert lo > 5.0 and hi < 95.0  # percentiles of both, not the ground truth's full range
    fig = plotting.depth_strip_figure(rgb, pred, gt)
    shown = [a for a in fig.axes if a.images]
    assert [a.get_title() for a in shown] == ["RGB", "prediction", "ground truth", "prediction, own scale"]
    shared, own = shown[1].images[0].norm, shown[3].images[0].norm
    assert (shared.vmin, shared.vmax) == (shown[2].images[0].norm.vmin, shown[2].images[0].norm.vmax)
    assert (own.vmin, own.vmax) == pytest.approx(plotting.depth_limits(pred))
    assert len(colour_bars(fig)) == 2 and all("mm" in bar.get_ylabel() for bar in colour_bars(fig))
    strip = plotting.to_rgb(fig)

    def colours(axes) -> int:  # distinct colours down the middle column of a panel
        x0, y0, x1, y1 = axes.get_window_extent().extents
        column = strip[int(strip.shape[0] - y1) + 2:int(strip.shape[0] - y0) - 2, int((x0 + x1) / 2)]
        return len(np.unique(column, axis=0))

    assert colours(shown[3]) >= 40 and colours(shown[3]) > 3 * colours(shown[1])  # 48 rows of structure
    # Without ground truth, or when the prediction spans the scale, no extra panel.
    assert len([a for a in plotting.depth_strip_figure(rgb, pred).axes if a.images]) == 2
    assert len([a for a in plotting.depth_strip_figure(rgb, gt * 1.1, gt).axes if a.images]) == 3
    with pytest.raises(ShapeError):
        plotting.depth_strip_figure(rgb, gt[:10], gt)


# --- motion ------------------------------------------------------------------------------------------


SUMMARY = {
    "c3vd": {1: {"median": 1.0, "p25": 0.8, "p75": 1.3, "reliable": True},
             5: {"median": 5.0, "p25": 4.0, "p75": 6.0, "reliable": False}},
    "hyperkvasir": {1: {"median": 3.0, "p25": 2.0, "p75": 4.0, "reliable": True},
                    2: {"median": 6.0, "p25": 5.0, "p75": 7.0, "reliable": True},
                    5: {"median": None, "p25": None, "p75": None, "reliable": False},
                    10: {"median": None, "reliable": False}},
}


def test_motion_plot_draws_lost_intervals_hollow_at_the_top_and_has_a_title():
    fig = plotting.motion_figure(SUMMARY, target=5.0)
    (axes,) = [a for a in fig.axes if a.lines]
    lost = [line for line in axes.lines if line.get_gid() == "lost"]
    assert sorted(float(line.get_xdata()[0]) for line in lost) == [5.0, 10.0]
    assert all(line.get_markerfacecolor() == "none" for line in lost)
    top = axes.get_ylim()[1]
    assert all(line.get_ydata()[0] > 0.9 * top for line in lost)
    unreliable = [line for line in axes.lines if line.get_xdata()[0] == 5 and line.get_marker() == "o"]
    assert [line.get_markerfacecolor() for line in unreliable] == ["none"]
    assert axes.get_title() and axes.get_xscale() == "log"
    labels = [t.get_text() for t in axes.get_legend().get_texts()]
    assert labels[:2] == ["c3vd", "hyperkvasir"] and any("lost" in t for t in labels)


def test_motion_plot_png_shows_the_lost_markers_colour_and_refuses_other_names(tmp_path: Path):
    path = plotting.plot_motion(SUMMARY, tmp_path / "plots" / "motion.png", target=5.0)
    image = cv2.imread(str(path))[..., ::-1]
    assert image.shape == (540, 900, 3)
    fig = plotting.motion_figure(SUMMARY, target=5.0)
    fig.canvas.draw()
    (axes,) = [a for a in fig.axes if a.lines]
    (marker,) = [line for line in axes.lines if line.get_gid() == "lost" and line.get_xdata()[0] == 10]
    x, y = axes.transData.transform((10.0, marker.get_ydata()[0]))
    row, column = int(round(540 - y)), int(round(x))
    patch = image[row - 8:row + 9, column - 8:column + 9]
    orange = np.array([int(plotting.PALETTE[1][i:i + 2], 16) for i in (1, 3, 5)])
    assert (np.abs(patch.astype(int) - orange).max(axis=-1) < 40).sum() > 5  # the ring is drawn
    assert (patch.astype(int).min(axis=-1) > 230).any()  # and hollow: white inside
    with pytest.raises(InputError, match="PNG"):
        plotting.plot_motion(SUMMARY, tmp_path / "motion.jpg")
    with pytest.raises(InputError, match="nothing to plot"):
        plotting.plot_motion({}, tmp_path / "empty.png")


# --- trajectories ----------------------------------------------------------------------------------


def test_trajectory_plot_draws_each_estimate_and_the_ground_truth_with_a_legend_in_mm():
    t = np.linspace(0, 1, 30)
    gt = np.c_[40 * t, 10 * np.sin(3 * t), 5 * t]
    series = [("untrained", 0.5 * gt), ("stage 2", gt + 1.0), ("stage 3", gt[:20])]
    fig = plotting.trajectory_figure(series, gt, title="clip", fps=25.0)
    (axes,) = fig.axes
    drawn = [line for line in axes.lines if line.get_gid() == "series"]
    assert [line.get_label() for line in drawn] == ["untrained", "stage 2", "stage 3"]
    np.testing.assert_allclose(np.asarray(drawn[1].get_data_3d()).T, gt + 1.0)
    assert len({line.get_color() for line in drawn}) == 3
    assert [line.get_label() for line in axes.lines if line.get_gid() == "gt"] == ["ground truth"]
    assert all("(mm)" in label for label in (axes.get_xlabel(), axes.get_ylabel(), axes.get_zlabel()))
    legend = [t.get_text() for t in axes.get_legend().get_texts()]
    assert legend == ["ground truth", "untrained", "stage 2", "stage 3"]
    assert "1.16 s" in axes.get_legend().get_title().get_text()  # 29 frames at 25 fps
    image = plotting.trajectory_image(series, gt, size=(480, 360))
    assert image.shape == (360, 480, 3) and image.dtype == np.uint8


def test_trajectory_of_one_array_or_a_single_pose_still_draws_and_bad_shapes_are_named():
    fig = plotting.trajectory_figure(np.zeros((1, 3)))
    assert [line.get_label() for line in fig.axes[0].lines if line.get_gid() == "series"] == ["estimate"]
    assert plotting.trajectory_image(np.zeros((1, 3))).shape == (540, 720, 3)
    with pytest.raises(ShapeError, match="gt"):
        plotting.trajectory_figure(np.zeros((4, 3)), np.zeros((4, 2)))
