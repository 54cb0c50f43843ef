"""Depth maps on disk for evaluation: reading, and pairing ground truth with predictions.

Formats (depth in millimetres after decoding; 0 = unknown):
  - "c3vd": C3VD ground truth `NNNN_depth.tiff`, uint16, v * 100 / 65535 mm, 0 and 65535 invalid.
  - "npy": float arrays `NNNN.npy` (or `NNNN_depth.npy`), shape (H, W) (or (1, H, W), (H, W, 1)).
  - "png16": 16-bit single-channel PNG `NNNN.png` (or `NNNN_depth.png`), v * png_scale mm.

Pairing rule: a file's frame number is the run of digits at the end of its name, once the
extension and a trailing `_depth` are removed: `0012_depth.tiff`, `0012.npy`, `frame_0012.png`
and `cecum_t1_a_0012.npy` are all frame 12. Ground truth and predictions pair by frame number;
every ground-truth frame needs a prediction and every prediction a ground-truth frame (a
partial set would silently change what the average means).

A `prism-eval predict` output folder (predict.json beside depth/, or above the files) is read
as it is: the files' scale comes from predict.json (`open_prediction_folder`). Predictions at
another resolution than the ground truth are resized onto it by one rule (`match_resolution`).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from prism.core.errors import InputError
from prism.datasets.c3vd_depth import decode_depth

__all__ = [
    "DEPTH_FORMATS",
    "DepthFormat",
    "DepthPair",
    "frame_number",
    "list_depth_files",
    "detect_prediction_format",
    "pair_depth_files",
    "load_depth",
    "PREDICT_SIDECAR",
    "PredictionFolder",
    "open_prediction_folder",
    "match_resolution",
    "ground_truth_crop",
]

#: The file `prism-eval predict` writes beside depth/ (prism.train.predict).
PREDICT_SIDECAR = "predict.json"
#: Two shapes have "the same aspect ratio" within this relative difference (rounding of sizes).
ASPECT_TOLERANCE = 0.01

DepthFormat = Literal["c3vd", "npy", "png16"]
DEPTH_FORMATS: tuple[str, ...] = ("c3vd", "npy", "png16")

_PATTERNS = {"c3vd": ("*_depth.tiff", "*_depth.tif"), "npy": ("*.npy",), "png16": ("*.png",)}
_TRAILING_DIGITS = re.compile(r"(\d+)$")


@dataclass(frozen=True)
class DepthPair:
    """One frame to evaluate: its number, the ground-truth file and the prediction file."""

    frame: int
    gt: Path
    pred: Path


def frame_number(path: Path) -> int | None:
    """The frame number of a depth file (see the module doc), or None if its name has none."""
    stem = path.name.split(".", 1)[0]
    if stem.endswith("_depth"):
        stem = stem[: -len("_depth")]
    match = _TRAILING_DIGITS.search(stem)
    return int(match.group(1)) if match else None


def list_depth_files(folder: Path, fmt: DepthFormat, role: str) -> dict[int, Path]:
    """frame number -> file, for the files of format `fmt` in `folder`.

    Raises:
        InputError: the folder is missing or holds no such file, a file has no frame number,
            or two files share one.
    """
    folder = Path(folder)
    if fmt not in DEPTH_FORMATS:
        raise InputError(
            f"--{role}-format", f"expected one of {', '.join(DEPTH_FORMATS)}, got {fmt!r}"
        )
    if not folder.is_dir():
        raise InputError(folder, f"{role} folder not found")
    files = sorted({p for pattern in _PATTERNS[fmt] for p in folder.glob(pattern) if p.is_file()})
    if not files:
        raise InputError(
            folder,
            f"no {role} depth files (expected {' or '.join(_PATTERNS[fmt])} for format {fmt})",
        )
    by_frame: dict[int, Path] = {}
    for path in files:
        number = frame_number(path)
        if number is None:
            raise InputError(
                path, "no frame number (expected the name to end in digits, e.g. 0012.npy)"
            )
        if number in by_frame:
            raise InputError(path, f"frame {number} also given by {by_frame[number].name}")
        by_frame[number] = path
    return by_frame


def detect_prediction_format(folder: Path) -> DepthFormat:
    """'npy' or 'png16', by which files the prediction folder holds."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "prediction folder not found")
    has_npy = any(folder.glob("*.npy"))
    has_png = any(folder.glob("*.png"))
    if has_npy and has_png:
        raise InputError(folder, "holds both .npy and .png files; choose one with --pred-format")
    if has_npy:
        return "npy"
    if has_png:
        return "png16"
    raise InputError(
        folder, "no prediction files (expected NNNN.npy or 16-bit NNNN.png depth maps)"
    )


def _frames_text(frames: list[int], limit: int = 5) -> str:
    shown = ", ".join(str(f) for f in frames[:limit])
    return shown + (f" and {len(frames) - limit} more" if len(frames) > limit else "")


def pair_depth_files(
    gt_dir: Path,
    pred_dir: Path,
    gt_format: DepthFormat = "c3vd",
    pred_format: DepthFormat | None = None,
) -> list[DepthPair]:
    """Ground-truth and prediction files paired by frame number, in frame order.

    Raises:
        InputError: a folder is missing or empty, or a frame is in one folder only.
    """
    pred_format = pred_format or detect_prediction_format(pred_dir)
    gt_files = list_depth_files(gt_dir, gt_format, "gt")
    pred_files = list_depth_files(pred_dir, pred_format, "prediction")
    missing = sorted(set(gt_files) - set(pred_files))
    extra = sorted(set(pred_files) - set(gt_files))
    if missing:
        raise InputError(
            pred_dir,
            f"no prediction for {len(missing)} of {len(gt_files)} ground-truth frames "
            f"({_frames_text(missing)})",
        )
    if extra:
        raise InputError(
            pred_dir,
            f"{len(extra)} predictions have no ground-truth frame in {gt_dir} "
            f"({_frames_text(extra)})",
        )
    return [DepthPair(f, gt_files[f], pred_files[f]) for f in sorted(gt_files)]


def _read_uint16_image(path: Path) -> np.ndarray:
    import cv2  # imported here: only image formats need it

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "cannot be read as an image")
    if image.dtype != np.uint16 or image.ndim != 2:
        raise InputError(
            path,
            f"expected a 16-bit single-channel image, got {image.dtype} with shape {image.shape}",
        )
    return image


def load_depth(path: Path, fmt: DepthFormat, png_scale: float | None = None) -> np.ndarray:
    """Read one depth map as (H, W) float64 millimetres (0 = unknown for ground truth).

    Args:
        fmt: "c3vd", "npy" or "png16".
        png_scale: millimetres per unit, required for "png16".
    """
    path = Path(path)
    if fmt == "c3vd":
        return decode_depth(_read_uint16_image(path), path, dtype=np.float64)
    if fmt == "png16":
        if png_scale is None:
            raise InputError(
                "--png-scale",
                f"16-bit PNG depth ({path.name}) needs --png-scale (mm per unit): the tool that "
                f"wrote the PNGs states it (prism-eval predict records it in {PREDICT_SIDECAR} beside "
                "depth/, read without the option; C3VD's encoding is 100/65535)",
            )
        return _read_uint16_image(path).astype(np.float64) * float(png_scale)
    if fmt == "npy":
        try:
            array = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(path, f"not a NumPy .npy array ({exc})") from None
        if array.ndim == 3 and 1 in (array.shape[0], array.shape[-1]):
            array = array.reshape(array.shape[1:] if array.shape[0] == 1 else array.shape[:-1])
        if array.ndim != 2 or not np.issubdtype(array.dtype, np.number):
            raise InputError(
                path, f"expected a numeric (H, W) depth map, got {array.dtype} {array.shape}"
            )
        return array.astype(np.float64)
    raise InputError("--format", f"expected one of {', '.join(DEPTH_FORMATS)}, got {fmt!r}")


@dataclass(frozen=True)
class PredictionFolder:
    """Where the prediction files are, and what `prism-eval predict` recorded about them.

    Attributes:
        folder: the folder holding the NNNN.png / NNNN.npy files.
        sidecar: its predict.json, or None for another tool's folder.
        doc: predict.json's content (None without one).
    """

    folder: Path
    sidecar: Path | None = None
    doc: dict | None = None

    @property
    def depth_format(self) -> str | None:
        """'png16' or 'npy' as predict.json records (files written before the option: png16)."""
        return None if self.doc is None else str(self.doc.get("depth_format") or "png16")

    @property
    def png_scale(self) -> float | None:
        """Network depth units per 16-bit PNG value (max_depth / 65535), None for .npy or no sidecar."""
        if self.doc is None or self.depth_format != "png16":
            return None
        try:
            return float(self.doc["depth_png"]["units_per_value"])
        except (KeyError, TypeError, ValueError):
            raise InputError(self.sidecar, "has no depth_png.units_per_value (the PNGs' scale)") from None

    @property
    def geometry(self) -> dict:
        """predict.json's "frames" (size, source_size, crop, undistorted), {} if not recorded."""
        return dict((self.doc or {}).get("frames") or {})


def open_prediction_folder(pred: Path) -> PredictionFolder:
    """The prediction files of `pred`: a `prism-eval predict` output folder (predict.json and
    depth/), its depth/ subfolder (predict.json one level up), or any folder of depth files.

    Raises:
        InputError: a predict.json that is not JSON or not from prism-eval predict.
    """
    pred = Path(pred)
    if (pred / PREDICT_SIDECAR).is_file() and (pred / "depth").is_dir():
        folder, sidecar = pred / "depth", pred / PREDICT_SIDECAR
    elif (pred.parent / PREDICT_SIDECAR).is_file() and pred.is_dir():
        folder, sidecar = pred, pred.parent / PREDICT_SIDECAR
    else:
        return PredictionFolder(pred)
    try:
        doc = json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(sidecar, f"cannot be read as JSON ({exc})") from None
    if not isinstance(doc, dict) or not str(doc.get("schema", "")).startswith("prism-predict/"):
        raise InputError(sidecar, "is not a prism-eval predict record (expected schema prism-predict/1)")
    return PredictionFolder(folder, sidecar, doc)


def _same_aspect(a: tuple[int, ...], b: tuple[int, ...]) -> bool:
    ratio_a, ratio_b = a[1] / a[0], b[1] / b[0]
    return abs(ratio_a - ratio_b) <= ASPECT_TOLERANCE * ratio_b


def ground_truth_crop(gt_shape: tuple[int, int], geometry: dict | None) -> tuple[int, int, int, int] | None:
    """The box (x, y, w, h), in ground-truth pixels, that a `prism-eval predict` frame shows.

    predict stores a crop [x, y, w, h] of the source frame ([H, W] source_size), resized; when
    the frames were not undistorted and the ground truth is the source frame at some size (same
    aspect ratio), the prediction shows exactly that box of the ground truth, scaled.
    None when predict.json does not record it, the frames were undistorted, the ground truth
    is not the source's shape, or the crop is the whole frame.
    """
    geometry = geometry or {}
    crop, source = geometry.get("crop"), geometry.get("source_size")
    if not crop or not source or geometry.get("undistorted") or len(crop) != 4 or len(source) != 2:
        return None
    source = (int(source[0]), int(source[1]))
    if not _same_aspect(source, tuple(gt_shape)):
        return None
    sy, sx = gt_shape[0] / source[0], gt_shape[1] / source[1]
    x, y, w, h = (int(round(v * s)) for v, s in zip(crop, (sx, sy, sx, sy)))
    x, y = max(0, x), max(0, y)
    w, h = min(w, gt_shape[1] - x), min(h, gt_shape[0] - y)
    if (x, y, w, h) == (0, 0, gt_shape[1], gt_shape[0]) or w < 1 or h < 1:
        return None
    return x, y, w, h


def match_resolution(pred: np.ndarray, gt_shape: tuple[int, int], path: Path, geometry: dict | None = None,
                     gt_path: Path | None = None) -> np.ndarray:
    """The (H, W) prediction on the ground truth's (H', W') pixel grid.

    The rule: equal shapes are compared as they are; otherwise the prediction is resized to
    the ground truth's size, bilinearly (cv2.INTER_LINEAR), as Monodepth2's evaluation and the
    C3VD protocol resize predictions (a prediction is dense, so interpolating it mixes no
    unknown pixels; ground truth, with its holes, is never resampled). A resize is only a
    correct mapping when both show the same field of view with the same projection, so it is
    refused when the aspect ratios differ (e.g. prism-eval predict's square centre crop
    against full 1350x1080 C3VD frames) or when `geometry` (predict.json's "frames") says the
    prediction's frames were undistorted (C3VD ground truth is on the distorted image).

    Raises:
        InputError: the geometry differs (naming the file and `prism-eval run` as the way).
    """
    if pred.shape == tuple(gt_shape):
        return pred
    geometry = geometry or {}
    against = f"the ground truth's {tuple(gt_shape)}" + (f" ({Path(gt_path).name})" if gt_path else "")
    way = ("evaluate with `prism-eval run` on a store ingested with the ground truth (`prism-data ingest` "
           "puts depth on the stored frames)")
    if geometry.get("undistorted"):
        raise InputError(path, f"shape {pred.shape} differs from {against} and predict.json says its frames "
                               "were undistorted, so a resize would not put it on the ground truth's pixels; "
                               + way)
    if not _same_aspect(pred.shape, tuple(gt_shape)):
        crop = geometry.get("crop")
        what = (f"it shows the source's crop {crop} (x, y, w, h)" if crop else "its field of view differs")
        raise InputError(path, f"shape {pred.shape} differs from {against} in aspect ratio ({what}), so no "
                               f"resize maps it onto the ground truth; {way}, or give predictions of the "
                               "ground truth's size or aspect ratio")
    import cv2  # imported here: only a resize needs it

    return cv2.resize(pred, (int(gt_shape[1]), int(gt_shape[0])), interpolation=cv2.INTER_LINEAR)
