"""The networks: ResNet encoders, Monodepth2 depth/pose decoders, DexiNed (EdgeNet), SHADeS (LumNet).

Every model's parameter names match the released weights it can start from, and every
loader returns a :class:`LoadReport` accounting for each key (see :mod:`.weights`).

Below the maps stage (prism.pipeline.maps.learned runs EdgeNet and LumNet) and the trainer.

Layer 2 of 7, beside prism.datasets (neither imports the other): imports prism.core only. The
order is written in prism.core's docstring and kept by pyproject.toml's import contracts.
"""

from prism.models.depth_decoder import DepthDecoder
from prism.models.depth_net import DepthNet
from prism.models.dexined import DexiNed, EdgeNet, load_dexined
from prism.models.lumnet import DecomposeDecoder, Decomposition, LumNet, load_shades
from prism.models.monodepth2 import load_monodepth2, load_monodepth2_encoder
from prism.models.pose_decoder import PoseDecoder
from prism.models.pose_net import PoseNet, PoseOutput
from prism.models.resnet import ResNet, ResnetEncoder, load_torchvision_resnet, widen_first_conv
from prism.models.weights import LoadReport, load_into, read_state_dict

__all__ = [
    "DecomposeDecoder",
    "Decomposition",
    "DepthDecoder",
    "DepthNet",
    "DexiNed",
    "EdgeNet",
    "LoadReport",
    "LumNet",
    "PoseDecoder",
    "PoseNet",
    "PoseOutput",
    "ResNet",
    "ResnetEncoder",
    "load_dexined",
    "load_into",
    "load_monodepth2",
    "load_monodepth2_encoder",
    "load_shades",
    "load_torchvision_resnet",
    "read_state_dict",
    "widen_first_conv",
]
