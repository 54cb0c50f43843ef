"""One optimiser step of a stage, and the non-finite guard around it.

The step: the batch to the device (and flipped, with `data.flip`), the task's forward under
autocast, backward, the gradient norm, and Adam's step, unless the loss or the gradients are not
finite: then the step is skipped (a `skipped_step` record) and `run.max_bad_steps` of them in a row
stop the run. Networks whose weights or buffers are no longer finite stop it too (`check_finite`,
also run before every checkpoint is written), with a TrainingError naming the step and the last
good checkpoint. prism.train.loop calls `take_step` once per batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch

from prism.core.errors import PrismError
from prism.train.checkpoint import StageState, first_nonfinite
from prism.train.config import TrainConfig
from prism.train.data import Batch, ManifestDataset
from prism.train.flip import flip_batch, flip_draws

if TYPE_CHECKING:  # the folder the step's records go to; run_folder imports this module
    from prism.train.run_folder import RunFolder


class TrainingError(PrismError):
    """Training cannot go on (too many non-finite steps in a row, weights no longer finite).

    Exit code 1, not 2: every input passed its checks; the run failed while training.
    """

    exit_code = 1


@dataclass
class StageRun:
    """One stage while it trains: its task, the model the steps call (the task, wrapped for DDP or
    compiled), data, optimiser, generators, position, and the loop's counters."""

    stage: str
    task: torch.nn.Module
    model: torch.nn.Module
    dataset: ManifestDataset
    val_plan: tuple[bool, bool] | None
    optimizer: torch.optim.Optimizer
    generators: dict[str, torch.Generator]
    state: StageState
    params: list[torch.Tensor]
    bad_in_row: int = 0
    last_losses: dict[str, float] = field(default_factory=dict)


def check_finite(models: dict[str, dict[str, torch.Tensor]], stage: str, step: int, lr: float,
                 last_good: str | None) -> None:
    """Raise unless every weight and buffer of `models` (network name -> state dict) is finite.

    Args:
        lr: the configured learning rate, named in the advice.
        last_good: the last checkpoint written ("last.pt (stage 2, step 8)"), or None.

    Raises:
        TrainingError: naming the first tensor that is not, the step and `last_good`.
    """
    bad = first_nonfinite(models)
    if bad is not None:
        raise TrainingError(
            f"stage {stage}, after step {step}: {bad} is no longer finite (lower the learning rate, "
            f"now {lr:g}, or check the data); stopped without writing it, so "
            + (f"the last good checkpoint stays: {last_good}" if last_good else
               "the run leaves no checkpoint (none was written before this step)"))


def take_step(run: StageRun, batch: Batch, config: TrainConfig, device: torch.device, autocast: bool,
              folder: RunFolder) -> tuple[dict[str, torch.Tensor], Batch] | None:
    """One optimiser step on `batch`: its outputs and the batch on the device, or None when the
    loss or the gradients were not finite (the step is skipped and recorded in `folder`).

    Args:
        autocast: run the forward under bfloat16 autocast.

    Raises:
        TrainingError: `run.max_bad_steps` skipped steps in a row, or weights no longer finite.
    """
    cfg, state, optimizer = config, run.state, run.optimizer
    # Drawn from the CPU indices before the copy: no device sync.
    flips = flip_draws(cfg.run.seed, run.stage, state.epoch, batch.index) if cfg.data.flip else None
    batch = batch.to(device, non_blocking=True)
    if flips is not None:
        batch = flip_batch(batch, flips.to(device, non_blocking=True))
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
        out = run.model(batch, run.generators["automask"], run.generators["jitter"])
    loss = out["loss"]
    state.step_in_epoch += 1
    optimizer.zero_grad(set_to_none=True)
    # Backward before the check: under DDP every rank must take part in the gradients'
    # all-reduce, and a rank's non-finite loss reaches every rank's gradients.
    loss.backward()
    grads = [p.grad for p in run.params if p.grad is not None]
    norm = torch.nn.utils.get_total_norm(grads) if grads else torch.zeros((), device=loss.device)
    # One scalar sync per step: a non-finite loss or gradient must not reach the weights
    # (a gradient norm that overflows is treated as non-finite: its step would be as wild).
    if not bool(torch.isfinite(loss.detach()) & torch.isfinite(norm)):
        run.bad_in_row += 1
        reason = "non-finite loss" if not bool(torch.isfinite(loss.detach())) else "non-finite gradients"
        folder.write_record({"kind": "skipped_step", "stage": run.stage, "epoch": state.epoch,
                             "step": state.step, "reason": reason, "in_a_row": run.bad_in_row})
        optimizer.zero_grad(set_to_none=True)
        # A forward in train mode updates BatchNorm's statistics, skipped step or not.
        folder.check_finite({n: m.state_dict() for n, m in run.task.models().items()}, run.stage, state.step)
        if run.bad_in_row >= cfg.run.max_bad_steps:
            raise TrainingError(f"{run.bad_in_row} steps in a row with a non-finite loss or gradients at "
                                f"step {state.step}; lower the learning rate or check the data")
        return None
    run.bad_in_row = 0
    optimizer.step()
    state.step += 1
    return out, batch
