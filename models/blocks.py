"""Small convolution blocks shared by the Monodepth2-style decoders (depth, SHADeS decomposition).

Their module nesting reproduces the key names of Monodepth2's saved decoders: a
:class:`ConvBlock` stores its weight as ``conv.conv.weight`` and a bare :class:`Conv3x3` as
``conv.weight``. Both decoders start with the same ten up-convolutions (`upconv_blocks`, run
by `upconv_decode`) and differ only in the heads they put on the levels' features.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn


class Conv3x3(nn.Module):
    """3x3 convolution on a reflection-padded input: (B, C_in, H, W) -> (B, C_out, H, W).

    Reflection padding (not zeros) avoids dark borders in dense predictions.
    """

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        # padding_mode="reflect" equals a ReflectionPad2d(1) before an unpadded conv.
        self.conv = nn.Conv2d(int(in_channels), int(out_channels), 3, padding=1, padding_mode="reflect")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class ConvBlock(nn.Module):
    """:class:`Conv3x3` followed by ELU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nonlin(self.conv(x))


def upsample2(x: torch.Tensor) -> torch.Tensor:
    """Nearest-neighbour upsampling by 2: (B, C, H, W) -> (B, C, 2H, 2W)."""
    return F.interpolate(x, scale_factor=2, mode="nearest")


def upconv_blocks(num_ch_enc: Sequence[int], num_ch_dec: Sequence[int]) -> list[nn.Module]:
    """The ten up-convolution ConvBlocks of a Monodepth2-style decoder, in its key order.

    For level i = 4, 3, 2, 1, 0 (deepest first): block 2(4-i) maps enc[4] (i == 4) or dec[i+1]
    channels to dec[i]; block 2(4-i)+1 maps dec[i] plus the skip enc[i-1] (i > 0) to dec[i].

    Args:
        num_ch_enc: channels of the encoder's five feature maps (shallow first).
        num_ch_dec: the decoder's channels per level (level 0 = full resolution).
    """
    blocks: list[nn.Module] = []
    for i in range(4, -1, -1):
        blocks.append(ConvBlock(num_ch_enc[4] if i == 4 else num_ch_dec[i + 1], num_ch_dec[i]))
        blocks.append(ConvBlock(num_ch_dec[i] + (num_ch_enc[i - 1] if i > 0 else 0), num_ch_dec[i]))
    return blocks


def upconv_decode(decoder: Sequence[nn.Module], features: Sequence[torch.Tensor],
                  on_level: Callable[[int, torch.Tensor], None] | None = None) -> torch.Tensor:
    """Run the `upconv_blocks` (the first ten of `decoder`) on the encoder's five features.

    Level i = 4..0: block 2(4-i), nearest upsampling x2, concatenation with feature i-1
    (i > 0), block 2(4-i)+1. `on_level(i, x)` is called with each level's output as it is made
    (for per-scale heads), x of shape (B, dec[i], H / 2^i, W / 2^i) for an H x W input.

    Returns:
        The level-0 (full-resolution) features, (B, dec[0], H, W).
    """
    x = features[4]
    for i in range(4, -1, -1):
        k = 2 * (4 - i)
        x = upsample2(decoder[k](x))
        if i > 0:
            x = torch.cat([x, features[i - 1]], dim=1)
        x = decoder[k + 1](x)
        if on_level is not None:
            on_level(i, x)
    return x
