"""Depth metrics: the one implementation used by evaluation and by validation.

Computed in NumPy float64; inputs may be NumPy arrays or torch tensors (detached and copied to
the CPU), so the trainer's validation calls these same functions. Trajectory metrics are in
prism.train.trajectory_metrics.

Depth (Eigen metrics plus MAE and MedAE), per frame:
  1. valid pixels: gt finite, gt > 0, min_depth <= gt <= max_depth, and the optional mask;
  2. scale the prediction: median scaling (ratio = median(gt) / median(pred) over valid
     pixels), a fixed factor, or none;
  3. cap the scaled prediction to [min_depth, max_depth];
  4. abs_rel, sq_rel, rmse, rmse_log, mae, medae, a1/a2/a3 (max(gt/pred, pred/gt) below
     1.25, 1.25^2, 1.25^3) over the valid pixels.
Frames are averaged with equal weight (per clip and overall); frames without any valid pixel
are left out and counted.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from prism.core.errors import InputError, ShapeError
from prism.datasets.c3vd_depth import DEPTH_RANGE_MM
from prism.train.numeric import as_float64

__all__ = [
    "DEPTH_METRICS",
    "C3VD_MAX_DEPTH_MM",
    "DEFAULT_MIN_DEPTH",
    "DepthOptions",
    "DepthFrameResult",
    "depth_frame_metrics",
    "depth_metrics",
    "aggregate_depth",
]

logger = logging.getLogger(__name__)

DEPTH_METRICS: tuple[str, ...] = (
    "abs_rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "mae",
    "medae",
    "a1",
    "a2",
    "a3",
)
#: C3VD's depth range, mm (its uint16 encoding covers 0..100 mm): the default evaluation cap.
C3VD_MAX_DEPTH_MM = DEPTH_RANGE_MM
#: Lower cap of predictions (Monodepth2's 1e-3), in the depth unit.
DEFAULT_MIN_DEPTH = 1e-3


@dataclass(frozen=True)
class DepthOptions:
    """How depth is evaluated.

    Attributes:
        max_depth: upper end of the valid range, in the depth unit (C3VD: 100 mm). Ground
            truth above it is ignored and predictions are capped to it.
        min_depth: lower end (default 1e-3): gt below is ignored, predictions capped to it.
        scaling: "median" (per-frame ratio median(gt)/median(pred)), "none", or a fixed
            positive factor applied to every prediction.
    """

    max_depth: float
    min_depth: float = DEFAULT_MIN_DEPTH
    scaling: str | float = "median"

    def __post_init__(self):
        if not (math.isfinite(self.min_depth) and math.isfinite(self.max_depth)):
            raise InputError("depth range", "min_depth and max_depth must be finite")
        if not 0 < self.min_depth < self.max_depth:
            raise InputError(
                "depth range",
                f"expected 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}",
            )
        scaling = self.scaling
        if isinstance(scaling, str):
            if scaling not in ("median", "none"):
                raise InputError(
                    "scaling", f"expected 'median', 'none' or a number, got {scaling!r}"
                )
        elif not (math.isfinite(float(scaling)) and float(scaling) > 0):
            raise InputError("scaling", f"expected a positive finite factor, got {scaling}")
        else:
            object.__setattr__(self, "scaling", float(scaling))

    def to_dict(self) -> dict:
        return {"scaling": self.scaling, "min_depth": self.min_depth, "max_depth": self.max_depth}


@dataclass(frozen=True)
class DepthFrameResult:
    """Metrics of one frame.

    Attributes:
        metrics: DEPTH_METRICS -> value (NaN for all when n_valid is 0).
        scale: factor applied to the prediction (the median ratio, the fixed factor, or 1).
        n_valid: number of valid ground-truth pixels used.
        clip: clip (sequence) name, for aggregation.
        frame: frame number, or None.
    """

    metrics: dict[str, float]
    scale: float
    n_valid: int
    clip: str = ""
    frame: int | None = None

    def to_dict(self) -> dict:
        return {
            "clip": self.clip,
            "frame": self.frame,
            "n_valid": self.n_valid,
            "scale": self.scale,
            **self.metrics,
        }


def _depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """The metrics of 1-D arrays of valid gt and (scaled, capped) predictions, both > 0."""
    diff = gt - pred
    abs_diff = np.abs(diff)
    ratio = np.maximum(gt / pred, pred / gt)
    return {
        "abs_rel": float(np.mean(abs_diff / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "mae": float(np.mean(abs_diff)),
        "medae": float(np.median(abs_diff)),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25**2)),
        "a3": float(np.mean(ratio < 1.25**3)),
    }


def depth_frame_metrics(
    gt, pred, options: DepthOptions, mask=None, *, clip: str = "", frame: int | None = None
) -> DepthFrameResult:
    """Metrics of one depth map.

    Args:
        gt: (H, W) ground-truth depth (0 or non-finite = unknown), array or tensor.
        pred: (H, W) predicted depth in any unit when median-scaled, else in gt's unit.
        options: range and scaling.
        mask: optional (H, W) bool/0-1 array; only pixels where it is true count.
    Raises:
        ShapeError: shapes differ.
        InputError: the prediction is non-finite on a valid pixel, or its median is not
            positive under median scaling.
    """
    gt = as_float64(gt, "gt")
    pred = as_float64(pred, "pred")
    if gt.ndim != 2:
        raise ShapeError("gt", "(H, W)", gt.shape)
    if pred.shape != gt.shape:
        raise ShapeError("pred", str(gt.shape), pred.shape)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gt) & (gt > 0) & (gt >= options.min_depth) & (gt <= options.max_depth)
    if mask is not None:
        mask = as_float64(mask, "mask")
        if mask.shape != gt.shape:
            raise ShapeError("mask", str(gt.shape), mask.shape)
        valid &= mask > 0
    n_valid = int(valid.sum())
    where = f"{clip or 'frame'}{'' if frame is None else f' {frame}'}"
    if n_valid == 0:
        logger.debug("%s: no valid ground-truth pixel", where)
        return DepthFrameResult({k: math.nan for k in DEPTH_METRICS}, math.nan, 0, clip, frame)
    g, p = gt[valid], pred[valid]
    if not np.all(np.isfinite(p)):
        raise InputError(
            where,
            f"prediction has {int((~np.isfinite(p)).sum())} non-finite values on valid pixels",
        )
    if options.scaling == "median":
        median_pred = float(np.median(p))
        if not median_pred > 0:
            raise InputError(
                where, f"median of the prediction is {median_pred}, cannot median-scale"
            )
        scale = float(np.median(g)) / median_pred
    elif options.scaling == "none":
        scale = 1.0
    else:
        scale = float(options.scaling)
    # Scale first, then cap (Monodepth2's order): capping makes every prediction positive.
    p = np.clip(p * scale, options.min_depth, options.max_depth)
    return DepthFrameResult(_depth_errors(g, p), scale, n_valid, clip, frame)


def _frames_first(x, name: str) -> np.ndarray:
    """(N, H, W) from (H, W), (N, H, W) or (N, 1, H, W)."""
    x = as_float64(x, name)
    if x.ndim == 2:
        return x[None]
    if x.ndim == 4 and x.shape[1] == 1:
        return x[:, 0]
    if x.ndim == 3:
        return x
    raise ShapeError(name, "(H, W), (N, H, W) or (N, 1, H, W)", x.shape)


def depth_metrics(
    gt,
    pred,
    options: DepthOptions,
    mask=None,
    *,
    clip: str = "",
    frames: Sequence[int] | None = None,
) -> list[DepthFrameResult]:
    """Per-frame metrics of a batch of depth maps (a validation batch, or a whole clip).

    Args:
        gt, pred: (H, W), (N, H, W) or (N, 1, H, W), arrays or tensors, same shape.
        options: range and scaling.
        mask: optional, the same shape as gt, or (H, W) shared by every frame.
        clip: clip name recorded in each result.
        frames: frame numbers recorded in each result (default 0..N-1).
    """
    g = _frames_first(gt, "gt")
    p = _frames_first(pred, "pred")
    if p.shape != g.shape:
        raise ShapeError("pred", str(g.shape), p.shape)
    m = None
    if mask is not None:
        m = as_float64(mask, "mask")
        m = np.broadcast_to(m, g.shape) if m.ndim == 2 else _frames_first(m, "mask")
    numbers = list(range(len(g))) if frames is None else list(frames)
    if len(numbers) != len(g):
        raise ShapeError("frames", f"({len(g)},)", (len(numbers),))
    return [
        depth_frame_metrics(
            g[i], p[i], options, None if m is None else m[i], clip=clip, frame=numbers[i]
        )
        for i in range(len(g))
    ]


def _mean_metrics(results: Sequence[DepthFrameResult]) -> dict:
    used = [r for r in results if r.n_valid > 0]
    out = {k: float(np.mean([r.metrics[k] for r in used])) for k in DEPTH_METRICS}
    scales = np.array([r.scale for r in used])
    out.update(
        n_frames=len(used),
        n_frames_without_valid_pixels=len(results) - len(used),
        scale_median=float(np.median(scales)),
        scale_std=float(np.std(scales)),
    )
    return out


def aggregate_depth(results: Sequence[DepthFrameResult], options: DepthOptions) -> dict:
    """Average per-frame results per clip and overall (every frame weighs the same).

    Returns:
        {"metric": "depth", "options": {...}, "overall": {metric: mean, n_frames, ...},
         "per_clip": {clip: {...}}}; scale_median/scale_std describe the applied factors.
    Raises:
        InputError: no frame has a valid ground-truth pixel.
    """
    if not any(r.n_valid > 0 for r in results):
        raise InputError(
            "ground truth",
            f"no valid pixel (gt > 0 within [{options.min_depth}, {options.max_depth}]) in "
            f"{len(results)} frames",
        )
    clips: dict[str, list[DepthFrameResult]] = {}
    for r in results:
        clips.setdefault(r.clip, []).append(r)
    per_clip = {
        name: _mean_metrics(rs) for name, rs in clips.items() if any(r.n_valid > 0 for r in rs)
    }
    return {
        "metric": "depth",
        "options": options.to_dict(),
        "overall": _mean_metrics(results),
        "per_clip": per_clip,
    }
