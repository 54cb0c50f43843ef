"""The training loop: stages, freezing, exact resume, interruption, non-finite losses, presets."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from prism.core.errors import InputError
from prism.train.checkpoint import first_nonfinite, load_checkpoint
from prism.train.config import from_dict
from prism.train.data import ManifestDataset, collate
from prism.train.loop import Trainer, TrainingError
from prism.train.schedule import planned_steps
from prism.train.presets import PRESETS, preset_config
from prism.train.task import DepthPoseTask
from tests.train.fixtures import make_manifest, make_store


@pytest.fixture
def manifest(tmp_path: Path):
    # 2 clips x 4 triplets, batch 2: 4 steps an epoch, small enough for two CPU cores.
    store = make_store(tmp_path / "s.zarr", n_clips=2, n_frames=6, size=64)
    return make_manifest(store, tmp_path / "m.json")


@pytest.fixture
def small_manifest(tmp_path: Path):
    # 1 clip x 4 triplets, batch 2: 2 steps an epoch (resume tests write several checkpoints).
    store = make_store(tmp_path / "one.zarr", n_clips=1, n_frames=6, size=64)
    return make_manifest(store, tmp_path / "one.json")


def _config(preset: str, out: Path, **optim):
    config = preset_config(preset)
    return replace(
        config,
        data=replace(config.data, workers=0),
        optim=replace(config.optim, batch_size=2, **{"epochs": 1, **optim}),
        run=replace(config.run, out=str(out), log_every=1, device="cpu", seed=3),
    ).validate()


def _losses(run_dir: Path) -> list[tuple[str, int, float]]:
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [(r["stage"], r["step"], r["loss"]) for r in records if r["kind"] == "train"]


def test_the_planned_steps_are_the_steps_a_run_takes(manifest, tmp_path: Path):
    config = _config("dl", tmp_path / "run")  # 8 triplets, batches of 2, one epoch
    summary = Trainer(config, manifest).run()
    assert planned_steps(config, len(manifest.samples)) == {"2": 4} == {"2": summary["stages"]["2"]["steps"]}


def test_stage3_changes_posenet_only_and_keeps_depthnet_batchnorm_statistics(manifest):
    config = _config("prism", Path("unused"))
    task = DepthPoseTask(config, stage="3")
    task.train()
    assert not task.depth.training and task.pose.training
    depth_before = {k: v.clone() for k, v in task.depth.state_dict().items()}
    pose_before = {k: v.clone() for k, v in task.pose.state_dict().items()}
    dataset = ManifestDataset(manifest, maps=task.required_maps)
    batch = collate([dataset[0], dataset[1]])
    optimizer = torch.optim.Adam(list(task.trainable_parameters()), lr=1e-3)
    out = task.step_losses(batch, torch.Generator().manual_seed(0), torch.Generator().manual_seed(0))
    assert "edge" in out  # the edge-guided loss is on in stage 3
    out["loss"].backward()
    optimizer.step()
    for key, value in task.depth.state_dict().items():  # weights and BatchNorm running stats
        assert torch.equal(value, depth_before[key]), key
    assert all(p.grad is None for p in task.depth.parameters())
    changed = [k for k, v in task.pose.state_dict().items() if not torch.equal(v, pose_before[k])]
    assert any("conv1.weight" in k for k in changed)


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    """One uninterrupted dlpe run (flips on), 2 epochs of 2 steps: what resumed runs must reproduce.

    Shared by the resume tests: each of them then trains only its own interrupted halves; the
    checkpoint tests read its run folder."""
    root = tmp_path_factory.mktemp("straight")
    store = make_store(root / "one.zarr", n_clips=1, n_frames=6, size=64)
    manifest = make_manifest(store, root / "one.json")
    Trainer(_flipping(_config("dlpe", root / "run", epochs=2)), manifest).run()
    return manifest, _losses(root / "run"), root / "run"


def _flipping(config):
    # Flips are drawn per (seed, stage, epoch, sample): resuming must redraw the same ones.
    return replace(config, data=replace(config.data, flip=True))


def test_resume_continues_exactly_as_an_uninterrupted_run(straight_run, tmp_path: Path):
    manifest, straight, _ = straight_run
    first = _flipping(_config("dlpe", tmp_path / "resumed", epochs=1))
    Trainer(first, manifest).run()
    Trainer(replace(first, optim=replace(first.optim, epochs=2)), manifest).run(resume=True)
    resumed = _losses(tmp_path / "resumed")
    assert len(straight) == 2 * 2 and [x[:2] for x in straight] == [x[:2] for x in resumed]
    np.testing.assert_allclose([x[2] for x in straight], [x[2] for x in resumed], rtol=0, atol=1e-6)


def test_interrupt_saves_last_checkpoint_and_resume_finishes_identically(straight_run, tmp_path: Path):
    # 2 steps an epoch, interrupted after the first: the resumed half-epoch must match.
    manifest, straight, _ = straight_run
    config = _flipping(_config("dlpe", tmp_path / "cut", epochs=1))
    trainer = Trainer(config, manifest)

    def interrupt_after_one_step(record):
        if record.get("kind") == "train" and record["step"] == 1:
            trainer._interrupted = True  # what Ctrl-C's handler sets

    trainer.on_log = interrupt_after_one_step
    summary = trainer.run()
    assert summary.get("interrupted")
    payload = load_checkpoint(tmp_path / "cut" / "last.pt")
    assert payload["step"] == 1 and payload["step_in_epoch"] == 1 and payload["epoch"] == 0
    assert not (tmp_path / "cut" / "stage2.pt").exists()  # the stage did not finish
    Trainer(config, manifest).run(resume=True)
    cut = _losses(tmp_path / "cut")
    assert [x[:2] for x in cut] == [x[:2] for x in straight[:2]]  # epoch 0 of the 2-epoch run
    np.testing.assert_allclose([x[2] for x in cut], [x[2] for x in straight[:2]], rtol=0, atol=1e-6)


def test_checkpoint_holds_config_and_rebuilds_the_model(manifest, tmp_path: Path):
    config = _config("dl", tmp_path / "run", max_steps=1)
    Trainer(config, manifest).run()
    payload = load_checkpoint(tmp_path / "run" / "stage2.pt")
    rebuilt = from_dict(payload["config"])
    assert rebuilt == config
    task = DepthPoseTask(rebuilt)
    task.depth.load_state_dict(payload["models"]["depth"])
    task.pose.load_state_dict(payload["models"]["pose"])
    assert (tmp_path / "run" / "config.yaml").is_file()


class _PoisonedTask(DepthPoseTask):
    """Fault injection on chosen calls: the loss becomes NaN (as a numerical blow-up would), or,
    with `poison = "gradient"`, the loss stays finite and its gradient is NaN."""

    poisoned_calls: set[int] = set()
    poison = "loss"

    def step_losses(self, batch, generator=None, jitter_generator=None):
        out = super().step_losses(batch, generator, jitter_generator)
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls in self.poisoned_calls and self.poison == "loss":
            out["loss"] = out["loss"] * float("nan")
        elif self.calls in self.poisoned_calls:
            weight = self.pose.decoder.net[3].bias
            out["loss"] = out["loss"] + torch.sqrt(weight * 0).sum()  # adds 0; d/dw = 0 / (2 sqrt(0)) = NaN
        return out


def test_a_nonfinite_loss_skips_its_step_and_training_goes_on(small_manifest, tmp_path: Path, monkeypatch):
    monkeypatch.setattr(_PoisonedTask, "poisoned_calls", {1})
    monkeypatch.setattr("prism.train.loop.build_task", lambda config, stage: _PoisonedTask(config, stage))
    summary = Trainer(_config("baseline", tmp_path / "run", epochs=1), small_manifest).run()
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["kind"] for r in records] == ["skipped_step", "train"]
    assert summary["stages"]["2"]["steps"] == 1  # 2 batches, the first skipped
    assert records[1]["step"] == 1 and np.isfinite(records[1]["loss"])


def test_many_nonfinite_losses_in_a_row_stop_the_run(manifest, tmp_path: Path, monkeypatch):
    monkeypatch.setattr(_PoisonedTask, "poisoned_calls", set(range(1, 100)))
    monkeypatch.setattr("prism.train.loop.build_task", lambda config, stage: _PoisonedTask(config, stage))
    config = _config("baseline", tmp_path / "run", epochs=3)
    config = replace(config, run=replace(config.run, max_bad_steps=3))
    with pytest.raises(TrainingError, match="3 steps in a row with a non-finite loss or gradients at step 0"):
        Trainer(config, manifest).run()


def test_a_step_with_nonfinite_gradients_is_skipped_and_no_checkpoint_holds_nan(small_manifest, tmp_path: Path,
                                                                               monkeypatch):
    monkeypatch.setattr(_PoisonedTask, "poisoned_calls", {1})
    monkeypatch.setattr(_PoisonedTask, "poison", "gradient")
    monkeypatch.setattr("prism.train.loop.build_task", lambda config, stage: _PoisonedTask(config, stage))
    summary = Trainer(_config("baseline", tmp_path / "run", epochs=1), small_manifest).run()
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [(r["kind"], r.get("reason")) for r in records] == [("skipped_step", "non-finite gradients"), ("train", None)]
    assert summary["stages"]["2"]["steps"] == 1
    for name in ("stage2.pt", "last.pt", "checkpoints/stage2_epoch001.pt"):
        assert first_nonfinite(load_checkpoint(tmp_path / "run" / name)["models"]) is None, name


def test_weights_that_turn_nonfinite_stop_the_run_and_keep_the_last_good_checkpoint(small_manifest, tmp_path: Path):
    # Epoch 1 trains as usual; epoch 2 runs at a learning rate that blows the weights up.
    config = _config("baseline", tmp_path / "run", epochs=1)
    Trainer(config, small_manifest).run()
    last = tmp_path / "run" / "last.pt"
    before = last.read_bytes()
    wild = replace(config, optim=replace(config.optim, epochs=2, lr=1e30))
    with pytest.raises(TrainingError, match=r"stage 2, after step 3: \S+ is no longer finite .*the last good "
                                            r"checkpoint stays: last\.pt \(stage 2, step 2\)"):
        Trainer(wild, small_manifest).run(resume=True)
    assert last.read_bytes() == before
    assert not (tmp_path / "run" / "checkpoints" / "stage2_epoch002.pt").exists()
    assert first_nonfinite(load_checkpoint(last)["models"]) is None


def test_clip_with_nonfinite_intrinsics_is_a_clear_error(manifest, tmp_path: Path):
    group = zarr.open_group(str(manifest.store_path / "clips" / "clip0"), mode="r+")
    group.attrs["K"] = [[float("nan"), 0, 31.5], [0, 38.4, 31.5], [0, 0, 1]]
    with pytest.raises(InputError, match="clip0: intrinsics K are not finite"):
        Trainer(_config("baseline", tmp_path / "run"), manifest).run()


@pytest.mark.parametrize("preset", [p for p in PRESETS if p not in ("edgenet", "prism")])
def test_every_depth_pose_preset_builds_and_runs_one_step(preset, manifest):
    config = _config(preset, Path("unused"))
    task = DepthPoseTask(config, stage="2")
    expected_depth = 3 + len(config.model.depth_maps)
    assert task.depth.encoder.encoder.conv1.in_channels == expected_depth
    assert task.pose.encoder.encoder.conv1.in_channels == 2 * (3 + len(config.model.pose_maps))
    dataset = ManifestDataset(manifest, maps=task.required_maps)
    batch = collate([dataset[0], dataset[1]])
    before = task.depth.encoder.encoder.conv1.weight.detach().clone()
    optimizer = torch.optim.Adam(list(task.trainable_parameters()), lr=1e-3)
    out = task(batch, torch.Generator().manual_seed(0), torch.Generator().manual_seed(0))
    out["loss"].backward()
    optimizer.step()
    assert torch.isfinite(out["loss"]) and not torch.equal(before, task.depth.encoder.encoder.conv1.weight)


def test_prism_preset_runs_stage2_then_stage3_from_stage2_weights(manifest, tmp_path: Path):
    summary = Trainer(_config("prism", tmp_path / "run", max_steps=1), manifest).run()
    assert list(summary["stages"]) == ["2", "3"]
    assert all(result["steps"] == 1 for result in summary["stages"].values())
    stage2 = load_checkpoint(tmp_path / "run" / "stage2.pt")["models"]["depth"]
    stage3 = load_checkpoint(tmp_path / "run" / "stage3.pt")["models"]["depth"]
    assert all(torch.equal(stage2[k], stage3[k]) for k in stage2)  # DepthNet frozen in stage 3


def test_edgenet_preset_runs_one_step_on_a_frames_manifest(tmp_path: Path):
    store = make_store(tmp_path / "s.zarr", n_clips=1, n_frames=3, size=32)
    for clip_id in store.clip_ids():
        writer = store.begin_array(clip_id, "edge_label", (32, 32), np.uint8)
        for i in range(3):
            label = np.zeros((32, 32), np.uint8)
            label[10 + i, :] = 1
            writer.append(label)
        store.finish_array(clip_id, "edge_label", writer, {})
    manifest = make_manifest(store, tmp_path / "f.json", kind="frames", modalities=("rgb", "edge_label"))
    summary = Trainer(_config("edgenet", tmp_path / "edge", max_steps=1), manifest).run()
    payload = load_checkpoint(tmp_path / "edge" / "stage1.pt")
    assert summary["stages"]["1"]["steps"] == 1 and payload["task"] == "edgenet"
    assert any(k.startswith("dexined.block_1") for k in payload["models"]["edgenet"])


def test_stage3_alone_without_stage2_weights_is_a_clear_error(manifest, tmp_path: Path):
    config = _config("prism", tmp_path / "run")
    config = replace(config, run=replace(config.run, stage="3"))
    with pytest.raises(InputError, match="stage 3 needs stage-2 weights"):
        Trainer(config, manifest).run()


def test_a_checkpoint_written_before_run_records_still_resumes(small_manifest, tmp_path: Path):
    config = _config("baseline", tmp_path / "run", epochs=1)
    Trainer(config, small_manifest).run()
    last = tmp_path / "run" / "last.pt"
    payload = load_checkpoint(last)
    del payload["record"]  # as checkpoints before the record was added
    torch.save(payload, last)
    Trainer(replace(config, optim=replace(config.optim, epochs=2)), small_manifest).run(resume=True)
    record = load_checkpoint(tmp_path / "run" / "stage2.pt")["record"]
    assert record["stages"]["2"]["resumed_without_record"] and record["stages"]["2"]["steps"] == 4
    assert record["stages_run"] == ["2"]


# --- what each checkpoint holds, and how many stay (issue 18, section 3) ------------------------

RESUME_KEYS = {"optimizer", "rng", "step_in_epoch"}


def test_only_last_pt_carries_the_resume_state_and_every_other_checkpoint_loads_in_prism_eval(straight_run):
    from prism.train.predictor import CheckpointPredictor

    _, _, run = straight_run  # dlpe, 2 epochs of 2 steps
    last = load_checkpoint(run / "last.pt")
    assert RESUME_KEYS <= set(last) and last["optimizer"]["state"]
    others = sorted(p for p in run.rglob("*.pt") if p.name != "last.pt")
    assert {str(p.relative_to(run)) for p in others} == {
        "stage2.pt", "checkpoints/stage2_epoch001.pt", "checkpoints/stage2_epoch002.pt"}
    for path in others:
        payload = load_checkpoint(path)
        assert not RESUME_KEYS & set(payload), path
        assert {"config", "task", "stage", "models", "step", "maps", "record"} <= set(payload), path
        predictor = CheckpointPredictor.from_checkpoint(path, device="cpu")
        assert predictor.stage == "2" and predictor.maps_record == payload["maps"], path
        assert predictor.maps_record  # dlpe reads lum and edge: recorded
    epoch1 = load_checkpoint(run / "checkpoints" / "stage2_epoch001.pt")
    assert epoch1["step"] == 2 and epoch1["epoch"] == 1
    # The stage's end: stage2.pt and the epoch file are one write; last.pt holds the same weights.
    assert (run / "stage2.pt").samefile(run / "checkpoints" / "stage2_epoch002.pt")
    final = load_checkpoint(run / "stage2.pt")["models"]
    assert all(torch.equal(final[net][k], last["models"][net][k]) for net in final for k in final[net])
    assert load_checkpoint(run / "stage2.pt")["record"] == last["record"]


def test_keep_epochs_deletes_exactly_the_older_epoch_checkpoints_of_each_stage(small_manifest, tmp_path: Path):
    # Batch 4 of 4 triplets: one step an epoch; 3 epochs of stage 2, then 3 of stage 3.
    config = _config("prism", tmp_path / "run", epochs=3)
    config = replace(config, optim=replace(config.optim, batch_size=4), run=replace(config.run, keep_epochs=2))
    Trainer(config, small_manifest).run()
    kept = sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir())
    # Stage 3's deletions leave stage 2's newest two alone.
    assert kept == ["stage2_epoch002.pt", "stage2_epoch003.pt", "stage3_epoch002.pt", "stage3_epoch003.pt"]
    assert not (tmp_path / "run" / "init.pt").exists()  # run.save_init is off by default


def test_keep_epochs_0_writes_no_epoch_checkpoint_and_resume_still_continues_the_curve(straight_run, tmp_path: Path):
    manifest, straight, _ = straight_run
    first = _flipping(_config("dlpe", tmp_path / "run", epochs=1))
    first = replace(first, run=replace(first.run, keep_epochs=0))
    Trainer(first, manifest).run()
    Trainer(replace(first, optim=replace(first.optim, epochs=2)), manifest).run(resume=True)
    assert not (tmp_path / "run" / "checkpoints").exists()
    assert {p.name for p in (tmp_path / "run").glob("*.pt")} == {"last.pt", "stage2.pt"}
    np.testing.assert_allclose([x[2] for x in straight], [x[2] for x in _losses(tmp_path / "run")], rtol=0, atol=1e-6)


def test_save_init_writes_the_networks_before_the_first_step_weights_only(small_manifest, tmp_path: Path):
    config = _config("baseline", tmp_path / "run", max_steps=1)
    config = replace(config, run=replace(config.run, save_init=True))
    Trainer(config, small_manifest).run()
    init = load_checkpoint(tmp_path / "run" / "init.pt")
    assert init["step"] == 0 and not RESUME_KEYS & set(init)
    assert init["record"]["init"] == {"spec": "random", "files": {}}
    trained = load_checkpoint(tmp_path / "run" / "stage2.pt")["models"]["depth"]
    assert not all(torch.equal(init["models"]["depth"][k], trained[k]) for k in trained)


def test_resume_of_a_finished_stage_whose_stage_checkpoint_is_missing_writes_it(small_manifest, tmp_path: Path):
    # An older version linked stage2.pt to last.pt after the stage's last save: a kill between
    # the two left last.pt at the stage's end and no stage2.pt.
    config = _config("baseline", tmp_path / "run", epochs=1)
    Trainer(config, small_manifest).run()
    (tmp_path / "run" / "stage2.pt").unlink()
    Trainer(config, small_manifest).run(resume=True)
    payload = load_checkpoint(tmp_path / "run" / "stage2.pt")
    assert payload["step"] == 2 and not RESUME_KEYS & set(payload)
    assert payload["record"]["stages"]["2"]["finished"]
