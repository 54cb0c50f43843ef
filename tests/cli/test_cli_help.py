"""`--help` of prism-data, prism-train and prism-eval: no value-type marker column, sub-commands
in the order they are run, and the group's summary naming every command (issue 19, section 4)."""

from __future__ import annotations

import re

import pytest
from typer.testing import CliRunner

from prism.cli.data import app as data_app
from prism.cli.eval import app as eval_app
from prism.cli.train import app as train_app

runner = CliRunner()
#: What typer >= 0.20 prints in front of each option's and argument's help: `<bool>` even for flags.
TYPE_MARKER = re.compile(r"<(bool|str|int|float|path|list\[\w+\])>", re.IGNORECASE)
DATA_COMMANDS = ["synth", "ingest", "maps", "stats", "sample", "inspect", "export"]
EVAL_COMMANDS = ["predict", "run", "depth", "traj", "compare"]


def _help(app, *args: str) -> str:
    result = runner.invoke(app, [*args, "--help"], env={"COLUMNS": "120"})
    assert result.exit_code == 0, result.output
    return result.stdout


def _listed_commands(text: str) -> list[str]:
    panel = text.split("Commands")[1]
    return [m.group(1) for m in re.finditer(r"^│ (\w+)\s", panel, re.MULTILINE)]


@pytest.mark.parametrize("app, args", [(data_app, []), *[(data_app, [c]) for c in DATA_COMMANDS],
                                       (eval_app, []), *[(eval_app, [c]) for c in EVAL_COMMANDS],
                                       (train_app, [])],
                         ids=lambda a: " ".join(a) if isinstance(a, list) else None)
def test_help_shows_no_value_type_marker_column(app, args):
    text = _help(app, *args)
    assert "--help" in text.split("─ Options ─")[1] and not TYPE_MARKER.search(text), text


def test_an_arguments_choices_still_show():
    assert "<hyperkvasir|c3vd|segcol|endomapper|videos>" in _help(data_app, "ingest")


def test_prism_data_lists_its_commands_in_the_order_they_are_run_and_names_export():
    text = _help(data_app)
    assert _listed_commands(text) == DATA_COMMANDS
    assert "synth, ingest, maps, stats, sample, inspect, export." in " ".join(text.split())


def test_prism_eval_lists_its_commands_in_the_order_they_are_run():
    assert _listed_commands(_help(eval_app)) == EVAL_COMMANDS


def test_ranges_still_show_without_the_type_column():
    assert "[x>=1]" in _help(data_app, "maps")  # --batch-size, min=1
