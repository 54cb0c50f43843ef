"""prism-train, run in-process with typer's CliRunner: a one-step run and the errors caught early."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from prism.train.checkpoint import load_checkpoint
from prism.cli.train import app, build_config
from prism.train.config import from_dict
from tests.train.fixtures import make_manifest, make_store
from tests.cli_errors import assert_one_error_line as assert_error_line
from tests.cli_errors import assert_only_error_line as assert_one_error_line

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])




@pytest.fixture
def store(tmp_path: Path):
    return make_store(tmp_path / "s.zarr", n_clips=1, n_frames=6, size=64)


def test_one_step_run_writes_config_metrics_and_the_stage_checkpoint(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "run"
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--max-steps", 1, "--workers", 0,
                    "--device", "cpu", "--out", out, "--flip", "--no-colour-jitter", "--no-tensorboard",
                    "--image-every", 7)
    assert result.exit_code == 0, result.output
    assert "stage 2: 1 step;" in result.stdout
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "random weights" in warnings[0] and "--init monodepth2:FOLDER" in warnings[0]
    config = from_dict(yaml.safe_load((out / "config.yaml").read_text()))
    assert config.run.preset == "dl" and config.model.depth_maps == ("lum",) and config.optim.max_steps == 1
    assert config.data.flip and not config.data.colour_jitter
    assert not config.run.tensorboard and config.run.image_every == 7
    assert not list(out.rglob("events.out.tfevents*"))
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r["kind"] == "train"]
    # One step, fewer than log_every (10): the end of the stage still writes its record.
    assert len(train) == 1 and train[0]["step"] == 1 and {"loss", "lr", "samples_per_s"} <= set(train[0])
    payload = load_checkpoint(out / "stage2.pt")
    assert payload["step"] == 1 and from_dict(payload["config"]) == config
    assert not (out / "init.pt").exists()  # written only with --save-init


def test_the_progress_bar_counts_to_the_planned_steps_and_tensorboard_asked_for_but_absent_is_one_warning(
        store, tmp_path: Path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "tensorboard", None)  # not installed: find_spec says None
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "run"
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--max-steps", 2, "--workers", 0,
                    "--device", "cpu", "--out", out, "--tensorboard")
    assert result.exit_code == 0, result.output
    # 4 samples, batches of 12: one batch per epoch, 20 epochs, --max-steps 2: a total of 2.
    assert "| 2/2 [" in result.stderr and "/?" not in result.stderr
    warnings = [line for line in result.stderr.splitlines() if "warning:" in line and "random weights" not in line]
    assert warnings == ["warning: --tensorboard: the tensorboard package is not installed, so no TensorBoard "
                        "events are written (pip install 'prism-endo[tensorboard]')"]
    assert not (out / "tensorboard").exists()


def test_a_manifest_without_the_presets_map_fails_before_training(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json", modalities=("rgb", "edge"))
    out = tmp_path / "run"
    result = invoke("--manifest", manifest.path, "--preset", "dlpe", "--workers", 0, "--device", "cpu", "--out", out)
    assert_one_error_line(result, "m.json", "needs lum", "prism-data maps")
    assert not out.exists()


def test_resume_without_last_checkpoint_is_a_clear_error(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "run"
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--device", "cpu", "--out", out, "--resume")
    assert_one_error_line(result, str(out / "last.pt"), "nothing to resume")
    assert not (out / "config.yaml").exists()


def test_options_left_out_keep_the_preset_and_a_bad_one_is_named(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--image-every", 0, "--out", tmp_path / "run")
    assert_one_error_line(result, "run.image_every must be >= 1")
    assert not (tmp_path / "run").exists()
    config = build_config(manifest.path, "dl", None, {"data": {"flip": None}, "run": {"tensorboard": None}})
    assert not config.data.flip and config.data.colour_jitter and config.run.tensorboard


def test_unknown_preset_is_a_clear_error(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    result = invoke("--manifest", manifest.path, "--preset", "dlxx", "--out", tmp_path / "run")
    assert_one_error_line(result, "--preset", "unknown preset 'dlxx'", "dlpe")


def test_a_config_file_with_an_unknown_key_names_file_and_key(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    config = tmp_path / "cfg.yaml"
    config.write_text("optim:\n  learning_rate: 0.1\n")
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--config", config, "--out", tmp_path / "run")
    assert_one_error_line(result, "cfg.yaml", "unknown key optim.learning_rate")


def _old_run(folder: Path) -> dict[str, bytes]:
    """A run folder as an earlier run left it; returns {relative path: bytes} to compare with later."""
    files = {"config.yaml": b"run:\n  preset: dl\n", "metrics.jsonl": b'{"kind": "train", "old": true}\n',
             "last.pt": b"old weights", "checkpoints/stage2_epoch009.pt": b"old epoch"}
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    return files


def _contents(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_an_existing_run_folder_is_refused_without_resume_or_overwrite(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "run"
    old = _old_run(out)
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--device", "cpu", "--out", out)
    assert_one_error_line(result, str(out), "already holds a run", "--resume", "--overwrite")
    assert _contents(out) == old  # nothing mixed in, nothing replaced


def test_overwrite_with_resume_is_refused(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "run"
    old = _old_run(out)
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--device", "cpu", "--out", out,
                    "--resume", "--overwrite")
    assert_one_error_line(result, "--overwrite", "cannot be combined with --resume")
    assert _contents(out) == old


def test_overwrite_of_a_folder_without_config_yaml_is_refused(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "notes.txt").write_text("not a run")
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--device", "cpu", "--out", out, "--overwrite")
    assert_one_error_line(result, str(out), "holds no config.yaml", "--overwrite empties run folders only")
    assert _contents(out) == {"notes.txt": b"not a run"}


def test_a_file_as_the_run_folder_is_refused(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    (tmp_path / "run").write_text("a file")
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--device", "cpu", "--out", tmp_path / "run")
    assert_one_error_line(result, str(tmp_path / "run"), "exists and is not a folder")


def test_overwrite_empties_the_old_run_before_training(store, tmp_path: Path):
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "run"
    _old_run(out)
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--max-steps", 1, "--workers", 0,
                    "--device", "cpu", "--out", out, "--no-tensorboard", "--overwrite")
    assert result.exit_code == 0, result.output
    assert not (out / "checkpoints" / "stage2_epoch009.pt").exists()
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert records and not any(r.get("old") for r in records)  # the old run's lines are gone, not appended to
    assert load_checkpoint(out / "last.pt")["step"] == 1


@pytest.mark.parametrize("save_init, last_good, written", [
    ((), "the run leaves no checkpoint (none was written before this step)", set()),
    (("--save-init",), "the last good checkpoint stays: init.pt (stage 2, step 0)", {"init.pt"}),
])
def test_weights_blown_up_by_the_learning_rate_stop_with_one_line_and_exit_1(store, tmp_path: Path, save_init,
                                                                             last_good, written):
    manifest = make_manifest(store, tmp_path / "m.json")
    out = tmp_path / "run"
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--batch-size", 2, "--lr", 1e30, "--workers", 0,
                    "--device", "cpu", "--out", out, "--no-tensorboard", *save_init)
    assert result.exit_code == 1
    line = assert_error_line(result, ("stage 2, after step 1:", "is no longer finite", last_good))
    assert "learning rate" in line
    assert not (out / "last.pt").exists() and not (out / "stage2.pt").exists()
    assert {p.name for p in out.rglob("*.pt")} == written


def test_keep_epochs_and_save_init_are_in_help_and_a_negative_count_is_refused(store, tmp_path: Path):
    # Wide enough that rich neither shortens the option names nor splits the phrases checked here.
    help_text = runner.invoke(app, ["--help"], env={"COLUMNS": "200"}).stdout
    assert "--keep-epochs" in help_text and "0 keeps none (2)" in help_text
    assert "--save-init" in help_text and "init.pt" in help_text
    manifest = make_manifest(store, tmp_path / "m.json")
    result = invoke("--manifest", manifest.path, "--preset", "dl", "--keep-epochs", -1, "--out", tmp_path / "run")
    assert_one_error_line(result, "command line", "run.keep_epochs must be >= 0 (0: no per-epoch checkpoints)")
    assert not (tmp_path / "run").exists()
