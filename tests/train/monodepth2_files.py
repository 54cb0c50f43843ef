"""Fake Monodepth2 weight folders for init tests (no download): the layout of mono_640x192."""

from __future__ import annotations

from pathlib import Path

import torch


def monodepth2_folder(folder: Path) -> dict[str, dict]:
    """Monodepth2's four mono_640x192 files, with its key names, built from our own modules
    (random weights: the layout and names are what matter); returns {file name: state dict}."""
    from prism.models.depth_decoder import DepthDecoder
    from prism.models.pose_decoder import PoseDecoder
    from prism.models.resnet import ResNet

    channels = (64, 64, 128, 256, 512)  # ResNet-18's feature widths
    folder.mkdir()
    torch.manual_seed(4)
    files = {
        "encoder.pth": {f"encoder.{k}": v for k, v in ResNet(18, 3, num_classes=1000).state_dict().items()},
        "depth.pth": DepthDecoder(channels).state_dict(),
        "pose_encoder.pth": {f"encoder.{k}": v for k, v in ResNet(18, 6, num_classes=1000).state_dict().items()},
        "pose.pth": PoseDecoder(channels).state_dict(),
    }
    files["encoder.pth"].update(height=192, width=640, use_stereo=False)
    for name, state in files.items():
        torch.save(state, folder / name)
    return files
