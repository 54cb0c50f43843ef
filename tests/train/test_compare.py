"""prism.train.compare and `prism-eval compare` on single runs: best and second marked, baseline changes.

Rows grouped over seeds, check marks, LaTeX and the chart: test_compare_table3.py.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from prism.core.errors import InputError
from prism.train import compare as cmp
from prism.cli.eval import app
from prism.train.evaluate import RUN_SCHEMA
from prism.train.tables import COLUMN_NAMES

runner = CliRunner()
OPTIONS = {"depth": {"scaling": "median", "min_depth": 0.001, "max_depth": 100.0},
           "pose": {"protocol": "prism", "align": "sim3", "delta": 1}}

# The paper's C3VD rows (RMSE, AbsRel, ATE) plus made-up accuracies.
ROWS = {
    "monodepth2": {"RMSE": 6.3138, "AbsRel": 0.1501, "ATE": 2.7025, "δ<1.25": 0.80},
    "shades": {"RMSE": 7.1065, "AbsRel": 0.1500, "ATE": 1.2533, "δ<1.25": 0.70},
    "prism": {"RMSE": 6.1246, "AbsRel": 0.1475, "ATE": 1.9077, "δ<1.25": 0.85},
}


def write_run(folder: Path, table: dict, protocol: str = "prism") -> Path:
    folder.mkdir(parents=True)
    full = {name: table.get(name) for name in COLUMN_NAMES}
    doc = {"schema": RUN_SCHEMA, "protocol": protocol, "options": OPTIONS, "overall": {"table": full},
           "per_clip": {}}
    (folder / "metrics.json").write_text(json.dumps(doc))
    return folder


@pytest.fixture
def runs(tmp_path: Path) -> list[Path]:
    return [write_run(tmp_path / name, table) for name, table in ROWS.items()]


def cell(markdown: str, run: str, column: str) -> str:
    lines = [line for line in markdown.splitlines() if line.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0].split(" ")[0] == run:
            return cells[header.index(column)]
    raise KeyError(run)


def test_best_is_bold_and_second_underlined_lower_is_better_for_errors(runs):
    markdown = cmp.comparison_markdown(cmp.compare_runs(runs))
    assert cell(markdown, "prism", "RMSE") == "**6.1246**"
    assert cell(markdown, "monodepth2", "RMSE") == "<u>6.3138</u>"
    assert cell(markdown, "shades", "RMSE") == "7.1065"
    assert cell(markdown, "shades", "ATE") == "**1.2533**"
    assert cell(markdown, "prism", "ATE") == "<u>1.9077</u>"
    assert cell(markdown, "shades", "AbsRel") == "<u>0.1500</u>"


def test_delta_accuracies_rank_higher_as_better(runs):
    markdown = cmp.comparison_markdown(cmp.compare_runs(runs))
    assert cell(markdown, "prism", "δ<1.25") == "**0.8500**"
    assert cell(markdown, "monodepth2", "δ<1.25") == "<u>0.8000</u>"
    assert cell(markdown, "shades", "δ<1.25") == "0.7000"


def test_ties_share_the_mark_and_missing_values_are_dashes(tmp_path: Path):
    a = write_run(tmp_path / "a", {"RMSE": 1.0})
    b = write_run(tmp_path / "b", {"RMSE": 1.0})
    c = write_run(tmp_path / "c", {"RMSE": 2.0})
    markdown = cmp.comparison_markdown(cmp.compare_runs([a, b, c]))
    assert cell(markdown, "a", "RMSE") == cell(markdown, "b", "RMSE") == "**1.0000**"
    assert cell(markdown, "c", "RMSE") == "<u>2.0000</u>"
    assert cell(markdown, "a", "ATE") == "–"


def test_rank_marks_needs_two_values():
    assert cmp.rank_marks([3.0, None], True) == [None, None]
    assert cmp.rank_marks([3.0, 1.0, 2.0], True) == [None, "best", "second"]
    assert cmp.rank_marks([3.0, 1.0, 2.0], False) == ["best", None, "second"]


def test_baseline_changes_are_green_when_better_and_red_when_worse(runs):
    table = cmp.compare_runs(runs, baseline=runs[0])
    markdown = cmp.comparison_markdown(table)
    assert cell(markdown, "monodepth2", "RMSE") == "<u>6.3138</u>"  # the baseline row has no change
    rmse = cell(markdown, "prism", "RMSE")
    assert rmse.startswith("**6.1246** ") and '<span style="color:green">▼0.1892 (-3.0%)</span>' in rmse
    worse = cell(markdown, "shades", "RMSE")
    assert '<span style="color:red">▲0.7927 (+12.6%)</span>' in worse
    # Accuracies: up is better.
    assert '<span style="color:green">▲0.0500' in cell(markdown, "prism", "δ<1.25")
    assert '<span style="color:red">▼0.1000' in cell(markdown, "shades", "δ<1.25")
    assert "monodepth2 (baseline)" in markdown


def test_a_baseline_outside_the_runs_becomes_the_first_row(runs):
    table = cmp.compare_runs(runs[1:], baseline=runs[0])
    assert [r.name for r in table.runs] == ["monodepth2", "shades", "prism"] and table.baseline == 0


def test_csv_is_long_one_line_per_run_and_metric(runs):
    rows = list(csv.DictReader(io.StringIO(cmp.comparison_csv(cmp.compare_runs(runs, baseline=runs[0])))))
    assert len(rows) == len(ROWS) * len(COLUMN_NAMES)
    prism = {r["metric"]: r for r in rows if r["run"] == "prism"}
    assert float(prism["RMSE"]["value"]) == 6.1246 and prism["ROT"]["value"] == ""
    assert prism["RMSE"]["seed"] == "" and prism["RMSE"]["configuration"] == ""  # nothing recorded of training


def test_runs_with_the_same_folder_name_are_told_apart(tmp_path: Path):
    a = write_run(tmp_path / "x" / "eval", {"RMSE": 1.0})
    b = write_run(tmp_path / "y" / "eval", {"RMSE": 2.0})
    assert [r.name for r in cmp.compare_runs([a, b]).runs] == ["x/eval", "y/eval"]


def test_different_protocols_are_refused_or_with_allow_mixed_noted(tmp_path: Path):
    a = write_run(tmp_path / "a", {"ATE": 1.0})
    b = write_run(tmp_path / "b", {"ATE": 2.0}, protocol="simcol")
    with pytest.raises(InputError, match=r"b: run b's poses were scored with protocol simcol.*run a's with protocol "
                                         r"prism.*do not compare in one column"):
        cmp.compare_runs([a, b])
    table = cmp.compare_runs([a, b], allow_mixed=True)
    assert table.notes and "pose protocol" in table.notes[0]


def test_cli_compare_prints_plain_text_and_out_stem_writes_markdown_csv_latex_and_chart(runs, tmp_path: Path):
    result = runner.invoke(app, ["compare", *map(str, runs), "--baseline", str(runs[0]),
                                 "--out", str(tmp_path / "table")])
    assert result.exit_code == 0, result.output
    assert "**" not in result.stdout and "<span" not in result.stdout and "<u>" not in result.stdout
    assert "6.1246* ▼0.1892 (-3.0%)" in result.stdout
    markdown = (tmp_path / "table.md").read_text()
    assert '**6.1246** <span style="color:green">▼0.1892 (-3.0%)</span>' in markdown
    assert (tmp_path / "table.csv").read_text().startswith("run,configuration,seed,metric,value")
    assert (tmp_path / "table.tex").read_text().count(r"\bottomrule") == 1
    assert (tmp_path / "table.png").stat().st_size > 0


def test_cli_compare_out_with_a_suffix_writes_that_format_only(runs, tmp_path: Path):
    result = runner.invoke(app, ["compare", *map(str, runs), "--out", str(tmp_path / "table.md"), "--format", "markdown"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "table.md").read_text() == result.stdout
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("table")) == ["table.md"]


def test_cli_compare_of_a_folder_without_metrics_is_one_error_line(tmp_path: Path, runs):
    (tmp_path / "empty").mkdir()
    result = runner.invoke(app, ["compare", str(runs[0]), str(tmp_path / "empty")])
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "no metrics.json" in lines[0]


def test_load_run_refuses_other_json(tmp_path: Path):
    (tmp_path / "metrics.json").write_text(json.dumps({"schema": "something/1"}))
    with pytest.raises(InputError, match="not a prism-eval run result"):
        cmp.load_run(tmp_path)


def test_a_run_scored_on_other_maps_is_named_in_the_notes(tmp_path: Path):
    runs = [write_run(tmp_path / name, table) for name, table in ROWS.items()]
    doc = json.loads((runs[2] / "metrics.json").read_text())
    doc["inputs"] = {"maps": {"allow_other_maps": True, "verified": False,
                              "problems": ["s.zarr/clips/c: has 'edge' maps made by classical-edges/2"]}}
    (runs[2] / "metrics.json").write_text(json.dumps(doc))
    result = runner.invoke(app, ["compare", *map(str, runs)])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert warnings == ["warning: prism was scored on maps of another kind than its training maps "
                        "(--allow-other-maps): s.zarr/clips/c: has 'edge' maps made by classical-edges/2"]
