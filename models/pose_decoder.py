"""Monodepth2's pose decoder, with the key names of its released ``pose.pth``.

Monodepth2 keeps the four convolutions in an ``nn.ModuleList`` called ``net``, so its keys
are ``net.0.*`` (squeeze, 1x1, enc[-1] -> 256), ``net.1.*`` (3x3, 256 * num_input_features ->
256), ``net.2.*`` (3x3, 256 -> 256) and ``net.3.*`` (1x1, 256 -> 6 * num_frames_to_predict_for).
Its trainer builds the separate-ResNet pose decoder with ``num_input_features=1`` and
``num_frames_to_predict_for=2`` and uses only the first prediction, so ``pose.pth`` has a
12-channel ``net.3``; the defaults here match it so that file loads unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

#: Monodepth2 scales the raw output down so the initial poses are near identity.
POSE_SCALE = 0.01


class PoseDecoder(nn.Module):
    """Regresses axis-angle rotations and translations from the deepest encoder feature(s).

    Args:
        num_ch_enc: encoder feature channels (the last one is used).
        num_input_features: how many encoder outputs are concatenated (1 for a pair encoder).
        num_frames_to_predict_for: poses predicted per sample (Monodepth2: 2, first one used).
        stride: stride of the two 3x3 convolutions (1).
    """

    def __init__(
        self,
        num_ch_enc: Sequence[int],
        num_input_features: int = 1,
        num_frames_to_predict_for: int = 2,
        stride: int = 1,
    ):
        super().__init__()
        self.num_input_features = num_input_features
        self.num_frames_to_predict_for = num_frames_to_predict_for
        self.net = nn.ModuleList([
            nn.Conv2d(int(num_ch_enc[-1]), 256, 1),
            nn.Conv2d(num_input_features * 256, 256, 3, stride, 1),
            nn.Conv2d(256, 256, 3, stride, 1),
            nn.Conv2d(256, 6 * num_frames_to_predict_for, 1),
        ])
        self.relu = nn.ReLU()

    def forward(self, deepest: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """deepest: ``num_input_features`` deepest feature maps, each (B, enc[-1], h, w).

        Returns:
            axisangle (B, F, 3) and translation (B, F, 3), F = num_frames_to_predict_for,
            already multiplied by 0.01; the rotation is axis-angle (radians), first 3 outputs.
        """
        if len(deepest) != self.num_input_features:
            raise ValueError(f"expected {self.num_input_features} feature maps, got {len(deepest)}")
        x = torch.cat([self.relu(self.net[0](f)) for f in deepest], dim=1)
        x = self.relu(self.net[1](x))
        x = self.relu(self.net[2](x))
        x = self.net[3](x)
        out = POSE_SCALE * x.mean(dim=(2, 3)).view(-1, self.num_frames_to_predict_for, 6)
        return out[..., :3], out[..., 3:]
