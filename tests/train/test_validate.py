"""Validation: depth abs_rel by the evaluation protocol when ground truth exists, else the loss."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from prism.core.errors import InputError
from prism.train.board import Board
from prism.train.checkpoint import load_checkpoint
from prism.train.data import Batch
from prism.train.loop import Trainer
from prism.train.depth_metrics import DepthOptions
from prism.train.presets import preset_config
from prism.train.task import DepthPoseTask
from prism.train.validate import manifest_has_depth, plan, validate
from tests.train.fixtures import make_manifest, make_store

MIN_DEPTH, MAX_DEPTH = 0.1, 100.0  # the model's disparity range (ModelConfig defaults)


def _batches(seed: int = 0, n: int = 2, size: int = 32) -> list[Batch]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        depth = 20.0 + 100.0 * torch.rand(2, 1, size, size, generator=g)  # some beyond the 100 mm cap
        depth[:, :, :4] = 0.0  # unknown
        valid = torch.ones(2, 1, size, size, dtype=torch.uint8)
        valid[:, :, :, :3] = 0
        out.append(Batch(frames=torch.randint(0, 256, (2, 3, 3, size, size), generator=g, dtype=torch.uint8),
                         offsets=(-1, 0, 1), maps={}, valid=valid, K=torch.eye(3).expand(2, 3, 3).clone(),
                         index=torch.tensor([2 * i, 2 * i + 1]), depth=depth))
    return out


def _expected_abs_rel(gt: np.ndarray, disparity: np.ndarray, valid: np.ndarray, cap: float) -> float:
    """Per frame: valid gt in (0, cap], median scaling, cap, mean |gt - pred| / gt; mean of frames."""
    pred = 1.0 / (1.0 / MAX_DEPTH + (1.0 / MIN_DEPTH - 1.0 / MAX_DEPTH) * disparity)
    values = []
    for g, p, v in zip(gt, pred, valid):
        mask = (g > 0) & (g <= cap) & (v > 0)
        g, p = g[mask], p[mask]
        p = np.clip(p * np.median(g) / np.median(p), 1e-3, cap)
        values.append(np.mean(np.abs(g - p) / g))
    return float(np.mean(values))


def test_depth_validation_is_the_evaluation_protocols_abs_rel(monkeypatch):
    task = DepthPoseTask(preset_config("baseline"))
    batches = _batches()
    g = torch.Generator().manual_seed(1)
    disparities = [torch.rand(2, 1, 32, 32, generator=g, dtype=torch.float64) for _ in batches]
    calls = iter(disparities)
    monkeypatch.setattr(task, "predict_depth_disparities", lambda rgb, maps: [next(calls).float()])
    result = validate(task, batches, device=torch.device("cpu"), autocast=False, with_loss=False,
                      depth_options=DepthOptions(max_depth=100.0))
    gt = torch.cat([b.depth for b in batches])[:, 0].double().numpy()
    valid = torch.cat([b.valid for b in batches])[:, 0].numpy()
    disparity = torch.cat(disparities)[:, 0].float().double().numpy()
    assert result.metric == "val_abs_rel"
    assert result.value == pytest.approx(_expected_abs_rel(gt, disparity, valid, 100.0), rel=1e-5)
    assert {"val_abs_rel", "val_rmse", "val_a1"} <= set(result.scalars) and "val_loss" not in result.scalars
    assert task.training  # the task's mode is restored


def test_stage3_validation_chooses_the_loss_even_with_depth(monkeypatch):
    task = DepthPoseTask(preset_config("baseline"))
    monkeypatch.setattr(task, "predict_depth_disparities", lambda rgb, maps: [torch.full((2, 1, 32, 32), 0.5)])
    monkeypatch.setattr(task, "step_losses", lambda batch, g, j: {"loss": torch.tensor(float(batch.index[0]))})
    result = validate(task, _batches(), device=torch.device("cpu"), autocast=False, with_loss=True,
                      depth_options=DepthOptions(max_depth=100.0), select_depth=False)
    assert result.metric == "val_loss" and result.value == pytest.approx(1.0)  # mean of 0, 0, 2, 2
    assert "val_abs_rel" in result.scalars


def test_validation_plan_follows_the_manifest(tmp_path: Path):
    task = DepthPoseTask(preset_config("baseline"))
    with_gt = make_store(tmp_path / "gt.zarr", n_clips=1, n_frames=4, size=32)
    without = make_store(tmp_path / "no.zarr", n_clips=1, n_frames=4, size=32, with_gt=False)
    assert manifest_has_depth(make_manifest(with_gt, tmp_path / "a.json"))
    assert plan(task, make_manifest(with_gt, tmp_path / "a.json")) == (True, True)
    assert plan(task, make_manifest(without, tmp_path / "b.json")) == (True, False)
    assert plan(task, make_manifest(with_gt, tmp_path / "c.json", kind="frames")) == (False, True)
    with pytest.raises(InputError, match=r"d\.json: a frames validation manifest without depth"):
        plan(task, make_manifest(without, tmp_path / "d.json", kind="frames"))


class _Writer:
    """Stands in for TensorBoard's SummaryWriter: records the calls."""

    def __init__(self):
        self.scalars, self.images = [], []

    def add_scalar(self, tag, value, step):
        self.scalars.append((tag, value, step))

    def add_image(self, tag, image, step, dataformats):
        self.images.append((tag, image.shape, image.dtype, step, dataformats))

    def flush(self):
        pass

    def close(self):
        pass


@pytest.fixture(scope="module")
def validated_run(tmp_path_factory):
    """One dl step with a validation manifest that has depth, TensorBoard replaced by a recorder."""
    root = tmp_path_factory.mktemp("val")
    store = make_store(root / "s.zarr", n_clips=1, n_frames=5, size=64)
    manifest = make_manifest(store, root / "m.json")
    config = preset_config("dl")
    config = replace(config, data=replace(config.data, workers=0, val_manifest=str(manifest.path)),
                     optim=replace(config.optim, batch_size=2, max_steps=1),
                     run=replace(config.run, out=str(root / "run"), device="cpu", image_every=1)).validate()
    writer = _Writer()
    mp = pytest.MonkeyPatch()
    mp.setattr("prism.train.loop.open_board", lambda out, enabled, every: Board(writer, every))
    try:
        Trainer(config, manifest, val_manifest=manifest).run()
    finally:
        mp.undo()
    return root / "run", writer


def test_best_checkpoint_is_chosen_by_depth_error_and_says_so(validated_run):
    run, _ = validated_run
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    val = [r for r in records if r["kind"] == "val"]
    assert len(val) == 1 and val[0]["metric"] == "val_abs_rel" and val[0]["value"] == val[0]["val_abs_rel"]
    assert 0 <= val[0]["val_abs_rel"] < 1 and "val_loss" in val[0]
    best = load_checkpoint(run / "best-stage2.pt")
    assert best["best_metric"] == "val_abs_rel" and best["best"] == pytest.approx(val[0]["value"])


def test_tensorboard_gets_every_record_and_a_disparity_image(validated_run):
    _, writer = validated_run
    tags = {tag for tag, _, _ in writer.scalars}
    assert {"stage2/train/loss", "stage2/train/lr", "stage2/train/samples_per_s", "stage2/val/val_abs_rel"} <= tags
    assert writer.images == [("stage2/disparity", (64, 64, 3), np.uint8, 1, "HWC")]
