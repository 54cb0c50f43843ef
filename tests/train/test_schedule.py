"""prism.train.schedule: the learning rate per epoch, the steps each stage takes, and each epoch's order."""

from __future__ import annotations

from dataclasses import replace

import pytest

from prism.train.presets import preset_config
from prism.train.schedule import epoch_order, lr_at_epoch, planned_steps, stages_of, steps_done


def test_lr_steps_down_after_step_epochs():
    config = replace(preset_config("baseline"), optim=replace(preset_config("baseline").optim, lr=1e-4, step_epochs=15))
    assert lr_at_epoch(config, 14) == pytest.approx(1e-4)
    assert lr_at_epoch(config, 15) == pytest.approx(1e-5)


@pytest.mark.parametrize("n_samples, world, max_steps, steps", [
    (100, 1, None, 160),  # 8 full batches of 12 (the last 4 samples dropped) x 20 epochs
    (100, 4, None, 40),  # rank 0's 25 samples: 2 batches
    (100, 1, 50, 50),  # --max-steps caps each stage
    (5, 1, None, 20),  # fewer samples than a batch: one partial batch an epoch
])
def test_planned_steps_are_epochs_times_batches_capped_by_max_steps(n_samples, world, max_steps, steps):
    config = preset_config("prism")  # stages 2 and 3, batches of 12, 20 epochs
    config = replace(config, optim=replace(config.optim, max_steps=max_steps))
    assert planned_steps(config, n_samples, world) == {"2": steps, "3": steps}


def test_a_resumed_run_has_the_earlier_stages_and_its_last_pts_steps_behind_it():
    planned = {"2": 160, "3": 160}
    assert steps_done(planned, None) == {}
    assert steps_done(planned, {"stage": "2", "step": 30}) == {"2": 30}
    assert steps_done(planned, {"stage": "3", "step": 7}) == {"2": 160, "3": 7}


def test_each_epoch_has_its_own_seeded_order_and_ranks_share_it_without_overlap():
    first = epoch_order(10, seed=3, stage="2", epoch=0)
    assert sorted(first) == list(range(10)) and first == epoch_order(10, seed=3, stage="2", epoch=0)
    assert first != epoch_order(10, seed=3, stage="2", epoch=1) and first != epoch_order(10, seed=3, stage="3", epoch=0)
    shares = [epoch_order(10, 3, "2", 0, rank, world=3) for rank in range(3)]
    assert sorted(sum(shares, [])) == list(range(10)) and shares[0] == first[0::3]


def test_the_run_stages_come_in_order():
    config = preset_config("prism")
    assert stages_of(config) == ["2", "3"]
    assert stages_of(replace(config, run=replace(config.run, stage="3"))) == ["3"]
