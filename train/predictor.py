"""A trained depth-and-pose checkpoint as an evaluation `Predictor` (prism.train.evaluate).

The checkpoint's own config says what the networks take: RGB followed by `model.depth_maps`
(DepthNet) and `model.pose_maps` (PoseNet, per frame), at `data.size` (frames of another
stored size are area-resized, as in training). Depth is the finest-scale disparity,
upsampled bilinearly to the stored resolution and turned into depth with the config's
`min_depth` / `max_depth` (`prism.train.geometry.disp_to_depth`), in the network's units.
Inference is batched, under `torch.inference_mode`, in float32.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from prism.core.errors import InputError
from prism.core.devices import resolve_device
from prism.train.checkpoint import load_checkpoint
from prism.train.config import TrainConfig, from_dict
from prism.train.evaluate import FrameBatch
from prism.train.geometry import disp_to_depth

__all__ = ["DEPTH_POSE_TASK", "CheckpointPredictor", "resolve_device"]

log = logging.getLogger(__name__)

#: The checkpoint `task` that holds DepthNet and PoseNet (stages 2 and 3).
DEPTH_POSE_TASK = "depth_pose"
#: The encoders downsample 32x: network inputs must be multiples of this.
SIDE_MULTIPLE = 32


def _as_float(array: np.ndarray) -> np.ndarray:
    """Stored frames or maps as float32 in [0, 1] (uint8 / 255; floats as they are)."""
    if array.dtype == np.uint8:
        return array.astype(np.float32) / np.float32(255.0)
    return array.astype(np.float32)


def _resize(images: np.ndarray, size: int | None) -> np.ndarray:
    """(B, H, W[, C]) resized to size x size with area filtering (training's resize), or as is."""
    if size is None or images.shape[1:3] == (size, size):
        return images
    return np.stack([cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA) for image in images])


class CheckpointPredictor:
    """DepthNet and PoseNet of a `depth_pose` checkpoint.

    Args:
        config: the run's config (rebuilt from the checkpoint).
        task: the DepthPoseTask holding the networks, with their weights loaded.
        device: where inference runs.
        source: the checkpoint file (recorded in `describe`).
        stage: the checkpoint's stage ("2" or "3").
        maps_record: what made the maps it was trained on (prism.train.map_record), None for a
            checkpoint written before checkpoints recorded it.
    """

    def __init__(self, config: TrainConfig, task: torch.nn.Module, device: torch.device, source: str = "",
                 stage: str = "2", step: int | None = None, maps_record: dict[str, Any] | None = None):
        self.config = config
        self.task = task.to(device).eval()
        self.device = device
        self.source = source
        self.stage = stage
        self.step = step
        self.maps_record = maps_record
        self.depth_maps = tuple(config.model.depth_maps)
        self.pose_maps = tuple(config.model.pose_maps)
        self.size = config.data.size
        self.min_depth = float(config.model.min_depth)
        self.max_depth = float(config.model.max_depth)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "auto") -> "CheckpointPredictor":
        """Load `path` (a prism checkpoint of task depth_pose) onto `device`.

        Raises:
            InputError: not a prism checkpoint, a checkpoint of another task (EdgeNet), or
                weights that do not fit the networks its config describes.
        """
        from prism.train.task import DepthPoseTask

        device = device if isinstance(device, torch.device) else resolve_device(device)
        payload = load_checkpoint(path, map_location="cpu")
        task_name = payload.get("task")
        if task_name != DEPTH_POSE_TASK:
            raise InputError(
                path,
                f"is a {task_name!r} checkpoint (stage {payload.get('stage')}); prism-eval needs a depth and pose "
                f"checkpoint (task {DEPTH_POSE_TASK!r}, stage 2 or 3, e.g. RUN/stage3.pt)",
            )
        config = from_dict(payload["config"], str(path))
        stage = str(payload.get("stage", "2"))
        task = DepthPoseTask(config, stage=stage if stage in ("2", "3") else "2")
        models = payload["models"]
        for name, module in task.models().items():
            state = models.get(name)
            if state is None:
                raise InputError(path, f"checkpoint has no {name!r} network (it holds {sorted(models)})")
            try:
                module.load_state_dict(state, strict=True)
            except RuntimeError as exc:
                raise InputError(
                    path, f"{name} weights do not fit the network its config describes ({str(exc).splitlines()[0]})"
                ) from None
        log.info("%s: %s checkpoint, stage %s, step %s", path, task_name, stage, payload.get("step"))
        return cls(config, task, device, str(path), stage, payload.get("step"), payload.get("maps"))

    # --- inputs ------------------------------------------------------------------------------------

    def _check_side(self, batch: FrameBatch) -> None:
        height, width = batch.rgb.shape[1:3]
        if self.size is None and (height % SIDE_MULTIPLE or width % SIDE_MULTIPLE):
            raise InputError(
                f"clip {batch.clip_id}",
                f"frames are {width}x{height}; the networks need sides that are multiples of {SIDE_MULTIPLE} "
                "(the checkpoint's config has no data.size to resize to)",
            )

    def _inputs(self, batch: FrameBatch, names: tuple[str, ...]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """RGB (B, 3, S, S) and maps {name: (B, 1, S, S)}, float in [0, 1], on the device."""
        self._check_side(batch)
        missing = [n for n in names if n not in batch.maps]
        if missing:
            raise InputError(f"clip {batch.clip_id}", f"no {', '.join(missing)} map in the batch")
        rgb = torch.from_numpy(np.ascontiguousarray(_as_float(_resize(batch.rgb, self.size))))
        rgb = rgb.permute(0, 3, 1, 2).to(self.device, non_blocking=True)
        maps = {}
        for name in names:
            values = _as_float(_resize(np.asarray(batch.maps[name]), self.size))
            maps[name] = torch.from_numpy(np.ascontiguousarray(values))[:, None].to(self.device, non_blocking=True)
        return rgb, maps

    # --- the Predictor interface -------------------------------------------------------------------

    def predict_depth(self, batch: FrameBatch) -> np.ndarray:
        """(B, H, W) float32 depth at the stored resolution, in the network's units."""
        height, width = batch.rgb.shape[1:3]
        with torch.inference_mode():
            rgb, maps = self._inputs(batch, self.depth_maps)
            disp = self.task.predict_depth_disparities(rgb, maps)[0].float()
            if disp.shape[-2:] != (height, width):
                disp = F.interpolate(disp, size=(height, width), mode="bilinear", align_corners=False)
            depth = disp_to_depth(disp, self.min_depth, self.max_depth)[:, 0]
            return depth.cpu().numpy().astype(np.float32)

    def predict_relative_pose(self, a: FrameBatch, b: FrameBatch) -> np.ndarray:
        """(B, 4, 4) float64 T_{a -> b} for pairs with a earlier than b."""
        with torch.inference_mode():
            rgb_a, maps_a = self._inputs(a, self.pose_maps)
            rgb_b, maps_b = self._inputs(b, self.pose_maps)
            T = self.task.predict_relative_pose(rgb_a, rgb_b, maps_a, maps_b)
            return T.double().cpu().numpy()

    def describe(self) -> dict[str, Any]:
        m = self.config.model
        return {
            "kind": "checkpoint",
            "checkpoint": self.source,
            "stage": self.stage,
            "step": self.step,
            "preset": self.config.run.preset,
            "depth_maps": list(self.depth_maps),
            "pose_maps": list(self.pose_maps),
            "input_size": self.size,
            "depth_range": [m.min_depth, m.max_depth],
            "num_layers": m.num_layers,
            "trained_on_maps": self.maps_record,
            "device": str(self.device),
        }

    def required_maps(self) -> tuple[str, ...]:
        """Every map the networks take, depth's then pose's, without repeats."""
        return tuple(dict.fromkeys((*self.depth_maps, *self.pose_maps)))
