"""TensorBoard events of a run (optional: only when the `tensorboard` package is installed).

    <out>/tensorboard/events.out.tfevents...   scalars of every metrics record, tagged
                                               stage<N>/<kind>/<name> at the stage's step,
                                               and a colour-mapped disparity image
                                               (stage<N>/disparity) every `image_every` steps

Written by the main process only. Without the package the run goes on: prism-train given
`--tensorboard` prints one warning line naming the extra (`tensorboard_missing`); the default
(on) says so at info level only.
"""

from __future__ import annotations

import importlib.util
import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor, nn

from prism.train.data import Batch

log = logging.getLogger(__name__)

#: Why no events are written without the optional package, and how to get it.
MISSING = ("the tensorboard package is not installed, so no TensorBoard events are written "
           "(pip install 'prism-endo[tensorboard]')")

#: Record fields that are positions, not measurements.
_NOT_SCALARS = ("kind", "stage", "epoch", "step", "metric")


def colour_disparity(disparity: np.ndarray | Tensor) -> np.ndarray:
    """(H, W) disparity -> (H, W, 3) uint8 RGB, magma colour map over [min, 95th percentile].

    The 95th-percentile top keeps a few near pixels (a fold touching the lens) from washing out
    the rest of the picture.
    """
    d = disparity.detach().float().cpu().numpy() if isinstance(disparity, Tensor) else np.asarray(disparity, np.float32)
    lo, hi = float(np.min(d)), float(np.percentile(d, 95))
    scaled = np.clip((d - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    bgr = cv2.applyColorMap(np.round(scaled * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)
    return np.ascontiguousarray(bgr[..., ::-1])


@torch.no_grad()
def preview_disparity(task: nn.Module, batch: Batch) -> Tensor | None:
    """Full-resolution disparity (H, W) of the first sample's target frame, or None for EdgeNet.

    Runs the depth network in eval mode (a batch of one must not move BatchNorm statistics)
    and restores the task's mode.
    """
    if not hasattr(task, "predict_depth_disparities"):
        return None
    was_training = task.training
    task.eval()
    try:
        ti = batch.target_index
        rgb = batch.frames[:1, ti].float() / 255.0
        maps = {n: batch.maps[n][:1, ti : ti + 1].float() / 255.0 for n in task.config.model.depth_maps}
        return task.predict_depth_disparities(rgb, maps)[0][0, 0].float()
    finally:
        task.train(was_training)


class Board:
    """A TensorBoard writer for one run; build it with :func:`open_board`."""

    def __init__(self, writer: Any, image_every: int):
        self.writer = writer
        self.image_every = image_every

    def wants_image(self, step: int) -> bool:
        return step % self.image_every == 0

    def record(self, record: dict[str, Any]) -> None:
        """Every numeric field of a metrics record as a scalar at the record's step."""
        if "step" not in record:
            return
        prefix = f"stage{record.get('stage', '?')}/{record.get('kind', 'record')}"
        for key, value in record.items():
            if key in _NOT_SCALARS or isinstance(value, bool) or not isinstance(value, (int, float)):
                continue
            self.writer.add_scalar(f"{prefix}/{key}", value, record["step"])

    def image(self, stage: str, step: int, disparity: Tensor) -> None:
        self.writer.add_image(f"stage{stage}/disparity", colour_disparity(disparity), step, dataformats="HWC")

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


def tensorboard_missing() -> bool:
    """True when the `tensorboard` package (the `prism-endo[tensorboard]` extra) is not installed."""
    return importlib.util.find_spec("tensorboard") is None


def open_board(out: Path, enabled: bool, image_every: int) -> Board | None:
    """A Board writing under `out`/tensorboard, or None when disabled or the package is absent."""
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # the optional `tensorboard` extra is not installed
        log.info("TensorBoard events not written: %s", MISSING)
        return None
    return Board(SummaryWriter(log_dir=str(Path(out) / "tensorboard")), image_every)
