"""`prism-train sweep`: the set, the sweep folder, runs that fail, finish, stop and resume, and the
SLURM plan whose task commands train the same runs as a local sweep.

Runs are real prism-train processes on the trainer's textured-plane manifest, one step each at
64 px; one preset (`dl`) needs the lum maps that the `rgb,edge` manifest lacks, so it fails fast.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from prism.train import sweep as sweeps
from prism.cli.sweep import app
from prism.train.config import from_dict
from tests.cli_errors import assert_only_error_line
from tests.train.fixtures import make_manifest, make_store

runner = CliRunner()

#: Every run: one step, no per-epoch checkpoints, no TensorBoard, on the CPU, at 64 px.
OPTIONS = ("--max-steps", "1", "--keep-epochs", "0", "--workers", "0", "--device", "cpu", "--no-tensorboard",
           "--size", "64")
#: How the sweep writes them back (prism-train's parameter order, values as strings).
CANONICAL = ["--size", "64", "--device", "cpu", "--workers", "0", "--max-steps", "1", "--no-tensorboard",
             "--keep-epochs", "0"]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def train_records(run: Path) -> list[dict]:
    lines = (run / "metrics.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["kind"] == "train"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("sweep")
    store = make_store(root / "s.zarr", n_clips=1, n_frames=6, size=64)
    return {"root": root, "full": make_manifest(store, root / "m.json").path,
            "edge_only": make_manifest(store, root / "m_edge.json", modalities=("rgb", "edge")).path}


@pytest.fixture(scope="module", autouse=True)
def _one_thread_children():
    # The runs are child processes: conftest's one torch thread does not reach them.
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("OMP_NUM_THREADS", "1")
        yield


@pytest.fixture(scope="module")
def local(data) -> dict:
    """A local sweep of dl (fails: no lum) then pe (trains), seed 0."""
    out = data["root"] / "local"
    result = invoke("--manifest", data["edge_only"], "--presets", "dl,pe", "--seeds", "0", "--out", out, *OPTIONS)
    return {"out": out, "result": result}


# --- the set ------------------------------------------------------------------------------------


def test_the_default_set_is_table3_with_prism_for_dlpe_s3_and_the_joint_edge_loss_on_dlpe():
    entries = sweeps.parse_set(None)
    assert len(entries) == 19 and entries[:9] == ("baseline", "pe", "pl", "de", "dl", "depl", "dlpe", "depe", "dlpl")
    assert entries[9:18] == ("baseline+s3", "pe+s3", "pl+s3", "de+s3", "dl+s3", "depl+s3", "prism", "depe+s3",
                             "dlpl+s3")
    assert "dlpe+s3" not in entries and entries[-1] == "dlpe+joint"
    assert sweeps.entry_preset("dlpe+joint") == ("dlpe", ("--edge-loss", "joint"))
    runs = sweeps.plan_runs(Path("m.json"), None, entries, (0, 1), Path("S"), ("--epochs", "2"))
    # Seed by seed: a sweep stopped half-way has whole tables first.
    assert [r.name for r in runs[:2]] == ["baseline_seed0", "pe_seed0"] and runs[19].name == "baseline_seed1"
    joint = runs[18]
    assert joint.name == "dlpe+joint_seed0" and joint.preset == "dlpe"
    assert joint.args[-4:] == ("--edge-loss", "joint", "--epochs", "2")
    assert joint.out == Path(os.path.abspath("S/dlpe+joint_seed0"))


def test_the_joint_entry_trains_stage_2_with_the_joint_edge_loss(data, tmp_path: Path):
    out = tmp_path / "s"
    result = invoke("--manifest", data["full"], "--val-manifest", data["full"], "--presets", "dlpe+joint", "--out",
                    out, "--plan-only", "--gpus", "2")
    assert result.exit_code == 0, result.output
    (line,) = (out / "commands.txt").read_text().splitlines()
    assert line == (f"prism-train --manifest {data['full']} --val-manifest {data['full']} --preset dlpe --seed 0 "
                    f"--out {out / 'dlpe+joint_seed0'} --edge-loss joint")
    assert yaml.safe_load((out / "sweep.yaml").read_text())["val_manifest"] == str(data["full"])
    script = (out / "sweep.sbatch").read_text()
    assert "#SBATCH --gres=gpu:2\n" in script and '--nproc_per_node "${GPUS:-2}"' in script
    from prism.cli.train import build_config

    config = build_config(data["full"], "dlpe", None, {"loss": {"edge_loss": "joint"}})
    assert config.run.stage == "2" and config.loss.edge_loss == "joint"


@pytest.mark.parametrize("args, fragments", [
    (["--presets", "pe,foo"], ("--presets: unknown entry 'foo'", "dlpe+joint")),
    (["--presets", "pe,pe"], ("--presets: pe given twice",)),
    (["--presets", "pl+joint+s3"], ("--presets: unknown entry 'pl+joint+s3'",)),
    (["--seeds", "0,x"], ("--seeds: expected whole numbers >= 0",)),
    (["--seeds", "1,1"], ("--seeds: a seed is given twice",)),
    (["--preset", "dl"], ("--preset: is set by the sweep", "--presets")),
    (["--seed", "1"], ("--seed: is set by the sweep", "--seeds")),
    (["--resume"], ("--resume: is set by the sweep",)),
    (["--edge-loss", "joint"], ("--edge-loss: is set by the sweep", "dlpe+joint")),
    (["--stage", "3"], ("--stage: is set by the sweep",)),
    (["--bogus", "1"], ("No such option: --bogus",)),
    (["--size", "65"], ("data.size must be a multiple of 32",)),
    (["--lr", "nan"], ("--lr", "finite")),
    (["--init", "resnet:nowhere.pth"], ("nowhere.pth: not found: the --init weights",)),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_a_bad_set_or_run_option_is_one_error_before_any_run(data, tmp_path: Path, args, fragments):
    out = tmp_path / "s"
    result = invoke("--manifest", data["full"], "--out", out, *args)
    assert_only_error_line(result, *fragments)
    assert not out.exists()


def test_a_bad_manifest_is_one_error_not_one_per_run(tmp_path: Path):
    result = invoke("--manifest", tmp_path / "none.json", "--out", tmp_path / "s")
    assert_only_error_line(result, "none.json")
    assert not (tmp_path / "s").exists()


# --- running ------------------------------------------------------------------------------------


def test_a_failed_run_is_reported_in_one_line_and_the_rest_go_on(local, data):
    result, out = local["result"], local["out"]
    assert result.exit_code == 1, result.output
    failed = [line for line in result.stderr.splitlines() if "dl_seed0" in line]
    assert failed == [f"[1/2] dl_seed0: failed (exit 2): {data['edge_only']}: preset 'dl' (stage 2) needs lum, but the "
                      "manifest has rgb, edge; run `prism-data maps` and `prism-data sample --modalities rgb,edge,lum` "
                      f"(log: {out / 'logs' / 'dl_seed0.log'})"]
    assert "[2/2] pe_seed0: done in" in result.stdout
    assert result.stdout.splitlines()[-1].startswith(
        "summary: 2 runs: 1 trained, 0 skipped (finished), 1 failed (dl_seed0); ")
    assert sweeps.run_state(out / "pe_seed0") == "finished" and not (out / "dl_seed0").exists()
    assert train_records(out / "pe_seed0")[0]["step"] == 1


def test_sweep_yaml_records_the_set_and_the_command(local, data):
    out = local["out"]
    record = yaml.safe_load((out / "sweep.yaml").read_text())
    assert record["schema"] == "prism-sweep/1" and record["manifest"] == str(data["edge_only"])
    assert record["options"] == CANONICAL and record["val_manifest"] is None
    assert record["command"] == ("prism-train sweep --manifest " + str(data["edge_only"]) + " --presets dl,pe "
                                 f"--seeds 0 --out {out} " + " ".join(CANONICAL))
    assert list(record["runs"]) == ["dl_seed0", "pe_seed0"]
    pe = record["runs"]["pe_seed0"]
    assert pe["entry"] == "pe" and pe["preset"] == "pe" and pe["seed"] == 0
    assert pe["args"] == ["--manifest", str(data["edge_only"]), "--preset", "pe", "--seed", "0", "--out",
                          str(out / "pe_seed0"), *CANONICAL]
    config = from_dict(yaml.safe_load((out / "pe_seed0" / "config.yaml").read_text()))
    assert config.run.out == str(out / "pe_seed0") and config.run.seed == 0 and config.optim.max_steps == 1


def test_a_rerun_skips_the_finished_run(local, data):
    out = local["out"]
    last = (out / "pe_seed0" / "last.pt").stat().st_mtime_ns
    # The same options spelled otherwise are the same sweep; a rerun may name part of its set.
    result = invoke("--manifest", data["edge_only"], "--presets", "pe", "--out", out, "--max-steps=1", *OPTIONS[2:])
    assert result.exit_code == 0, result.output
    assert "[1/1] pe_seed0: skipped, finished (stages 2)" in result.stdout.splitlines()
    assert "summary: 1 run: 0 trained, 1 skipped (finished); " in result.stdout
    assert (out / "pe_seed0" / "last.pt").stat().st_mtime_ns == last
    record = yaml.safe_load((out / "sweep.yaml").read_text())
    assert len(record["commands"]) == 2 and list(record["runs"]) == ["dl_seed0", "pe_seed0"]


def test_a_killed_run_resumes_from_its_last_checkpoint(local, data):
    out = local["out"]
    run = out / "pe_seed0"
    # What a kill after an epoch's last.pt leaves: a record whose stage has not finished.
    config = yaml.safe_load((run / "config.yaml").read_text())
    config["record"]["stages_run"] = []
    config["record"]["stages"]["2"]["finished"] = False
    (run / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    assert sweeps.run_state(run) == "resumable"
    last = (run / "last.pt").stat().st_mtime_ns
    result = invoke("--manifest", data["edge_only"], "--presets", "pe", "--out", out, *OPTIONS)
    assert result.exit_code == 0, result.output
    assert f"[1/1] pe_seed0: resume from last.pt (log: {out / 'logs' / 'pe_seed0.log'})" in result.stdout
    attempts = [line for line in (out / "logs" / "pe_seed0.log").read_text().splitlines() if line.startswith("# ")]
    assert attempts[-1].endswith(" --resume")
    # Continued, not trained again: its one step stays the only one, last.pt is untouched.
    assert sweeps.run_state(run) == "finished" and len(train_records(run)) == 1
    assert (run / "last.pt").stat().st_mtime_ns == last


def test_an_interrupt_is_passed_on_once_and_stops_the_sweep(tmp_path: Path):
    ready, seen = tmp_path / "ready", tmp_path / "seen"
    child = tmp_path / "child.py"
    child.write_text(
        "import os, signal, sys, time\n"
        "def target(n):\n"
        "    try: return os.readlink(f'/proc/self/fd/{n}')\n"
        "    except OSError: return ''  # listdir's own descriptor, closed by now\n"
        "fds = [target(n) for n in os.listdir('/proc/self/fd')]\n"
        f"open({str(tmp_path / 'locked')!r}, 'w').write(str(any(f.endswith('/.lock') for f in fds)))\n"
        "hits = []\n"
        "signal.signal(signal.SIGINT, lambda *a: hits.append(1))\n"
        f"open({str(ready)!r}, 'w').close()\n"
        "while not hits: time.sleep(0.01)\n"
        "time.sleep(0.3)  # a second signal, if any, arrives meanwhile\n"
        f"open({str(seen)!r}, 'w').write(str(len(hits)))\n"
        "sys.exit(130)\n")
    runs = sweeps.plan_runs(tmp_path / "m.json", None, ("pe", "dl"), (0,), tmp_path / "s", ())

    def press_ctrl_c():
        deadline = time.monotonic() + 30
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        if ready.exists():  # else the child failed: the assertions below say so
            os.kill(os.getpid(), signal.SIGINT)

    lines = []
    presser = threading.Thread(target=press_ctrl_c)
    presser.start()
    with sweeps.sweep_lock(tmp_path / "s") as lock:
        summary = sweeps.run_sweep(runs, tmp_path / "s", lambda line, err: lines.append(line),
                                   program=(sys.executable, str(child)), lock=lock)
    presser.join()
    assert seen.read_text() == "1"
    # The run holds the sweep's lock too: a sweep killed while its run trains still keeps others out.
    assert (tmp_path / "locked").read_text() == "True"
    assert summary.interrupted == "pe_seed0" and summary.exit_code == 130 and not summary.trained
    assert "rerun the same command" in lines[-1] and not (tmp_path / "s" / "logs" / "dl_seed0.log").exists()


# --- the sweep folder ---------------------------------------------------------------------------


def test_a_sweep_folder_holds_one_sweep(local, data, tmp_path: Path):
    result = invoke("--manifest", data["edge_only"], "--presets", "pe", "--out", local["out"], *OPTIONS[:-2],
                    "--size", "96", "--plan-only")
    assert_only_error_line(result, f"{local['out'] / 'sweep.yaml'}: records another sweep (options --size 64 ",
                           "there, --size 96 ", "choose another --out")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    result = invoke("--manifest", data["edge_only"], "--out", other, "--plan-only")
    assert_only_error_line(result, f"{other}: holds files but no sweep.yaml")


def test_a_second_sweep_in_a_running_sweeps_folder_is_refused(data, tmp_path: Path):
    import fcntl

    out = tmp_path / "s"
    with sweeps.sweep_lock(out):
        result = invoke("--manifest", data["full"], "--presets", "pe", "--out", out, "--plan-only")
        assert_only_error_line(result, f"{out}: another prism-train sweep is running in this folder (started by pid "
                                       f"{os.getpid()} on ", "wait for it to end or stop it")
        assert not (out / "sweep.yaml").exists()
    assert invoke("--manifest", data["full"], "--presets", "pe", "--out", out, "--plan-only").exit_code == 0
    with open(out / ".lock") as handle:  # released when the sweep ends
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _record(folder: Path, planned, run, files=("last.pt",)) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    stages = {s: {"finished": s in run, "checkpoint": f"stage{s}.pt"} for s in planned}
    (folder / "config.yaml").write_text(yaml.safe_dump(
        {"run": {"stage": "all"}, "record": {"stages_planned": planned, "stages_run": run, "stages": stages}}))
    for name in files:
        (folder / name).write_bytes(b"")
    return folder


def test_a_run_folder_says_what_the_sweep_does_with_it(tmp_path: Path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    cases = {
        tmp_path / "absent": "new",
        tmp_path / "empty": "new",
        tmp_path / "foreign": "foreign",
        _record(tmp_path / "before-first-checkpoint", ["2", "3"], [], files=()): "started",
        _record(tmp_path / "in-stage-3", ["2", "3"], ["2"], files=("last.pt", "stage2.pt")): "resumable",
        # Killed between stage 3's record and its stage3.pt (a run of an older version).
        _record(tmp_path / "no-stage3.pt", ["2", "3"], ["2", "3"], files=("last.pt", "stage2.pt")): "resumable",
        _record(tmp_path / "done", ["2", "3"], ["2", "3"], files=("last.pt", "stage2.pt", "stage3.pt")): "finished",
    }
    assert {folder.name: sweeps.run_state(folder) for folder in cases} == {f.name: s for f, s in cases.items()}
    # sweep.sbatch's question, per task: what to add to the run's command.
    answers = {"done": "skip", "in-stage-3": "--resume", "before-first-checkpoint": "--overwrite", "absent": ""}
    for name, answer in answers.items():
        assert sweeps._main(["--manifest", "m.json", "--out", str(tmp_path / name)]) == 0
        assert capsys.readouterr().out == answer + "\n"
    assert sweeps._main(["--out", str(tmp_path / "foreign")]) == 2
    assert "holds files but no config.yaml" in capsys.readouterr().err


def test_a_foreign_folder_in_the_sweep_is_a_failed_run_left_untouched(data, tmp_path: Path):
    out = tmp_path / "s"
    assert invoke("--manifest", data["full"], "--presets", "pe", "--out", out, "--plan-only").exit_code == 0
    (out / "pe_seed0").mkdir()
    (out / "pe_seed0" / "notes.txt").write_text("mine")
    result = invoke("--manifest", data["full"], "--presets", "pe", "--out", out)
    assert result.exit_code == 1
    assert f"[1/1] pe_seed0: failed: {out / 'pe_seed0'}: holds files but no config.yaml" in result.stderr
    assert [p.name for p in (out / "pe_seed0").iterdir()] == ["notes.txt"]


def test_prism_train_sweep_is_dispatched_and_prism_train_alone_still_trains(monkeypatch, capsys):
    from prism.cli.entry import prism_train

    for argv, expect in ((["prism-train", "sweep", "--help"], "--presets"),
                         (["prism-train", "--help"], "prism-train sweep --help")):
        monkeypatch.setattr(sys, "argv", argv)
        with pytest.raises(SystemExit) as exit_:
            prism_train()
        assert exit_.value.code == 0
        assert expect in capsys.readouterr().out
    # `prism-train --manifest ...`: the train command itself, not a group wanting a command name.
    monkeypatch.setattr(sys, "argv", ["prism-train", "--manifest", "none.json", "--preset", "nope"])
    with pytest.raises(SystemExit) as exit_:
        prism_train()
    assert exit_.value.code == 2 and "--preset: unknown preset 'nope'" in capsys.readouterr().err


# --- SLURM ----------------------------------------------------------------------------------------


def test_the_slurm_plan_runs_nothing_and_its_tasks_train_the_runs_a_local_sweep_trains(local, data, tmp_path: Path):
    out = tmp_path / "planned"
    result = invoke("--manifest", data["edge_only"], "--presets", "dl,pe", "--seeds", "0", "--out", out, *OPTIONS,
                    "--slurm")
    assert result.exit_code == 0, result.output
    assert "planned 2 runs" in result.stdout and f"sbatch {out / 'sweep.sbatch'}" in result.stdout
    assert sorted(p.name for p in out.iterdir()) == [".lock", "commands.txt", "logs", "sweep.sbatch", "sweep.yaml"]
    lines = (out / "commands.txt").read_text().splitlines()
    assert lines == [f"prism-train --manifest {data['edge_only']} --preset {p} --seed 0 --out {out / (p + '_seed0')} "
                     + " ".join(CANONICAL) for p in ("dl", "pe")]
    script = out / "sweep.sbatch"
    text = script.read_text()
    assert "#SBATCH --array=0-1\n" in text and "#SBATCH --gres=gpu:1\n" in text
    assert 'torchrun --standalone --nproc_per_node "${GPUS:-1}" -m prism.cli.train' in text
    subprocess.run(["bash", "-n", str(script)], check=True)

    bin_dir = tmp_path / "bin"  # the tasks' PATH: this environment's python and torchrun first
    bin_dir.mkdir()
    if shutil.which("torchrun", path=os.path.dirname(sys.executable)) is None:
        (bin_dir / "torchrun").write_text(f'#!/bin/sh\nexec "{sys.executable}" -m torch.distributed.run "$@"\n')
        (bin_dir / "torchrun").chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}:{os.path.dirname(sys.executable)}:{os.environ['PATH']}",
               PYTHON=sys.executable)

    def task(index: int) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(script)], env={**env, "SLURM_ARRAY_TASK_ID": str(index)},
                              cwd=tmp_path, capture_output=True, text=True, timeout=300)

    # Task 1 (pe; task 0, dl, fails as it does locally, see the local sweep), then task 1 again.
    trained = task(1)
    assert trained.returncode == 0, trained.stdout + trained.stderr
    runs = lambda root: sorted(p.name for p in root.iterdir() if p.is_dir() and p.name != "logs")  # noqa: E731
    assert runs(out) == runs(local["out"]) == ["pe_seed0"]
    here, there = (from_dict(yaml.safe_load((root / "pe_seed0" / "config.yaml").read_text()))
                   for root in (out, local["out"]))
    assert here == replace(there, run=replace(there.run, out=str(out / "pe_seed0")))
    assert train_records(out / "pe_seed0")[0]["loss"] == pytest.approx(train_records(local["out"] / "pe_seed0")[0]["loss"],
                                                                       rel=1e-5)
    again = task(1)
    assert again.returncode == 0 and "finished, skipped" in again.stdout
    beyond = task(2)
    assert beyond.returncode == 2 and "commands.txt has no line 3" in beyond.stderr
