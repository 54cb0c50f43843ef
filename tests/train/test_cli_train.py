"""prism-train, run in-process with typer's CliRunner: a one-step run and the errors caught early."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from prism.train.checkpoint import load_checkpoint
from prism.train.cli.train import app, build_config
from prism.train.config import from_dict
from tests.train.fixtures import make_manifest, make_store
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
    assert "stage 2: 1 steps" in result.stdout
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
