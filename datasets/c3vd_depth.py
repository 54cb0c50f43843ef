"""C3VD's depth format: uint16 codes and millimetres, both ways, written once.

`NNNN_depth.tiff` holds z-depth as v = round(depth / 100 mm * 65535); 0 and 65535 are invalid.
NumPy only, so prism-eval reads ground truth without loading the dataset adapters (OpenCV, PyAV).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prism.core.errors import InputError

#: Depth range of the uint16 encoding, mm: code v holds v / DEPTH_MAX_CODE * DEPTH_RANGE_MM.
DEPTH_RANGE_MM = 100.0
DEPTH_MAX_CODE = 65535
DEPTH_INVALID_CODES = (0, DEPTH_MAX_CODE)


def decode_depth(code: np.ndarray, path: Path | str = "depth", dtype: type = np.float32) -> np.ndarray:
    """C3VD's uint16 depth image (any shape) -> z-depth in mm, 0 where invalid (0 or 65535).

    The one decoding of the format: ingest reads ground truth in float32, prism-eval in float64
    (`dtype`); the value is v * 100 / 65535 computed in `dtype`.

    Raises:
        InputError naming `path`: the values are not uint16.
    """
    code = np.asarray(code)
    if code.dtype != np.uint16:
        raise InputError(path, f"expected a 16-bit depth image, got {code.dtype}")
    depth = code.astype(dtype) * dtype(DEPTH_RANGE_MM / DEPTH_MAX_CODE)
    depth[np.isin(code, DEPTH_INVALID_CODES)] = 0.0
    return depth


def encode_depth(depth_mm: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """z-depth in mm -> C3VD's uint16 code round(depth / 100 mm * 65535); 0 where unknown.

    The one encoding of the format (the synthetic C3VD writer, `prism-data export`'s depth PNGs).
    Depth beyond 100 mm (and +inf) is written as 65535, which the format reads back as invalid;
    0, negative, NaN, or `valid` == 0 become 0.

    Args:
        depth_mm: (H, W) float z-depth, mm; 0 = no surface.
        valid: (H, W), nonzero where the depth is a surface inside the field; None = everywhere.
    """
    depth = np.asarray(depth_mm, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        code = np.rint(depth * (DEPTH_MAX_CODE / DEPTH_RANGE_MM))
    code = np.clip(np.nan_to_num(code, nan=0.0, posinf=DEPTH_MAX_CODE), 0, DEPTH_MAX_CODE)
    unknown = ~(depth > 0) if valid is None else (np.asarray(valid) == 0) | ~(depth > 0)
    code[unknown] = 0
    return code.astype(np.uint16)
