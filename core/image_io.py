"""Writing images with OpenCV: the channel swap at the boundary and a writer that raises.

The project holds images as RGB (H, W, 3) uint8; OpenCV's writers take BGR. These two
functions are the only place that conversion and the `cv2.imwrite` check live, for the
pictures of evaluation and prediction, the preview strip and the synthetic dataset writers.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from prism.core.errors import InputError

__all__ = ["rgb_to_bgr", "write_image"]


def rgb_to_bgr(rgb: np.ndarray) -> np.ndarray:
    """RGB (..., 3) -> BGR for OpenCV's writers, as a contiguous uint8 copy."""
    rgb = np.asarray(rgb)
    return np.ascontiguousarray(rgb[..., ::-1], dtype=np.uint8)


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """`cv2.imwrite(path, image)` that raises instead of returning False.

    Args:
        path: the file; its extension picks the format (.png, .tiff, ...). Its folder must exist.
        image: what OpenCV writes as is: (H, W) grey or (H, W, 3) BGR, uint8 or uint16
            (convert RGB with `rgb_to_bgr` first).
    Returns:
        The path written. Raises InputError (a full disk, a missing folder, an unknown
        extension) naming the file.
    """
    path = Path(path)
    if not cv2.imwrite(str(path), image):
        raise InputError(path, "could not be written (is the folder there and writable, and the extension an image's?)")
    return path
