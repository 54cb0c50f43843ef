"""Preview strips: one row per stored array, evenly spaced frames, tiles equal to the stored data."""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pytest
from matplotlib.colors import Normalize

from prism.pipeline import plotting
from prism.pipeline.maps.preview import BAR_HEIGHT, GAP, HEADER_HEIGHT, LABEL_WIDTH, preview_frames, write_preview
from prism.pipeline.store import Store, StoreError

H, W, N = 24, 32, 10


def _store(path: Path, with_depth: bool) -> Path:
    store = Store(path, mode="a")
    rng = np.random.default_rng(0)
    writer = store.begin_clip("clip0", {"K": np.eye(3), "source_hash": "0"})
    rgb = writer.frame_array("rgb", (H, W, 3), np.uint8)
    depth = writer.frame_array("depth", (H, W), np.float32) if with_depth else None
    for i in range(N):
        rgb.append(rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        if depth is not None:
            d = rng.uniform(5.0, 80.0, (H, W)).astype(np.float32)
            d[:4] = 0.0  # unknown
            depth.append(d)
    writer.static_array("valid", np.ones((H, W), np.uint8))
    writer.finish()
    for name in ("edge", "lum"):
        fw = store.begin_array("clip0", name, (H, W), np.uint8)
        for _ in range(N):
            fw.append(rng.integers(0, 256, (H, W), dtype=np.uint8))
        store.finish_array("clip0", name, fw, {"extractor": "test"})
    return path


def _block(image: np.ndarray, layout, row: int, column: int) -> np.ndarray:
    y, x = layout.tile_origin(row, column)
    return image[y : y + H, x : x + W]


def test_preview_rows_show_the_stored_arrays_of_evenly_spaced_frames(tmp_path: Path):
    path = _store(tmp_path / "s.zarr", with_depth=True)
    out = tmp_path / "out" / "preview.png"
    layout = write_preview(path, "clip0", out, n_frames=4)
    image = cv2.imread(str(out), cv2.IMREAD_COLOR)
    grid = HEADER_HEIGHT + GAP + 4 * (H + GAP)
    assert image.shape == (grid + BAR_HEIGHT, LABEL_WIDTH + GAP + 4 * (W + GAP), 3)
    assert layout.size == image.shape[:2] and layout.bar_top == grid
    assert layout.rows == ("rgb", "edge", "lum", "depth")
    assert layout.frames == (0, 3, 6, 9)

    clip = Store(path).clip("clip0")
    for c, index in enumerate(layout.frames):
        np.testing.assert_array_equal(_block(image, layout, 0, c), clip.read("rgb", index)[..., ::-1])
        for r, name in ((1, "edge"), (2, "lum")):
            block = _block(image, layout, r, c)
            np.testing.assert_array_equal(block, np.repeat(clip.read(name, index)[..., None], 3, axis=-1))
        depth = clip.read("depth", index)
        block = _block(image, layout, 3, c)
        assert (block[depth == 0] == plotting.UNKNOWN_RGB[::-1]).all()  # unknown depth is grey
    # One scale for the frames shown (1st-99th percentile): a known depth gets the colour
    # matplotlib's depth colour map gives it, the near end bright.
    shown = clip.read("depth", list(layout.frames))
    lo, hi = np.percentile(shown[shown > 0], [1, 99])
    assert layout.depth_limits == pytest.approx((lo, hi))
    cmap = matplotlib.colormaps[plotting.DEPTH_CMAP]
    block, depth = _block(image, layout, 3, 1), shown[1]
    y, x = np.argwhere(depth > 0)[7]
    expected = cmap(Normalize(lo, hi, clip=True)(depth[y, x]), bytes=True)[:3]
    np.testing.assert_array_equal(block[y, x], expected[::-1])
    np.testing.assert_array_equal(block[(depth > 0) & (depth <= lo)][0], cmap(0.0, bytes=True)[2::-1])
    # Under the grid, the colour bar: dark ink (ticks, label) on white, and the map's colours.
    bar = image[layout.bar_top:, LABEL_WIDTH:]
    assert (bar.min(axis=-1) > 240).mean() > 0.3 and (bar.max(axis=-1) < 90).sum() > 30
    # The label margin and header hold text, not frames.
    assert image[:HEADER_HEIGHT, LABEL_WIDTH:].max() > 100 and image[HEADER_HEIGHT:, :LABEL_WIDTH].max() > 100


def test_preview_without_depth_has_three_rows_and_every_frame_of_a_short_clip(tmp_path: Path):
    path = _store(tmp_path / "s.zarr", with_depth=False)
    layout = write_preview(path, "clip0", tmp_path / "p.png", n_frames=20)
    assert layout.rows == ("rgb", "edge", "lum") and layout.frames == tuple(range(N))
    expected = (HEADER_HEIGHT + GAP + 3 * (H + GAP), LABEL_WIDTH + GAP + N * (W + GAP))
    assert cv2.imread(str(tmp_path / "p.png")).shape[:2] == expected


def test_large_frames_are_downscaled_to_the_tile_limit(tmp_path: Path):
    path = _store(tmp_path / "s.zarr", with_depth=False)
    layout = write_preview(path, "clip0", tmp_path / "p.png", n_frames=2, max_tile_side=16)
    assert layout.tile_size == (12, 16)
    assert cv2.imread(str(tmp_path / "p.png")).shape[:2] == layout.size


def test_preview_frames_are_evenly_spaced_and_a_missing_clip_is_named(tmp_path: Path):
    assert preview_frames(100, 5) == [0, 25, 50, 74, 99]
    assert preview_frames(3, 6) == [0, 1, 2]
    path = _store(tmp_path / "s.zarr", with_depth=False)
    with pytest.raises(StoreError, match="nope"):
        write_preview(path, "nope", tmp_path / "p.png")
