"""`prism-demo`: the whole chain on a built-in synthetic colon, on the CPU.

Every stage runs the real command (in this process) with the options printed beside it, so
the work folder holds exactly what the commands write and any stage can be rerun by hand:

    <workdir>/raw/hyperkvasir/     synthetic Hyper-Kvasir release (fast motion, BBPS label mix)
    <workdir>/raw/c3vd/            synthetic C3VD sequences with depth and pose ground truth
    <workdir>/prism.zarr           the store: ingested clips, then edge and luminance maps
    <workdir>/manifests/           train (Hyper-Kvasir triplets) and test (C3VD sequences)
    <workdir>/runs/prism/          the prism preset: stage 2 then stage 3
    <workdir>/eval/                prism-eval results of the untrained and the trained networks
"""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import typer

from prism.cli.app import PrismCommand
from prism.core.errors import InputError, PrismError


class DemoError(PrismError):
    """A stage of the demo failed; the message names the command."""


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo; `quick` shrinks everything for a run of about a minute (47 s on the 2-core VM)."""

    workdir: Path
    quick: bool

    @property
    def size(self) -> int:
        """Stored and trained frame side (a multiple of 32)."""
        return 64 if self.quick else 96

    @property
    def hk(self) -> dict:
        return {"clips": 3 if self.quick else 6, "frames": 16 if self.quick else 40, "size": "360x288"}

    @property
    def c3vd(self) -> dict:
        return {"clips": 1 if self.quick else 2, "frames": 12 if self.quick else 30, "size": "338x270"}

    @property
    def train_steps(self) -> int:
        """Steps per stage."""
        return 20 if self.quick else 150

    @property
    def batch_size(self) -> int:
        return 4 if self.quick else 6


def _command(program: str) -> Callable[[list[str]], int]:
    """The in-process entry of one of prism's command lines (returns the exit code)."""
    import typer.main

    if program == "prism-data":
        from prism.cli.data import app
    elif program == "prism-train":
        from prism.cli.train import app
    else:
        from prism.cli.eval import app
    command = typer.main.get_command(app)

    def run(args: list[str]) -> int:
        try:
            result = command.main(args, prog_name=program, standalone_mode=False)
        except SystemExit as exc:  # typer.Exit inside a command
            return int(exc.code or 0)
        except Exception as exc:  # click's Exit is an exception carrying the code
            code = getattr(exc, "exit_code", None)
            if code is None:
                raise
            return int(code)
        return int(result or 0)

    return run


def _run(program: str, args: list[str]) -> None:
    line = " ".join([program, *map(shlex.quote, args)])
    typer.echo(f"$ {line}")
    code = _command(program)(args)
    if code != 0:
        raise DemoError(f"`{line}` exited with {code}")


def stages(cfg: DemoConfig) -> list[tuple[str, list[tuple[str, list[str]]]]]:
    """The demo's stages: (title, [(program, args), ...])."""
    w = cfg.workdir
    store = str(w / "prism.zarr")
    size = str(cfg.size)
    train = str(w / "manifests" / "train.json")
    test = str(w / "manifests" / "test.json")
    run = w / "runs" / "prism"
    common_train = ["--manifest", train, "--preset", "prism", "--size", size, "--batch-size", str(cfg.batch_size),
                    "--device", "cpu", "--workers", "0", "--seed", "0", "--log-every", "5"]
    return [
        ("synthesise raw datasets", [
            ("prism-data", ["synth", "hyperkvasir", str(w / "raw" / "hyperkvasir"), "--clips", str(cfg.hk["clips"]),
                            "--frames", str(cfg.hk["frames"]), "--size", cfg.hk["size"], "--seed", "1"]),
            ("prism-data", ["synth", "c3vd", str(w / "raw" / "c3vd"), "--clips", str(cfg.c3vd["clips"]),
                            "--frames", str(cfg.c3vd["frames"]), "--size", cfg.c3vd["size"], "--seed", "2"]),
        ]),
        ("ingest into the store", [
            ("prism-data", ["ingest", "hyperkvasir", "--root", str(w / "raw" / "hyperkvasir"), "--out", store,
                            "--bbps", "2-3", "--size", size, "--workers", "1"]),
            ("prism-data", ["ingest", "c3vd", "--root", str(w / "raw" / "c3vd"), "--out", store, "--size", size,
                            "--workers", "1"]),
        ]),
        ("edge and luminance maps", [("prism-data", ["maps", "--store", store])]),
        ("motion statistics", [("prism-data", ["stats", "--store", store])]),
        ("sample manifests", [
            ("prism-data", ["sample", "--store", store, "--dataset", "hyperkvasir", "--interval", "1",
                            "--split", "all", "--out", train]),
            ("prism-data", ["sample", "--store", store, "--dataset", "c3vd", "--kind", "sequence",
                            "--split", "all", "--out", test]),
        ]),
        ("train the prism preset (stage 2, then stage 3)", [
            # --save-init: init.pt, the untrained networks evaluated beside the trained ones below.
            ("prism-train", [*common_train, "--out", str(run), "--max-steps", str(cfg.train_steps),
                             "--epochs", "1000", "--save-init"]),
        ]),
        ("evaluate on the C3VD-like test set", [
            ("prism-eval", ["run", "--checkpoint", str(run / "init.pt"), "--manifest", test,
                            "--out", str(w / "eval" / "untrained"), "--device", "cpu"]),
            ("prism-eval", ["run", "--checkpoint", str(run / "stage3.pt"), "--manifest", test,
                            "--out", str(w / "eval" / "prism"), "--device", "cpu"]),
            ("prism-eval", ["compare", str(w / "eval" / "untrained"), str(w / "eval" / "prism"),
                            "--baseline", str(w / "eval" / "untrained"), "--out", str(w / "eval" / "compare.md")]),
        ]),
    ]


def run_demo(workdir: Path, quick: bool) -> list[str]:
    """Run every stage in order; returns the summary lines (what was written where)."""
    cfg = DemoConfig(workdir=workdir, quick=quick)
    if cfg.workdir.exists() and not cfg.workdir.is_dir():
        raise InputError(cfg.workdir, "exists and is not a folder; expected a folder for the demo (--workdir)")
    cfg.workdir.mkdir(parents=True, exist_ok=True)
    summary = []
    for title, commands in stages(cfg):
        typer.echo(f"\n== {title}")
        start = time.perf_counter()
        for program, args in commands:
            _run(program, args)
        summary.append(f"{title}: {time.perf_counter() - start:.1f} s")
    pictures = sorted(str(p) for p in (cfg.workdir / "eval" / "prism").glob("*.png"))
    strips = sorted((cfg.workdir / "eval" / "prism" / "depth").glob("*/strip_*.png"))[:2]
    summary.append("pictures: " + ", ".join(pictures + [str(p) for p in strips]))
    return summary


app = typer.Typer(
    name="prism-demo",
    help="Run the PRISM chain end to end on a built-in synthetic colon (CPU).",
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.command(cls=PrismCommand)
def demo(
    workdir: Path = typer.Option(Path("prism-demo"), help="Folder for everything the demo writes."),
    quick: bool = typer.Option(False, "--quick", help="Smaller data and shorter training (about a minute on 2 cores)."),
) -> None:
    """Synthesise data, ingest, make maps, sample, train stage 2 and 3, and evaluate."""
    try:
        summary = run_demo(workdir, quick)
    except PrismError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo("\nWhat the demo did:")
    for line in summary:
        typer.echo(f"  {line}")
    typer.echo(f"Everything is in {workdir}; rerun any stage with the commands printed above.")


def main() -> None:
    """Entry point of the `prism-demo` console script."""
    app(prog_name="prism-demo")
