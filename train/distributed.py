"""This process's place in a run: its rank among torchrun's processes, and the device it trains on.

Without torchrun (WORLD_SIZE unset or 1) a run is one process of rank 0; under it the process group
is joined here (NCCL with CUDA, else Gloo) and each rank trains on the GPU of its LOCAL_RANK.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch

from prism.core.devices import resolve_device


@dataclass
class Distributed:
    """Rank of this process, number of processes, and rank on this machine."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def distributed_from_env() -> Distributed:
    """This process's place from torchrun's environment, joining the process group if needed."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed()
    import torch.distributed as dist

    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend)
    return Distributed(dist.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0")))


def training_device(requested: str, dist: Distributed) -> torch.device:
    """The device of `requested` (run.device: "auto", "cpu", "cuda", ...); under torchrun with
    CUDA, the GPU of this rank's LOCAL_RANK, made the current one."""
    device = resolve_device(requested)
    if device.type == "cuda" and dist.world > 1:
        device = torch.device("cuda", dist.local_rank)
        torch.cuda.set_device(device)
    return device
