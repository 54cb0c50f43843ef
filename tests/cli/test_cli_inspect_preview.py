"""prism-data inspect STORE --preview CLIP: a picture of the clip's frames, maps and depth."""

from __future__ import annotations

from pathlib import Path

import cv2
from typer.testing import CliRunner

from prism.cli.data import app
from tests.train.fixtures import make_store


def test_preview_writes_a_strip_with_a_row_per_array(tmp_path: Path):
    make_store(tmp_path / "s.zarr", n_clips=1, n_frames=5, size=64)
    out = tmp_path / "preview.png"
    result = CliRunner().invoke(app, ["inspect", str(tmp_path / "s.zarr"), "--preview", "clip0", "--out", str(out),
                                      "--frames", "3"])
    assert result.exit_code == 0, result.output
    picture = cv2.imread(str(out))
    # rows rgb, edge, lum, depth of 64-pixel tiles; columns 3 frames
    assert picture.shape[0] >= 4 * 64 and picture.shape[1] >= 3 * 64


def test_preview_of_a_missing_clip_or_on_a_manifest_is_one_clear_error(tmp_path: Path):
    make_store(tmp_path / "s.zarr", n_clips=1, n_frames=3, size=64)
    result = CliRunner().invoke(app, ["inspect", str(tmp_path / "s.zarr"), "--preview", "nope",
                                      "--out", str(tmp_path / "p.png")])
    assert result.exit_code == 2 and "clip 'nope' is not in the store" in result.output
    (tmp_path / "m.json").write_text("{}")
    result = CliRunner().invoke(app, ["inspect", str(tmp_path / "m.json"), "--preview", "clip0"])
    assert result.exit_code == 2 and "--preview needs a store folder" in result.output
    assert not (tmp_path / "p.png").exists()
