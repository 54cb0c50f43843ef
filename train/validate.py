"""Validation at the end of an epoch: the number each stage's best-stage<S>.pt is chosen by.

Two measures, computed over every sample of the validation manifest:

* `val_loss`: the task's own training loss (no augmentation, no automask noise), for triplet
  manifests (and EdgeNet's frames);
* `val_abs_rel`: the depth protocol of prism.train.depth_metrics (per frame: valid ground truth, median
  scaling, predictions capped to [min, max] depth, abs_rel; frames averaged with equal weight),
  when every clip of the validation manifest has depth ground truth.

The selection metric is `val_abs_rel` when it exists and DepthNet is being trained, else
`val_loss`: in stage 3 DepthNet is frozen, so its depth error cannot improve and says nothing
about the pose refinement.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Iterable

import torch
from torch import nn

from prism.core.errors import InputError
from prism.pipeline.store import Store
from prism.train.data import Batch
from prism.train.geometry import disp_to_depth
from prism.train.depth_metrics import DepthOptions, aggregate_depth, depth_metrics

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Validation:
    """One validation pass.

    Attributes:
        metric: the name best-stage<S>.pt is chosen by ("val_abs_rel" or "val_loss"); lower is better.
        value: its value.
        scalars: every number computed (val_loss, val_abs_rel, val_rmse, ...), for metrics.jsonl.
    """

    metric: str
    value: float
    scalars: dict[str, float] = field(default_factory=dict)


def manifest_has_depth(manifest: Any) -> bool:
    """True when every clip of `manifest` has a complete depth array in its store."""
    store = Store(manifest.store_path)
    return bool(manifest.clips) and all(store.clip(c).has("depth") for c in manifest.clips)


def plan(task: nn.Module, manifest: Any) -> tuple[bool, bool]:
    """(with_loss, with_depth) for validating `task` on `manifest`, checked before training starts.

    Raises:
        InputError: the manifest allows neither (a frames manifest without depth, for the
            depth/pose task, whose loss needs triplets).
    """
    depth_task = hasattr(task, "predict_depth_disparities")
    with_loss = manifest.kind == "triplets" or not depth_task
    with_depth = depth_task and manifest_has_depth(manifest)
    if not (with_loss or with_depth):
        raise InputError(manifest.path, f"a {manifest.kind} validation manifest without depth ground truth gives "
                         "nothing to validate; use a triplets manifest (val loss) or one with depth")
    return with_loss, with_depth


def _target_depth(task: nn.Module, batch: Batch) -> torch.Tensor:
    """The task's full-resolution depth (B, 1, H, W) of each sample's target frame, fp32."""
    ti = batch.target_index
    rgb = batch.frames[:, ti].float() / 255.0
    maps = {name: batch.maps[name][:, ti : ti + 1].float() / 255.0 for name in task.config.model.depth_maps}
    disparity = task.predict_depth_disparities(rgb, maps)[0]
    m = task.config.model
    return disp_to_depth(disparity.float(), m.min_depth, m.max_depth)


@torch.no_grad()
def validate(task: nn.Module, batches: Iterable[Batch], *, device: torch.device, autocast: bool,
             with_loss: bool, depth_options: DepthOptions | None, select_depth: bool = True) -> Validation:
    """Run `task` (in eval mode) over `batches` and measure it.

    Args:
        task: a DepthPoseTask or EdgeNetTask.
        batches: the validation batches (on the CPU; moved to `device` here).
        device: the task's device.
        autocast: run the networks under bf16 autocast (as training does).
        with_loss: compute the task's loss (needs triplets for the depth/pose task).
        depth_options: compute the depth metrics with these options (None: not computed);
            batches must then carry depth.
        select_depth: choose best by abs_rel when it was computed (False in stage 3).

    Returns:
        The chosen metric and every scalar; `val_loss` is the per-sample mean of the loss.
    """
    was_training = task.training
    task.eval()
    loss_sum, n_samples, frames = 0.0, 0, []
    try:
        for batch in batches:
            batch = batch.to(device)
            size = batch.frames.shape[0]
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
                if with_loss:
                    loss_sum += float(task.step_losses(batch, None, None)["loss"]) * size
                if depth_options is not None:
                    if batch.depth is None:
                        raise ValueError("validation batches carry no depth; open the dataset with ground_truth=True")
                    pred = _target_depth(task, batch)
                    frames += depth_metrics(batch.depth, pred, depth_options, mask=batch.valid)
            n_samples += size
    finally:
        task.train(was_training)
    scalars: dict[str, float] = {}
    if with_loss:
        scalars["val_loss"] = loss_sum / max(n_samples, 1)
    if frames and any(r.n_valid for r in frames):
        overall = aggregate_depth(frames, depth_options)["overall"]
        scalars.update({f"val_{k}": float(overall[k]) for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1")})
    elif depth_options is not None:
        log.warning("validation: no frame has a valid ground-truth depth pixel; choosing by the loss")
    if "val_abs_rel" in scalars and (select_depth or "val_loss" not in scalars):
        return Validation("val_abs_rel", scalars["val_abs_rel"], scalars)
    if "val_loss" not in scalars:
        raise ValueError("validation measured nothing: no loss asked for and no valid depth ground truth")
    return Validation("val_loss", scalars["val_loss"], scalars)
