"""`prism-eval compare`: the runs' tables (the paper's Table 3), CSV and the bar chart."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from prism.cli.eval.app import app


class CompareFormat(str, Enum):
    text = "text"
    markdown = "markdown"
    latex = "latex"
    csv = "csv"


@app.command()
def compare(
    runs: list[Path] = typer.Argument(
        ..., help="prism-eval run output folders (or their metrics.json), other methods' folders written by "
                  "`depth/traj --out`, or folders holding several, such as an evaluated sweep "
                  "(EVAL/<run>/metrics.json)."),
    baseline: Optional[Path] = typer.Option(None, "--baseline", help="Mark changes against this run's row."),
    fmt: CompareFormat = typer.Option(
        CompareFormat.text, "--format", help="What is printed: text (aligned, best *, second '), markdown, "
                                             "latex (booktabs) or csv (one line per run and metric)."),
    out: Optional[list[Path]] = typer.Option(
        None, "--out", help="Also write the table to FILE, in the format its suffix names: .txt .md .tex .csv "
                            ".json, or .png (bar chart of AbsRel and ATE, error bars over seeds); any other "
                            "path is a stem: STEM.md, STEM.csv, STEM.tex and STEM.png. Repeatable."),
    allow_mixed: bool = typer.Option(
        False, "--allow-mixed", help="Show runs whose depth or poses were scored differently (depth scaling or "
                                     "range; pose protocol, alignment or delta) side by side, with a warning, "
                                     "instead of refusing them."),
    as_json: bool = typer.Option(False, "--json", help="Print the table as JSON (instead of --format)."),
) -> None:
    """One table across runs, shaped like the paper's Table 3.

    Runs that differ only in the training seed (read from the config.yaml beside each evaluated
    checkpoint) form one row: mean ± std over them, n runs. Check marks say which maps DepthNet
    and PoseNet take and whether the checkpoint is after stage 3; then depth, then pose metrics.
    The best value of each column is marked, and the second. Another method's outputs
    (`depth/traj --out`) are a row of their own, named by the method, "-" in the check marks.
    Runs scored with other depth options or another pose protocol are refused (--allow-mixed).
    """
    from prism.train import compare as comparing

    table = comparing.compare_runs(runs, baseline, allow_mixed)
    if out:
        comparing.write_outputs(table, out)
    for note in table.notes:
        typer.echo(f"warning: {note}", err=True)
    typer.echo(comparing.render(table, "json" if as_json else fmt.value).rstrip())
