"""ResNet-18/34/50 with torchvision's parameter names, any number of input channels.

The module tree is laid out so that ``state_dict()`` keys are exactly torchvision's
(``conv1.weight``, ``bn1.running_mean``, ``layer1.0.conv1.weight``,
``layer2.0.downsample.0.weight``, ..., ``fc.weight``): torchvision-format weight files load by
name. ``fc`` exists only when ``num_classes`` is given; encoders have none.

:class:`ResnetEncoder` is the Monodepth2-style encoder: it holds the ResNet as ``encoder`` (so
its keys are ``encoder.conv1.weight``..., the names in Monodepth2's ``encoder.pth``) and
returns the five feature maps (after ``relu``, ``layer1``, ``layer2``, ``layer3``, ``layer4``).

Widening the first convolution (:func:`widen_first_conv`): an encoder that takes
``num_images`` frames, each an image block ``[R, G, B, A_1..A_e]`` (extra channels after
RGB, blocks in temporal order: ``[RGB_a, A_a, RGB_b, A_b]``), gets its ``conv1`` kernels from
a pretrained 3-channel kernel ``W`` as follows (Monodepth2's convention for the RGB part):

* RGB kernels: ``W`` tiled once per image block and divided by ``num_images``;
* each extra channel: the mean of the RGB kernels, ``W.mean(over RGB)``, divided by
  ``num_images`` too (``extra_init="mean"``), or zero (``extra_init="zero"``).

So for ``num_images`` equal frames whose extra channels are zero, the widened convolution
gives exactly the original 3-channel response; an extra channel ``a`` adds
``conv(a, mean RGB kernel)`` per frame, i.e. it responds like a grey image of value ``a``.
A source kernel that already has one RGB block per image (Monodepth2's ``pose_encoder.pth``,
6 channels for 2 frames) keeps its blocks as they are and only gains the extra channels
(each the mean of its own block's RGB kernels).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from prism.core.errors import ShapeError
from prism.models.weights import LoadReport, SkipRule, add_prefix, load_into, read_state_dict

#: Monodepth2's input normalisation, applied to every channel: (x - 0.45) / 0.225.
MONODEPTH2_MEAN = 0.45
MONODEPTH2_STD = 0.225


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (ResNet-18/34)."""

    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carrying the stride, as torchvision >= 0.4), 1x1 expand x4 (ResNet-50)."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


#: num_layers -> (block type, blocks per stage), as in the ResNet paper and torchvision.
ARCHITECTURES: dict[int, tuple[type[nn.Module], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
}


class ResNet(nn.Module):
    """A ResNet whose state-dict keys are torchvision's.

    Args:
        num_layers: 18, 34 or 50.
        in_channels: channels of the input image (3 for RGB; more for stacked frames or maps).
        num_classes: size of the classifier ``fc``; None (default) builds no classifier.

    ``features(x)`` returns the five maps an encoder uses; ``forward(x)`` returns class logits
    (B, num_classes), or the pooled (B, C) features when there is no classifier.
    """

    def __init__(self, num_layers: int = 18, in_channels: int = 3, num_classes: int | None = None):
        super().__init__()
        if num_layers not in ARCHITECTURES:
            raise ValueError(f"num_layers must be one of {sorted(ARCHITECTURES)}, got {num_layers}")
        if in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {in_channels}")
        block, counts = ARCHITECTURES[num_layers]
        self.num_layers = num_layers
        self.in_channels = in_channels
        self.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self._inplanes = 64
        self.layer1 = self._make_layer(block, 64, counts[0], stride=1)
        self.layer2 = self._make_layer(block, 128, counts[1], stride=2)
        self.layer3 = self._make_layer(block, 256, counts[2], stride=2)
        self.layer4 = self._make_layer(block, 512, counts[3], stride=2)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512 * block.expansion, num_classes) if num_classes is not None else None
        #: channels of the five feature maps returned by :meth:`features`.
        self.feature_channels: tuple[int, ...] = (64,) + tuple(c * block.expansion for c in (64, 128, 256, 512))
        self._init_weights()

    def _make_layer(self, block: type[nn.Module], planes: int, count: int, stride: int) -> nn.Sequential:
        downsample = None
        out_channels = planes * block.expansion
        if stride != 1 or self._inplanes != out_channels:
            # torchvision's names: downsample.0 (1x1 conv), downsample.1 (BatchNorm)
            downsample = nn.Sequential(
                nn.Conv2d(self._inplanes, out_channels, 1, stride=stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )
        layers = [block(self._inplanes, planes, stride, downsample)]
        self._inplanes = out_channels
        layers += [block(self._inplanes, planes) for _ in range(1, count)]
        return nn.Sequential(*layers)

    def _init_weights(self) -> None:
        # torchvision's initialisation, so training from scratch behaves as users expect.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The five feature maps of x (B, in_channels, H, W).

        Returns, for H and W multiples of 32: (B, 64, H/2, W/2), (B, c1, H/4, W/4),
        (B, c2, H/8, W/8), (B, c3, H/16, W/16), (B, c4, H/32, W/32) with
        ``(64, c1, ..., c4) == feature_channels``.
        """
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.flatten(self.avgpool(self.features(x)[-1]), 1)
        return pooled if self.fc is None else self.fc(pooled)


class ResnetEncoder(nn.Module):
    """Monodepth2-style ResNet encoder returning five feature maps.

    Args:
        num_layers: 18, 34 or 50.
        in_channels: total input channels, ``num_images * channels_per_image``; each image
            block is RGB followed by its extra channels.
        num_images: frames stacked in the input (1 for DepthNet and LumNet, 2 for PoseNet);
            used to lay out a widened first convolution when pretrained weights are loaded.
        normalize: apply Monodepth2's ``(x - 0.45) / 0.225`` to every input channel inside
            the encoder (DepthNet, PoseNet). LumNet (SHADeS) uses the raw [0, 1] image:
            ``normalize=False``.

    Attributes:
        encoder: the :class:`ResNet` (no classifier); its keys start with ``encoder.``.
        num_ch_enc: channels of the five feature maps, e.g. (64, 64, 128, 256, 512) for
            ResNet-18/34 and (64, 256, 512, 1024, 2048) for ResNet-50.
    """

    def __init__(self, num_layers: int = 18, in_channels: int = 3, *, num_images: int = 1, normalize: bool = True):
        super().__init__()
        if num_images < 1 or in_channels % num_images != 0 or in_channels // num_images < 3:
            raise ValueError(
                f"in_channels ({in_channels}) must be num_images ({num_images}) blocks of at least 3 channels (RGB first)"
            )
        self.num_images = num_images
        self.channels_per_image = in_channels // num_images
        self.in_channels = in_channels
        self.normalize = normalize
        self.encoder = ResNet(num_layers, in_channels, num_classes=None)
        self.num_ch_enc: tuple[int, ...] = self.encoder.feature_channels

    @property
    def extra_channels_per_image(self) -> int:
        return self.channels_per_image - 3

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x: (B, in_channels, H, W), RGB and maps in [0, 1]. Returns the five maps (see ResNet.features)."""
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ShapeError("encoder input", f"(B, {self.in_channels}, H, W)", tuple(x.shape))
        if self.normalize:
            x = (x - MONODEPTH2_MEAN) / MONODEPTH2_STD
        return self.encoder.features(x)


def widen_first_conv(
    weight: torch.Tensor,
    num_images: int,
    channels_per_image: int,
    extra_init: str = "mean",
) -> tuple[torch.Tensor, str]:
    """Widen a pretrained first-conv kernel to ``num_images`` blocks of [RGB, extras].

    Args:
        weight: (O, 3, k, k), a single-image RGB kernel (torchvision, Monodepth2's
            ``encoder.pth``), or (O, 3 * num_images, k, k), one RGB block per image
            (Monodepth2's ``pose_encoder.pth``).
        num_images: image blocks in the target input.
        channels_per_image: channels of each block (3 + extra channels).
        extra_init: "mean" (each extra channel = the mean RGB kernel of its block) or "zero".

    Returns:
        The (O, num_images * channels_per_image, k, k) kernel and a sentence describing it.
        A 3-channel source is tiled per block and divided by ``num_images`` (so are the extra
        channels, being the mean of the divided RGB kernels); see the module docstring.

    Raises:
        ValueError: the source channel count fits neither layout, or extra_init is unknown.
    """
    if extra_init not in ("mean", "zero"):
        raise ValueError(f"extra_init must be 'mean' or 'zero', got {extra_init!r}")
    if weight.ndim != 4:
        raise ValueError(f"expected a 4-d conv kernel, got {weight.ndim} dimensions")
    extra = channels_per_image - 3
    if extra < 0:
        raise ValueError(f"channels_per_image must be >= 3, got {channels_per_image}")
    src = weight.shape[1]
    if src == 3:
        rgb_blocks = [weight / num_images] * num_images
        how = f"RGB kernels tiled x{num_images} / {num_images}"
    elif src == 3 * num_images:
        rgb_blocks = list(torch.split(weight, 3, dim=1))
        how = f"{num_images} RGB blocks kept"
    else:
        raise ValueError(f"source has {src} input channels; expected 3 or 3 x {num_images} images")
    blocks = []
    for rgb in rgb_blocks:
        blocks.append(rgb)
        if extra:
            seed = rgb.mean(dim=1, keepdim=True) if extra_init == "mean" else torch.zeros_like(rgb[:, :1])
            blocks.append(seed.expand(-1, extra, -1, -1))
    widened = torch.cat(blocks, dim=1).contiguous()
    if extra:
        how += f", {extra} extra {'channel' if extra == 1 else 'channels'} per image from the " + (
            "mean RGB kernel" if extra_init == "mean" else "zero kernel")
    return widened, f"{tuple(weight.shape)} -> {tuple(widened.shape)}: {how}"


def first_conv_adapter(encoder: ResnetEncoder, extra_init: str = "mean"):
    """An adapter (see :mod:`prism.models.weights`) widening conv1 for ``encoder``'s layout."""

    def adapt(value: torch.Tensor, want: torch.Size) -> tuple[torch.Tensor, str]:
        if value.shape[0] != want[0] or value.shape[2:] != want[2:]:
            raise ValueError("only the input-channel dimension can differ")
        return widen_first_conv(value, encoder.num_images, encoder.channels_per_image, extra_init)

    return adapt


#: Plain values Monodepth2-style trainers store in ``encoder.pth`` beside the weights.
ENCODER_METADATA_KEYS = ("height", "width", "use_stereo")


def encoder_file_skip_rule(state: Mapping[str, object], prefix: str = "encoder.") -> SkipRule:
    """Skip rule for a ResnetEncoder file: the ImageNet classifier (``<prefix>fc.*``), which an
    encoder does not have, and Monodepth2's training metadata (``height``, ``width``,
    ``use_stereo``); the reasons quote the metadata values."""

    def rule(key: str) -> str | None:
        if key in ENCODER_METADATA_KEYS and not isinstance(state.get(key), torch.Tensor):
            return f"training metadata ({key}={state[key]!r}), not a weight"
        if key.startswith(prefix + "fc."):
            return "ImageNet classifier head: not part of an encoder"
        return None

    return rule


def load_torchvision_resnet(
    encoder: ResnetEncoder,
    path: str | Path,
    *,
    extra_init: str = "mean",
    strict: bool = True,
) -> LoadReport:
    """Load a torchvision-format ResNet file (``conv1.weight``, ..., ``fc.bias``) into ``encoder``.

    The classifier is skipped (reported); ``conv1`` is widened to the encoder's layout with
    :func:`widen_first_conv` when the encoder takes more than one 3-channel image.

    Raises:
        InputError: unreadable file, a tensor of the wrong shape (the message names the key
            and both shapes), or (``strict``) missing/unexpected keys — e.g. a ResNet-50 file
            into a ResNet-18 encoder.
    """
    state = add_prefix(read_state_dict(path), "encoder.")
    return load_into(
        encoder,
        state,
        source=path,
        skip=encoder_file_skip_rule(state),
        adapters={"encoder.conv1.weight": first_conv_adapter(encoder, extra_init)},
        strict=strict,
    )

