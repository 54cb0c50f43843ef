"""A preview strip of one clip: what the store holds for a few frames, side by side (OpenCV only).

Layout (BGR PNG)::

    +-------+---------+---------+-----+
    |       | #0      | #12     | ... |     header: stored frame numbers
    +-------+---------+---------+-----+
    | rgb   | frame   | frame   |     |     one row per array present:
    | edge  | map     | map     |     |     rgb, edge_label, edge, lum, depth
    | lum   | ...     |         |     |
    | depth | depth   |         |     |
    +-------+---------+---------+-----+
    |       [ colour bar of depth, mm ] |     where there is a depth row
    +-----------------------------------+

Each tile is the stored frame itself (downscaled with INTER_AREA only when a side exceeds
`max_tile_side`), so the preview shows exactly the arrays training reads. Maps (uint8,
value / 255) are shown as grey levels, labels (0/1) as white lines, depth (mm, 0 = unknown)
in prism.pipeline.plotting's convention (depth, reversed magma: bright = near, unknown grey),
scaled linearly from the 1st to the 99th percentile of the known depths of the frames shown,
with a colour bar in mm under the grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from prism.pipeline import plotting
from prism.core.errors import InputError
from prism.core.image_io import rgb_to_bgr, write_image
from prism.pipeline.store import Store

#: Rows in display order; rgb is always there, the others where the clip has them.
ROW_ORDER = ("rgb", "edge_label", "edge", "lum", "depth")
LABEL_WIDTH = 72
HEADER_HEIGHT = 18
GAP = 2
BACKGROUND = (32, 32, 32)
TEXT = (235, 235, 235)
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.4
#: Height of the depth colour bar under the grid, pixels.
BAR_HEIGHT = 64
BAR_LABEL = "depth (mm); grey = no depth"


@dataclass(frozen=True)
class PreviewLayout:
    """Where everything went: tile (row r, column c) has its top-left corner at `tile_origin(r, c)`.

    Attributes:
        path: the PNG written.
        frames: the stored frame indices shown, one per column.
        rows: the array names shown, one per row.
        tile_size: (height, width) of each tile, pixels.
        size: (height, width) of the whole image.
        depth_limits: the depth (mm) at the colour map's two ends, None without a depth row.
        bar_top: first pixel row of the depth colour bar (BAR_HEIGHT tall), None without one.
    """

    path: Path
    frames: tuple[int, ...]
    rows: tuple[str, ...]
    tile_size: tuple[int, int]
    size: tuple[int, int]
    depth_limits: tuple[float, float] | None = None
    bar_top: int | None = None

    def tile_origin(self, row: int, column: int) -> tuple[int, int]:
        """(y, x) of the tile's top-left pixel."""
        th, tw = self.tile_size
        return HEADER_HEIGHT + GAP + row * (th + GAP), LABEL_WIDTH + GAP + column * (tw + GAP)


def preview_frames(n_stored: int, n_frames: int) -> list[int]:
    """`n_frames` stored-frame indices evenly spaced from the first to the last (all if fewer)."""
    if n_frames < 1:
        raise InputError("n_frames", f"{n_frames}; expected at least 1")
    if n_stored <= n_frames:
        return list(range(n_stored))
    return sorted({int(round(i)) for i in np.linspace(0, n_stored - 1, n_frames)})


def depth_limits(depth: np.ndarray) -> tuple[float, float] | None:
    """(N, H, W) depth in mm, 0 = unknown -> the scale of all frames: the 1st and 99th
    percentile of their known depths (None when none is known)."""
    return plotting.depth_limits(depth, percentiles=(1.0, 99.0))


def _tiles(name: str, data: np.ndarray, limits: tuple[float, float] | None) -> np.ndarray:
    """Stored arrays of one row (N, H, W[, 3]) -> BGR uint8 tiles (N, H, W, 3)."""
    if name == "rgb":
        return rgb_to_bgr(data)
    if name == "depth":
        return rgb_to_bgr(plotting.colour_depth(data.astype(np.float32), limits))
    if name == "edge_label":
        grey = np.where(data > 0, 255, 0).astype(np.uint8)
    else:
        grey = data.astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=-1)


def _fit(tile: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    if tile.shape[:2] == size:
        return tile
    return cv2.resize(tile, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def write_preview(
    store_path: Path, clip_id: str, out_png: Path, n_frames: int = 6, max_tile_side: int = 320
) -> PreviewLayout:
    """Write the preview strip of clip `clip_id` to `out_png`; returns the layout.

    Args:
        store_path: the store.
        clip_id: a complete clip of it.
        out_png: the PNG to write (its folder is created).
        n_frames: columns: stored frames evenly spaced over the clip.
        max_tile_side: tiles larger than this are downscaled (aspect kept).

    Raises:
        StoreError: no such complete clip. InputError: the PNG cannot be written.
    """
    clip = Store(store_path).clip(clip_id)
    frames = preview_frames(clip.n_frames, n_frames)
    rows = tuple(name for name in ROW_ORDER if name == "rgb" or clip.has(name))
    height, width = clip.array("rgb").shape[1:3]
    scale = min(1.0, max_tile_side / max(height, width))
    tile_size = (max(1, int(round(height * scale))), max(1, int(round(width * scale))))
    th, tw = tile_size
    depth = clip.read("depth", frames) if "depth" in rows else None
    limits = depth_limits(depth) if depth is not None else None
    grid = (HEADER_HEIGHT + GAP + len(rows) * (th + GAP), LABEL_WIDTH + GAP + len(frames) * (tw + GAP))
    bar_top = grid[0] if limits is not None else None
    size = (grid[0] + (BAR_HEIGHT if limits is not None else 0), grid[1])
    layout = PreviewLayout(Path(out_png), tuple(frames), rows, tile_size, size, limits, bar_top)

    canvas = np.full((*size, 3), BACKGROUND, np.uint8)
    for c, index in enumerate(frames):
        _, x = layout.tile_origin(0, c)
        cv2.putText(canvas, f"#{index}", (x + 2, HEADER_HEIGHT - 5), FONT, FONT_SCALE, TEXT, 1, cv2.LINE_AA)
    for r, name in enumerate(rows):
        y, _ = layout.tile_origin(r, 0)
        cv2.putText(canvas, name, (4, y + min(th, 2 * HEADER_HEIGHT) // 2 + 4), FONT, FONT_SCALE, TEXT, 1, cv2.LINE_AA)
        tiles = _tiles(name, depth if name == "depth" else clip.read(name, frames), limits)
        for c, tile in enumerate(tiles):
            ty, tx = layout.tile_origin(r, c)
            canvas[ty : ty + th, tx : tx + tw] = _fit(tile, tile_size)

    if limits is not None:  # labelled in mm, near and far named
        bar = plotting.colour_bar_image(limits, BAR_LABEL, size[1] - LABEL_WIDTH, BAR_HEIGHT, vertical=False)
        canvas[bar_top:, :] = 255
        canvas[bar_top:, LABEL_WIDTH:] = rgb_to_bgr(bar)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    write_image(out_png, canvas)
    return layout
