"""Which torch device a command runs on: one rule for prism-data maps, prism-train and prism-eval."""

from __future__ import annotations

from typing import TYPE_CHECKING

from prism.core.errors import InputError

if TYPE_CHECKING:
    import torch


def resolve_device(name: str, option: str = "--device") -> "torch.device":
    """`auto` (CUDA when available), `cpu`, `cuda` or `cuda:N`, checked against this machine.

    Raises:
        InputError naming `option`: not a device torch knows, another device type, or CUDA asked
        for where no CUDA device is available.
    """
    import torch  # here, not at the top: `prism-train --help` should not wait seconds for torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise InputError(option, f"{name!r} is not a device; expected auto, cpu, cuda or cuda:N") from None
    if device.type not in ("cpu", "cuda"):
        raise InputError(option, f"{name!r} is not a device prism runs on; expected auto, cpu, cuda or cuda:N")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(option, f"{name} asked for, but no CUDA device is available on this machine")
    return device
