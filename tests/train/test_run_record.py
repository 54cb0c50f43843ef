"""What a run records of itself: which stages ran with which loss, the init and its weight files'
sha256, each stage's best checkpoint, and which stage-2 checkpoint stage 3 started from and why.

The record is config.yaml's `record` section and the `record` entry of every checkpoint
(prism.train.loop); the runs here are one or two steps a stage on the trainer's 64 px store.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import yaml
from typer.testing import CliRunner

from prism.train.checkpoint import load_checkpoint
from prism.cli.train import app, build_config
from prism.train.config import RECORD_SECTION, from_dict
from prism.train.loop import Trainer
from prism.train.presets import PRESETS, WITH_STAGE3, preset_config, run_description
from prism.train.validate import Validation
from tests.cli_errors import assert_only_error_line
from tests.train.fixtures import make_manifest, make_store
from tests.train.monodepth2_files import monodepth2_folder

runner = CliRunner()
CONFIGURATIONS = ("baseline", "pe", "pl", "de", "dl", "depl", "dlpe", "depe", "dlpl")


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _record(run: Path) -> dict:
    return yaml.safe_load((run / "config.yaml").read_text())[RECORD_SECTION]


def _records(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def manifest(tmp_path_factory):
    # 1 clip x 4 triplets: 2 steps an epoch at batch 2.
    root = tmp_path_factory.mktemp("record")
    return make_manifest(make_store(root / "s.zarr", n_clips=1, n_frames=6, size=64), root / "m.json")


def _train(manifest, out: Path, *args):
    return runner.invoke(app, [str(a) for a in ("--manifest", manifest.path, "--out", out, "--max-steps", 1,
                                                "--batch-size", 2, "--workers", 0, "--device", "cpu",
                                                "--no-tensorboard", *args)])


@pytest.fixture(scope="module")
def dlpl_all(manifest, tmp_path_factory):
    """`--preset dlpl --stage all` from random weights, no validation manifest: one step a stage."""
    out = tmp_path_factory.mktemp("dlpl") / "run"
    result = _train(manifest, out, "--preset", "dlpl", "--stage", "all")
    assert result.exit_code == 0, result.output
    return out, result


@pytest.fixture(scope="module")
def pl_s3_from_monodepth2(manifest, tmp_path_factory):
    """`--preset pl+s3 --init monodepth2:FOLDER` (fake mono_640x192 files): one step a stage."""
    root = tmp_path_factory.mktemp("pl_s3")
    monodepth2_folder(root / "mono_640x192")
    result = _train(manifest, root / "run", "--preset", "pl+s3", "--init", f"monodepth2:{root / 'mono_640x192'}",
                    "--save-init")  # init.pt too: every checkpoint's record is checked
    assert result.exit_code == 0, result.output
    return root, result


# --- stage 3 runs with its edge loss (issue 16, section 2) -------------------------------------


@pytest.mark.parametrize("stage", ["3", "all"])
@pytest.mark.parametrize("preset", [p for p in PRESETS if p != "edgenet"])
def test_every_preset_run_with_stage_3_uses_the_stage3_edge_loss(preset, stage):
    config = build_config(Path("m.json"), preset, None, {"run": {"stage": stage}})
    assert config.run.stage == stage and config.loss.edge_loss == "stage3"


def test_dlpl_stage_all_trains_stage3_with_the_edge_loss_and_records_it(dlpl_all):
    out, _ = dlpl_all
    train = [r for r in _records(out) if r["kind"] == "train"]
    assert [r["stage"] for r in train] == ["2", "3"]
    assert "edge" not in train[0] and "edge" in train[1]  # the edge-guided term, logged in stage 3 only
    record = _record(out)
    assert record["stages_run"] == ["2", "3"] and record["configuration"] == "dlpl"
    assert record["stages"]["2"]["edge_guided_loss"] is False and record["stages"]["2"]["trains"] == ["depth", "pose"]
    assert record["stages"]["3"]["edge_guided_loss"] is True and record["stages"]["3"]["trains"] == ["pose"]
    assert all(record["stages"][s]["finished"] for s in ("2", "3"))
    assert "dlpl followed by stage 3" in record["description"] and "Table 3" in record["description"]
    # Read back as a config, the record section is not a setting.
    assert from_dict(yaml.safe_load((out / "config.yaml").read_text())).run.preset == "dlpl"


@pytest.mark.parametrize("stage", ["3", "all"])
def test_edge_loss_none_on_a_stage3_run_is_refused_with_one_line(manifest, tmp_path: Path, stage):
    result = _train(manifest, tmp_path / "run", "--preset", "dlpl", "--stage", stage, "--edge-loss", "none")
    assert_only_error_line(result, "--edge-loss", f"loss.edge_loss none with run.stage {stage}", "--stage 2")
    assert not (tmp_path / "run").exists()


def test_edge_loss_none_from_a_config_file_names_the_file(manifest, tmp_path: Path):
    config = tmp_path / "cfg.yaml"
    config.write_text("loss:\n  edge_loss: none\n")
    result = _train(manifest, tmp_path / "run", "--preset", "dlpe", "--stage", "all", "--config", config)
    assert_only_error_line(result, "cfg.yaml", "loss.edge_loss none with run.stage all")


@pytest.mark.parametrize("name", CONFIGURATIONS)
def test_each_configuration_followed_by_stage3_has_a_name(name):
    alone = build_config(Path("m.json"), name, None, {})
    followed = build_config(Path("m.json"), name + WITH_STAGE3, None, {})
    assert name + WITH_STAGE3 in PRESETS
    assert (alone.run.stage, followed.run.stage) == ("2", "all") and followed.run.preset == name + WITH_STAGE3
    assert (followed.model.depth_maps, followed.model.pose_maps) == (alone.model.depth_maps, alone.model.pose_maps)
    assert followed.loss.edge_loss == "stage3"


def test_a_s3_preset_run_records_its_configuration_followed_by_stage3(pl_s3_from_monodepth2):
    root, _ = pl_s3_from_monodepth2
    record = _record(root / "run")
    assert record["configuration"] == "pl" and record["stages_run"] == ["2", "3"]
    assert record["description"].startswith("input configuration pl followed by stage 3")
    assert "Table 3 row marked with a dagger" in record["description"]
    assert record["stages"]["3"]["edge_guided_loss"] is True


def test_the_prism_preset_is_dlpe_followed_by_stage3():
    prism = preset_config("prism")
    assert (prism.model.depth_maps, prism.model.pose_maps) == (("lum",), ("edge",))
    assert run_description(prism).startswith("input configuration dlpe followed by stage 3")


# --- the init, said and recorded (section 3) ---------------------------------------------------


def test_a_random_init_run_prints_one_warning_line(dlpl_all):
    _, result = dlpl_all  # two stages, one warning
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "random weights" in warnings[0] and "--init monodepth2:FOLDER" in warnings[0]
    assert _record(dlpl_all[0])["init"] == {"spec": "random", "files": {}}


def test_monodepth2_init_prints_no_warning_and_records_each_files_sha256(pl_s3_from_monodepth2):
    root, result = pl_s3_from_monodepth2
    assert "warning:" not in result.stderr
    folder = root / "mono_640x192"
    expected = {"spec": f"monodepth2:{folder}",
                "files": {str((folder / name).resolve()): _sha256(folder / name)
                          for name in ("encoder.pth", "depth.pth", "pose_encoder.pth", "pose.pth")}}
    assert _record(root / "run")["init"] == expected
    checkpoints = sorted((root / "run").rglob("*.pt"))
    names = {p.name for p in checkpoints}
    assert {"init.pt", "last.pt", "stage2.pt", "stage3.pt", "stage2_epoch000.pt", "stage3_epoch000.pt"} <= names
    for path in checkpoints:  # every checkpoint says what the run started from
        assert load_checkpoint(path)["record"]["init"] == expected, path


# --- a best checkpoint per stage, and stage 3's start (section 6) ------------------------------


def test_without_a_val_manifest_stage3_starts_from_stage2s_last_weights_and_says_so(dlpl_all):
    out, _ = dlpl_all
    start = _record(out)["stages"]["3"]["start"]
    assert start["checkpoint"] == str((out / "stage2.pt").resolve())
    assert start["sha256"] == _sha256(out / "stage2.pt") and start["step"] == 1
    assert "stage 2's last weights" in start["rule"] and "no --val-manifest" in start["rule"]
    assert load_checkpoint(out / "stage3.pt")["record"]["stages"]["3"]["start"] == start
    assert not list(out.glob("best*.pt"))  # nothing validated, nothing called best


@pytest.fixture(scope="module")
def validated_prism(manifest, tmp_path_factory):
    """prism, 2 epochs a stage (2 steps each) with a validation manifest whose values the test
    chooses: stage 2 is best after its first epoch, stage 3 after its second."""
    values = {("2", 1): 1.0, ("2", 2): 2.0, ("3", 1): 5.0, ("3", 2): 3.0}  # by (stage, epoch)
    calls: dict[str, int] = {}

    def chosen_validation(task, loader, **kwargs):
        calls[task.stage] = calls.get(task.stage, 0) + 1
        return Validation("val_loss", values[(task.stage, calls[task.stage])])

    out = tmp_path_factory.mktemp("validated") / "run"
    config = preset_config("prism")
    config = replace(config, data=replace(config.data, workers=0, val_manifest=str(manifest.path)),
                     optim=replace(config.optim, batch_size=2, epochs=2),
                     run=replace(config.run, out=str(out), device="cpu", tensorboard=False)).validate()
    mp = pytest.MonkeyPatch()
    mp.setattr("prism.train.loop.validate", chosen_validation)
    try:
        Trainer(config, manifest, val_manifest=manifest, record={"from_the_caller": [1, 2]}).run()
    finally:
        mp.undo()
    return out


def test_each_stage_keeps_its_own_best_checkpoint(validated_prism):
    out = validated_prism
    assert not (out / "best.pt").exists()
    best2, best3 = load_checkpoint(out / "best-stage2.pt"), load_checkpoint(out / "best-stage3.pt")
    assert (best2["stage"], best2["step"], best2["best"]) == ("2", 2, 1.0)  # not replaced by stage 3's
    assert (best3["stage"], best3["step"], best3["best"]) == ("3", 4, 3.0)
    # Weights only (last.pt alone holds the optimiser), sharing the bytes of their moment's files.
    assert "optimizer" not in best2 and "optimizer" not in best3
    assert (out / "best-stage2.pt").samefile(out / "checkpoints" / "stage2_epoch001.pt")
    assert (out / "best-stage3.pt").samefile(out / "stage3.pt")
    assert _record(out)["from_the_caller"] == [1, 2]  # what the CLI adds (official test clips) is kept
    assert _record(out)["stages"]["2"]["best"] == {"checkpoint": "best-stage2.pt", "metric": "val_loss", "value": 1.0,
                                                   "epoch": 1, "step": 2}


def test_stage3_starts_from_stage2s_best_and_records_the_rule_and_the_file(validated_prism):
    out = validated_prism
    start = _record(out)["stages"]["3"]["start"]
    assert start["checkpoint"] == str((out / "best-stage2.pt").resolve()) and start["step"] == 2
    assert start["sha256"] == _sha256(out / "best-stage2.pt") and "lowest val_loss" in start["rule"]
    for name in ("stage3.pt", "best-stage3.pt", "checkpoints/stage3_epoch001.pt"):
        assert load_checkpoint(out / name)["record"]["stages"]["3"]["start"] == start, name
    # DepthNet is frozen in stage 3: it still holds the weights of stage 2's best, not of its last.
    best2 = load_checkpoint(out / "best-stage2.pt")["models"]["depth"]
    last2 = load_checkpoint(out / "stage2.pt")["models"]["depth"]
    stage3 = load_checkpoint(out / "stage3.pt")["models"]["depth"]
    assert all(torch.equal(best2[k], stage3[k]) for k in best2)
    assert not all(torch.equal(last2[k], stage3[k]) for k in last2)


def test_a_stage3_run_alone_records_the_init_checkpoint_it_starts_from(dlpl_all, manifest, tmp_path: Path):
    stage2 = dlpl_all[0] / "stage2.pt"
    result = _train(manifest, tmp_path / "run", "--preset", "dlpl", "--stage", "3", "--init", f"checkpoint:{stage2}")
    assert result.exit_code == 0, result.output
    assert "warning:" not in result.stderr  # not random weights
    record = _record(tmp_path / "run")
    assert record["init"] == {"spec": f"checkpoint:{stage2}", "files": {str(stage2.resolve()): _sha256(stage2)}}
    assert record["stages"]["3"]["start"] == {"rule": f"--init checkpoint:{stage2} (a stage-3 run alone)",
                                              "checkpoint": str(stage2.resolve()), "sha256": _sha256(stage2)}
    assert record["stages_run"] == ["3"] and record["description"].startswith("stage 3 alone of input configuration dlpl")


def test_a_run_resumed_in_stage3_keeps_its_record(manifest, tmp_path: Path):
    out = tmp_path / "run"
    config = preset_config("prism")
    config = replace(config, data=replace(config.data, workers=0), optim=replace(config.optim, batch_size=2, epochs=1),
                     run=replace(config.run, out=str(out), device="cpu", tensorboard=False)).validate()
    trainer = Trainer(config, manifest)

    def interrupt_in_stage3(record):
        if record.get("kind") == "train" and record["stage"] == "3":
            trainer._interrupted = True  # what Ctrl-C's handler sets

    trainer.on_log = interrupt_in_stage3
    assert trainer.run().get("interrupted")
    cut = _record(out)
    assert cut["stages_run"] == ["2"] and cut["stages"]["3"]["finished"] is False
    assert load_checkpoint(out / "last.pt")["record"] == cut
    Trainer(config, manifest).run(resume=True)
    record = _record(out)
    assert record["stages_run"] == ["2", "3"] and record["stages"]["3"]["finished"] is True
    assert record["stages"]["3"]["start"] == cut["stages"]["3"]["start"]  # not chosen again
    assert record["stages"]["3"]["start"]["sha256"] == _sha256(out / "stage2.pt")
    assert record["init"] == {"spec": "random", "files": {}}
