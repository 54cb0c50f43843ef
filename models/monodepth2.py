"""Loading Monodepth2's released weights (e.g. ``mono_640x192``) into DepthNet and PoseNet.

The folder holds four plain state dicts:

* ``encoder.pth``: the depth ResnetEncoder, keys ``encoder.conv1.weight`` ... plus the unused
  ImageNet classifier ``encoder.fc.*`` and the training metadata ``height``, ``width``,
  ``use_stereo`` (plain values, not tensors) — both skipped and reported;
* ``depth.pth``: the depth decoder, keys ``decoder.<k>.conv(.conv).weight/bias``;
* ``pose_encoder.pth``: the pose ResnetEncoder, ``conv1`` over 6 channels (two RGB frames),
  plus ``encoder.fc.*``;
* ``pose.pth``: the pose decoder, keys ``net.0`` ... ``net.3``.

Extra input channels are added to ``conv1`` as :func:`prism.models.resnet.widen_first_conv`
documents: the depth encoder's 3-channel kernel is kept (1 image) and each extra channel starts
as the mean RGB kernel; the pose encoder's two RGB blocks are kept and each image block gains
extra channels equal to its own block's mean RGB kernel.
"""

from __future__ import annotations

from pathlib import Path

from prism.core.errors import InputError
from prism.models.depth_net import DepthNet
from prism.models.pose_net import PoseNet
from prism.models.resnet import ResnetEncoder, encoder_file_skip_rule, first_conv_adapter
from prism.models.weights import LoadReport, load_into, read_state_dict

#: The files of a Monodepth2 weights folder.
FILES = ("encoder.pth", "depth.pth", "pose_encoder.pth", "pose.pth")
def load_monodepth2_encoder(encoder: ResnetEncoder, path: str | Path, *, extra_init: str = "mean",
                            strict: bool = True) -> LoadReport:
    """Load Monodepth2's ``encoder.pth`` or ``pose_encoder.pth`` into a ResnetEncoder, widening conv1."""
    state = read_state_dict(path)
    return load_into(
        encoder, state, source=path, skip=encoder_file_skip_rule(state),
        adapters={"encoder.conv1.weight": first_conv_adapter(encoder, extra_init)}, strict=strict,
    )


def load_monodepth2(
    depth_net: DepthNet | None,
    pose_net: PoseNet | None,
    folder: str | Path,
    *,
    extra_init: str = "mean",
    strict: bool = True,
) -> dict[str, LoadReport]:
    """Fill ``depth_net`` and/or ``pose_net`` from a Monodepth2 weights folder.

    Args:
        depth_net: receives ``encoder.pth`` and ``depth.pth`` (None: not loaded).
        pose_net: receives ``pose_encoder.pth`` and ``pose.pth`` (None: not loaded).
        folder: the folder holding the files (e.g. ``mono_640x192/``).
        extra_init: how extra input channels start, "mean" (the mean RGB kernel) or "zero".
        strict: raise on missing/unexpected keys (True) or only report them (False).

    Returns:
        One :class:`LoadReport` per file loaded, keyed by file name.

    Raises:
        InputError: a file is absent or unreadable, a tensor has the wrong shape (key and
            both shapes named), or (strict) keys are missing or unexpected.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "Monodepth2 weights folder not found")
    reports: dict[str, LoadReport] = {}
    if depth_net is not None:
        reports["encoder.pth"] = load_monodepth2_encoder(
            depth_net.encoder, folder / "encoder.pth", extra_init=extra_init, strict=strict)
        reports["depth.pth"] = load_into(
            depth_net.decoder, read_state_dict(folder / "depth.pth"), source=folder / "depth.pth", strict=strict)
    if pose_net is not None:
        reports["pose_encoder.pth"] = load_monodepth2_encoder(
            pose_net.encoder, folder / "pose_encoder.pth", extra_init=extra_init, strict=strict)
        reports["pose.pth"] = load_into(
            pose_net.decoder, read_state_dict(folder / "pose.pth"), source=folder / "pose.pth", strict=strict)
    return reports
