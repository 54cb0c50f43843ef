"""`prism.train.sweep.final_checkpoint`: the checkpoint to evaluate from a sweep's run folder
(used by bench/sweep.py): the last planned stage's, and a clear refusal for any other folder."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from prism.core.errors import InputError
from prism.train import sweep as sweeps


def _run(folder: Path, planned, ran, files) -> Path:
    """A run folder as prism.train.loop leaves it: config.yaml's record and the named (empty) files."""
    folder.mkdir(parents=True, exist_ok=True)
    stages = {s: {"finished": s in ran, "checkpoint": f"stage{s}.pt"} for s in planned}
    (folder / "config.yaml").write_text(yaml.safe_dump(
        {"record": {"stages_planned": planned, "stages_run": ran, "stages": stages}}))
    for name in files:
        (folder / name).write_bytes(b"")
    return folder


def test_a_run_with_stage_3_ends_with_stage3_pt(tmp_path: Path):
    run = _run(tmp_path / "prism_seed0", ["2", "3"], ["2", "3"], ("last.pt", "stage2.pt", "stage3.pt"))
    assert sweeps.final_checkpoint(run) == run / "stage3.pt"


def test_a_stage_2_run_ends_with_stage2_pt(tmp_path: Path):
    run = _run(tmp_path / "dlpe_seed1", ["2"], ["2"], ("last.pt", "stage2.pt"))
    assert sweeps.final_checkpoint(run) == run / "stage2.pt"


@pytest.mark.parametrize("make, fragment", [
    (lambda p: p, "holds no finished run (absent or empty)"),
    (lambda p: _run(p, ["2", "3"], ["2"], ("last.pt", "stage2.pt")),
     "holds no finished run (stopped: a last.pt, not every planned stage ran)"),
    (lambda p: _run(p, ["2"], [], ()), "holds no finished run (stopped before its first checkpoint)"),
    (lambda p: (p.mkdir(), (p / "x.pt").write_bytes(b""), p)[-1], "holds no finished run (files but no config.yaml)"),
])
def test_a_folder_without_a_finished_run_is_refused_naming_what_it_holds(tmp_path: Path, make, fragment):
    folder = make(tmp_path / "run")
    with pytest.raises(InputError) as caught:
        sweeps.final_checkpoint(folder)
    message = str(caught.value)
    assert str(folder) in message and fragment in message and "rerun the sweep to finish it" in message
