"""Checkpoints: one file holding everything needed to rebuild and resume a run.

Built here (`weights_payload`, `with_resume_state`) and restored here (`restore`), so what a
checkpoint holds is written in one place. What prism.train.loop writes in every checkpoint
(epoch checkpoints, best-stage<S>.pt, stage<S>.pt, init.pt with --save-init, last.pt): the
weights payload, what prism-eval and `--init checkpoint:FILE` read,

    {"format": "prism-checkpoint/1", "version": ..., "config": {...}, "task": "depth_pose" | "edgenet",
     "stage": "2", "models": {"depth": state_dict, "pose": state_dict},
     "epoch": completed epochs of the stage, "step": optimiser steps of the stage (0 in init.pt),
     "best": lowest validation value so far (inf without one), "best_metric": its name or None,
     "maps": what made each map the task reads (prism.train.map_record),
     "record": the run's record as of this checkpoint (init spec and weight sha256s, the stages,
               stage 3's start checkpoint and the rule that chose it; the `record` section of
               config.yaml)}

and in last.pt alone, what `--resume` needs besides: "optimizer": state_dict (Adam's two
moments per trained weight: twice the trained networks' size), "step_in_epoch": steps into the
next epoch, "rng": {"automask": ByteTensor, "jitter": ByteTensor}. No checkpoint holds a
non-finite weight or buffer: the loop checks with `first_nonfinite` before every write and stops
the run instead.

Written to a temporary file in the same folder and swapped in with `os.replace`, so a crash
mid-write never leaves a truncated checkpoint. Loaded with `weights_only=True`: a checkpoint is
data, never code, and a pickle that tries to run code is refused.
"""

from __future__ import annotations

import copy
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from prism.core.errors import InputError
from prism.core.version import __version__
from prism.models.weights import CHECKPOINT_FORMAT, read_weights_file


@dataclass
class StageState:
    """Where a stage stands: completed epochs, steps within the current epoch, total steps, and
    the best validation value so far (with its metric's name)."""

    stage: str
    epoch: int = 0
    step_in_epoch: int = 0
    step: int = 0
    best: float = math.inf
    best_metric: str | None = None


def weights_payload(config: Any, task: Any, state: StageState, maps: dict[str, Any],
                    record: dict[str, Any]) -> dict[str, Any]:
    """The payload of every checkpoint: the networks and what they are (what evaluation and
    `--init checkpoint:FILE` read).

    Args:
        config: the run's TrainConfig (stored as its dict).
        task: the training task (its `task_name` and its networks' state dicts).
        state: the stage's position and best value.
        maps: what made each map the task reads (prism.train.map_record).
        record: the run's record, copied (the loop goes on changing its own).
    """
    return {
        "config": config.to_dict(),
        "task": task.task_name,
        "stage": state.stage,
        "models": {name: m.state_dict() for name, m in task.models().items()},
        "epoch": state.epoch,
        "step": state.step,
        "best": state.best,
        "best_metric": state.best_metric,
        "maps": maps,
        "record": copy.deepcopy(record),
    }


def with_resume_state(weights: dict[str, Any], optimizer: torch.optim.Optimizer, state: StageState,
                   generators: dict[str, torch.Generator]) -> dict[str, Any]:
    """last.pt's payload: `weights` (a `weights_payload`) plus what --resume needs."""
    return {
        **weights,
        "optimizer": optimizer.state_dict(),
        "step_in_epoch": state.step_in_epoch,
        "rng": {name: g.get_state() for name, g in generators.items()},
    }


def restore(payload: dict[str, Any], task: Any, optimizer: torch.optim.Optimizer,
            generators: dict[str, torch.Generator]) -> StageState:
    """Put a last.pt `payload` (a `with_resume_state` payload) back: the networks' weights, the optimiser,
    the generators' states; returns the stage's position."""
    for name, module in task.models().items():
        module.load_state_dict(payload["models"][name])
    optimizer.load_state_dict(payload["optimizer"])
    for name, g in generators.items():
        g.set_state(payload["rng"][name])
    return StageState(payload["stage"], payload["epoch"], payload["step_in_epoch"], payload["step"],
                      payload["best"], payload.get("best_metric"))


def save_checkpoint(payload: dict[str, Any], path: Path) -> None:
    """Write `payload` (plus format and version) to `path` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": CHECKPOINT_FORMAT, "version": __version__, **payload}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(payload, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def link_checkpoint(source: Path, path: Path) -> None:
    """Make `path` another name of the checkpoint `source`, atomically (no second write).

    A checkpoint is about 100 MB at the default network size; the epoch file, stage<S>.pt and
    best-stage<S>.pt of one moment are the same bytes, so they share them through a hard link
    (a copy where the file system has no links).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.link.tmp")
    if tmp.exists():
        tmp.unlink()
    try:
        os.link(source, tmp)
    except OSError:
        import shutil

        shutil.copyfile(source, tmp)
    os.replace(tmp, path)


def first_nonfinite(models: dict[str, dict[str, torch.Tensor]]) -> str | None:
    """The name ("pose.decoder.net.3.bias") of the first floating-point tensor of `models`
    ({network: state_dict}) holding a NaN or an infinity, or None when all are finite.

    One host-device sync for all tensors, so it is cheap enough before every checkpoint.
    """
    named = [(f"{net}.{key}", t) for net, state in models.items() for key, t in state.items()
             if torch.is_tensor(t) and t.is_floating_point()]
    if not named:
        return None
    finite = torch.stack([torch.isfinite(t).all().to(named[0][1].device) for _, t in named])
    if bool(finite.all()):
        return None
    return named[int((~finite).nonzero()[0, 0])][0]


def load_weights_file(path: Path, map_location: str | torch.device = "cpu") -> Any:
    """torch.load with weights_only=True; one clear InputError for anything that is not plain data."""
    return read_weights_file(path, map_location)


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load and check a prism checkpoint (format key and required fields)."""
    payload = load_weights_file(path, map_location)
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise InputError(path, f"not a prism checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})")
    for key in ("config", "models", "task"):
        if key not in payload:
            raise InputError(path, f"checkpoint has no {key!r} entry")
    return payload
