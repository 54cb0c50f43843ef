"""DepthNet: Monodepth2's ResNet encoder and depth decoder, with optional extra input channels.

PRISM feeds a map (luminance or edges, in [0, 1]) as a 4th channel after RGB; only the
first convolution widens. The encoder applies Monodepth2's (x - 0.45) / 0.225 to every
channel, the maps included.
"""

from __future__ import annotations

import torch
from torch import nn

from prism.core.errors import ShapeError
from prism.models.depth_decoder import DepthDecoder
from prism.models.resnet import ResnetEncoder

#: The encoder downsamples by 32 and the decoder concatenates skips: sides must divide by 32.
SIDE_MULTIPLE = 32


class DepthNet(nn.Module):
    """Single-image depth network.

    Args:
        num_layers: ResNet depth (18, 34, 50).
        extra_channels: map channels after RGB (0 for RGB only, 1 for DL / DE).

    Submodules ``encoder`` (:class:`ResnetEncoder`, keys ``encoder.encoder.*``) and
    ``decoder`` (:class:`DepthDecoder`, keys ``decoder.decoder.*``) are filled from
    Monodepth2's ``encoder.pth`` and ``depth.pth`` by
    :func:`prism.models.monodepth2.load_monodepth2`.
    """

    def __init__(self, num_layers: int = 18, extra_channels: int = 0):
        super().__init__()
        if extra_channels < 0:
            raise ValueError(f"extra_channels must be >= 0, got {extra_channels}")
        self.extra_channels = extra_channels
        self.encoder = ResnetEncoder(num_layers, 3 + extra_channels, num_images=1, normalize=True)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc)

    @property
    def in_channels(self) -> int:
        return 3 + self.extra_channels

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x: (B, 3 + extra_channels, H, W), RGB then maps, in [0, 1]; H, W multiples of 32.

        Returns four sigmoid disparities; index s is scale s, (B, 1, H / 2^s, W / 2^s).
        Convert with :func:`prism.train.geometry.disp_to_depth`.
        """
        if x.ndim != 4 or x.shape[1] != self.in_channels or x.shape[2] % SIDE_MULTIPLE or x.shape[3] % SIDE_MULTIPLE:
            raise ShapeError("DepthNet input", f"(B, {self.in_channels}, H, W) with H, W multiples of 32", tuple(x.shape))
        return self.decoder(self.encoder(x))
