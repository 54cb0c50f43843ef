"""The pictures of a `prism-eval run` folder: predictions after the protocol's scaling, in mm,
coloured as prism.pipeline.plotting says, one scale per clip, strips on one shared scale."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from prism.pipeline import plotting
from prism.train.eval_report import RunWriter
from prism.train.evaluate import ClipSpec, FrameBatch

H, W = 40, 48


def batch(frames: list[int]) -> FrameBatch:
    rgb = np.full((len(frames), H, W, 3), 120, np.uint8)
    return FrameBatch("clip", np.asarray(frames), rgb, {}, np.ones((H, W), np.uint8), np.eye(3))


def test_depth_pictures_show_the_median_scaled_prediction_on_the_clips_first_batch_scale(tmp_path: Path):
    writer = RunWriter(tmp_path, [ClipSpec("clip", tuple(range(4)))], strips=2)
    ramp = np.linspace(0.2, 0.6, H * W).reshape(H, W)  # network units
    depth = np.stack([ramp, ramp * 2.0])
    gt = np.stack([ramp * 100.0, ramp * 100.0])  # mm: median scales 100 and 50
    writer.on_batch(batch([0, 1]), depth, gt, [SimpleNamespace(scale=100.0), SimpleNamespace(scale=50.0)])
    limits = plotting.depth_limits(depth * np.array([100.0, 50.0])[:, None, None])
    for frame in (0, 1):
        picture = cv2.imread(str(tmp_path / "depth" / "clip" / f"{frame:04d}.png"))[..., ::-1]
        assert picture.shape == (H, W + plotting.BAR_WIDTH, 3)
        np.testing.assert_array_equal(picture[:, :W], plotting.colour_depth(ramp * 100.0, limits))
    # A later batch keeps the clip's scale, and its colour bar is the one in mm for that scale.
    writer.on_batch(batch([2]), depth[:1] * 3.0, gt[:1], [SimpleNamespace(scale=100.0 / 3.0)])
    later = cv2.imread(str(tmp_path / "depth" / "clip" / "0002.png"))[..., ::-1]
    np.testing.assert_array_equal(later[:, :W], plotting.colour_depth(ramp * 100.0, limits))
    bar = plotting.colour_bar_image(limits, plotting.depth_label("mm"), plotting.BAR_WIDTH, H)
    np.testing.assert_array_equal(later[:, W:], bar)
    # The strips (frames 0 and 3 of 4; 0 written here): taller than MIN_ROW_PX.
    strip = cv2.imread(str(tmp_path / "depth" / "clip" / "strip_0000.png"))
    assert strip.shape[0] > plotting.MIN_ROW_PX


def test_without_ground_truth_the_pictures_are_in_model_units(tmp_path: Path):
    writer = RunWriter(tmp_path, [ClipSpec("clip", (0,))], strips=1)
    depth = np.linspace(0.2, 0.6, H * W).reshape(1, H, W)
    writer.on_batch(batch([0]), depth, None, [])
    picture = cv2.imread(str(tmp_path / "depth" / "clip" / "0000.png"))[..., ::-1]
    limits = plotting.depth_limits(depth)
    np.testing.assert_array_equal(picture[:, :W], plotting.colour_depth(depth[0], limits))
    bar = plotting.colour_bar_image(limits, plotting.depth_label("model units"), plotting.BAR_WIDTH, H)
    np.testing.assert_array_equal(picture[:, W:], bar)
    assert (tmp_path / "depth" / "clip" / "strip_0000.png").is_file()
