"""LumNet: the SHADeS decomposition network (albedo + shading); its shading is PRISM's luminance.

Key names come from the public IID-SfMLearner code (bobo909/IID-SfmLearner,
``networks/decompose_decoder.py`` and ``networks/resnet_encoder.py``), on which SHADeS builds;
the SHADeS repository itself was not in the searchable index. A public SHADeS++ fork
(mkwak13/SHADeSpp, whose README is SHADeS's) has the same decoder plus one extra 1x1 head
(``decoder.14``, a specular mask); ``specular_mask_head=True`` builds it so such files load too.
Released weights: ``decompose_encoder.pth`` (a Monodepth2 ResnetEncoder state dict:
``encoder.conv1.weight`` ... and the unused ImageNet classifier ``encoder.fc.*``, which is
skipped and reported) and ``decompose.pth`` (``decoder.<k>.*``).

Architecture (ResNet-18 encoder on the raw [0, 1] RGB image, no mean/std normalisation):

* albedo decoder, Monodepth2-style with channels ``dec = (32, 64, 64, 128, 256)``: for level
  i = 4..0, ``decoder[2(4-i)]`` ConvBlock (enc[4] if i == 4 else dec[i+1] -> dec[i]), nearest
  upsampling x2, concatenation with encoder feature i-1 (i > 0), ``decoder[2(4-i)+1]``
  ConvBlock (-> dec[i]); then ``decoder[12]``, a reflection-padded 3x3 conv 32 -> 3, sigmoid:
  the albedo (B, 3, H, W).
* shading head: ``decoder[10]`` ConvBlock on the first encoder feature (64 -> 32, at H/2),
  nearest upsampling x2, concatenated (shading features first) with the albedo decoder's
  full-resolution features (32), ``decoder[11]`` ConvBlock (64 -> 32), ``decoder[13]`` a 1x1
  conv 32 -> 1, sigmoid: the shading (B, 1, H, W) — the luminance map.
* optional ``decoder[14]``: 1x1 conv 32 -> 1 on the albedo features, sigmoid (SHADeS++ mask).

A ConvBlock's weight is ``decoder.k.conv.conv.weight``, the albedo head's
``decoder.12.conv.weight``, the 1x1 heads' ``decoder.13.weight`` / ``decoder.14.weight``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import torch
from torch import nn

from prism.core.errors import InputError, ShapeError
from prism.models.blocks import Conv3x3, ConvBlock, upconv_blocks, upconv_decode, upsample2
from prism.models.resnet import ResnetEncoder, encoder_file_skip_rule
from prism.models.weights import LoadReport, load_into, read_state_dict

#: Albedo decoder channels per level (level 0 = full resolution).
NUM_CH_DEC = (32, 64, 64, 128, 256)
SIDE_MULTIPLE = 32


class Decomposition(NamedTuple):
    """albedo (B, 3, H, W) and shading (B, 1, H, W) in [0, 1]; specular_mask (B, 1, H, W) or None."""

    albedo: torch.Tensor
    shading: torch.Tensor
    specular_mask: torch.Tensor | None = None


class DecomposeDecoder(nn.Module):
    """Albedo decoder and shading head on ResnetEncoder features (see the module docstring)."""

    def __init__(self, num_ch_enc: Sequence[int], specular_mask_head: bool = False):
        super().__init__()
        if len(num_ch_enc) != 5:
            raise ValueError(f"num_ch_enc must list 5 feature channels, got {list(num_ch_enc)}")
        enc = tuple(int(c) for c in num_ch_enc)
        blocks = upconv_blocks(enc, NUM_CH_DEC)                     # 0-9: the albedo decoder
        blocks.append(ConvBlock(enc[0], NUM_CH_DEC[0]))            # 10: shading, on feature 0
        blocks.append(ConvBlock(2 * NUM_CH_DEC[0], NUM_CH_DEC[0]))  # 11: shading after the concat
        blocks.append(Conv3x3(NUM_CH_DEC[0], 3))                    # 12: albedo head
        blocks.append(nn.Conv2d(NUM_CH_DEC[0], 1, kernel_size=1))   # 13: shading head
        if specular_mask_head:
            blocks.append(nn.Conv2d(NUM_CH_DEC[0], 1, kernel_size=1))  # 14: SHADeS++ mask head
        self.specular_mask_head = specular_mask_head
        self.decoder = nn.ModuleList(blocks)

    def forward(self, features: Sequence[torch.Tensor]) -> Decomposition:
        """features: the encoder's five maps. Returns the :class:`Decomposition` at full resolution."""
        x = upconv_decode(self.decoder, features)
        albedo = torch.sigmoid(self.decoder[12](x))
        s = upsample2(self.decoder[10](features[0]))
        s = self.decoder[11](torch.cat([s, x], dim=1))
        shading = torch.sigmoid(self.decoder[13](s))
        mask = torch.sigmoid(self.decoder[14](x)) if self.specular_mask_head else None
        return Decomposition(albedo, shading, mask)


class LumNet(nn.Module):
    """SHADeS decomposition network: RGB [0, 1] -> albedo and shading (the luminance map).

    Args:
        num_layers: ResNet depth of the encoder (SHADeS: 18).
        specular_mask_head: build the extra mask head of the SHADeS++ fork (``decoder.14``).

    Submodules: ``encoder`` (ResnetEncoder with ``normalize=False``, keys
    ``encoder.encoder.*``) and ``decoder`` (DecomposeDecoder, keys ``decoder.decoder.*``),
    filled by :func:`load_shades` from ``decompose_encoder.pth`` and ``decompose.pth``.
    """

    def __init__(self, num_layers: int = 18, specular_mask_head: bool = False):
        super().__init__()
        self.encoder = ResnetEncoder(num_layers, 3, num_images=1, normalize=False)
        self.decoder = DecomposeDecoder(self.encoder.num_ch_enc, specular_mask_head)

    def forward(self, images: torch.Tensor) -> Decomposition:
        """images: (B, 3, H, W) RGB in [0, 1], H and W multiples of 32."""
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[2] % SIDE_MULTIPLE or images.shape[3] % SIDE_MULTIPLE:
            raise ShapeError("LumNet input", "(B, 3, H, W) with H, W multiples of 32", tuple(images.shape))
        return self.decoder(self.encoder(images))

    def luminance(self, images: torch.Tensor) -> torch.Tensor:
        """The shading map (B, 1, H, W) in [0, 1] (the reference feeds it x 255; we store [0, 1])."""
        return self(images).shading


def load_shades(
    lumnet: LumNet,
    folder: str | Path | None = None,
    *,
    encoder_path: str | Path | None = None,
    decoder_path: str | Path | None = None,
    strict: bool = True,
) -> dict[str, LoadReport]:
    """Fill ``lumnet`` from SHADeS's ``decompose_encoder.pth`` and ``decompose.pth``.

    Give the ``folder`` holding both, or each path explicitly (explicit paths win).

    Returns:
        Reports keyed "decompose_encoder.pth" and "decompose.pth".

    Raises:
        InputError: a file is absent or unreadable, a wrong shape (key and both shapes
            named), or (strict) missing/unexpected keys (e.g. a ``decoder.14`` mask head the
            model was built without).
    """
    if encoder_path is None or decoder_path is None:
        if folder is None:
            raise InputError("load_shades", "give the weights folder or both file paths")
        folder = Path(folder)
        encoder_path = encoder_path or folder / "decompose_encoder.pth"
        decoder_path = decoder_path or folder / "decompose.pth"
    enc_state = read_state_dict(encoder_path)
    return {
        "decompose_encoder.pth": load_into(
            lumnet.encoder, enc_state, source=encoder_path, skip=encoder_file_skip_rule(enc_state), strict=strict),
        "decompose.pth": load_into(lumnet.decoder, read_state_dict(decoder_path), source=decoder_path, strict=strict),
    }
