"""prism.train.plots: magma inverse depth, strips and trajectory pictures (OpenCV only)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from prism.core.errors import ShapeError
from prism.train import plots


def magma(value: int) -> np.ndarray:
    """OpenCV's magma colour of grey level `value`, as RGB."""
    return cv2.applyColorMap(np.array([[value]], np.uint8), cv2.COLORMAP_MAGMA)[0, 0, ::-1]


def test_inverse_depth_limits_are_the_minimum_and_95th_percentile():
    depth = np.linspace(10.0, 100.0, 400).reshape(20, 20)
    lo, hi = plots.inverse_depth_limits(depth)
    assert lo == pytest.approx(0.01) and hi == pytest.approx(np.percentile(1 / depth, 95))
    assert plots.inverse_depth_limits(np.zeros((4, 4))) is None


def test_near_is_bright_far_is_dark_and_unknown_is_black():
    depth = np.array([[10.0, 20.0], [0.0, 100.0]])
    valid = np.array([[1, 1], [1, 0]])
    image = plots.colour_inverse_depth(depth, valid, limits=(1 / 100, 1 / 10))
    np.testing.assert_array_equal(image[0, 0], magma(255))
    np.testing.assert_array_equal(image[0, 1], magma(round((1 / 20 - 1 / 100) / (1 / 10 - 1 / 100) * 255)))
    np.testing.assert_array_equal(image[1, 0], [0, 0, 0])  # depth 0: unknown
    np.testing.assert_array_equal(image[1, 1], [0, 0, 0])  # outside the valid mask


def test_depth_strip_puts_prediction_on_the_ground_truths_scale():
    rgb = np.full((32, 32, 3), 90, np.uint8)
    gt = np.linspace(10, 60, 32 * 32).reshape(32, 32)
    strip = plots.depth_strip(rgb, gt.copy(), gt)
    caption = strip.shape[0] - 32
    assert strip.shape == (32 + caption, 96, 3) and caption > 0
    np.testing.assert_array_equal(strip[caption:, 32:64], strip[caption:, 64:96])  # same scale, same colours
    np.testing.assert_array_equal(strip[caption:, :32], rgb)
    assert plots.depth_strip(rgb, gt).shape[1] == 64
    with pytest.raises(ShapeError):
        plots.depth_strip(rgb, gt[:10])


def test_trajectory_image_draws_ground_truth_in_grey_and_the_estimate_by_time():
    t = np.linspace(0, 1, 30)
    gt = np.c_[40 * t, 10 * np.sin(3 * t), 5 * t]
    est = gt + np.c_[0 * t, 0 * t, 8 * t]
    image = plots.trajectory_image(est, gt, title="clip", fps=25.0, size=(480, 360))
    assert image.shape == (360, 480, 3) and image.dtype == np.uint8
    grey = np.all(image == (150, 150, 150), axis=-1)
    assert grey.sum() > 50
    # Inside the plot area (not the colour bar), the start and end colours both appear.
    plot_area = image[50:360 - 70, 70:480 - 90]
    for value in (0, 255):
        colour = cv2.applyColorMap(np.array([[value]], np.uint8), plots.TIME_COLOURMAP)[0, 0, ::-1]
        assert np.all(plot_area == colour, axis=-1).sum() > 10, value


def test_trajectory_image_of_a_single_pose_without_ground_truth_still_draws():
    image = plots.trajectory_image(np.zeros((1, 3)))
    assert image.shape == (540, 720, 3)
