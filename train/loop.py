"""The training loop: one loop, two tasks, stages run in order, resumable to the step.

Run folder:

    <out>/config.yaml                 the full config of the run, and its `record` section
    <out>/metrics.jsonl               one line per log interval and per validation
    <out>/checkpoints/stage2_epoch001.pt ...
                                      the weights at the end of each epoch: the newest
                                      `run.keep_epochs` of each stage (--keep-epochs; older ones
                                      are deleted as new ones are written)
    <out>/stage2.pt, stage3.pt        the final weights of each stage
    <out>/init.pt                     the networks before the first step, with `run.save_init`
                                      (--save-init) only
    <out>/last.pt                     the latest state (end of every epoch, and on Ctrl-C): the only
                                      file with what --resume needs (optimiser, generators, position)
    <out>/best-stage2.pt, best-stage3.pt
                                      each stage's best validation (with a validation manifest: loss,
                                      or depth abs_rel when ground truth exists; the checkpoint's
                                      "best_metric" names which, see prism.train.validate)
    <out>/tensorboard/                TensorBoard events, when the optional package is installed

Every file but last.pt is weights only (prism.train.checkpoint: the networks, config, task,
stage, step, maps and record; what prism-eval loads): Adam's two moments per trained weight would
triple a stage-2 file (107 MB of weights at the default size, 322 MB with them), and only
--resume reads them. Files of one moment share their bytes through hard links.

Stage 3 of a `--stage all` run starts from stage 2's best-stage2.pt when a validation manifest
chose one, else from stage 2's last weights (stage2.pt); the rule, the file and its sha256 are
recorded. The record (config.yaml's `record` section, and the `record` entry of every
checkpoint) says what the run is (e.g. a Table 3 row), the init (spec, or "random", and the
sha256 of each weight file read), and per stage: what it trains, whether the edge-guided loss
is on, its best checkpoint, whether it finished, and stage 3's start.

Non-finite numbers: a step whose loss or gradients are not finite is skipped (logged as
`skipped_step`); `run.max_bad_steps` of them in a row, or networks whose weights or buffers are
no longer finite, stop the run with a TrainingError naming the step, and no checkpoint holding
them is written: the last one written stays the last good one.

Determinism: the data order of epoch e is a permutation drawn from a generator seeded with
seed + e (and the stage); colour jitter and automask noise come from generators whose states are
checkpointed, and flips from (seed, stage, epoch, sample index), so `--resume` continues exactly
where the run stopped.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch
from torch.utils.data import DataLoader

from prism.core.errors import InputError, PrismError
from prism.train.checkpoint import (
    StageState,
    first_nonfinite,
    link_checkpoint,
    load_checkpoint,
    restore,
    with_resume_state,
    save_checkpoint,
    weights_payload,
)
from prism.train.config import TrainConfig, from_dict, save_yaml
from prism.train.board import open_board, preview_disparity
from prism.train.data import Batch, ManifestDataset, collate
from prism.core.devices import resolve_device
from prism.train.flip import flip_batch, flip_draws
from prism.train.init import start_weights
from prism.train.depth_metrics import DepthOptions
from prism.train.task import DepthPoseTask, EdgeNetTask
from prism.train.schedule import epoch_order, lr_at_epoch, stage_rank, stages_of
from prism.train.validate import Validation, plan, validate

log = logging.getLogger(__name__)


class TrainingError(PrismError):
    """Training cannot go on (too many non-finite steps in a row, weights no longer finite).

    Exit code 1, not 2: every input passed its checks; the run failed while training.
    """

    exit_code = 1


def _worker_init(_: int) -> None:
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    # Ctrl-C reaches the whole process group: a worker that died of it would break the loader
    # before the main process could save last.pt. The main process alone handles it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def build_task(config: TrainConfig, stage: str) -> torch.nn.Module:
    return EdgeNetTask(config) if stage == "1" else DepthPoseTask(config, stage)


@dataclass
class _StageRun:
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


@dataclass
class _Window:
    """The steps since the last `train` record: summed outputs, samples, steps, start time."""

    start: float = field(default_factory=time.perf_counter)
    samples: int = 0
    steps: int = 0
    sums: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass
class Distributed:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _distributed_from_env() -> Distributed:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed()
    import torch.distributed as dist

    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend)
    return Distributed(dist.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0")))


class Trainer:
    """Runs the stages of a config into its run folder.

    Args:
        config: the validated run config.
        manifest: the loaded training manifest.
        val_manifest: optional loaded validation manifest.
        on_log: called with every metrics record (the CLI updates its progress bar).
        record: entries the caller adds to the run's record (e.g. "official_test_clips", see
            prism.manifests.official); the trainer's own keys win.
    """

    def __init__(self, config: TrainConfig, manifest: Any, val_manifest: Any = None,
                 on_log: Callable[[dict[str, Any]], None] | None = None, record: dict[str, Any] | None = None):
        self.config = config
        self.manifest = manifest
        self.val_manifest = val_manifest
        self.on_log = on_log or (lambda record: None)
        self.out = Path(config.run.out)
        self.dist = _distributed_from_env()
        device = resolve_device(config.run.device)
        if device.type == "cuda" and self.dist.world > 1:
            device = torch.device("cuda", self.dist.local_rank)
            torch.cuda.set_device(device)
        self.device = device
        precision = config.run.precision
        self.autocast = (precision == "bf16") or (precision == "auto" and device.type == "cuda")
        self._interrupted = False
        self._board = None
        self._resume_payload: dict[str, Any] | None = None
        self._maps_records: dict[tuple[str, ...], dict[str, Any]] = {}
        #: What the run did so far (see the module docstring); in config.yaml and every checkpoint.
        self.record: dict[str, Any] = {}
        self._caller_record = dict(record or {})
        self._last_good: str | None = None  # the last checkpoint written, named in a TrainingError

    # --- pieces ------------------------------------------------------------------------------

    def _dataset(self, manifest: Any, task: torch.nn.Module) -> ManifestDataset:
        return ManifestDataset(
            manifest,
            maps=task.required_maps,
            size=self.config.data.size,
            ground_truth=self.config.loss.supervised_weight > 0 or manifest is self.val_manifest,
            edge_labels=isinstance(task, EdgeNetTask),
        )

    def _loader(self, dataset: ManifestDataset, order: list[int], train: bool = True) -> DataLoader:
        """Batches of `order`; training drops a last partial batch (BatchNorm), validation keeps it."""
        workers = self.config.data.workers
        return DataLoader(
            dataset,
            batch_size=self.config.optim.batch_size,
            sampler=order,
            num_workers=workers,
            collate_fn=collate,
            pin_memory=self.device.type == "cuda",
            drop_last=train and len(order) >= self.config.optim.batch_size,
            worker_init_fn=_worker_init if workers else None,
            multiprocessing_context="spawn" if workers else None,
            persistent_workers=False,
        )

    def _write_record(self, record: dict[str, Any]) -> None:
        self.on_log(record)
        if not self.dist.is_main:
            return
        if self._board is not None:
            self._board.record(record)
        with open(self.out / "metrics.jsonl", "a") as handle:
            handle.write(json.dumps(record, sort_keys=True) + "\n")

    def _weights(self, task, state: StageState) -> dict[str, Any]:
        """The weights payload of `task` now (prism.train.checkpoint.weights_payload)."""
        return weights_payload(self.config, task, state, self._maps_record(task), self.record)

    def _last(self, run: _StageRun) -> dict[str, Any]:
        """last.pt's payload now: the weights plus what --resume needs."""
        return with_resume_state(self._weights(run.task, run.state), run.optimizer, run.state, run.generators)

    def _prune_epochs(self, stage: str, epoch: int) -> None:
        """Delete the stage's per-epoch checkpoints older than the newest `run.keep_epochs`
        (the one of `epoch` just written included)."""
        if not self.dist.is_main:
            return
        keep_from = epoch - self.config.run.keep_epochs + 1
        for path in (self.out / "checkpoints").glob(f"stage{stage}_epoch*.pt"):
            number = path.stem.rpartition("_epoch")[2]
            if number.isdigit() and int(number) < keep_from:
                path.unlink()

    def _maps_record(self, task) -> dict[str, Any]:
        """What made each map the task reads (prism.train.map_record), read once per set of maps."""
        from prism.train.map_record import training_record

        names = tuple(task.required_maps)
        if names not in self._maps_records:
            self._maps_records[names] = training_record(self.manifest, names)
        return self._maps_records[names]

    def _save(self, payload: dict[str, Any], *names: str) -> None:
        """Write `payload` once under the first name; the other names link to the same file.

        Raises:
            TrainingError: a weight or buffer of the payload is not finite (nothing is written).
        """
        self._check_finite(payload["models"], payload["stage"], payload["step"])  # on every rank: all stop
        if not self.dist.is_main:
            return
        first = self.out / names[0]
        save_checkpoint(payload, first)
        for name in names[1:]:
            link_checkpoint(first, self.out / name)
        shown = "last.pt" if "last.pt" in names else names[0]
        self._last_good = f"{shown} (stage {payload['stage']}, step {payload['step']})"
        self._write_config()

    def _check_finite(self, models: dict[str, dict[str, torch.Tensor]], stage: str, step: int) -> None:
        bad = first_nonfinite(models)
        if bad is not None:
            raise TrainingError(
                f"stage {stage}, after step {step}: {bad} is no longer finite (lower the learning rate, "
                f"now {self.config.optim.lr:g}, or check the data); stopped without writing it, so "
                + (f"the last good checkpoint stays: {self._last_good}" if self._last_good else
                   "the run leaves no checkpoint (none was written before this step)"))

    def _write_config(self) -> None:
        if self.dist.is_main:
            save_yaml(self.config, self.out / "config.yaml", self.record)

    def _new_record(self, init: str | None) -> dict[str, Any]:
        from prism.train.presets import configuration_of, run_description

        return {**copy.deepcopy(self._caller_record),
                "description": run_description(self.config), "configuration": configuration_of(self.config),
                "stages_planned": stages_of(self.config), "stages_run": [],
                # the files and their sha256 once they are read (prism.train.init.start_weights)
                "init": {"spec": init or "random", "files": {}}, "stages": {}}

    # --- running -----------------------------------------------------------------------------

    def run(self, resume: bool = False, init: str | None = None) -> dict[str, Any]:
        """Train every stage of the config; returns a summary (steps, last losses, paths)."""
        # Checked before anything is written, so a mistaken --resume changes nothing.
        resume_payload = self.resume_state() if resume else None
        self.out.mkdir(parents=True, exist_ok=True)
        # The init spec fills the first stage run here; stage 3 after stage 2 starts from stage 2's
        # best or last checkpoint (prism.train.init.stage3_start).
        init = init if init is not None else self.config.model.init
        self.record = self._new_record(init)
        if resume_payload is not None:
            # A checkpoint written before records existed has none: the run's record starts now.
            self.record = copy.deepcopy(resume_payload.get("record") or self.record)
            self._last_good = f"last.pt (stage {resume_payload['stage']}, step {resume_payload['step']})"
        if self.dist.is_main:
            self._write_config()
            self._board = open_board(self.out, self.config.run.tensorboard, self.config.run.image_every)
        summary: dict[str, Any] = {"stages": {}}
        previous_interrupt = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, self._on_sigint)
        try:
            for stage in stages_of(self.config):
                if resume_payload is not None and stage_rank(stage) < stage_rank(resume_payload["stage"]):
                    continue  # finished before the interruption
                payload = resume_payload if resume_payload is not None and resume_payload["stage"] == stage else None
                summary["stages"][stage] = self._run_stage(stage, payload, init)
                resume_payload = None if payload is not None else resume_payload
                init = None
                if self._interrupted:
                    summary["interrupted"] = True
                    break
        finally:
            signal.signal(signal.SIGINT, previous_interrupt)
            if self._board is not None:
                self._board.close()
                self._board = None
        return summary

    def resume_state(self) -> dict[str, Any]:
        """The state in <out>/last.pt, checked against this run's config (read once, then cached).

        Raises:
            InputError: there is no last.pt, or it was written by a run of another model or stage.
        """
        if self._resume_payload is None:
            last = self.out / "last.pt"
            if not last.is_file():
                raise InputError(last, "nothing to resume: no last.pt in the run folder")
            payload = load_checkpoint(last)
            saved = from_dict(payload["config"], str(last))
            if saved.model != self.config.model or saved.run.stage != self.config.run.stage:
                raise InputError(last, "was written by a run with another model or stage; resume with the same preset")
            self._resume_payload = payload
        return self._resume_payload

    def _on_sigint(self, signum, frame) -> None:  # noqa: ARG002
        if self._interrupted:  # a second Ctrl-C: stop now
            raise KeyboardInterrupt
        self._interrupted = True
        log.warning("interrupt: saving last.pt after this step (Ctrl-C again to abort)")

    def _run_stage(self, stage: str, payload: dict[str, Any] | None, init: str | None) -> dict[str, Any]:
        """Train one stage, from its start or from `payload` (a last.pt of it), to its end or a stop."""
        cfg = self.config
        run = self._start_stage(stage, payload, init)
        state, max_steps = run.state, cfg.optim.max_steps
        while state.epoch < cfg.optim.epochs and not (max_steps and state.step >= max_steps):
            finished_epoch = self._train_epoch(run)
            if self._interrupted:
                self._save(self._last(run), "last.pt")
                self._write_record({"kind": "interrupted", "stage": stage, "epoch": state.epoch, "step": state.step})
                return {"steps": state.step, "interrupted": True, "losses": run.last_losses}
            if finished_epoch:
                state.epoch += 1
                state.step_in_epoch = 0
            self._end_epoch(run)
        if self.dist.is_main and not (self.out / f"stage{stage}.pt").is_file():
            # Resumed from a last.pt of the stage's end and no stage<S>.pt: a run of a version
            # that linked stage<S>.pt to last.pt after it, killed between the two.
            self._save(self._weights(run.task, state), f"stage{stage}.pt")
        return {"steps": state.step, "epochs": state.epoch, "losses": run.last_losses,
                "checkpoint": str(self.out / f"stage{stage}.pt")}

    def _start_stage(self, stage: str, payload: dict[str, Any] | None, init: str | None) -> _StageRun:
        """Build the stage's task, data, optimiser and generators: fresh (its initial weights, and
        init.pt with --save-init), or restored from `payload`."""
        cfg = self.config
        seed = cfg.run.seed
        torch.manual_seed(seed + stage_rank(stage))
        task = build_task(cfg, stage).to(self.device)
        if payload is None:
            self.record["stages"][stage] = {
                "finished": False,
                "trains": [name for name, m in task.models().items() if any(p.requires_grad for p in m.parameters())],
                "edge_guided_loss": bool(getattr(task, "uses_edge_loss", False)),
            }
            start_weights(task, stage, init, self.record, self.out, validated=self.val_manifest is not None)
            self._write_config()
            if cfg.run.save_init and stage == stages_of(cfg)[0]:
                # The networks before any step: evaluating it next to the trained run shows what
                # training changed (prism-demo does). Asked for only: it is as large as stage2.pt.
                self._save(self._weights(task, StageState(stage)), "init.pt")
        dataset = self._dataset(self.manifest, task)
        if len(dataset) == 0:
            raise InputError(self.manifest.path, "manifest has no samples")
        val_plan = plan(task, self.val_manifest) if self.val_manifest is not None else None
        if self.device.type == "cuda":
            task = task.to(memory_format=torch.channels_last)
        model = task
        if self.dist.world > 1:
            model = torch.nn.parallel.DistributedDataParallel(
                task, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        if cfg.run.compile:
            model = torch.compile(model)
        optimizer = torch.optim.Adam(list(task.trainable_parameters()), lr=cfg.optim.lr,
                                     betas=cfg.optim.betas, weight_decay=cfg.optim.weight_decay,
                                     foreach=True)  # one fused launch per group, also on the CPU
        noise_device = self.device if self.device.type == "cuda" else torch.device("cpu")
        generators = {
            "automask": torch.Generator(device=noise_device).manual_seed(seed + 17),
            "jitter": torch.Generator().manual_seed(seed + 29),
        }
        state = StageState(stage)
        if payload is not None:
            state = restore(payload, task, optimizer, generators)
            # A checkpoint written before records existed: what its stage did before is unknown.
            self.record["stages"].setdefault(stage, {"finished": False, "resumed_without_record": True})
        params = [p for group in optimizer.param_groups for p in group["params"]]
        return _StageRun(stage, task, model, dataset, val_plan, optimizer, generators, state, params)

    def _train_epoch(self, run: _StageRun) -> bool:
        """Train the rest of the current epoch; False when a stop (max_steps, Ctrl-C) cut it short."""
        cfg, state, max_steps = self.config, run.state, self.config.optim.max_steps
        for group in run.optimizer.param_groups:
            group["lr"] = lr_at_epoch(cfg, state.epoch)
        order = epoch_order(len(run.dataset), cfg.run.seed, run.stage, state.epoch, self.dist.rank, self.dist.world)
        loader = self._loader(run.dataset, order[state.step_in_epoch * cfg.optim.batch_size:])
        run.task.train()
        window, finished_epoch = _Window(), True
        for batch in loader:
            taken = self._step(run, batch)
            if taken is None:
                continue  # a skipped step: the stop checks below wait for a step taken
            out, batch = taken
            window.steps += 1
            window.samples += batch.frames.shape[0]
            for k, v in out.items():
                window.sums[k] = window.sums.get(k, 0.0) + v.detach().float()
            if self._board is not None and self._board.wants_image(state.step):
                disparity = preview_disparity(run.task, batch)
                if disparity is not None:
                    self._board.image(run.stage, state.step, disparity)
            if state.step % cfg.run.log_every == 0:
                run.last_losses = self._log_window(run, window)
                window = _Window()
            if self._interrupted or (max_steps and state.step >= max_steps):
                finished_epoch = state.step_in_epoch * cfg.optim.batch_size >= len(order)
                break
        if window.steps:  # the steps since the last record (an epoch's end, a stop, an interrupt)
            run.last_losses = self._log_window(run, window)
        return finished_epoch

    def _step(self, run: _StageRun, batch: Batch) -> tuple[dict[str, torch.Tensor], Batch] | None:
        """One optimiser step on `batch`: its outputs and the batch on the device, or None when the
        loss or the gradients were not finite (the step is skipped and recorded).

        Raises:
            TrainingError: `run.max_bad_steps` skipped steps in a row, or weights no longer finite.
        """
        cfg, state, optimizer = self.config, run.state, run.optimizer
        # Drawn from the CPU indices before the copy: no device sync.
        flips = flip_draws(cfg.run.seed, run.stage, state.epoch, batch.index) if cfg.data.flip else None
        batch = batch.to(self.device, non_blocking=True)
        if flips is not None:
            batch = flip_batch(batch, flips.to(self.device, non_blocking=True))
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.autocast):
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
            self._write_record({"kind": "skipped_step", "stage": run.stage, "epoch": state.epoch,
                                "step": state.step, "reason": reason, "in_a_row": run.bad_in_row})
            optimizer.zero_grad(set_to_none=True)
            # A forward in train mode updates BatchNorm's statistics, skipped step or not.
            self._check_finite({n: m.state_dict() for n, m in run.task.models().items()}, run.stage, state.step)
            if run.bad_in_row >= cfg.run.max_bad_steps:
                raise TrainingError(f"{run.bad_in_row} steps in a row with a non-finite loss or gradients at "
                                    f"step {state.step}; lower the learning rate or check the data")
            return None
        run.bad_in_row = 0
        optimizer.step()
        state.step += 1
        return out, batch

    def _log_window(self, run: _StageRun, window: _Window) -> dict[str, float]:
        """Write the window's `train` record; returns its mean losses."""
        # The only host-device sync besides the finiteness check: once per log interval.
        elapsed = max(time.perf_counter() - window.start, 1e-9)
        losses = {k: float(v) / window.steps for k, v in window.sums.items()}
        self._write_record({"kind": "train", "stage": run.stage, "epoch": run.state.epoch, "step": run.state.step,
                            "lr": run.optimizer.param_groups[0]["lr"],
                            "samples_per_s": window.samples / elapsed, **losses})
        return losses

    def _end_epoch(self, run: _StageRun) -> None:
        """Validate, then write the epoch's checkpoints: the weights under their names, then last.pt."""
        cfg, stage, state, max_steps = self.config, run.stage, run.state, self.config.optim.max_steps
        result = self._validate(run.task, stage, state, run.val_plan)
        # Weights only under every name but last.pt (see the module docstring).
        names = [f"checkpoints/stage{stage}_epoch{state.epoch:03d}.pt"] if cfg.run.keep_epochs else []
        entry = self.record["stages"][stage]
        if result is not None and result.value < state.best:
            state.best, state.best_metric = result.value, result.metric
            names.append(f"best-stage{stage}.pt")  # one per stage: stage 3 must not replace stage 2's
            entry["best"] = {"checkpoint": f"best-stage{stage}.pt", "metric": result.metric,
                             "value": float(result.value), "epoch": state.epoch, "step": state.step}
        if state.epoch >= cfg.optim.epochs or (max_steps and state.step >= max_steps):
            # This save is the stage's last: its record says so (stage<S>.pt shares its bytes).
            entry.update(finished=True, epochs=state.epoch, steps=state.step, checkpoint=f"stage{stage}.pt")
            if stage not in self.record["stages_run"]:
                self.record["stages_run"].append(stage)
            names.append(f"stage{stage}.pt")
        # The weights before last.pt: a kill between the two leaves last.pt one epoch behind,
        # and --resume redoes that epoch and rewrites them (never a last.pt ahead of them).
        if names:
            self._save(self._weights(run.task, state), *names)
        self._save(self._last(run), "last.pt")
        if cfg.run.keep_epochs:
            self._prune_epochs(stage, state.epoch)

    def _validate(self, task, stage: str, state: StageState, val_plan: tuple[bool, bool] | None) -> Validation | None:
        """Measure the task on the validation manifest (None without one); see prism.train.validate."""
        if self.val_manifest is None or val_plan is None:
            return None
        with_loss, with_depth = val_plan
        dataset = self._dataset(self.val_manifest, task)
        loader = self._loader(dataset, list(range(len(dataset))), train=False)
        options = DepthOptions(max_depth=self.config.data.val_max_depth) if with_depth else None
        result = validate(task, loader, device=self.device, autocast=self.autocast, with_loss=with_loss,
                          depth_options=options, select_depth=stage != "3")
        self._write_record({"kind": "val", "stage": stage, "epoch": state.epoch, "step": state.step,
                            "metric": result.metric, "value": result.value, **result.scalars})
        return result
