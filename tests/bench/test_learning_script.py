"""bench/learning.py, the learning check, run as a script: it must reach its argument checks
(it once lost its entry point and exited 0 having done nothing), refuse bad --parts and --seeds
before any work, and name each seed's prism run so that seed 0 keeps the folder it always had.
The learning itself (minutes of training) is a benchmark, not a test."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "learning.py"


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.mark.parametrize("args, message", [
    (("--parts", "bogus"), "--parts: 'bogus'; expected learning, intervals or both"),
    (("--seeds", "0,x"), "--seeds: '0,x'; expected integers separated by commas"),
    (("--seeds", "1,1"), "--seeds: [1, 1] names a seed twice"),
])
def test_bad_arguments_are_refused_before_any_work(tmp_path, args, message):
    done = _run(*args, "--work", str(tmp_path / "work"), cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr
    assert not (tmp_path / "work").exists()


def test_help_describes_the_seeds_option(tmp_path):
    done = _run("--help", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Learning check" in done.stdout and "--seeds" in done.stdout


def test_each_seed_has_its_own_run_folder():
    spec = importlib.util.spec_from_file_location("bench_learning", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert [module._run_name(seed) for seed in (0, 1, 7)] == ["prism", "prism_seed1", "prism_seed7"]
