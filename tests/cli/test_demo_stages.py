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
    # stage3.pt: the prism preset's last stage; init.pt: written by --save-init.
    assert evaluated == [run / "init.pt", run / "stage3.pt"]
