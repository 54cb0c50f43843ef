"""Monodepth2's depth decoder, with the key names of its released ``depth.pth``.

Monodepth2 keeps its convolutions in one ``nn.ModuleList`` called ``decoder`` (built from an
OrderedDict keyed by tuples), so its saved keys are ``decoder.<index>.*``. The index layout,
reproduced here (level ``i`` runs 4, 3, 2, 1, 0 from the deepest feature up):

=========  ==========================  ===========================================
index      block                       channels (ResNet-18 encoder)
=========  ==========================  ===========================================
2(4-i)     upconv (i, 0): ConvBlock    in: enc[4]=512 if i == 4 else dec[i+1]; out dec[i]
2(4-i)+1   upconv (i, 1): ConvBlock    in: dec[i] + enc[i-1] (skip, i > 0); out dec[i]
10 + s     dispconv s: Conv3x3         dec[s] -> 1, for scales s = 0, 1, 2, 3
=========  ==========================  ===========================================

with ``dec = (16, 32, 64, 128, 256)``. A ConvBlock's weight is ``decoder.k.conv.conv.weight``,
a dispconv's ``decoder.k.conv.weight``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from prism.models.blocks import Conv3x3, upconv_blocks, upconv_decode

#: Decoder channels per level (level 0 = full resolution).
NUM_CH_DEC = (16, 32, 64, 128, 256)
NUM_SCALES = 4


class DepthDecoder(nn.Module):
    """Upsampling decoder with skips producing sigmoid disparities at four scales.

    Args:
        num_ch_enc: channels of the encoder's five feature maps (``ResnetEncoder.num_ch_enc``).
        num_output_channels: channels of each disparity map (1).
    """

    def __init__(self, num_ch_enc: Sequence[int], num_output_channels: int = 1):
        super().__init__()
        if len(num_ch_enc) != 5:
            raise ValueError(f"num_ch_enc must list 5 feature channels, got {list(num_ch_enc)}")
        self.num_ch_enc = tuple(int(c) for c in num_ch_enc)
        blocks = upconv_blocks(self.num_ch_enc, NUM_CH_DEC)
        for s in range(NUM_SCALES):
            blocks.append(Conv3x3(NUM_CH_DEC[s], num_output_channels))
        self.decoder = nn.ModuleList(blocks)

    def forward(self, features: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """features: the encoder's five maps (shallow first).

        Returns four disparity maps in (0, 1), index = scale: scale s is
        (B, 1, H / 2^s, W / 2^s) for an encoder input of H x W (multiples of 32).
        """
        disps: list[torch.Tensor | None] = [None] * NUM_SCALES

        def disparity_head(i: int, x: torch.Tensor) -> None:
            if i < NUM_SCALES:
                disps[i] = torch.sigmoid(self.decoder[10 + i](x))

        upconv_decode(self.decoder, features, disparity_head)
        return disps  # type: ignore[return-value]
