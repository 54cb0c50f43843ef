"""A run's schedule: its stages in order, the learning rate of each epoch, each epoch's sample
order, and the optimiser steps each stage takes (prism-train's progress bar).

Pure functions of the config (and the seed): a resumed run recomputes exactly the same schedule.
"""

from __future__ import annotations

from typing import Any

import torch

from prism.train.config import TrainConfig


def lr_at_epoch(config: TrainConfig, epoch: int) -> float:
    """Learning rate during epoch `epoch` (0-based): x gamma after every `step_epochs` epochs."""
    return config.optim.lr * config.optim.gamma ** (epoch // config.optim.step_epochs)


def stages_of(config: TrainConfig) -> list[str]:
    """The stages `run.stage` runs, in order ("all": 2 then 3)."""
    return {"all": ["2", "3"], "1": ["1"], "2": ["2"], "3": ["3"]}[config.run.stage]


def planned_steps(config: TrainConfig, n_samples: int, world: int = 1) -> dict[str, int]:
    """The optimiser steps each stage of the run takes in full, in the run's stage order.

    A stage runs `optim.epochs` epochs of a rank's share of the `n_samples` (every world-th),
    in batches of `optim.batch_size`; training drops a last partial batch, except when the
    share is smaller than one batch (then it is that one batch). `optim.max_steps` caps each
    stage. For the progress bar's total: an estimate only where a stage is interrupted.
    """
    per_rank = -(-n_samples // world)  # rank 0's share, the largest
    batch = config.optim.batch_size
    batches = per_rank // batch if per_rank >= batch else min(per_rank, 1)
    steps = config.optim.epochs * batches
    if config.optim.max_steps:
        steps = min(steps, config.optim.max_steps)
    return {stage: steps for stage in stages_of(config)}


def steps_done(planned: dict[str, int], payload: dict[str, Any] | None) -> dict[str, int]:
    """The steps of `planned` a resumed run has behind it: every stage before the one its
    last.pt `payload` holds in full, and that stage's `step`; none for a new run."""
    if payload is None:
        return {}
    done = {stage: steps for stage, steps in planned.items() if stage_rank(stage) < stage_rank(payload["stage"])}
    if payload["stage"] in planned:
        done[payload["stage"]] = int(payload["step"])
    return done


def epoch_order(n_samples: int, seed: int, stage: str, epoch: int, rank: int = 0, world: int = 1) -> list[int]:
    """The sample order of one epoch: seeded by (seed, stage, epoch); rank r takes every world-th."""
    generator = torch.Generator().manual_seed(seed * 1_000_003 + int(stage) * 10_007 + epoch)
    order = torch.randperm(n_samples, generator=generator).tolist()
    return order[rank::world]


def stage_rank(stage: str) -> int:
    """1, 2 or 3: the order of stages "1", "2", "3"."""
    return {"1": 1, "2": 2, "3": 3}[stage]
