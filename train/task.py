"""Tasks: what one training step computes. The loop never sees loss internals.

A task owns its networks and returns, from `step_losses(batch)`, a dict holding `loss` (the
scalar to optimise) plus detached scalars worth logging. Two tasks share one loop:

- `DepthPoseTask` (stages 2 and 3): DepthNet and PoseNet on triplets, the self-supervised
  view-synthesis loss with the maps as extra inputs; in stage 3 DepthNet is frozen (no
  gradients, eval mode so BatchNorm statistics stay put) and the edge-guided loss is added.
- `EdgeNetTask` (stage 1): DexiNed on fold labels with class-balanced BCE over its 7 outputs.
"""

from __future__ import annotations

from typing import Iterator

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from prism.train.augment import colour_jitter
from prism.train.config import TrainConfig
from prism.train.data import Batch
from prism.train.geometry import pose_vec_to_matrix
from prism.train.losses import EdgeMaps, multiscale_view_synthesis_loss, supervised_l1
from prism.models.depth_net import DepthNet
from prism.models.dexined import EdgeNet
from prism.models.pose_net import PoseNet

#: DexiNed's per-output loss weights (6 side outputs, then the fused one).
DEXINED_OUTPUT_WEIGHTS = (0.7, 0.7, 1.1, 1.1, 0.3, 0.3, 1.3)


def _to_float(frames: Tensor) -> Tensor:
    return frames.float().div_(255.0)


class DepthPoseTask(nn.Module):
    """Stages 2 and 3 of PRISM.

    Args:
        config: the run's config (model inputs, loss weights).
        stage: "2" (both networks) or "3" (PoseNet only, edge loss on).
    """

    task_name = "depth_pose"

    def __init__(self, config: TrainConfig, stage: str = "2"):
        super().__init__()
        self.config = config
        self.stage = stage
        m = config.model
        self.depth = DepthNet(m.num_layers, extra_channels=len(m.depth_maps))
        self.pose = PoseNet(m.num_layers, extra_channels_per_image=len(m.pose_maps))
        self.weights = config.loss.weights
        self.set_stage(stage)

    @property
    def required_maps(self) -> tuple[str, ...]:
        """Maps a batch must carry: the networks' inputs, plus edges when the edge loss is on."""
        names = set(self.config.model.depth_maps) | set(self.config.model.pose_maps)
        if self.uses_edge_loss:
            names.add("edge")
        return tuple(sorted(names))

    @property
    def uses_edge_loss(self) -> bool:
        edge_loss = self.config.loss.edge_loss
        return (edge_loss == "stage3" and self.stage == "3") or edge_loss == "joint"

    def set_stage(self, stage: str) -> None:
        """Stage 3 freezes DepthNet entirely: no gradients, and eval mode for its BatchNorms."""
        self.stage = stage
        frozen = stage == "3"
        for p in self.depth.parameters():
            p.requires_grad_(not frozen)
        self.train(self.training)

    def train(self, mode: bool = True) -> "DepthPoseTask":
        super().train(mode)
        if self.stage == "3":
            self.depth.eval()
        return self

    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        return (p for p in self.parameters() if p.requires_grad)

    def models(self) -> dict[str, nn.Module]:
        return {"depth": self.depth, "pose": self.pose}

    def _inputs(self, frames: Tensor, batch: Batch, names: tuple[str, ...], frame: int) -> Tensor:
        """RGB of frame `frame` (B, 3, H, W) followed by its maps `names` (B, len, H, W)."""
        parts = [frames[:, frame]]
        parts += [_to_float(batch.maps[name][:, frame : frame + 1]) for name in names]
        return torch.cat(parts, dim=1)

    def predict_depth_disparities(self, rgb: Tensor, maps: dict[str, Tensor]) -> list[Tensor]:
        """Disparities of single frames: rgb float (B, 3, H, W) [0, 1], maps {name: (B, 1, H, W) [0, 1]}."""
        x = torch.cat([rgb, *[maps[n] for n in self.config.model.depth_maps]], dim=1)
        return self.depth(x)

    def predict_relative_pose(self, rgb_a: Tensor, rgb_b: Tensor, maps_a: dict[str, Tensor], maps_b: dict[str, Tensor]) -> Tensor:
        """T_{a -> b} (B, 4, 4) for a temporally ordered pair (a earlier): maps points of camera
        a's frame into camera b's. Chain camera-to-world poses with P_b = P_a @ inv(T_{a -> b})."""
        names = self.config.model.pose_maps
        a = torch.cat([rgb_a, *[maps_a[n] for n in names]], dim=1)
        b = torch.cat([rgb_b, *[maps_b[n] for n in names]], dim=1)
        out = self.pose(a, b)
        return pose_vec_to_matrix(out.axisangle[:, 0].float(), out.translation[:, 0].float())

    def forward(self, batch: Batch, generator: torch.Generator | None = None,
                jitter_generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """The step's losses (what DDP and torch.compile wrap); see `step_losses`."""
        return self.step_losses(batch, generator, jitter_generator)

    def step_losses(self, batch: Batch, generator: torch.Generator | None = None,
                    jitter_generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Losses of one batch: {"loss": scalar to optimise, ...: detached scalars to log}.

        Args:
            batch: a triplets batch on the task's device.
            generator: automasking's tie-breaking noise (None: no noise).
            jitter_generator: CPU generator of the colour jitter (None: no jitter).
        """
        frames = _to_float(batch.frames)  # (B, F, 3, H, W), for the losses
        net_frames = frames
        if self.config.data.colour_jitter and self.training and jitter_generator is not None:
            net_frames = colour_jitter(frames, jitter_generator)
        ti = batch.target_index
        m = self.config.model
        disparities = self.depth(self._inputs(net_frames, batch, m.depth_maps, ti))
        poses, sources, source_ids = [], [], []
        for fi, sign in enumerate(batch.offsets):
            if sign == 0:
                continue
            # Temporal order into PoseNet; a source before the target needs the inverse.
            first, second = (fi, ti) if sign < 0 else (ti, fi)
            out = self.pose(self._inputs(net_frames, batch, m.pose_maps, first),
                            self._inputs(net_frames, batch, m.pose_maps, second))
            T = pose_vec_to_matrix(out.axisangle[:, 0].float(), out.translation[:, 0].float(), invert=sign < 0)
            poses.append(T)
            sources.append(frames[:, fi])
            source_ids.append(fi)
        edges = None
        if self.uses_edge_loss:
            edge = _to_float(batch.maps["edge"])
            form = "in_minimum" if self.config.loss.edge_loss == "joint" else "separate"
            edges = EdgeMaps(target=edge[:, ti : ti + 1], sources=[edge[:, fi : fi + 1] for fi in source_ids], form=form)
        result = multiscale_view_synthesis_loss(
            disparities, frames[:, ti], sources, poses, batch.K.float(),
            valid_mask=batch.valid.bool(), weights=self.weights,
            depth_range=(m.min_depth, m.max_depth), automask=self.config.loss.automask,
            generator=generator, edges=edges,
        )
        logs = result.scalars()
        total = result.total
        if self.config.loss.supervised_weight > 0 and batch.depth is not None:
            sup = supervised_l1(result.depths[0], batch.depth.float(), batch.depth > 0)
            total = total + self.config.loss.supervised_weight * sup
            logs["supervised"] = sup.detach()
        logs["loss"] = total
        return logs


def balanced_bce(logits: Tensor, labels: Tensor) -> Tensor:
    """DexiNed's class-balanced BCE: positives weighted neg/total, negatives 1.1 pos/total.

    Args:
        logits: (B, 1, H, W).
        labels: (B, 1, H, W) float in [0, 1] (the prepared labels); > 0.5 counts as positive
            for the weights.
    """
    positive = (labels > 0.5).float()
    n_pos = positive.sum(dim=(1, 2, 3), keepdim=True)
    n_total = torch.tensor(labels[0].numel(), dtype=logits.dtype, device=logits.device)
    n_neg = n_total - n_pos
    weight = torch.where(positive > 0, n_neg / n_total, 1.1 * n_pos / n_total)
    return F.binary_cross_entropy_with_logits(logits.float(), labels.float(), weight=weight, reduction="sum") / labels.shape[0]


def prepare_edge_labels(label: Tensor) -> Tensor:
    """Fold labels (0/1 uint8) to DexiNed's training targets: value, +0.2 where > 0.1, clipped to 1."""
    y = label.float()
    return torch.clamp(torch.where(y > 0.1, y + 0.2, y), max=1.0)


class EdgeNetTask(nn.Module):
    """Stage 1: DexiNed trained from scratch on fold labels (frames manifests with edge_label)."""

    task_name = "edgenet"
    required_maps: tuple[str, ...] = ()

    def __init__(self, config: TrainConfig):
        super().__init__()
        self.config = config
        self.edgenet = EdgeNet()

    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        return (p for p in self.parameters() if p.requires_grad)

    def models(self) -> dict[str, nn.Module]:
        return {"edgenet": self.edgenet}

    def forward(self, batch: Batch, generator: torch.Generator | None = None,
                jitter_generator: torch.Generator | None = None) -> dict[str, Tensor]:
        return self.step_losses(batch, generator, jitter_generator)

    def step_losses(self, batch: Batch, generator: torch.Generator | None = None,
                    jitter_generator: torch.Generator | None = None) -> dict[str, Tensor]:
        if batch.edge_label is None:
            raise ValueError("EdgeNetTask needs edge_label in the batch (a SegCol frames manifest)")
        images = _to_float(batch.frames[:, batch.target_index])
        labels = prepare_edge_labels(batch.edge_label) * batch.valid.float()
        outputs = self.edgenet(images)
        terms = [w * balanced_bce(o, labels) for w, o in zip(DEXINED_OUTPUT_WEIGHTS, outputs)]
        total = torch.stack(terms).sum()
        return {"loss": total, "fused_bce": terms[-1].detach()}
