"""What a training run writes into its folder, and how: records, checkpoints, config.yaml.

- records: every metrics record goes to the caller's `on_log`, and on the main rank to
  <out>/metrics.jsonl (one JSON object a line, sorted keys) and the TensorBoard board if open;
  `Window` sums the steps between two `train` records.
- checkpoints: written on the main rank only, after the finiteness check on every rank (so all
  ranks stop together); one file per moment, its other names hard links to it; per-epoch files
  beyond `run.keep_epochs` pruned. Each save rewrites config.yaml, whose `record` section is the
  run's record as it stands.

The names and the moments (which file when) are prism.train.loop's; see its docstring for the
folder's layout.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

from prism.train.checkpoint import StageState, link_checkpoint, save_checkpoint, weights_payload, with_resume_state
from prism.train.config import TrainConfig, save_yaml
from prism.train.step import StageRun, check_finite


@dataclass
class Window:
    """The steps since the last `train` record: summed outputs, samples, steps, start time."""

    start: float = field(default_factory=time.perf_counter)
    samples: int = 0
    steps: int = 0
    sums: dict[str, torch.Tensor] = field(default_factory=dict)

    def add(self, out: dict[str, torch.Tensor], samples: int) -> None:
        """Count one step taken: its outputs (scalars, summed on the device) and its batch size."""
        self.steps += 1
        self.samples += samples
        for k, v in out.items():
            self.sums[k] = self.sums.get(k, 0.0) + v.detach().float()


class RunFolder:
    """The run folder `out` of one process of a run.

    Args:
        config: the run's config (saved in config.yaml and every checkpoint).
        manifest: the training manifest (what made its maps goes into every checkpoint).
        is_main: this process writes files (rank 0); the others only check and report.
        on_log: called with every metrics record, on every rank.
    """

    def __init__(self, out: Path, config: TrainConfig, manifest: Any, is_main: bool,
                 on_log: Callable[[dict[str, Any]], None]):
        self.out = out
        self.config = config
        self.manifest = manifest
        self.is_main = is_main
        self.on_log = on_log
        #: What the run did so far (see prism.train.loop); in config.yaml and every checkpoint.
        self.record: dict[str, Any] = {}
        self.board = None  # prism.train.board's Board while a run is on, when TensorBoard is there
        self.last_good: str | None = None  # the last checkpoint written, named in a TrainingError
        self._maps_records: dict[tuple[str, ...], dict[str, Any]] = {}

    def write_record(self, record: dict[str, Any]) -> None:
        self.on_log(record)
        if not self.is_main:
            return
        if self.board is not None:
            self.board.record(record)
        with open(self.out / "metrics.jsonl", "a") as handle:
            handle.write(json.dumps(record, sort_keys=True) + "\n")

    def log_window(self, run: StageRun, window: Window) -> dict[str, float]:
        """Write the window's `train` record; returns its mean losses."""
        # The only host-device sync besides the finiteness check: once per log interval.
        elapsed = max(time.perf_counter() - window.start, 1e-9)
        losses = {k: float(v) / window.steps for k, v in window.sums.items()}
        self.write_record({"kind": "train", "stage": run.stage, "epoch": run.state.epoch, "step": run.state.step,
                           "lr": run.optimizer.param_groups[0]["lr"],
                           "samples_per_s": window.samples / elapsed, **losses})
        return losses

    def weights(self, task, state: StageState) -> dict[str, Any]:
        """The weights payload of `task` now (prism.train.checkpoint.weights_payload)."""
        return weights_payload(self.config, task, state, self._maps_record(task), self.record)

    def last(self, run: StageRun) -> dict[str, Any]:
        """last.pt's payload now: the weights plus what --resume needs."""
        return with_resume_state(self.weights(run.task, run.state), run.optimizer, run.state, run.generators)

    def _maps_record(self, task) -> dict[str, Any]:
        """What made each map the task reads (prism.train.map_record), read once per set of maps."""
        from prism.train.map_record import training_record

        names = tuple(task.required_maps)
        if names not in self._maps_records:
            self._maps_records[names] = training_record(self.manifest, names)
        return self._maps_records[names]

    def save(self, payload: dict[str, Any], *names: str) -> None:
        """Write `payload` once under the first name; the other names link to the same file.

        Raises:
            TrainingError: a weight or buffer of the payload is not finite (nothing is written).
        """
        self.check_finite(payload["models"], payload["stage"], payload["step"])  # on every rank: all stop
        if not self.is_main:
            return
        first = self.out / names[0]
        save_checkpoint(payload, first)
        for name in names[1:]:
            link_checkpoint(first, self.out / name)
        shown = "last.pt" if "last.pt" in names else names[0]
        self.last_good = f"{shown} (stage {payload['stage']}, step {payload['step']})"
        self.write_config()

    def check_finite(self, models: dict[str, dict[str, torch.Tensor]], stage: str, step: int) -> None:
        """prism.train.step.check_finite, naming this run's learning rate and last good checkpoint."""
        check_finite(models, stage, step, self.config.optim.lr, self.last_good)

    def prune_epochs(self, stage: str, epoch: int) -> None:
        """Delete the stage's per-epoch checkpoints older than the newest `run.keep_epochs`
        (the one of `epoch` just written included)."""
        if not self.is_main:
            return
        keep_from = epoch - self.config.run.keep_epochs + 1
        for path in (self.out / "checkpoints").glob(f"stage{stage}_epoch*.pt"):
            number = path.stem.rpartition("_epoch")[2]
            if number.isdigit() and int(number) < keep_from:
                path.unlink()

    def write_config(self) -> None:
        if self.is_main:
            save_yaml(self.config, self.out / "config.yaml", self.record)
