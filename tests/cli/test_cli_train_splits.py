"""prism-train and official test clips: refused without the manifest's record, said out loud with it.

The store holds C3VD clips named after the paper's test sequence cecum_t4_b and train sequence
cecum_t1_a (the trainer's textured plane, 64 px); manifests come from `prism-data sample` itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from prism.manifests.schema import load_manifest
from prism.cli.data import app as data_app
from prism.pipeline.store import Store
from prism.train.checkpoint import load_checkpoint
from prism.cli.train import app as train_app
from tests.cli_errors import assert_only_error_line
from tests.sampling_stores import write_clip
from tests.train.fixtures import textured_frames

runner = CliRunner()
SIZE = 64
K = np.array([[0.6 * SIZE, 0, SIZE / 2 - 0.5], [0, 0.6 * SIZE, SIZE / 2 - 0.5], [0, 0, 1]])


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("splits") / "prism.zarr"
    store = Store(path, mode="a")
    for seed, clip_id in enumerate(("c3vd_cecum_t1_a", "c3vd_cecum_t4_b")):
        write_clip(store, clip_id, frames=textured_frames(6, SIZE, 2, seed), dataset="c3vd", attrs={"K": K})
    return path


def sample(store: Path, out: Path, *extra: str) -> Path:
    result = runner.invoke(data_app, ["sample", "--store", str(store), "--interval", "1", "--out", str(out), *extra])
    assert result.exit_code == 0, result.output
    return out


def train(manifest: Path, out: Path, *extra):
    args = ["--manifest", manifest, "--preset", "dl", "--max-steps", 1, "--workers", 0, "--device", "cpu",
            "--out", out, "--no-tensorboard", *extra]
    return runner.invoke(train_app, [str(a) for a in args])


def test_a_manifest_holding_an_official_test_clip_is_refused_before_anything_is_written(store: Path, tmp_path: Path):
    manifest = sample(store, tmp_path / "all.json", "--split", "all")
    assert "c3vd_cecum_t4_b" in load_manifest(manifest).clips
    result = train(manifest, tmp_path / "run")
    assert_only_error_line(result, str(manifest), "'c3vd_cecum_t4_b'", "official test split of c3vd",
                           "--allow-test-clips-in-train", "`prism-data sample`")
    assert not (tmp_path / "run").exists()


def test_a_val_manifest_holding_one_is_refused_too(store: Path, tmp_path: Path):
    manifest = sample(store, tmp_path / "train.json")
    assert set(load_manifest(manifest).clips) == {"c3vd_cecum_t1_a"}
    val = sample(store, tmp_path / "test.json", "--split", "test")
    result = train(manifest, tmp_path / "run", "--val-manifest", val)
    assert_only_error_line(result, str(val), "'c3vd_cecum_t4_b'", "a val manifest must not hold",
                           "--allow-test-clips-in-train")
    assert not (tmp_path / "run").exists()


def test_with_the_record_training_goes_on_with_one_warning_line(store: Path, tmp_path: Path):
    manifest = sample(store, tmp_path / "train.json", "--allow-test-clips-in-train")
    assert "c3vd_cecum_t4_b" in load_manifest(manifest).clips
    out = tmp_path / "run"
    result = train(manifest, out)
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if "official test split" in line]
    assert len(warnings) == 1 and warnings[0].startswith(f"warning: {manifest}: the train manifest holds 1 clip")
    assert "'c3vd_cecum_t4_b'" in warnings[0] and "--allow-test-clips-in-train record" in warnings[0]
    assert "stage 2: 1 step;" in result.stdout
    expected = {"train": ["c3vd_cecum_t4_b"], "allowed_by": "prism-data sample --allow-test-clips-in-train"}
    assert yaml.safe_load((out / "config.yaml").read_text())["record"]["official_test_clips"] == expected
    assert load_checkpoint(out / "stage2.pt")["record"]["official_test_clips"] == expected


def test_a_train_manifest_without_test_clips_trains_without_that_warning(store: Path, tmp_path: Path):
    manifest = sample(store, tmp_path / "train.json")
    result = train(manifest, tmp_path / "run")
    assert result.exit_code == 0, result.output
    assert "official test split" not in result.output
    assert yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["record"]["official_test_clips"] == {}
