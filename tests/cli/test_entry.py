"""Start-up costs: importing the console scripts' entry points costs nothing, so a worker process
spawned by a command (which re-imports the script) does not load the command-line stack; and the
command line itself loads only typer until a command runs."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import prism.cli.entry as entry

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("typer", "zarr", "torch", "cv2", "av", "h5py", "pandas")


def _run(code: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120,
                          cwd=cwd)


def test_every_console_script_goes_through_an_entry_function():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == {"prism-data", "prism-demo", "prism-eval", "prism-train"}
    for name, target in scripts.items():
        module, function = target.split(":")
        assert module == "prism.cli.entry", name
        assert callable(getattr(entry, function)), name


def test_importing_the_entry_points_loads_nothing_heavy():
    done = _run(f"import sys, prism.cli.entry; print([m for m in {HEAVY!r} if m in sys.modules])")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("function, expected", [("prism_data", "ingest"), ("prism_eval", "depth"),
                                                ("prism_train", "--preset")])
def test_each_entry_point_runs_its_command(function, expected):
    done = _run(f"import sys; sys.argv[1:] = ['--help']; from prism.cli.entry import {function}; {function}()")
    assert done.returncode == 0, done.stderr
    assert expected in done.stdout


def test_a_worker_spawned_by_a_console_script_does_not_import_the_cli(tmp_path):
    # What a console script is: a file importing the entry point, calling it under __main__.
    script = tmp_path / "prism-data"
    script.write_text(textwrap.dedent("""
        import sys
        from prism.cli.entry import prism_data


        def loaded(_):
            return sorted(m for m in ("typer", "prism.cli.data", "h5py") if m in sys.modules)


        if __name__ == "__main__":
            import concurrent.futures as cf
            import multiprocessing

            with cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
                print(pool.submit(loaded, 0).result())
    """))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_command_line_loads_without_the_heavy_libraries():
    # `prism-data --help`, a mistyped option and every command's start pay only for typer: each
    # command imports what it uses when it runs.
    heavy = tuple(m for m in HEAVY if m != "typer")
    done = _run(f"import sys, prism.cli.data; print([m for m in {heavy!r} if m in sys.modules])")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("module", ["prism.cli.train", "prism.cli.eval"])
def test_the_training_and_evaluation_command_lines_load_without_torch(module):
    # torch takes seconds to import: `prism-train --help` and a mistyped option should not wait
    # for it (it took 4.5 s when the device check imported torch at the top).
    done = _run(f"import sys, {module}; print([m for m in ('torch', 'cv2', 'zarr') if m in sys.modules])")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_synth_commands_layout_list_is_the_writers():
    from prism.datasets.synthetic.writers import LAYOUTS
    from prism.cli.data import synth

    assert synth.LAYOUTS == LAYOUTS
