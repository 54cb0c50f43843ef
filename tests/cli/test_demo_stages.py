"""prism-demo's stages, without running them: every checkpoint its prism-eval commands read is
one its prism-train command writes (init.pt only exists when training asks for it)."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer.main

from prism.cli.demo import DemoConfig, stages
from prism.cli.train import app as train_app


@pytest.mark.parametrize("quick", [True, False])
def test_the_demo_trains_with_save_init_and_evaluates_the_init_pt_that_writes(quick: bool, tmp_path: Path):
    commands = [command for _, group in stages(DemoConfig(tmp_path, quick)) for command in group]
    (train_args,) = [args for program, args in commands if program == "prism-train"]
    params = typer.main.get_command(train_app).make_context("prism-train", list(train_args)).params
    assert params["save_init"] is True
    run = Path(params["out"])
    evaluated = [Path(args[args.index("--checkpoint") + 1]) for program, args in commands
                 if program == "prism-eval" and "--checkpoint" in args]
    # init.pt: written by --save-init; stage2.pt and stage3.pt: the prism preset's two stages.
    assert evaluated == [run / "init.pt", run / "stage2.pt", run / "stage3.pt"]


@pytest.mark.parametrize("quick", [True, False])
def test_the_demo_scores_only_c3vd_test_split_sequences_and_writes_one(quick: bool, tmp_path: Path):
    from prism.datasets.c3vd import split_of
    from prism.datasets.synthetic.writers import plan_clips

    cfg = DemoConfig(tmp_path, quick)
    commands = [args for _, group in stages(cfg) for program, args in group if program == "prism-data"]
    (synth,) = [a for a in commands if a[:2] == ["synth", "c3vd"]]
    (sample,) = [a for a in commands if a[0] == "sample" and "c3vd" in a]
    assert sample[sample.index("--split") + 1] == "test"
    clips = int(synth[synth.index("--clips") + 1])
    frames = int(synth[synth.index("--frames") + 1]) if "--frames" in synth else None
    planned = plan_clips("c3vd", clips, frames, (64, 52))
    tested = [c for c in planned if split_of(c.sequence) == "test"]
    assert [c.sequence for c in tested] == ["cecum_t4_b"]
    # The full demo scores a real-length sequence; --quick a short one (its --help says so).
    assert tested[0].request.n_frames == (12 if quick else 425)
