"""PoseNet: Monodepth2's separate pose ResNet on a pair of frames, with optional extra channels.

The two frames enter in temporal order, each as an image block ``[RGB, A]`` (A: the extra
map channels of that frame), concatenated per block: ``[RGB_a, A_a, RGB_b, A_b]``. (The
reference code interleaves the channels of the two frames wrongly; per-block is what a
widened pretrained first convolution expects, see :mod:`prism.models.resnet`.)
As in Monodepth2, the pair is always fed in temporal order (earlier frame first); for a
source frame before the target, Monodepth2 inverts the resulting transform. Turning
(axisangle, translation) into a 4x4 transform, and that inversion, belong to the geometry code.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from prism.core.errors import ShapeError
from prism.models.pose_decoder import PoseDecoder
from prism.models.resnet import ResnetEncoder


class PoseOutput(NamedTuple):
    """axisangle (B, 1, 3) radians, translation (B, 1, 3) in the network's depth units."""

    axisangle: torch.Tensor
    translation: torch.Tensor


class PoseNet(nn.Module):
    """Pair pose network: ResNet encoder on 2 stacked frames + Monodepth2 pose decoder.

    Args:
        num_layers: ResNet depth (18, 34, 50).
        extra_channels_per_image: map channels after each frame's RGB (0, or 1 for PE / PL).

    Submodules ``encoder`` (keys ``encoder.encoder.*``; conv1 takes 2 * (3 + extra) channels)
    and ``decoder`` (:class:`PoseDecoder`, keys ``decoder.net.*``; predicts 2 poses and the
    first is used, as Monodepth2) load from ``pose_encoder.pth`` and ``pose.pth``.
    """

    num_images = 2

    def __init__(self, num_layers: int = 18, extra_channels_per_image: int = 0):
        super().__init__()
        if extra_channels_per_image < 0:
            raise ValueError(f"extra_channels_per_image must be >= 0, got {extra_channels_per_image}")
        self.extra_channels_per_image = extra_channels_per_image
        self.encoder = ResnetEncoder(
            num_layers, self.num_images * self.channels_per_image, num_images=self.num_images, normalize=True
        )
        self.decoder = PoseDecoder(self.encoder.num_ch_enc, num_input_features=1, num_frames_to_predict_for=2)

    @property
    def channels_per_image(self) -> int:
        return 3 + self.extra_channels_per_image

    def forward(self, frame_a: torch.Tensor, frame_b: torch.Tensor) -> PoseOutput:
        """frame_a, frame_b: (B, 3 + extra, H, W) in temporal order, RGB then maps, in [0, 1].

        Returns :class:`PoseOutput` (axisangle, translation), each (B, 1, 3).
        """
        want = f"(B, {self.channels_per_image}, H, W)"
        for name, frame in (("frame_a", frame_a), ("frame_b", frame_b)):
            if frame.ndim != 4 or frame.shape[1] != self.channels_per_image:
                raise ShapeError(f"PoseNet {name}", want, tuple(frame.shape))
        if frame_a.shape != frame_b.shape:
            raise ShapeError("PoseNet frame_b", f"same shape as frame_a {tuple(frame_a.shape)}", tuple(frame_b.shape))
        features = self.encoder(torch.cat([frame_a, frame_b], dim=1))
        axisangle, translation = self.decoder([features[-1]])
        return PoseOutput(axisangle[:, :1], translation[:, :1])
