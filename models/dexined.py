"""DexiNed (Dense Extreme Inception Network for edge detection) and the EdgeNet wrapper.

The architecture and the module names follow the official PyTorch implementation
(xavysp/DexiNed, ``model.py``), so an official checkpoint such as ``10_model.pth`` (a plain
state dict) loads with ``strict=True``. Its structure:

* ``block_1``: two 3x3 conv + BN + ReLU, 3 -> 32 (stride 2) -> 64;
  ``block_2``: 64 -> 128 -> 128 (no final ReLU). Max-pool (3x3, stride 2) after blocks 2-4.
* ``dblock_3`` .. ``dblock_6``: dense blocks of 2, 3, 3, 3 layers (``denselayerN``: ReLU on the
  input, then 3x3 conv padding 2 + BN + ReLU + 3x3 conv padding 0 + BN; the output is averaged
  with a second input carried through the block), channels 128->256, 256->512, 512->512,
  512->256.
* ``side_1`` .. ``side_5`` and ``pre_dense_2`` .. ``pre_dense_6``: 1x1 conv + BN skip paths
  ("SingleConvBlock"). ``side_5`` is built but unused by the official forward pass; it is kept
  so the checkpoint's keys match.
* ``up_block_1`` .. ``up_block_6``: per side output, ``up_scale`` stages (1, 1, 2, 3, 4, 4) of
  1x1 conv (to 16 channels, 1 in the last stage) + ReLU + transposed conv (kernel
  2^up_scale, stride 2, padding 2^(up_scale-1) - 1), each stage doubling the size; keys
  ``up_block_k.features.<3i>`` (conv) and ``.features.<3i+2>`` (transposed conv).
* ``block_cat``: 1x1 conv fusing the 6 side outputs into one (a SingleConvBlock whose BN is
  built but not applied, as in the official code; kept for the keys).

Output: 7 logit maps (B, 1, H, W), the six side outputs then the fused one; sigmoid outside.
Input: BGR, 0-255, minus the mean (103.939, 116.779, 123.68); sides a multiple of 16 (the
network downsamples by 16 and its transposed convolutions double exactly).
:class:`EdgeNet` does that conversion from our RGB frames, pads to a multiple of 16 and crops
back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from prism.core.errors import InputError, ShapeError
from prism.models.weights import LoadReport, load_into, read_state_dict, strip_prefix

#: Per-channel mean subtracted from the BGR 0-255 input (B, G, R order).
BGR_MEAN = (103.939, 116.779, 123.68)
#: Sides of DexiNed's input must be multiples of this.
SIDE_MULTIPLE = 16
NUM_OUTPUTS = 7


class SingleConvBlock(nn.Module):
    """1x1 conv (with stride) followed by BatchNorm unless ``use_bn`` is False (the BN exists anyway)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int, use_bn: bool = True):
        super().__init__()
        self.use_bn = use_bn
        self.conv = nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=True)
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        return self.bn(x) if self.use_bn else x


class DoubleConvBlock(nn.Module):
    """3x3 conv + BN + ReLU, 3x3 conv + BN (+ ReLU if ``use_act``)."""

    def __init__(self, in_channels: int, mid_channels: int, out_channels: int | None = None,
                 stride: int = 1, use_act: bool = True):
        super().__init__()
        out_channels = mid_channels if out_channels is None else out_channels
        self.use_act = use_act
        self.conv1 = nn.Conv2d(in_channels, mid_channels, 3, padding=1, stride=stride)
        self.bn1 = nn.BatchNorm2d(mid_channels)
        self.conv2 = nn.Conv2d(mid_channels, out_channels, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.bn1(self.conv1(x)))
        x = self.bn2(self.conv2(x))
        return self.relu(x) if self.use_act else x


class DenseLayer(nn.Sequential):
    """ReLU(x1) -> conv1 (3x3, pad 2) -> norm1 -> relu1 -> conv2 (3x3, pad 0) -> norm2; mean with x2.

    The padding pair (2, then 0) keeps the size, as the official layer does.
    """

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.add_module("conv1", nn.Conv2d(in_channels, out_channels, 3, padding=2, bias=True))
        self.add_module("norm1", nn.BatchNorm2d(out_channels))
        self.add_module("relu1", nn.ReLU())
        self.add_module("conv2", nn.Conv2d(out_channels, out_channels, 3, bias=True))
        self.add_module("norm2", nn.BatchNorm2d(out_channels))

    def forward(self, pair: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        x1, x2 = pair
        new = super().forward(F.relu(x1))
        return 0.5 * (new + x2), x2


class DenseBlock(nn.Sequential):
    """``num_layers`` DenseLayers named ``denselayer1``...; carries the second input through."""

    def __init__(self, num_layers: int, in_channels: int, out_channels: int):
        super().__init__()
        for i in range(num_layers):
            self.add_module(f"denselayer{i + 1}", DenseLayer(in_channels, out_channels))
            in_channels = out_channels


class UpConvBlock(nn.Module):
    """Upsample a side feature by 2^up_scale to one logit channel (``features``: a Sequential)."""

    hidden_channels = 16

    def __init__(self, in_channels: int, up_scale: int):
        super().__init__()
        kernel = 2 ** up_scale
        pad = 2 ** (up_scale - 1) - 1  # with stride 2: out = 2 * in exactly
        layers: list[nn.Module] = []
        for i in range(up_scale):
            out_channels = 1 if i == up_scale - 1 else self.hidden_channels
            layers += [
                nn.Conv2d(in_channels, out_channels, 1),
                nn.ReLU(),
                nn.ConvTranspose2d(out_channels, out_channels, kernel, stride=2, padding=pad),
            ]
            in_channels = out_channels
        self.features = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


def _init_dexined(module: nn.Module) -> None:
    """Xavier-normal kernels, zero biases; single-output transposed convs N(0, 0.1) (as the official init)."""
    if isinstance(module, nn.ConvTranspose2d):
        if module.weight.shape[1] == 1:
            nn.init.normal_(module.weight, std=0.1)
        else:
            nn.init.xavier_normal_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Conv2d):
        nn.init.xavier_normal_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


class DexiNed(nn.Module):
    """The DexiNed network: (B, 3, H, W) BGR mean-subtracted -> 7 logit maps (B, 1, H, W).

    H and W must be multiples of 16 (use :class:`EdgeNet` for any size and for RGB input).
    """

    def __init__(self):
        super().__init__()
        self.block_1 = DoubleConvBlock(3, 32, 64, stride=2)
        self.block_2 = DoubleConvBlock(64, 128, use_act=False)
        self.dblock_3 = DenseBlock(2, 128, 256)
        self.dblock_4 = DenseBlock(3, 256, 512)
        self.dblock_5 = DenseBlock(3, 512, 512)
        self.dblock_6 = DenseBlock(3, 512, 256)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)

        self.side_1 = SingleConvBlock(64, 128, 2)
        self.side_2 = SingleConvBlock(128, 256, 2)
        self.side_3 = SingleConvBlock(256, 512, 2)
        self.side_4 = SingleConvBlock(512, 512, 1)
        self.side_5 = SingleConvBlock(512, 256, 1)  # unused in forward, kept for the checkpoint keys

        self.pre_dense_2 = SingleConvBlock(128, 256, 2)
        self.pre_dense_3 = SingleConvBlock(128, 256, 1)
        self.pre_dense_4 = SingleConvBlock(256, 512, 1)
        self.pre_dense_5 = SingleConvBlock(512, 512, 1)
        self.pre_dense_6 = SingleConvBlock(512, 256, 1)

        self.up_block_1 = UpConvBlock(64, 1)
        self.up_block_2 = UpConvBlock(128, 1)
        self.up_block_3 = UpConvBlock(256, 2)
        self.up_block_4 = UpConvBlock(512, 3)
        self.up_block_5 = UpConvBlock(512, 4)
        self.up_block_6 = UpConvBlock(256, 4)
        self.block_cat = SingleConvBlock(6, 1, stride=1, use_bn=False)

        self.apply(_init_dexined)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x: (B, 3, H, W), H and W multiples of 16. Returns 7 logits (B, 1, H, W), fused last."""
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % SIDE_MULTIPLE or x.shape[3] % SIDE_MULTIPLE:
            raise ShapeError("DexiNed input", "(B, 3, H, W) with H, W multiples of 16", tuple(x.shape))
        b1 = self.block_1(x)                                   # H/2, 64
        b1_side = self.side_1(b1)                              # H/4, 128
        b2 = self.block_2(b1)                                  # H/2, 128
        b2_down = self.maxpool(b2)                             # H/4
        b2_add = b2_down + b1_side
        b2_side = self.side_2(b2_add)                          # H/8, 256

        b3, _ = self.dblock_3((b2_add, self.pre_dense_3(b2_down)))   # H/4, 256
        b3_down = self.maxpool(b3)                             # H/8
        b3_add = b3_down + b2_side
        b3_side = self.side_3(b3_add)                          # H/16, 512

        b2_half = self.pre_dense_2(b2_down)                    # H/8, 256
        b4, _ = self.dblock_4((b3_add, self.pre_dense_4(b3_down + b2_half)))  # H/8, 512
        b4_down = self.maxpool(b4)                             # H/16
        b4_add = b4_down + b3_side
        b4_side = self.side_4(b4_add)                          # H/16, 512

        b5, _ = self.dblock_5((b4_add, self.pre_dense_5(b4_down)))   # H/16, 512
        b5_add = b5 + b4_side
        b6, _ = self.dblock_6((b5_add, self.pre_dense_6(b5)))       # H/16, 256

        sides = [
            self.up_block_1(b1), self.up_block_2(b2), self.up_block_3(b3),
            self.up_block_4(b4), self.up_block_5(b5), self.up_block_6(b6),
        ]
        fused = self.block_cat(torch.cat(sides, dim=1))
        return sides + [fused]


def load_dexined(model: "DexiNed | EdgeNet", path: str | Path, *, strict: bool = True) -> LoadReport:
    """Load an official DexiNed checkpoint (plain state dict, e.g. ``10_model.pth``) into ``model``.

    A ``module.`` prefix (a checkpoint saved from DataParallel) is removed and reported.

    Raises:
        InputError: unreadable file, a wrong shape (key and both shapes named), or (strict)
            missing/unexpected keys.
    """
    net = model.dexined if isinstance(model, EdgeNet) else model
    state, renamed = strip_prefix(read_state_dict(path), "module.")
    return load_into(net, state, source=path, strict=strict, renamed=renamed)


class EdgeNet(nn.Module):
    """DexiNed behind our image convention: RGB frames in, edge maps in [0, 1] out.

    Input: (B, 3, H, W) RGB, float in [0, 1] or uint8 in [0, 255] (:meth:`from_frames` turns
    store frames (N, H, W, 3) uint8 into that). Any H, W: the sides are padded (edge
    replication) to a multiple of 16 and the outputs cropped back.
    The network is ``dexined`` (keys ``dexined.block_1...``); load official weights with
    :func:`load_dexined`.
    """

    def __init__(self):
        super().__init__()
        self.dexined = DexiNed()
        self.register_buffer("bgr_mean", torch.tensor(BGR_MEAN).view(1, 3, 1, 1), persistent=False)

    @staticmethod
    def from_frames(frames: np.ndarray) -> torch.Tensor:
        """Store frames (N, H, W, 3) uint8 RGB -> (N, 3, H, W) uint8 tensor."""
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ShapeError("frames", "(N, H, W, 3) uint8", tuple(frames.shape))
        return torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2)

    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """RGB (B, 3, H, W) [0, 1] float or uint8 -> BGR 0-255 minus the mean, padded to multiples of 16."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ShapeError("EdgeNet input", "(B, 3, H, W) RGB", tuple(images.shape))
        if images.dtype == torch.uint8:
            x = images.to(self.bgr_mean.dtype)
        elif images.is_floating_point():
            if images.numel() and float(images.max()) > 1.0 + 1e-3:
                raise InputError("EdgeNet input", "float images must be RGB in [0, 1] (pass uint8 for 0-255)")
            x = images.to(self.bgr_mean.dtype) * 255.0
        else:
            raise InputError("EdgeNet input", f"expected float in [0, 1] or uint8, got {images.dtype}")
        x = x.flip(1) - self.bgr_mean  # RGB -> BGR, then the official mean
        h, w = x.shape[-2:]
        pad_h, pad_w = (-h) % SIDE_MULTIPLE, (-w) % SIDE_MULTIPLE
        if pad_h or pad_w:
            x = F.pad(x, (0, pad_w, 0, pad_h), mode="replicate")
        return x

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images: (B, 3, H, W) RGB. Returns the 7 logit maps (B, 1, H, W), fused last (for training)."""
        h, w = images.shape[-2:]
        return [out[..., :h, :w] for out in self.dexined(self.prepare(images))]

    def edge_map(self, images: torch.Tensor, output: str = "mean") -> torch.Tensor:
        """Edge probability map (B, 1, H, W) in [0, 1].

        Args:
            images: (B, 3, H, W) RGB, float [0, 1] or uint8.
            output: "mean" — each of the 7 outputs through a sigmoid, min-max normalised per
                image (over the H x W crop), then averaged (the PRISM reference's edge maps);
                "fused" — the sigmoid of the fused output.
        """
        if output not in ("mean", "fused"):
            raise ValueError(f"output must be 'mean' or 'fused', got {output!r}")
        logits = self(images)
        if output == "fused":
            return torch.sigmoid(logits[-1])
        maps = torch.sigmoid(torch.cat(logits, dim=1))        # (B, 7, H, W)
        lo = maps.amin(dim=(2, 3), keepdim=True)
        hi = maps.amax(dim=(2, 3), keepdim=True)
        normalised = (maps - lo) / (hi - lo).clamp_min(1e-12)  # a constant map becomes 0
        return normalised.mean(dim=1, keepdim=True).clamp(0.0, 1.0)
