"""`prism-train`: train PRISM (stages 2 and 3) or EdgeNet (stage 1) on a manifest.

    prism-train --manifest m.json                       # the prism preset: DLPE stage 2, then stage 3
    prism-train --manifest m.json --preset baseline --epochs 5 --out runs/baseline
    prism-train --manifest m.json --preset dlpl+s3      # any configuration followed by stage 3
    prism-train --manifest m.json --init monodepth2:mono_640x192/   # the paper's start (default: random)
    prism-train --manifest segcol_frames.json --preset edgenet
    prism-train --manifest m.json --out runs/prism --resume
    torchrun --nproc_per_node 4 -m prism.cli.train --manifest m.json   # DDP
    prism-train sweep --manifest m.json --seeds 0,1,2   # the paper's Table 3 set (prism.cli.sweep)

The config is built in this order, each step overriding the one before: defaults, the preset,
`--config CFG.yaml`, then the options given here.

A run folder belongs to one run: an existing, non-empty `--out` is refused unless `--resume`
continues it or `--overwrite` empties it first.

Official test clips (C3VD's test sequences, any clip whose dataset records split test) never
train silently: a train or val manifest holding them is refused unless `prism-data sample` made
it with `--allow-test-clips-in-train`; then the run prints one warning line and its record
(config.yaml, checkpoints) lists them under `official_test_clips`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer
from tqdm import tqdm

from prism.cli.app import PrismCommand
from prism.cli.options import finite
from prism.core.errors import InputError, plural
from prism.core.devices import resolve_device
from prism.train.config import TrainConfig, load_yaml, merge
from prism.train.presets import PRESETS, preset_config

app = typer.Typer(
    name="prism-train",
    help="Train PRISM's depth and pose networks (stages 2, 3) or EdgeNet (stage 1) on a manifest.",
    add_completion=False,
    pretty_exceptions_enable=False,
)


def build_config(
    manifest: Path,
    preset: str,
    config_file: Optional[Path],
    options: dict[str, dict[str, Any]],
) -> TrainConfig:
    """Defaults, then the preset, then the YAML file, then the given options; validated."""
    if preset not in PRESETS:
        raise InputError("--preset", f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    config = preset_config(preset)
    if config_file is not None:
        config = merge(config, load_yaml(config_file), source=str(config_file))
    given = {section: {k: v for k, v in values.items() if v is not None} for section, values in options.items()}
    given.setdefault("data", {})["manifest"] = str(manifest)
    config = merge(config, given, source="command line")
    config.validate("command line" if config_file is None else str(config_file))
    edge_loss_given = options.get("loss", {}).get("edge_loss") is not None
    return config.check_stages("--edge-loss" if edge_loss_given or config_file is None else str(config_file))


def _check_manifest_fits(manifest: Any, config: TrainConfig, stages: list[str]) -> None:
    """Fail before training when the manifest cannot feed the preset."""
    from prism.train.loop import build_task

    for stage in stages:
        task = build_task(config, stage)
        if stage == "1":
            if manifest.kind != "frames":
                raise InputError(manifest.path, f"the edgenet preset needs a frames manifest, this one is {manifest.kind!r}")
            needed = ("edge_label",)
        else:
            if manifest.kind != "triplets":
                raise InputError(manifest.path, f"stage {stage} needs a triplets manifest, this one is {manifest.kind!r}")
            needed = task.required_maps
        missing = [m for m in needed if m not in manifest.modalities]
        if missing:
            raise InputError(
                manifest.path,
                f"preset {config.run.preset!r} (stage {stage}) needs {', '.join(missing)}, but the manifest has "
                f"{', '.join(manifest.modalities)}; run `prism-data maps` and `prism-data sample --modalities rgb,edge,lum`",
            )
        from prism.train.map_record import training_record

        training_record(manifest, needed)  # maps of mixed extractors: refused before anything is written


def _check_run_folder(out: Path, resume: bool, overwrite: bool) -> None:
    """A new run needs an empty or absent folder: another run's config, checkpoints and metrics
    must neither be mixed with this one's nor silently replaced."""
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder; expected a run folder (--out)")
    if resume and overwrite:
        raise InputError("--overwrite", "cannot be combined with --resume (one continues the run, the other deletes it)")
    if resume or not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        raise InputError(out, "already holds a run; pass --resume to continue it, --overwrite to delete what it "
                              "holds and start again, or another --out")
    if not (out / "config.yaml").is_file():
        raise InputError(out, "--overwrite empties run folders only, and this one holds no config.yaml; "
                              "choose another --out")


def _empty_run_folder(out: Path) -> None:
    """--overwrite: delete what the run folder holds (checked by _check_run_folder to be a run)."""
    import shutil

    for entry in out.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


@app.command(cls=PrismCommand)  # bad options: one `error:` line, as prism-data
def train(
    manifest: Path = typer.Option(..., "--manifest", help="Training manifest (prism-data sample)."),
    preset: str = typer.Option("prism", help=f"One of: {', '.join(PRESETS)}."),
    config_file: Optional[Path] = typer.Option(None, "--config", help="YAML config (sections data, model, loss, optim, run)."),
    stage: Optional[str] = typer.Option(None, help="2, 3 or all (1 = EdgeNet, set by the edgenet preset)."),
    out: Optional[Path] = typer.Option(None, help="Run folder (default runs/<preset>)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from <out>/last.pt exactly."),
    overwrite: bool = typer.Option(False, "--overwrite",
                                   help="Delete what the run folder holds, then start a new run in it."),
    init: Optional[str] = typer.Option(None, help="monodepth2:FOLDER (mono_640x192: the paper's start), resnet:FILE, "
                                                  "checkpoint:FILE or dexined:FILE (default: random weights)."),
    val_manifest: Optional[Path] = typer.Option(None, help="Validation manifest: best-stage<S>.pt per stage, and "
                                                           "stage 3 starts from best-stage2.pt."),
    epochs: Optional[int] = typer.Option(None, help="Epochs per stage (20)."),
    batch_size: Optional[int] = typer.Option(None, help="Samples per step (12)."),
    lr: Optional[float] = typer.Option(None, callback=finite, help="Learning rate (1e-4)."),
    size: Optional[int] = typer.Option(None, help="Input side in pixels (default: as stored)."),
    device: Optional[str] = typer.Option(None, help="auto, cpu, cuda or cuda:N."),
    workers: Optional[int] = typer.Option(None, help="DataLoader workers (2)."),
    seed: Optional[int] = typer.Option(None, help="Seed of every generator (0)."),
    max_steps: Optional[int] = typer.Option(None, help="Stop each stage after this many steps."),
    edge_loss: Optional[str] = typer.Option(None, help="stage3 (PoseNet in stage 3; the default), joint (both "
                                                       "networks) or none (stage 2 runs only)."),
    supervised_weight: Optional[float] = typer.Option(None, callback=finite,
                                                      help="L1 to ground-truth depth (C3VD variant, e.g. 0.5)."),
    log_every: Optional[int] = typer.Option(None, help="Steps between log records (10)."),
    precision: Optional[str] = typer.Option(None, help="auto (bf16 on CUDA), bf16 or fp32."),
    compile: Optional[bool] = typer.Option(None, "--compile/--no-compile", help="torch.compile the networks."),
    flip: Optional[bool] = typer.Option(None, "--flip/--no-flip", help="Random horizontal flips, cx mirrored (off)."),
    colour_jitter: Optional[bool] = typer.Option(None, "--colour-jitter/--no-colour-jitter",
                                                 help="Monodepth2's colour augmentation (on)."),
    tensorboard: Optional[bool] = typer.Option(None, "--tensorboard/--no-tensorboard",
                                               help="TensorBoard events in the run folder when installed (on)."),
    image_every: Optional[int] = typer.Option(None, help="Steps between TensorBoard depth images (200)."),
    keep_epochs: Optional[int] = typer.Option(None, help="Per-epoch checkpoints (weights only) kept per stage, the "
                                                         "newest; older ones are deleted; 0 keeps none (2). "
                                                         "last.pt alone holds what --resume needs."),
    save_init: Optional[bool] = typer.Option(None, "--save-init/--no-save-init",
                                             help="Also write init.pt, the networks before the first step "
                                                  "(off)."),
) -> None:
    """Train on MANIFEST with a preset; writes config.yaml, metrics.jsonl and checkpoints to the run folder.

    Many presets x seeds in one command: `prism-train sweep --help`.
    """
    _train(**locals())  # PrismCommand turns a PrismError into one `error:` line and exit code 2


def _train(manifest, preset, config_file, stage, out, resume, overwrite, init, val_manifest, epochs, batch_size, lr, size,
           device, workers, seed, max_steps, edge_loss, supervised_weight, log_every, precision, compile, flip,
           colour_jitter, tensorboard, image_every, keep_epochs, save_init) -> None:
    from prism.manifests.official import check_test_clips, record_of_test_clips, warning_for_test_clips
    from prism.manifests.schema import load_manifest
    from prism.train.init import random_init_warning
    from prism.train.loop import Trainer, TrainingError
    from prism.train.schedule import planned_steps, stages_of, steps_done

    options = {
        "data": {"val_manifest": str(val_manifest) if val_manifest else None, "size": size, "workers": workers,
                 "flip": flip, "colour_jitter": colour_jitter},
        "optim": {"epochs": epochs, "batch_size": batch_size, "lr": lr, "max_steps": max_steps},
        "loss": {"edge_loss": edge_loss, "supervised_weight": supervised_weight},
        "run": {"stage": stage, "out": str(out) if out else f"runs/{preset}", "device": device, "seed": seed,
                "log_every": log_every, "precision": precision, "compile": compile, "tensorboard": tensorboard,
                "image_every": image_every, "keep_epochs": keep_epochs, "save_init": save_init},
        "model": {"init": init},
    }
    config = build_config(manifest, preset, config_file, options)
    _check_run_folder(Path(config.run.out), resume, overwrite)
    resolve_device(config.run.device)  # an unknown device or absent CUDA fails before any work
    train_manifest = load_manifest(manifest)
    _check_manifest_fits(train_manifest, config, stages_of(config))
    val = load_manifest(val_manifest) if val_manifest else None
    # Official test clips (C3VD's test sequences, ...) train only where the manifest records
    # `prism-data sample --allow-test-clips-in-train`; refused here, before anything is written.
    roles = {"train": train_manifest, "val": val}
    test_clips = {role: (m, check_test_clips(m, role)) for role, m in roles.items() if m is not None}
    seen: dict[str, int] = {}

    def on_log(record: dict[str, Any]) -> None:
        if record.get("kind") == "train":
            stage_name = record["stage"]
            bar.update(record["step"] - seen.get(stage_name, 0))
            seen[stage_name] = record["step"]
            bar.set_postfix(stage=stage_name, loss=f"{record['loss']:.4f}", lr=f"{record['lr']:.1e}")

    # config.yaml and every checkpoint name the official test clips the run used (none: {}).
    trainer = Trainer(config, train_manifest, val, on_log=on_log,
                      record={"official_test_clips": record_of_test_clips(roles)})
    if resume:
        trainer.resume_state()  # no or another run's last.pt: the error comes before the progress bar
    elif overwrite and trainer.dist.is_main and Path(config.run.out).is_dir():
        _empty_run_folder(Path(config.run.out))  # only now: a refused option above left the old run intact
    warning = None if resume else random_init_warning(config, config.model.init)  # --init or the --config file's
    if warning and trainer.dist.is_main:
        typer.echo(f"warning: {warning}", err=True)
    for role, (used, clips) in test_clips.items():
        if clips and trainer.dist.is_main:
            typer.echo(f"warning: {warning_for_test_clips(used, clips, role)}", err=True)
    if tensorboard and trainer.dist.is_main:  # asked for by name: say why nothing is written
        from prism.train import board

        if board.tensorboard_missing():
            typer.echo(f"warning: --tensorboard: {board.MISSING}", err=True)
    # Opened only now and always closed: an error line must not land on a live progress bar.
    # Under torchrun only rank 0 reports (every rank trains).
    is_main = trainer.dist.is_main
    # The total is every planned stage's steps (epochs x batches, --max-steps capping each), so
    # the bar has an ETA; a resumed run starts at the steps its last.pt has behind it.
    planned = planned_steps(config, len(train_manifest.samples), trainer.dist.world)
    seen.update(steps_done(planned, trainer.resume_state() if resume else None))
    bar = tqdm(unit="step", desc=f"train {config.run.preset}", total=sum(planned.values()),
               initial=sum(seen.values()), disable=not is_main)
    try:
        summary = trainer.run(resume=resume, init=init)
    except TrainingError as exc:
        bar.close()
        # Exit 1, not 2: every input passed its checks; the run failed while training.
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(TrainingError.exit_code) from None
    finally:
        bar.close()
    if not is_main:
        return
    for stage_name, result in summary["stages"].items():
        losses = ", ".join(f"{k} {v:.4f}" for k, v in sorted(result.get("losses", {}).items()))
        typer.echo(f"stage {stage_name}: {plural(result['steps'], 'step')}; {losses}")
    if summary.get("interrupted"):
        typer.echo(f"interrupted: state saved to {Path(config.run.out) / 'last.pt'}; continue with --resume")
        raise typer.Exit(130)
    typer.echo(f"run folder: {config.run.out} (config.yaml, metrics.jsonl, last.pt, stage checkpoints)")


def main() -> None:
    """Entry point of the `prism-train` console script; `prism-train sweep ...` is prism.cli.sweep.

    Dispatched by the first argument rather than as a typer sub-command: `prism-train --manifest
    m.json` (no command name) must keep working.
    """
    import sys

    if sys.argv[1:2] == ["sweep"]:
        from prism.cli.sweep import main as sweep_main

        sweep_main(sys.argv[2:])
        return
    app(prog_name="prism-train")


if __name__ == "__main__":
    main()
