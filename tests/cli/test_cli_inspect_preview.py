"""prism-data inspect STORE --preview CLIP: a picture of the clip's frames, maps and depth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from prism.pipeline import plotting
from prism.cli.data import app
from prism.pipeline.maps.preview import BAR_HEIGHT, BAR_LABEL, GAP, HEADER_HEIGHT, LABEL_WIDTH
from prism.pipeline.store import Store
from tests.train.fixtures import make_store


def test_preview_writes_a_strip_with_a_row_per_array(tmp_path: Path):
    make_store(tmp_path / "s.zarr", n_clips=1, n_frames=5, size=64)
    out = tmp_path / "preview.png"
    result = CliRunner().invoke(app, ["inspect", str(tmp_path / "s.zarr"), "--preview", "clip0", "--out", str(out),
                                      "--frames", "3"])
    assert result.exit_code == 0, result.output
    picture = cv2.imread(str(out))
    # rows rgb, edge, lum, depth of 64-pixel tiles; columns 3 frames; the depth colour bar below
    layout_height = HEADER_HEIGHT + GAP + 4 * (64 + GAP)
    assert picture.shape == (layout_height + BAR_HEIGHT, LABEL_WIDTH + GAP + 3 * (64 + GAP), 3)
    # The bar under the grid is the colour bar of the frames' depth scale, labelled in mm.
    depth = Store(tmp_path / "s.zarr").clip("clip0").read("depth", [0, 2, 4])
    limits = plotting.depth_limits(depth, percentiles=(1.0, 99.0))
    width = picture.shape[1] - LABEL_WIDTH
    bar = plotting.colour_bar_image(limits, BAR_LABEL, width, BAR_HEIGHT, vertical=False)
    np.testing.assert_array_equal(picture[layout_height:, LABEL_WIDTH:], bar[..., ::-1])
    figure = plotting.colour_bar_figure(limits, BAR_LABEL, width, BAR_HEIGHT, vertical=False)
    (axes,) = figure.axes
    assert "mm" in axes.get_xlabel() and axes.get_xlim() == pytest.approx(limits)


def test_preview_of_a_missing_clip_or_on_a_manifest_is_one_clear_error(tmp_path: Path):
    make_store(tmp_path / "s.zarr", n_clips=1, n_frames=3, size=64)
    result = CliRunner().invoke(app, ["inspect", str(tmp_path / "s.zarr"), "--preview", "nope",
                                      "--out", str(tmp_path / "p.png")])
    assert result.exit_code == 2 and "clip 'nope' is not in the store" in result.output
    (tmp_path / "m.json").write_text("{}")
    result = CliRunner().invoke(app, ["inspect", str(tmp_path / "m.json"), "--preview", "clip0"])
    assert result.exit_code == 2 and "--preview needs a store folder" in result.output
    assert not (tmp_path / "p.png").exists()
