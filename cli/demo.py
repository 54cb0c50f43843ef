"""`prism-demo`: the whole chain on a built-in synthetic colon, on the CPU.

Every stage runs the real command (in this process) with the options printed beside it, so
the work folder holds exactly what the commands write and any stage can be rerun by hand:

    <workdir>/raw/hyperkvasir/     synthetic Hyper-Kvasir release (fast motion, BBPS label mix)
    <workdir>/raw/c3vd/            synthetic C3VD sequences with depth and pose ground truth
    <workdir>/prism.zarr           the store: ingested clips, then edge and luminance maps
    <workdir>/manifests/           train (Hyper-Kvasir triplets) and test (the C3VD test split's sequences)
    <workdir>/runs/prism/          the prism preset: stage 2 then stage 3
    <workdir>/eval/                prism-eval results of the untrained networks, stage 2 alone and
                                   stage 2 + 3, their table side by side (compare.md) and their
                                   trajectories of the most curved test sequence (trajectory_stages_*.png)

The C3VD-like sequences are named like the real ones and split as the paper splits C3VD: the
networks train on Hyper-Kvasir alone and are scored on the test split's sequences only
(`cecum_t4_b`, the second synthetic clip; the first, `cecum_t1_a`, is a training name and only
ingested). The full demo writes them at their real lengths (276 and 425 frames, the second
turning 30-45 degrees: `path_style.py`); --quick writes 12 frames of each, enough to run every
stage but not to say anything about pose.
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
    """Sizes of the demo; `quick` shrinks everything (see `QUICK_HELP`)."""

    workdir: Path
    quick: bool

    @property
    def size(self) -> int:
        """Stored and trained frame side (a multiple of 32)."""
        return 64 if self.quick else 96

    @property
    def hk(self) -> dict:
        return {"clips": 3 if self.quick else 6, "frames": 16 if self.quick else 40,
                "size": "180x144" if self.quick else "360x288"}

    @property
    def c3vd(self) -> dict:
        """Two clips: the first a training name, the second (cecum_t4_b) of the test split. The full demo
        leaves --frames out (each sequence's real length); both render at a quarter of C3VD's 675x540
        (still above the stored size)."""
        return {"clips": 2, "frames": 12 if self.quick else None, "size": "169x135"}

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
                            *(["--frames", str(cfg.c3vd["frames"])] if cfg.c3vd["frames"] else []),
                            "--size", cfg.c3vd["size"], "--seed", "2"]),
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
                            "--split", "test", "--out", test]),
        ]),
        ("train the prism preset (stage 2, then stage 3)", [
            # --save-init: init.pt, the untrained networks evaluated beside the trained ones below.
            ("prism-train", [*common_train, "--out", str(run), "--max-steps", str(cfg.train_steps),
                             "--epochs", "1000", "--save-init"]),
        ]),
        ("evaluate on the C3VD-like test set: untrained, stage 2, stage 2 + 3", [
            *[("prism-eval", ["run", "--checkpoint", str(run / checkpoint), "--manifest", test,
                              "--out", str(w / "eval" / name), "--device", "cpu"])
              for name, _, checkpoint in EVALUATED],
            ("prism-eval", ["compare", *[str(w / "eval" / name) for name, _, _ in EVALUATED],
                            "--baseline", str(w / "eval" / "stage2"), "--out", str(w / "eval" / "compare.md")]),
        ]),
    ]


#: The networks the demo scores: (eval folder, label in the pictures, checkpoint of the run).
EVALUATED = (("untrained", "untrained", "init.pt"), ("stage2", "stage 2", "stage2.pt"),
             ("prism", "stage 2 + 3", "stage3.pt"))


def stage_picture(workdir: Path) -> Path:
    """The three estimates of the most curved test sequence against its ground truth (eval/trajectory_stages_*.png)."""
    from prism.train.stage_trajectories import most_curved_clip, write_stage_picture

    runs = [(label, workdir / "eval" / name) for name, label, _ in EVALUATED]
    clip = most_curved_clip(runs[0][1])
    return write_stage_picture(runs, clip, workdir / "eval" / f"trajectory_stages_{clip}.png")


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
    pictures = [str(stage_picture(cfg.workdir))]
    pictures += sorted(str(p) for p in (cfg.workdir / "eval" / "prism").glob("*.png"))
    strips = sorted((cfg.workdir / "eval" / "prism" / "depth").glob("*/strip_*.png"))[:2]
    summary.append("pictures: " + ", ".join(pictures + [str(p) for p in strips]))
    return summary


QUICK_HELP = ("Smaller data and shorter training: 64 px frames, 3 Hyper-Kvasir clips of 16 frames at 180x144, "
              "2 C3VD clips of 12 frames (not real-length: every stage runs, the pose scores mean nothing), "
              "20 steps a stage. Measured on an idle 2-core AMD EPYC (Zen 5) VM: 23-36 s (training 15-23 s), "
              "62-67 s the first time on a fresh clone (rendering 25-31 s: the renderer's kernels compile once, "
              "34 CPU-s on two cores); "
              "other jobs on the cores make training several times slower.")

app = typer.Typer(
    name="prism-demo",
    help="Run the PRISM chain end to end on a built-in synthetic colon (CPU).",
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.command(cls=PrismCommand)
def demo(
    workdir: Path = typer.Option(Path("prism-demo"), help="Folder for everything the demo writes."),
    quick: bool = typer.Option(False, "--quick", help=QUICK_HELP),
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
