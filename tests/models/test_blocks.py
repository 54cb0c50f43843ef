"""The up-convolution trunk both Monodepth2-style decoders share (depth, SHADeS albedo)."""

from __future__ import annotations

import torch

from prism.models.blocks import ConvBlock, upconv_blocks, upconv_decode, upsample2

ENC = (64, 64, 128, 256, 512)
DEC = (16, 32, 64, 128, 256)


def features(h: int = 64, w: int = 96) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    return [torch.randn(2, c, h // 2 ** (k + 1), w // 2 ** (k + 1), generator=g) for k, c in enumerate(ENC)]


def test_upconv_blocks_follow_monodepth2s_channel_layout():
    blocks = upconv_blocks(ENC, DEC)
    shapes = [tuple(b.conv.conv.weight.shape[:2]) for b in blocks]
    # (out, in) per block: level i = 4..0, first block then the block after the skip concat.
    assert shapes == [(256, 512), (256, 256 + 256), (128, 256), (128, 128 + 128), (64, 128), (64, 64 + 64),
                      (32, 64), (32, 32 + 64), (16, 32), (16, 16)]
    assert all(isinstance(b, ConvBlock) for b in blocks)


def test_upconv_decode_reports_every_level_and_returns_full_resolution():
    torch.manual_seed(0)
    blocks = upconv_blocks(ENC, DEC)
    feats = features()
    seen = []
    out = upconv_decode(blocks, feats, lambda i, x: seen.append((i, tuple(x.shape))))
    assert seen == [(i, (2, DEC[i], 64 // 2 ** i, 96 // 2 ** i)) for i in (4, 3, 2, 1, 0)]
    # Against the recurrence written out by hand.
    x = feats[4]
    for i in range(4, -1, -1):
        x = upsample2(blocks[2 * (4 - i)](x))
        if i > 0:
            x = torch.cat([x, feats[i - 1]], dim=1)
        x = blocks[2 * (4 - i) + 1](x)
    assert torch.equal(out, x)
