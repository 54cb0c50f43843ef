"""Sweeps: a set of presets times seeds trained from one manifest into one folder (`prism-train sweep`).

    SWEEP/sweep.yaml         the set (run name -> set entry, preset, seed, prism-train arguments),
                             the manifest, the options every run shares, and the command(s)
    SWEEP/<entry>_seed<S>/   one prism-train run folder per run (see prism.train.loop)
    SWEEP/logs/<run>.log     what each run printed (appended to by every attempt)
    SWEEP/commands.txt       with --plan-only: one full `prism-train` command per run, in
                             sweep.yaml's order
    SWEEP/sweep.sbatch       with --plan-only: a SLURM array script; task i runs line i+1 of
                             commands.txt through `torchrun` (several GPUs per run with GPUS=N)
    SWEEP/.lock              held (flock) by a running sweep and the run it started: a second
                             sweep in the same folder is refused while either lives

The set. An entry is a preset name (prism.train.presets) or `<configuration>+joint`: that input
configuration trained in stage 2 with the joint edge loss (`--edge-loss joint`: both networks
trained with it; the paper's Table 3 row with a check mark and no dagger). The default set is
the paper's Table 3: the nine configurations (stage 2), each followed by stage 3 (`+s3`), and the
joint edge loss on the proposed configuration, DLPE (`dlpe+joint`). `prism` stands for
`dlpe+s3`: it is the same training under the paper's name, and training both would train one
row twice. That makes 19 runs per seed.

Running. Runs go one after another, seed by seed (every entry of seed 0 first, so that an
interrupted sweep has whole tables first), each in its own `prism-train` process: a crash or an
exhausted GPU memory ends that run only. Before each run its folder says what to do
(`run_state`): absent or empty: train; finished (config.yaml's record has run every planned stage
and their stage checkpoints exist): skip; a last.pt: `--resume`; a config.yaml and no last.pt
(stopped before its first checkpoint): `--overwrite`, i.e. start again; anything else: the
folder is not the sweep's, and the run is reported failed without touching it. Ctrl-C (or
SIGTERM) is passed to the running run once, which saves last.pt after its step; the sweep then
stops, and the same command continues it. sweep.sbatch asks the same question per task
(`python -m prism.train.sweep ARGS...`), so a requeued task resumes too.
"""

from __future__ import annotations

import fcntl
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import yaml

from prism.core.errors import InputError
from prism.pipeline.atomic import write_atomic
from prism.train.presets import CONFIGURATIONS, PRESETS, WITH_STAGE3

#: The suffix of a configuration trained with the joint edge loss (stage 2).
JOINT = "+joint"

#: The paper's Table 3 (see the module docstring): 19 entries.
TABLE3 = (*CONFIGURATIONS, *("prism" if c == "dlpe" else f"{c}{WITH_STAGE3}" for c in CONFIGURATIONS),
          f"dlpe{JOINT}")

SCHEMA = "prism-sweep/1"

#: The file a running sweep holds locked (flock) in its folder; its runs hold it too.
LOCK = ".lock"

#: What each run state makes the sweep do; "finished" is skipped, "foreign" is not touched.
STATE_FLAGS = {"new": (), "resumable": ("--resume",), "started": ("--overwrite",)}
STATE_WORDS = {"new": "train", "resumable": "resume from last.pt",
               "started": "start again (it stopped before its first checkpoint)"}
FOREIGN = "holds files but no config.yaml: not a run this sweep started; move them away or choose another --out"

#: Exit code of a prism-train run stopped by Ctrl-C (it saved last.pt).
INTERRUPTED = 130

#: What each run starts (with the run's arguments after it): prism-train, in this environment.
TRAIN_PROGRAM = (sys.executable, "-m", "prism.cli.train")


def entry_preset(entry: str) -> tuple[str, tuple[str, ...]]:
    """The preset of set entry `entry` and the prism-train options it adds.

    Raises:
        InputError: `entry` is neither a preset nor `<configuration>+joint`.
    """
    if entry in PRESETS:
        return entry, ()
    if entry.endswith(JOINT) and entry.removesuffix(JOINT) in CONFIGURATIONS:
        return entry.removesuffix(JOINT), ("--edge-loss", "joint")
    raise InputError("--presets", f"unknown entry {entry!r}; expected presets ({', '.join(PRESETS)}) or "
                                  f"<configuration>{JOINT} (e.g. dlpe{JOINT}: stage 2 with the joint edge loss)")


def parse_set(text: str | None) -> tuple[str, ...]:
    """The entries of `--presets a,b,...` (None: the Table 3 set), each checked, none twice."""
    if text is None:
        return TABLE3
    entries = tuple(e.strip() for e in text.split(",") if e.strip())
    if not entries:
        raise InputError("--presets", f"expected presets separated by commas, got {text!r}")
    for entry in entries:
        entry_preset(entry)
    twice = sorted({e for e in entries if entries.count(e) > 1})
    if twice:
        raise InputError("--presets", f"{', '.join(twice)} given twice; a run folder is one run")
    return entries


def parse_seeds(text: str) -> tuple[int, ...]:
    """The seeds of `--seeds 0,1,2`: whole numbers >= 0, none twice."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts or not all(p.isdigit() for p in parts):
        raise InputError("--seeds", f"expected whole numbers >= 0 separated by commas, got {text!r}")
    seeds = tuple(int(p) for p in parts)
    if len(set(seeds)) != len(seeds):
        raise InputError("--seeds", f"a seed is given twice in {text!r}")
    return seeds


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep.

    Attributes:
        name: `<entry>_seed<seed>`, also its folder's name under the sweep folder.
        entry: the set entry (a preset or `<configuration>+joint`).
        preset: the prism-train preset.
        seed: the run's seed.
        args: prism-train's arguments (the program name left out), paths absolute.
    """

    name: str
    entry: str
    preset: str
    seed: int
    args: tuple[str, ...]

    @property
    def out(self) -> Path:
        return Path(self.args[self.args.index("--out") + 1])

    def command(self) -> str:
        """The run as one shell command line."""
        return shlex.join(["prism-train", *self.args])

    def to_dict(self) -> dict[str, Any]:
        return {"entry": self.entry, "preset": self.preset, "seed": self.seed, "args": list(self.args)}


def plan_runs(manifest: Path, val_manifest: Path | None, entries: Sequence[str], seeds: Sequence[int], out: Path,
              options: Sequence[str]) -> list[SweepRun]:
    """The runs of entries x seeds, seed by seed; `options` (prism-train's) go to every run."""
    shared = ["--manifest", os.path.abspath(manifest)]
    if val_manifest is not None:
        shared += ["--val-manifest", os.path.abspath(val_manifest)]
    runs = []
    for seed in seeds:
        for entry in entries:
            preset, extra = entry_preset(entry)
            name = f"{entry}_seed{seed}"
            args = (*shared, "--preset", preset, "--seed", str(seed), "--out", os.path.abspath(Path(out) / name),
                    *extra, *options)
            runs.append(SweepRun(name, entry, preset, seed, args))
    return runs


def record_sweep(out: Path, runs: Sequence[SweepRun], command: str, shared: dict[str, Any]) -> list[SweepRun]:
    """Write (or extend) SWEEP/sweep.yaml; returns every run it records, earlier ones first.

    A sweep folder holds one sweep: a rerun must give the same manifest(s) and options (`shared`);
    it may name other entries or seeds, whose runs are added (the recorded runs keep their place,
    so the array indices of a sweep.sbatch written before stay right).

    Called inside `sweep_lock(out)`, which makes sure `out` is a folder.

    Raises:
        InputError: `out` holds files but no sweep.yaml, or its sweep.yaml records other shared
            settings or the same run with other arguments.
    """
    out = Path(out)
    path = out / "sweep.yaml"
    recorded: dict[str, Any] = {}
    if path.is_file():
        recorded = _load_record(path)
        for key, value in shared.items():
            if recorded.get(key) != value:
                there, here = (shlex.join(v) or "none" if isinstance(v, list) else repr(v)
                               for v in (recorded.get(key), value))
                raise InputError(path, f"records another sweep ({key} {there} there, {here} in this command); rerun "
                                       "with the same manifest and options to continue it, or choose another --out")
    elif out.is_dir() and any(p.name != LOCK for p in out.iterdir()):
        raise InputError(out, "holds files but no sweep.yaml; expected an empty folder or a sweep folder (--out)")
    known = {name: SweepRun(name, **{k: v for k, v in entry.items() if k != "args"}, args=tuple(entry["args"]))
             for name, entry in (recorded.get("runs") or {}).items()}
    for run in runs:
        if run.name in known and known[run.name] != run:
            raise InputError(path, f"records run {run.name} with other arguments ({known[run.name].command()}); "
                                   "choose another --out")
    every = [*known.values(), *(run for run in runs if run.name not in known)]
    data = {"schema": SCHEMA, "command": command, "commands": [*recorded.get("commands", []), command], **shared,
            "runs": {run.name: run.to_dict() for run in every}}
    out.mkdir(parents=True, exist_ok=True)
    _write_text(path, yaml.safe_dump(data, sort_keys=False))
    return every


@contextmanager
def sweep_lock(out: Path) -> Iterator[int]:
    """Hold SWEEP/.lock for the block (creating the folder); yields its descriptor, which
    `run_sweep` passes to every run, so that the lock outlives a sweep killed mid-run while its
    run still trains.

    Raises:
        InputError: `out` is a file, or another sweep (or a run it started) holds the lock.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder; expected a sweep folder (--out)")
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 200).decode(errors="replace").strip() or "a process"
            raise InputError(out, f"another prism-train sweep is running in this folder (started by {holder}; a "
                                  "run it started may still be training); wait for it to end or stop it") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}".encode())
        yield fd
    finally:
        os.close(fd)


def _load_record(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise InputError(path, f"not valid YAML ({exc.__class__.__name__})") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA or not isinstance(data.get("runs"), dict):
        raise InputError(path, f"is not a sweep record (expected schema {SCHEMA} and runs); choose another --out")
    return data


def _write_text(path: Path, text: str) -> None:
    write_atomic(path, text.encode("utf-8"))  # a reader sees the old file or the whole new one


def run_state(folder: Path) -> str:
    """What a run folder holds: "new" (absent or empty), "finished", "resumable" (a last.pt),
    "started" (a config.yaml, no last.pt) or "foreign" (files, no config.yaml).

    Finished: config.yaml's record has run every stage it planned (`stages_run`, written by
    prism.train.loop when a stage's last checkpoint is saved) and each stage's checkpoint exists.
    """
    folder = Path(folder)
    if not folder.is_dir() or not any(folder.iterdir()):
        return "new"
    config = folder / "config.yaml"
    if not config.is_file():
        return "foreign"
    if _finished(folder, config):
        return "finished"
    return "resumable" if (folder / "last.pt").is_file() else "started"


def _finished(folder: Path, config: Path) -> bool:
    try:
        record = (yaml.safe_load(config.read_text()) or {}).get("record") or {}
    except (yaml.YAMLError, AttributeError):
        return False
    planned, done = record.get("stages_planned") or [], record.get("stages_run") or []
    stages = record.get("stages") or {}
    return bool(planned) and set(planned) <= set(done) and all(
        (folder / (stages.get(s) or {}).get("checkpoint", f"stage{s}.pt")).is_file() for s in planned)


def final_checkpoint(folder: Path) -> Path:
    """The checkpoint a finished run ends with, the one to evaluate: the stage checkpoint of its
    last planned stage (RUN/stage3.pt for a run with stage 3, else RUN/stage2.pt).

    Raises:
        InputError: `folder` holds no finished run (say what it holds instead).
    """
    folder = Path(folder)
    state = run_state(folder)
    if state != "finished":
        raise InputError(folder, f"holds no finished run ({_UNFINISHED[state]}); expected a run folder whose every "
                                 "planned stage ran (rerun the sweep to finish it)")
    record = yaml.safe_load((folder / "config.yaml").read_text())["record"]
    last = record["stages_planned"][-1]
    # The record names it relative to the run folder (as run_state's check reads it).
    return folder / ((record.get("stages") or {}).get(last) or {}).get("checkpoint", f"stage{last}.pt")


#: What a folder holds instead of a finished run, by `run_state`.
_UNFINISHED = {"new": "absent or empty", "resumable": "stopped: a last.pt, not every planned stage ran",
               "started": "stopped before its first checkpoint", "foreign": "files but no config.yaml"}


def stages_done(folder: Path) -> list[str]:
    """The stages a run folder's record says ran ([] without a readable record)."""
    try:
        record = (yaml.safe_load((Path(folder) / "config.yaml").read_text()) or {}).get("record") or {}
    except (OSError, yaml.YAMLError, AttributeError):
        return []
    return list(record.get("stages_run") or [])


@dataclass
class SweepSummary:
    """What a sweep did: run names per outcome, and the run an interrupt stopped (if any)."""

    trained: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # name -> the error line
    interrupted: str | None = None

    @property
    def exit_code(self) -> int:
        """0 when every run finished; 130 after an interrupt; 1 when a run failed."""
        return INTERRUPTED if self.interrupted else 1 if self.failed else 0


def run_sweep(runs: Sequence[SweepRun], out: Path, say: Callable[[str, bool], None],
              program: Sequence[str] = TRAIN_PROGRAM, lock: int | None = None) -> SweepSummary:
    """Run `runs` one after another, each in its own process (`program` then the run's arguments),
    logging to `out`/logs/<run>.log; `say(line, is_error)` reports each step. `lock` (from
    `sweep_lock`) is inherited by every run. See the module docstring."""
    logs = Path(out) / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    summary = SweepSummary()
    width = len(str(len(runs)))
    for number, run in enumerate(runs, 1):
        head = f"[{number:{width}}/{len(runs)}] {run.name}"
        state = run_state(run.out)
        if state == "finished":
            summary.skipped.append(run.name)
            say(f"{head}: skipped, finished (stages {', '.join(stages_done(run.out))})", False)
            continue
        log = logs / f"{run.name}.log"
        if state == "foreign":
            summary.failed[run.name] = f"{run.out}: {FOREIGN}"
            say(f"{head}: failed: {run.out}: {FOREIGN}", True)
            continue
        say(f"{head}: {STATE_WORDS[state]} (log: {log})", False)
        start = time.monotonic()
        code, interrupted, message = _run_one([*program, *run.args, *STATE_FLAGS[state]], log, lock)
        seconds = time.monotonic() - start
        if interrupted or code == INTERRUPTED:
            summary.interrupted = run.name
            say(f"{head}: interrupted after {seconds:.1f} s; it saved last.pt if it had started its first step: "
                "rerun the same command to continue the sweep", True)
            break
        if code == 0:
            summary.trained.append(run.name)
            say(f"{head}: done in {seconds:.1f} s", False)
        else:
            summary.failed[run.name] = message
            say(f"{head}: failed (exit {code}): {message} (log: {log})", True)
    return summary


def _run_one(argv: Sequence[str], log: Path, lock: int | None = None) -> tuple[int, bool, str]:
    """Run `argv` as a child process appending to `log`; returns its exit code, whether a signal
    stopped it, and the last `error:` line it printed (else its last line)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # The log is a file: the progress bar at most once a minute, not ten times a second.
    env.setdefault("TQDM_MININTERVAL", "60")
    with open(log, "ab") as handle:
        handle.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(argv)}\n".encode())
        handle.flush()
        begin = handle.tell()
        # A session of its own: a terminal's Ctrl-C reaches the sweep alone, which passes it on
        # exactly once (twice would abort the run before it saved last.pt).
        child = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=handle, stderr=subprocess.STDOUT, env=env,
                                 start_new_session=True, pass_fds=() if lock is None else (lock,))
        stopped: list[int] = []

        def pass_on(signum: int, frame: Any) -> None:  # noqa: ARG001
            stopped.append(signum)
            child.send_signal(signal.SIGINT)

        previous = {s: signal.signal(s, pass_on) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        try:
            code = child.wait()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    return code, bool(stopped), _last_error(log, begin)


def _last_error(log: Path, begin: int) -> str:
    with open(log, "rb") as handle:
        handle.seek(begin)
        lines = [line.strip() for line in handle.read().decode(errors="replace").replace("\r", "\n").splitlines()]
    lines = [line for line in lines if line]
    errors = [line for line in lines if line.startswith("error: ")]
    if errors:
        return errors[-1].removeprefix("error: ")
    return lines[-1] if lines else "no output"


SBATCH = """#!/bin/bash
# PRISM sweep {out}: {n} prism-train runs, one per array task (written by `prism-train sweep --plan-only`).
#   sbatch {out}/sweep.sbatch                         # GPUs per run: {gpus}
#   GPUS=4 sbatch --gres=gpu:4 {out}/sweep.sbatch     # 4 per run: torchrun starts 4 processes (DDP)
# Submit from the environment prism is installed in: sbatch passes the submitting shell's
# environment (PATH with python and torchrun; PYTHON=... to name another) to every task. A task whose run finished exits at
# once; one whose run was stopped resumes it from its last.pt (a requeued task included).
#SBATCH --job-name=prism-sweep
#SBATCH --array=0-{last}
#SBATCH --gres=gpu:{gpus}
#SBATCH --chdir={cwd}
#SBATCH --output={out}/logs/%x-%A_%a.out
set -euo pipefail
SWEEP={sweep}
task=${{SLURM_ARRAY_TASK_ID:?run under sbatch, or set SLURM_ARRAY_TASK_ID}}
line=$(sed -n "$((task + 1))p" "$SWEEP/commands.txt")
if [ -z "$line" ]; then
    echo "error: $SWEEP/commands.txt has no line $((task + 1)) (array task $task)" >&2
    exit 2
fi
eval "set -- $line"
shift  # prism-train: torchrun starts its module instead
# Skip, --resume, --overwrite or nothing, from what the run folder holds (prism.train.sweep).
flags=$("${{PYTHON:-python}}" -m prism.train.sweep "$@")
if [ "$flags" = skip ]; then
    echo "array task $task: $line: finished, skipped"
    exit 0
fi
export TQDM_MININTERVAL=${{TQDM_MININTERVAL:-60}}
# --standalone: a free rendezvous port per task, so tasks sharing a node do not collide.
exec torchrun --standalone --nproc_per_node "${{GPUS:-{gpus}}}" -m prism.cli.train "$@" $flags
"""


def write_plan(out: Path, runs: Sequence[SweepRun], gpus: int = 1) -> tuple[Path, Path]:
    """Write SWEEP/commands.txt (one command per run, in `runs`' order) and SWEEP/sweep.sbatch
    (array task i runs line i+1 with `gpus` GPUs by default); returns both paths."""
    out = Path(out).absolute()
    (out / "logs").mkdir(parents=True, exist_ok=True)  # SLURM does not create --output's folder
    commands, script = out / "commands.txt", out / "sweep.sbatch"
    _write_text(commands, "".join(run.command() + "\n" for run in runs))
    _write_text(script, SBATCH.format(out=out, sweep=shlex.quote(str(out)), n=len(runs), last=len(runs) - 1,
                                        gpus=gpus, cwd=Path.cwd()))
    script.chmod(0o755)
    return commands, script


def _main(argv: Sequence[str]) -> int:
    """`python -m prism.train.sweep PRISM_TRAIN_ARGS...` (sweep.sbatch's question): prints `skip`
    for a finished run, else the flags its run folder (--out) needs; exit 2 for a foreign folder."""
    args = list(argv)
    if "--out" not in args[:-1]:
        print("error: expected prism-train arguments with --out RUN_FOLDER", file=sys.stderr)
        return 2
    out = Path(args[args.index("--out") + 1])
    state = run_state(out)
    if state == "foreign":
        print(f"error: {out}: {FOREIGN}", file=sys.stderr)
        return 2
    print("skip" if state == "finished" else " ".join(STATE_FLAGS[state]))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
