"""prism.train.checkpoint: the payload a checkpoint holds, written and restored in one place."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from prism.core.errors import InputError
from prism.train.checkpoint import (
    CHECKPOINT_FORMAT,
    StageState,
    load_checkpoint,
    restore,
    save_checkpoint,
    weights_payload,
    with_resume_state,
)
from prism.train.presets import preset_config


class TwoNets(torch.nn.Module):
    """The part of a training task a checkpoint reads: its name and its networks."""

    task_name = "depth_pose"

    def __init__(self, seed: int):
        super().__init__()
        torch.manual_seed(seed)
        self.depth = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
        self.pose = torch.nn.Linear(4, 6)

    def models(self) -> dict[str, torch.nn.Module]:
        return {"depth": self.depth, "pose": self.pose}


def _trained_optimizer(task: torch.nn.Module) -> torch.optim.Adam:
    optimizer = torch.optim.Adam(task.parameters(), lr=1e-3)
    loss = task.depth(torch.ones(1, 3, 5, 5)).mean() + task.pose(torch.ones(4)).sum()
    loss.backward()
    optimizer.step()
    return optimizer


def test_last_pt_holds_the_documented_keys_and_restores_weights_optimiser_and_generators(tmp_path: Path):
    config = preset_config("prism")
    task = TwoNets(seed=1)
    optimizer = _trained_optimizer(task)
    generators = {"automask": torch.Generator().manual_seed(5), "jitter": torch.Generator().manual_seed(7)}
    torch.rand(3, generator=generators["jitter"])  # a state other than the seed's
    state = StageState("2", epoch=3, step_in_epoch=2, step=41, best=0.25, best_metric="val_abs_rel")
    weights = weights_payload(config, task, state, {"edges": {"extractor": "x"}}, {"stages": {"2": {}}})
    save_checkpoint(with_resume_state(weights, optimizer, state, generators), tmp_path / "last.pt")

    payload = load_checkpoint(tmp_path / "last.pt")
    assert set(payload) == {"format", "version", "config", "task", "stage", "models", "epoch", "step", "best",
                            "best_metric", "maps", "record", "optimizer", "step_in_epoch", "rng"}
    assert payload["format"] == CHECKPOINT_FORMAT and payload["config"] == config.to_dict()
    assert set(weights) == set(payload) - {"format", "version", "optimizer", "step_in_epoch", "rng"}

    fresh = TwoNets(seed=2)
    fresh_optimizer = torch.optim.Adam(fresh.parameters(), lr=1e-3)
    fresh_generators = {"automask": torch.Generator(), "jitter": torch.Generator()}
    assert restore(payload, fresh, fresh_optimizer, fresh_generators) == state
    for name, module in task.models().items():
        for key, value in module.state_dict().items():
            assert torch.equal(fresh.models()[name].state_dict()[key], value), (name, key)
    assert torch.equal(fresh_optimizer.state_dict()["state"][0]["exp_avg"], optimizer.state_dict()["state"][0]["exp_avg"])
    for name, g in generators.items():
        assert torch.equal(torch.rand(4, generator=fresh_generators[name]), torch.rand(4, generator=g)), name


def test_the_weights_payload_copies_the_record_the_loop_goes_on_changing():
    record = {"stages": {"2": {"finished": False}}}
    weights = weights_payload(preset_config("prism"), TwoNets(seed=1), StageState("2"), {}, record)
    record["stages"]["2"]["finished"] = True
    assert weights["record"]["stages"]["2"]["finished"] is False
    assert weights["step"] == 0 and weights["best"] == float("inf") and weights["best_metric"] is None


def test_a_file_that_is_not_a_prism_checkpoint_is_named(tmp_path: Path):
    torch.save({"format": "other/1"}, tmp_path / "x.pt")
    with pytest.raises(InputError, match="x.pt.*not a prism checkpoint"):
        load_checkpoint(tmp_path / "x.pt")
