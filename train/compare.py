"""`prism-eval compare`: one table across evaluation runs, as the paper's tables.

Each run is a `prism-eval run` folder (its metrics.json); its row is the overall row. In every
column the best value is in bold and the second best underlined (`<u>..</u>`), lower being
better except for the delta accuracies; ties share the mark. With a baseline, every other
run's cells also show the change against it: ▼ (went down) or ▲ (went up), green when the
change is an improvement and red when it is not, with the relative change in percent.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from prism.pipeline.errors import InputError
from prism.train import tables
from prism.train.evaluate import RUN_SCHEMA

__all__ = ["RunRow", "Comparison", "load_run", "rank_marks", "compare_runs", "comparison_markdown",
           "comparison_csv", "comparison_json"]

BEST, SECOND = "best", "second"
GREEN, RED = "green", "red"


@dataclass(frozen=True)
class RunRow:
    """One run's overall row.

    Attributes:
        name: the label in the table (the folder's name, made unique).
        path: the run folder.
        values: the values in `tables.COLUMN_NAMES` order (None where not measured).
        protocol: the pose protocol.
        options: the run's evaluation options (metrics.json "options").
    """

    name: str
    path: Path
    values: tuple[float | None, ...]
    protocol: str
    options: dict


@dataclass(frozen=True)
class Comparison:
    """The table: rows, per-cell marks, and changes against the baseline.

    Attributes:
        runs: the rows in the order given (the baseline first when it was not among them).
        marks: per row, per column: "best", "second" or None.
        baseline: index of the baseline row, or None.
        deltas: per row, per column: value - baseline value (None without either).
        notes: differences between the runs' options that make them less comparable.
    """

    runs: list[RunRow]
    marks: list[list[str | None]]
    baseline: int | None = None
    deltas: list[list[float | None]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def load_run(path: str | Path) -> tuple[Path, dict]:
    """A run folder (or its metrics.json) -> (folder, the metrics document).

    Raises:
        InputError: no metrics.json, not JSON, or not a prism-eval run document.
    """
    path = Path(path)
    file = path / "metrics.json" if path.is_dir() else path
    if not file.is_file():
        raise InputError(path, "has no metrics.json (is it a `prism-eval run` output folder?)")
    try:
        doc = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(file, f"cannot be read as JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != RUN_SCHEMA:
        found = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise InputError(file, f"is not a prism-eval run result (schema {found!r}, expected {RUN_SCHEMA!r})")
    try:
        doc["overall"]["table"], doc["options"]
    except (KeyError, TypeError):
        raise InputError(file, "lacks the overall table or the options") from None
    return file.parent, doc


def _unique_names(paths: Sequence[Path]) -> list[str]:
    """The shortest path suffixes that tell the runs apart (folder names when they differ)."""
    parts = [Path(p).resolve().parts for p in paths]
    depth = 1
    while True:
        names = ["/".join(p[-depth:]) for p in parts]
        if len(set(names)) == len(names) or depth >= max(len(p) for p in parts):
            return names
        depth += 1


def rank_marks(values: Sequence[float | None], lower_is_better: bool) -> list[str | None]:
    """"best" for the best value(s), "second" for the next distinct value, None otherwise.

    Nothing is marked when fewer than two values are known (a ranking of one says nothing).
    """
    known = sorted({v for v in values if v is not None and math.isfinite(v)}, reverse=not lower_is_better)
    n_known = sum(v is not None and math.isfinite(v) for v in values)
    if n_known < 2:
        return [None] * len(values)
    marks: list[str | None] = []
    for v in values:
        if v is None or not math.isfinite(v):
            marks.append(None)
        elif v == known[0]:
            marks.append(BEST)
        elif len(known) > 1 and v == known[1]:
            marks.append(SECOND)
        else:
            marks.append(None)
    return marks


def _differences(docs: Sequence[dict], names: Sequence[str]) -> list[str]:
    notes = []
    for key, label in (("protocol", "pose protocol"),):
        seen = {n: d.get(key) for n, d in zip(names, docs)}
        if len(set(seen.values())) > 1:
            notes.append(f"the runs differ in {label}: " + ", ".join(f"{n} {v}" for n, v in seen.items()))
    depth = {n: json.dumps(d["options"].get("depth"), sort_keys=True) for n, d in zip(names, docs)}
    if len(set(depth.values())) > 1:
        notes.append("the runs differ in depth options: " + "; ".join(f"{n} {v}" for n, v in depth.items()))
    for name, doc in zip(names, docs):  # prism.train.map_record: a result the user let through, said again here
        maps = (doc.get("inputs") or {}).get("maps")
        if isinstance(maps, dict) and maps.get("verified") is False:
            notes.append(f"{name} was scored on maps of another kind than its training maps (--allow-other-maps): "
                         + "; ".join(maps.get("problems") or ["see its metrics.json"]))
    return notes


def compare_runs(paths: Sequence[str | Path], baseline: str | Path | None = None) -> Comparison:
    """Read the runs and rank every column.

    Args:
        paths: run folders (at least one).
        baseline: a run folder to measure changes against (added as the first row when it
            is not among `paths`).
    """
    if not paths:
        raise InputError("DIRS", "expected at least one run folder")
    loaded = [load_run(p) for p in paths]
    folders = [f.resolve() for f, _ in loaded]
    base_index = None
    if baseline is not None:
        base_folder, base_doc = load_run(baseline)
        base_folder = base_folder.resolve()
        if base_folder in folders:
            base_index = folders.index(base_folder)
        else:
            loaded.insert(0, (base_folder, base_doc))
            folders.insert(0, base_folder)
            base_index = 0
    names = _unique_names(folders)
    runs = [RunRow(name, folder, tuple(tables.table_values(doc["overall"]["table"])), str(doc.get("protocol")),
                   doc["options"]) for name, folder, (_, doc) in zip(names, folders, loaded)]
    columns = list(zip(*[r.values for r in runs])) if runs else []
    column_marks = [rank_marks(col, tables.LOWER_IS_BETTER[name]) for name, col in zip(tables.COLUMN_NAMES, columns)]
    marks = [[column_marks[c][r] for c in range(len(columns))] for r in range(len(runs))]
    deltas: list[list[float | None]] = []
    if base_index is not None:
        base = runs[base_index].values
        for run in runs:
            deltas.append([None if v is None or b is None else v - b for v, b in zip(run.values, base)])
    return Comparison(runs, marks, base_index, deltas, _differences([d for _, d in loaded], names))


def _delta_text(delta: float, base: float, lower_is_better: bool) -> str:
    if delta == 0:
        return "±0"
    arrow = "▼" if delta < 0 else "▲"
    better = (delta < 0) == lower_is_better
    percent = f" ({100.0 * delta / abs(base):+.1f}%)" if base != 0 else ""
    colour = GREEN if better else RED
    return f'<span style="color:{colour}">{arrow}{abs(delta):.4f}{percent}</span>'


def comparison_markdown(comparison: Comparison) -> str:
    """The table in Markdown: best **bold**, second <u>underlined</u>, changes coloured."""
    header = ["run", *tables.COLUMN_NAMES]
    rows = []
    for r, run in enumerate(comparison.runs):
        label = run.name + (" (baseline)" if comparison.baseline == r else "")
        cells = [label]
        for c, (name, value) in enumerate(zip(tables.COLUMN_NAMES, run.values)):
            text = tables.format_value(value)
            mark = comparison.marks[r][c]
            if mark == BEST:
                text = f"**{text}**"
            elif mark == SECOND:
                text = f"<u>{text}</u>"
            if comparison.baseline is not None and r != comparison.baseline:
                delta = comparison.deltas[r][c]
                base = comparison.runs[comparison.baseline].values[c]
                if delta is not None and base is not None:
                    text += " " + _delta_text(delta, base, tables.LOWER_IS_BETTER[name])
            cells.append(text)
        rows.append(cells)
    lines = [tables.markdown_table(header, rows), "",
             "Best in bold, second underlined; lower is better except δ. Lengths in mm, ROT in degrees."]
    if comparison.baseline is not None:
        lines.append(f"Changes against {comparison.runs[comparison.baseline].name}: ▼ down, ▲ up; "
                     "green better, red worse.")
    for note in comparison.notes:
        lines.append(f"Note: {note}.")
    return "\n".join(lines) + "\n"


def comparison_csv(comparison: Comparison) -> str:
    """The table as CSV: run, path, the columns, then (with a baseline) one change column each."""
    header = ["run", "path", *tables.COLUMN_NAMES]
    with_deltas = comparison.baseline is not None
    if with_deltas:
        header += [f"{name} change" for name in tables.COLUMN_NAMES]
    rows = []
    for r, run in enumerate(comparison.runs):
        row: list[Any] = [run.name, str(run.path), *run.values]
        if with_deltas:
            row += comparison.deltas[r]
        rows.append(row)
    return tables.csv_table(header, rows)


def comparison_json(comparison: Comparison) -> dict:
    """The table as a JSON-able dict (for --json)."""
    return {
        "columns": list(tables.COLUMN_NAMES),
        "lower_is_better": tables.LOWER_IS_BETTER,
        "baseline": None if comparison.baseline is None else comparison.runs[comparison.baseline].name,
        "runs": [
            {"name": run.name, "path": str(run.path), "protocol": run.protocol,
             "values": dict(zip(tables.COLUMN_NAMES, run.values)),
             "marks": dict(zip(tables.COLUMN_NAMES, comparison.marks[r])),
             **({"changes": dict(zip(tables.COLUMN_NAMES, comparison.deltas[r]))}
                if comparison.baseline is not None else {})}
            for r, run in enumerate(comparison.runs)
        ],
        "notes": comparison.notes,
    }
