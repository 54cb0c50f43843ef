"""Thin edge masks to polylines, the way SegCol's JSON files describe fold edges.

SegCol annotates each fold as an open polyline of a few to a few dozen vertices (pixel
coordinates [x, y]) and rasterises the same lines into its label maps. The renderer gives us
the raster (~1 px wide fold crests), so the writer traces it back into polylines: walk each
8-connected chain of pixels from an end, then drop the vertices that a straight segment
reproduces to within `tolerance_px` (Douglas-Peucker, cv2.approxPolyDP).
"""

from __future__ import annotations

import cv2
import numpy as np

from prism.core.errors import ShapeError

# Neighbour offsets (dy, dx): the 4-connected ones first, so a walk takes the step that
# skips no pixel before a diagonal shortcut.
_STEPS = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _neighbour_counts(mask: np.ndarray) -> np.ndarray:
    kernel = np.ones((3, 3), np.float32)
    kernel[1, 1] = 0
    counts = cv2.filter2D(mask.astype(np.float32), -1, kernel, borderType=cv2.BORDER_CONSTANT)
    return np.rint(counts).astype(np.int32) * mask


def trace_chains(mask: np.ndarray) -> list[np.ndarray]:
    """Split a thin binary mask into chains of 8-connected pixels.

    Args:
        mask: (H, W), nonzero on the lines.

    Returns:
        chains, each an (N, 2) int array of (x, y) pixel coordinates in walking order. Every
        nonzero pixel is in exactly one chain; a chain starts at a line end when it has one.
    """
    if np.ndim(mask) != 2:
        raise ShapeError("mask", "(H, W)", np.shape(mask))
    on = np.asarray(mask) != 0
    h, w = on.shape
    degree = _neighbour_counts(on.astype(np.uint8))
    visited = np.zeros_like(on)
    ys, xs = np.nonzero(on)
    # Ends first (one neighbour), then everything else (closed loops, blobs).
    order = np.lexsort((xs, ys, degree[ys, xs] != 1))
    chains = []
    for k in order:
        y, x = int(ys[k]), int(xs[k])
        if visited[y, x]:
            continue
        chain = [(x, y)]
        visited[y, x] = True
        while True:
            for dy, dx in _STEPS:
                ny, nx = y + dy, x + dx
                if 0 <= ny < h and 0 <= nx < w and on[ny, nx] and not visited[ny, nx]:
                    y, x = ny, nx
                    visited[y, x] = True
                    chain.append((x, y))
                    break
            else:
                break
        chains.append(np.asarray(chain, dtype=np.int64))
    return chains


def mask_to_polylines(mask: np.ndarray, tolerance_px: float = 0.75, min_pixels: int = 3) -> list[np.ndarray]:
    """Polylines (float (N, 2) arrays of [x, y] pixels, N >= 2) that redraw a thin mask.

    Args:
        mask: (H, W), nonzero on the lines (~1 px wide).
        tolerance_px: how far a dropped vertex may lie from the simplified line, pixels.
        min_pixels: chains with fewer pixels are specks, not folds, and are left out.
    """
    lines = []
    for chain in trace_chains(mask):
        if len(chain) < min_pixels:
            continue
        simplified = cv2.approxPolyDP(chain.reshape(-1, 1, 2).astype(np.int32), tolerance_px, False)
        points = simplified.reshape(-1, 2).astype(np.float64)
        if len(points) < 2:
            points = chain[[0, -1]].astype(np.float64)
        lines.append(points)
    return lines


def draw_polylines(lines: list[np.ndarray], height: int, width: int) -> np.ndarray:
    """Rasterise polylines 1 px wide: (H, W) uint8, 1 on the lines (the inverse of the tracing)."""
    canvas = np.zeros((height, width), np.uint8)
    pts = [np.rint(np.asarray(line)).astype(np.int32).reshape(-1, 1, 2) for line in lines]
    if pts:
        cv2.polylines(canvas, pts, isClosed=False, color=1, thickness=1, lineType=cv2.LINE_8)
    return canvas
