"""The training loop: one loop, two tasks, stages run in order, resumable to the step.

This module is the stage runner: the stages in order, each stage's epochs, each epoch's steps,
validation and the checkpoints at each epoch's end, Ctrl-C. The work it hands out: one step
(forward, loss, backward, the non-finite guard) in prism.train.step; writing records, checkpoints
and config.yaml in prism.train.run_folder; the payloads in prism.train.checkpoint; datasets and
loaders in prism.train.loaders; ranks and devices in prism.train.distributed.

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
import logging
import signal
from pathlib import Path
from typing import Any, Callable

import torch

from prism.core.errors import InputError
from prism.train.board import open_board, preview_disparity
from prism.train.checkpoint import StageState, load_checkpoint, restore
from prism.train.config import TrainConfig, from_dict
from prism.train.depth_metrics import DepthOptions
from prism.train.distributed import distributed_from_env, training_device
from prism.train.init import start_weights
from prism.train.loaders import stage_dataset, stage_loader
from prism.train.run_folder import RunFolder, Window
from prism.train.schedule import epoch_order, lr_at_epoch, stage_rank, stages_of
from prism.train.step import StageRun, TrainingError, take_step
from prism.train.task import DepthPoseTask, EdgeNetTask
from prism.train.validate import Validation, plan, validate

# TrainingError is what a run raises when it cannot go on: importable from here, with the Trainer.
__all__ = ["Trainer", "TrainingError", "build_task"]

log = logging.getLogger(__name__)


def build_task(config: TrainConfig, stage: str) -> torch.nn.Module:
    return EdgeNetTask(config) if stage == "1" else DepthPoseTask(config, stage)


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
        self.dist = distributed_from_env()
        self.device = device = training_device(config.run.device, self.dist)
        precision = config.run.precision
        self.autocast = (precision == "bf16") or (precision == "auto" and device.type == "cuda")
        self._interrupted = False
        self._resume_payload: dict[str, Any] | None = None
        self._caller_record = dict(record or {})
        # Records reach self.on_log as it is when written: a caller may set it after construction.
        self.folder = RunFolder(self.out, config, manifest, self.dist.is_main, lambda record: self.on_log(record))

    # --- pieces ------------------------------------------------------------------------------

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
        self.folder.record = self._new_record(init)
        if resume_payload is not None:
            # A checkpoint written before records existed has none: the run's record starts now.
            self.folder.record = copy.deepcopy(resume_payload.get("record") or self.folder.record)
            self.folder.last_good = f"last.pt (stage {resume_payload['stage']}, step {resume_payload['step']})"
        if self.dist.is_main:
            self.folder.write_config()
            self.folder.board = open_board(self.out, self.config.run.tensorboard, self.config.run.image_every)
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
            if self.folder.board is not None:
                self.folder.board.close()
                self.folder.board = None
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
                self.folder.save(self.folder.last(run), "last.pt")
                self.folder.write_record({"kind": "interrupted", "stage": stage, "epoch": state.epoch,
                                          "step": state.step})
                return {"steps": state.step, "interrupted": True, "losses": run.last_losses}
            if finished_epoch:
                state.epoch += 1
                state.step_in_epoch = 0
            self._end_epoch(run)
        if self.dist.is_main and not (self.out / f"stage{stage}.pt").is_file():
            # Resumed from a last.pt of the stage's end and no stage<S>.pt: a run of a version
            # that linked stage<S>.pt to last.pt after it, killed between the two.
            self.folder.save(self.folder.weights(run.task, state), f"stage{stage}.pt")
        return {"steps": state.step, "epochs": state.epoch, "losses": run.last_losses,
                "checkpoint": str(self.out / f"stage{stage}.pt")}

    def _start_stage(self, stage: str, payload: dict[str, Any] | None, init: str | None) -> StageRun:
        """Build the stage's task, data, optimiser and generators: fresh (its initial weights, and
        init.pt with --save-init), or restored from `payload`."""
        cfg = self.config
        seed = cfg.run.seed
        torch.manual_seed(seed + stage_rank(stage))
        task = build_task(cfg, stage).to(self.device)
        if payload is None:
            self.folder.record["stages"][stage] = {
                "finished": False,
                "trains": [name for name, m in task.models().items() if any(p.requires_grad for p in m.parameters())],
                "edge_guided_loss": bool(getattr(task, "uses_edge_loss", False)),
            }
            start_weights(task, stage, init, self.folder.record, self.out, validated=self.val_manifest is not None)
            self.folder.write_config()
            if cfg.run.save_init and stage == stages_of(cfg)[0]:
                # The networks before any step: evaluating it next to the trained run shows what
                # training changed (prism-demo does). Asked for only: it is as large as stage2.pt.
                self.folder.save(self.folder.weights(task, StageState(stage)), "init.pt")
        # The validation manifest itself (one object passed as both) is read with its ground truth.
        dataset = stage_dataset(self.manifest, task, cfg, ground_truth=self.manifest is self.val_manifest)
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
            self.folder.record["stages"].setdefault(stage, {"finished": False, "resumed_without_record": True})
        params = [p for group in optimizer.param_groups for p in group["params"]]
        return StageRun(stage, task, model, dataset, val_plan, optimizer, generators, state, params)

    def _train_epoch(self, run: StageRun) -> bool:
        """Train the rest of the current epoch; False when a stop (max_steps, Ctrl-C) cut it short."""
        cfg, state, max_steps = self.config, run.state, self.config.optim.max_steps
        for group in run.optimizer.param_groups:
            group["lr"] = lr_at_epoch(cfg, state.epoch)
        order = epoch_order(len(run.dataset), cfg.run.seed, run.stage, state.epoch, self.dist.rank, self.dist.world)
        loader = stage_loader(run.dataset, order[state.step_in_epoch * cfg.optim.batch_size:], cfg, self.device)
        run.task.train()
        window, finished_epoch = Window(), True
        for batch in loader:
            taken = take_step(run, batch, cfg, self.device, self.autocast, self.folder)
            if taken is None:
                continue  # a skipped step: the stop checks below wait for a step taken
            out, batch = taken
            window.add(out, batch.frames.shape[0])
            if self.folder.board is not None and self.folder.board.wants_image(state.step):
                disparity = preview_disparity(run.task, batch)
                if disparity is not None:
                    self.folder.board.image(run.stage, state.step, disparity)
            if state.step % cfg.run.log_every == 0:
                run.last_losses = self.folder.log_window(run, window)
                window = Window()
            if self._interrupted or (max_steps and state.step >= max_steps):
                finished_epoch = state.step_in_epoch * cfg.optim.batch_size >= len(order)
                break
        if window.steps:  # the steps since the last record (an epoch's end, a stop, an interrupt)
            run.last_losses = self.folder.log_window(run, window)
        return finished_epoch

    def _end_epoch(self, run: StageRun) -> None:
        """Validate, then write the epoch's checkpoints: the weights under their names, then last.pt."""
        cfg, stage, state, max_steps = self.config, run.stage, run.state, self.config.optim.max_steps
        result = self._validate(run.task, stage, state, run.val_plan)
        # Weights only under every name but last.pt (see the module docstring).
        names = [f"checkpoints/stage{stage}_epoch{state.epoch:03d}.pt"] if cfg.run.keep_epochs else []
        entry = self.folder.record["stages"][stage]
        if result is not None and result.value < state.best:
            state.best, state.best_metric = result.value, result.metric
            names.append(f"best-stage{stage}.pt")  # one per stage: stage 3 must not replace stage 2's
            entry["best"] = {"checkpoint": f"best-stage{stage}.pt", "metric": result.metric,
                             "value": float(result.value), "epoch": state.epoch, "step": state.step}
        if state.epoch >= cfg.optim.epochs or (max_steps and state.step >= max_steps):
            # This save is the stage's last: its record says so (stage<S>.pt shares its bytes).
            entry.update(finished=True, epochs=state.epoch, steps=state.step, checkpoint=f"stage{stage}.pt")
            if stage not in self.folder.record["stages_run"]:
                self.folder.record["stages_run"].append(stage)
            names.append(f"stage{stage}.pt")
        # The weights before last.pt: a kill between the two leaves last.pt one epoch behind,
        # and --resume redoes that epoch and rewrites them (never a last.pt ahead of them).
        if names:
            self.folder.save(self.folder.weights(run.task, state), *names)
        self.folder.save(self.folder.last(run), "last.pt")
        if cfg.run.keep_epochs:
            self.folder.prune_epochs(stage, state.epoch)

    def _validate(self, task, stage: str, state: StageState, val_plan: tuple[bool, bool] | None) -> Validation | None:
        """Measure the task on the validation manifest (None without one); see prism.train.validate."""
        if self.val_manifest is None or val_plan is None:
            return None
        with_loss, with_depth = val_plan
        dataset = stage_dataset(self.val_manifest, task, self.config, ground_truth=True)
        loader = stage_loader(dataset, list(range(len(dataset))), self.config, self.device, train=False)
        options = DepthOptions(max_depth=self.config.data.val_max_depth) if with_depth else None
        result = validate(task, loader, device=self.device, autocast=self.autocast, with_loss=with_loss,
                          depth_options=options, select_depth=stage != "3")
        self.folder.write_record({"kind": "val", "stage": stage, "epoch": state.epoch, "step": state.step,
                                  "metric": result.metric, "value": result.value, **result.scalars})
        return result
