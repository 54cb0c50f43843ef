"""`prism-train sweep`: a set of presets times seeds from one manifest, into one sweep folder.

    prism-train sweep --manifest m.json                          # the paper's Table 3 set, seed 0
    prism-train sweep --manifest m.json --val-manifest v.json --seeds 0,1,2 --out runs/table3
    prism-train sweep --manifest m.json --presets baseline,dlpe,prism --max-steps 200 --size 256
    prism-train sweep --manifest m.json --seeds 0,1,2 --plan-only    # commands.txt + sweep.sbatch
    sbatch runs/sweep/sweep.sbatch                                   # one run per array task

Every option not listed by `prism-train sweep --help` is a prism-train option (`prism-train
--help`) given to every run, e.g. --epochs, --size, --device, --init, --max-steps. The sweep sets
--preset, --seed and --out per run and resumes or restarts runs itself, so it refuses those, and
--stage and --edge-loss (a set entry names what a run trains: `dlpe+s3`, `dlpe+joint`).

Rerunning the same command continues the sweep: finished runs are skipped, stopped ones resume
from their last.pt. See prism.train.sweep for the folder's layout and the default set.
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path
from typing import Any, Optional, Sequence

import typer

from prism.cli.app import PrismCommand
from prism.core.errors import InputError, plural
from prism.train import sweep as sweeps

app = typer.Typer(
    name="prism-train sweep",
    help="Train a set of presets times seeds from one manifest into one sweep folder, or plan it for SLURM.",
    add_completion=False,
    pretty_exceptions_enable=False,
)

#: prism-train options a sweep sets itself, and what to use instead.
_SET_BY_SWEEP = {
    "preset": "name the presets with --presets a,b,...",
    "seed": "name the seeds with --seeds 0,1,...",
    "out": "runs go to SWEEP/<run> (--out names the sweep folder)",
    "resume": "a rerun of the same sweep resumes stopped runs itself",
    "overwrite": "a rerun of the same sweep starts runs again that stopped before their first checkpoint; "
                 "to train anew choose another --out",
    "stage": "a set entry names what a run trains (e.g. dlpe for stage 2, dlpe+s3 for stages 2 and 3)",
    "edge_loss": f"a set entry names what a run trains (e.g. dlpe{sweeps.JOINT} for the joint edge loss)",
}


@app.command(cls=PrismCommand, context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def sweep(
    ctx: typer.Context,
    manifest: Path = typer.Option(..., "--manifest", help="Training manifest of every run (prism-data sample)."),
    val_manifest: Optional[Path] = typer.Option(None, help="Validation manifest of every run."),
    presets: Optional[str] = typer.Option(
        None, help="Set entries, comma-separated: presets or <configuration>+joint (stage 2 with the joint edge "
                   "loss). Default: the paper's Table 3, the nine configurations, each followed by stage 3 "
                   "(+s3; prism for dlpe+s3), and dlpe+joint: 19 runs."),
    seeds: str = typer.Option("0", help="Seeds, comma-separated: each entry is trained once per seed."),
    out: Path = typer.Option(Path("runs/sweep"), help="Sweep folder: sweep.yaml, one run folder per run, logs/."),
    plan_only: bool = typer.Option(False, "--plan-only", "--slurm",
                                   help="Write commands.txt and the SLURM array script sweep.sbatch; run nothing."),
    gpus: int = typer.Option(1, min=1, help="GPUs per run in sweep.sbatch (torchrun processes; GPUS=N overrides)."),
) -> None:
    """Train each set entry x seed in turn (finished runs skipped, stopped ones resumed); other options go to
    every run (see `prism-train --help`)."""
    entries = sweeps.parse_set(presets)
    seed_list = sweeps.parse_seeds(seeds)
    options, given = _run_options(ctx.args)
    from prism.manifests.schema import load_manifest

    # Once here, not once per run: a bad manifest or option value is one error, not one per run.
    for path in (manifest, val_manifest):
        if path is not None:
            load_manifest(path)
    configs = _check_configs(manifest, val_manifest, entries, given)
    warning = next(filter(None, (_check_init(config) for config in configs)), None)
    runs = sweeps.plan_runs(manifest, val_manifest, entries, seed_list, out, options)
    command = shlex.join(["prism-train", "sweep", "--manifest", os.path.abspath(manifest),
                          *(["--val-manifest", os.path.abspath(val_manifest)] if val_manifest else []),
                          *(["--presets", ",".join(entries)] if presets is not None else []),
                          "--seeds", ",".join(map(str, seed_list)), "--out", os.path.abspath(out),
                          *(["--plan-only"] if plan_only else []), *(["--gpus", str(gpus)] if gpus != 1 else []),
                          *options])
    shared = {"manifest": os.path.abspath(manifest),
              "val_manifest": os.path.abspath(val_manifest) if val_manifest else None, "options": list(options)}
    with sweeps.sweep_lock(out) as lock:
        every = sweeps.record_sweep(out, runs, command, shared)
        if warning:
            typer.echo(f"warning: {warning}", err=True)
        if plan_only:
            commands, script = sweeps.write_plan(out, every, gpus)
            typer.echo(f"planned {plural(len(every), 'run')}: {commands} (one prism-train command per run) and "
                       f"{script} (array 0-{len(every) - 1}); submit with: sbatch {script}")
            return
        typer.echo(f"sweep {out}: {plural(len(runs), 'run')} ({plural(len(entries), 'entry', 'entries')} x "
                   f"{plural(len(seed_list), 'seed')}); record: {out / 'sweep.yaml'}")
        summary = sweeps.run_sweep(runs, out, lambda line, is_error: typer.echo(line, err=is_error), lock=lock)
    failed = f", {len(summary.failed)} failed ({', '.join(summary.failed)})" if summary.failed else ""
    stopped = f", interrupted at {summary.interrupted}" if summary.interrupted else ""
    typer.echo(f"summary: {plural(len(runs), 'run')}: {len(summary.trained)} trained, {len(summary.skipped)} "
               f"skipped (finished){failed}{stopped}; run folders in {out}, logs in {out / 'logs'}")
    if summary.exit_code:
        raise typer.Exit(summary.exit_code)


def _run_options(args: Sequence[str]) -> tuple[tuple[str, ...], dict[str, Any]]:
    """The prism-train options given to every run, checked by prism-train's own parser and
    written out canonically (`--max-steps 1`, `--no-flip`, paths absolute), so that a rerun
    spelling them differently is still the same sweep; and their values by parameter name.

    Raises:
        InputError: an option the sweep sets itself (_SET_BY_SWEEP).
    """
    from typer.main import get_command

    from prism.cli.train import app as train_app

    command = get_command(train_app)
    # A bad option or value: prism-train's one `error:` line and exit 2, before any run starts.
    ctx = command.make_context("prism-train", ["--manifest", "-", *args])
    tokens: list[str] = []
    given: dict[str, Any] = {}
    for param in command.params:
        if param.name == "manifest" or ctx.get_parameter_source(param.name).name != "COMMANDLINE":
            continue
        if param.name in _SET_BY_SWEEP:
            raise InputError(param.opts[0], f"is set by the sweep; {_SET_BY_SWEEP[param.name]}")
        tokens += _tokens(param, ctx.params[param.name])
        given[param.name] = ctx.params[param.name]
    return tuple(tokens), given


def _check_configs(manifest: Path, val_manifest: Path | None, entries: Sequence[str],
                   given: dict[str, Any]) -> list[Any]:
    """Each entry's config, built as prism-train will, so that a value it refuses (`--size 65`, a
    bad --config file) is one error now rather than one failed run per entry and seed.

    prism-train's options are named after the config fields they set; an option that sets no
    field is left to the run's own checks.
    """
    from prism.cli.train import build_config
    from prism.train.config import TrainConfig

    sections = {name: set(keys) for name, keys in TrainConfig().to_dict().items()}
    values = {**given, "val_manifest": val_manifest}
    options: dict[str, dict[str, Any]] = {name: {} for name in sections}
    for name, value in values.items():
        section = next((s for s, known in sections.items() if name in known and name != "manifest"), None)
        if section is not None and value is not None:
            options[section][name] = str(value) if isinstance(value, Path) else value
    configs = []
    for entry in entries:
        preset, extra = sweeps.entry_preset(entry)
        loss = {**options["loss"], **({"edge_loss": extra[1]} if extra else {})}
        configs.append(build_config(manifest, preset, given.get("config_file"), {**options, "loss": loss}))
    return configs


def _check_init(config: Any) -> str | None:
    """Refuse an --init spec (of the options or the --config file) whose weight files are not there;
    returns the random-weights warning where the run starts from none (printed once per sweep)."""
    from prism.train.init import random_init_warning, weight_files

    if config.model.init is None:
        return random_init_warning(config, None)
    for path in weight_files(config.model.init):
        if not path.is_file():
            raise InputError(path, f"not found: the --init weights ({config.model.init}) of every run")
    return None


def _tokens(param: Any, value: Any) -> list[str]:
    if param.is_flag:
        return [param.opts[0]] if value else param.secondary_opts[:1]
    # Paths absolute: the same files from any working directory (sbatch's included).
    if isinstance(value, Path):
        value = os.path.abspath(value)
    elif param.name == "init":
        from prism.train.init import parse_init

        kind, path = parse_init(value)
        value = f"{kind}:{os.path.abspath(path)}"
    return [param.opts[0], str(value)]


def main(argv: Sequence[str] | None = None) -> None:
    """`prism-train sweep ...` (dispatched by prism.cli.train.main)."""
    app(args=list(argv) if argv is not None else None, prog_name="prism-train sweep")
