"""`prism-eval compare`: one table across evaluation runs, shaped like the paper's Table 3.

Each run is a `prism-eval run` folder, or another method's outputs recorded by `prism-eval depth
/ traj --out DIR` (prism.train.external), by its metrics.json; a folder holding several, such as a
sweep's evaluations SWEEP_EVAL/<run>/metrics.json, stands for all of them. What a run trained
is read from the checkpoint it evaluated: the maps and stage from metrics.json's "predictor",
the seed and the rest of the training config from the config.yaml of that checkpoint's run
folder (its `record` section names the input configuration). Another method is a row of its
own, named by its recorded name, with "-" in the check-mark columns (no prism configuration).

The numbers of one column must mean the same thing: runs whose depth was scored with other depth
options (scaling, range), or whose poses under another protocol, alignment or delta, are refused,
naming two such runs (`allow_mixed` shows them anyway, with a note).

Rows are configurations: runs whose training config and evaluation differ only in the seed
form one row, with the mean and the sample standard deviation (ddof 1) over them and their
number n; a run whose config.yaml cannot be found stands alone. Columns: check marks for the
maps DepthNet and PoseNet take and for stage 3, then the depth metrics, then the pose metrics.
In every column the best mean is marked and the second best too (lower is better except the
delta accuracies; ties share the mark). With a baseline, every other row also shows the change
of its mean against the baseline row's: ▼ (went down) or ▲ (went up).

Formats: `comparison_text` (aligned columns for the terminal, best `*`, second `'`),
`comparison_markdown` (best **bold**, second <u>underlined</u>, changes coloured green/red),
`comparison_latex` (booktabs, \\textbf / \\underline), `comparison_csv` (long format, one row per
run and metric), `comparison_chart` (PNG bars of AbsRel and ATE per row, error bars over seeds).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd
import yaml

from prism.core.errors import InputError
from prism.train import external, tables
from prism.train.evaluate import PAPER_COLUMNS, RUN_SCHEMA

__all__ = ["RunSetup", "RunRow", "Row", "Comparison", "TABLE_COLUMNS", "FORMATS", "OUT_SUFFIXES", "load_run",
           "find_runs", "run_setup", "rank_marks", "compare_runs", "runs_frame", "comparison_text",
           "comparison_markdown", "comparison_latex", "comparison_csv", "comparison_json", "comparison_chart",
           "chart_size", "render", "output_files", "write_outputs"]

BEST, SECOND = "best", "second"
GREEN, RED = "green", "red"
#: The metric columns in Table 3's order: depth (errors, then the delta accuracies), then pose.
TABLE_COLUMNS: tuple[str, ...] = (tuple(c[0] for c in PAPER_COLUMNS if c[1] == "depth")
                                  + tuple(c[0] for c in PAPER_COLUMNS if c[1] == "pose"))
DEPTH_COLUMNS = frozenset(c[0] for c in PAPER_COLUMNS if c[1] == "depth")
#: What `render` prints and `--out` writes, by file suffix.
FORMATS = ("text", "markdown", "latex", "csv")
OUT_SUFFIXES = {".txt": "text", ".md": "markdown", ".tex": "latex", ".csv": "csv", ".json": "json", ".png": "chart"}
#: What `--out STEM` (a path without one of OUT_SUFFIXES) writes.
STEM_SUFFIXES = (".md", ".csv", ".tex", ".png")
#: Training-config sections whose every key can change the trained networks (run.* says where and
#: how fast a run executes, its seed apart; data.workers only how fast samples load).
_RESULT_SECTIONS = ("data", "model", "loss", "optim")
_SPEED_KEYS = {"data": ("workers",)}
_CHECK_COLUMNS = (("D.edge", "depth", "edge"), ("D.lum", "depth", "lum"), ("P.edge", "pose", "edge"),
                  ("P.lum", "pose", "lum"), ("S3", "stage3", None))
TICK = "✓"
#: The check-mark cells of another method's row: they do not apply.
NOT_PRISM = "-"


@dataclass(frozen=True)
class RunSetup:
    """What a run trained, as far as its files say.

    Attributes:
        depth_maps: maps DepthNet takes after RGB (None: not recorded, e.g. another method).
        pose_maps: maps PoseNet takes after RGB (None: not recorded).
        stage3: whether the evaluated checkpoint is after stage 3 (None: not recorded).
        joint: trained with the joint edge loss (stage 2 with it on both networks); None unknown.
        configuration: e.g. "dlpe+s3" (None when nothing is recorded).
        preset: the training preset name (None when unknown).
        seed: the training seed (None without the run's config.yaml).
        config_file: the config.yaml read, or None.
        key: runs with equal keys differ only in the seed (None: groups with no other run).
        method: another method's name (`prism-eval depth/traj --out`); None for a prism run.
    """

    depth_maps: tuple[str, ...] | None = None
    pose_maps: tuple[str, ...] | None = None
    stage3: bool | None = None
    joint: bool | None = None
    configuration: str | None = None
    preset: str | None = None
    seed: int | None = None
    config_file: Path | None = None
    key: str | None = None
    method: str | None = None


@dataclass(frozen=True)
class RunRow:
    """One run's overall row.

    Attributes:
        name: its label (the folder's name, made unique).
        path: the run folder.
        values: the values in `tables.COLUMN_NAMES` order (None where not measured).
        protocol: the pose protocol.
        options: the run's evaluation options (metrics.json "options").
        setup: what it trained.
    """

    name: str
    path: Path
    values: tuple[float | None, ...]
    protocol: str
    options: dict
    setup: RunSetup = field(default_factory=RunSetup)

    def value(self, column: str) -> float | None:
        return self.values[tables.COLUMN_NAMES.index(column)]


@dataclass(frozen=True)
class Row:
    """One row of the table: a run, or runs that differ only in the seed.

    Attributes:
        label: the run's name (one run), else its configuration (see `_label`).
        runs: indices into `Comparison.runs`.
        setup: the first run's setup (the others differ only in the seed).
        mean, std: per column of TABLE_COLUMNS, over the runs that measured it (std None with
            fewer than two); None where no run measured it.
        counts: per column, how many runs measured it.
    """

    label: str
    runs: tuple[int, ...]
    setup: RunSetup
    mean: tuple[float | None, ...]
    std: tuple[float | None, ...]
    counts: tuple[int, ...]

    @property
    def n(self) -> int:
        return len(self.runs)


@dataclass(frozen=True)
class Comparison:
    """The table: runs, their rows, per-cell marks, and changes against the baseline row.

    Attributes:
        runs: the runs in the order given (the baseline first when it was not among them).
        rows: the table's rows, in order of their first run.
        marks: per row, per column of TABLE_COLUMNS: "best", "second" or None.
        baseline: index of the baseline row, or None.
        deltas: per row, per column: mean - baseline mean (None without either).
        notes: what makes the runs less comparable, or a row less than it seems.
    """

    runs: list[RunRow]
    rows: list[Row]
    marks: list[list[str | None]]
    baseline: int | None = None
    deltas: list[list[float | None]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def has_setups(self) -> bool:
        """Whether any run says what it trained (else the check-mark columns are left out)."""
        return any(r.setup.depth_maps is not None for r in self.runs)

    @property
    def has_joint(self) -> bool:
        return any(r.setup.joint for r in self.runs)


# --- reading -------------------------------------------------------------------------------------


def load_run(path: str | Path) -> tuple[Path, dict]:
    """A run folder (or its metrics.json) -> (folder, the metrics document).

    Raises:
        InputError: no metrics.json, not JSON, or not a prism-eval run document.
    """
    path = Path(path)
    file = path / "metrics.json" if path.is_dir() else path
    if not file.is_file():
        raise InputError(path, "has no metrics.json (is it a `prism-eval run` output folder, or one of "
                               "`prism-eval depth/traj --out`?)")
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


def _run_folders_below(folder: Path) -> list[Path]:
    """Folders below `folder` that hold a metrics.json, sorted; a run folder's own subfolders (its
    thousands of depth pictures) are not searched."""
    found = []
    for current, subfolders, files in os.walk(folder):
        if "metrics.json" in files and current != str(folder):
            found.append(Path(current))
            subfolders.clear()
        subfolders.sort()
    return sorted(found)


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """Run folders from the arguments: each a run folder or metrics.json, or a folder holding
    run folders at any depth (sorted by path), such as an evaluated sweep.

    Raises:
        InputError: nothing given; a path that is neither; a run reached twice.
    """
    if not paths:
        raise InputError("DIRS", "expected at least one run folder")
    found: list[Path] = []
    for path in map(Path, paths):
        if path.is_file() or (path / "metrics.json").is_file() or not path.is_dir():
            found.append(path)  # load_run reads it or says what is missing
            continue
        inside = _run_folders_below(path)
        if not inside:
            raise InputError(path, "has no metrics.json, nor any folder below it (is it a `prism-eval run` output "
                                   "folder, or a folder of them? a training run or sweep is evaluated first, with "
                                   "`prism-eval run --checkpoint RUN/stage3.pt --out EVAL/RUN`; another method's "
                                   "outputs with `prism-eval depth/traj ... --out EVAL/METHOD`)")
        found += inside
    seen: dict[Path, Path] = {}
    for path in found:
        folder = (path.parent if path.is_file() else path).resolve()
        if folder in seen:
            raise InputError(path, f"is given twice (as {seen[folder]} and {path}); each run counts once in a mean")
        seen[folder] = path
    return found


def _config_file(checkpoint: Path, folder: Path) -> Path | None:
    """The config.yaml of the run folder a checkpoint is in (RUN/stage3.pt, RUN/checkpoints/x.pt).

    A relative checkpoint path is as `prism-eval run` was given it: from the current folder, or,
    when compare runs elsewhere, from a folder above the evaluation `folder` (where `run` ran).
    """
    bases = [Path()] if checkpoint.is_absolute() else [Path(), *Path(folder).resolve().parents]
    for base in bases:
        path = base / checkpoint
        for run in (path.parent, path.parent.parent):
            if (run / "config.yaml").is_file():
                return run / "config.yaml"
    return None


def _configuration_name(depth_maps: Sequence[str], pose_maps: Sequence[str]) -> str:
    """The paper's name of an input configuration (dlpe, ...), or one spelled out from the maps."""
    from prism.train.config import TrainConfig, merge
    from prism.train.presets import configuration_of

    config = merge(TrainConfig(), {"model": {"depth_maps": list(depth_maps), "pose_maps": list(pose_maps)},
                                   "run": {"stage": "2"}})
    return configuration_of(config) or f"D[{'+'.join(depth_maps) or '-'}]P[{'+'.join(pose_maps) or '-'}]"


def _maps(value: Any) -> tuple[str, ...] | None:
    return tuple(str(v) for v in value) if isinstance(value, (list, tuple)) else None


def run_setup(folder: Path, doc: Mapping[str, Any], name: str | None = None) -> tuple[RunSetup, list[str]]:
    """What the run in `folder` (called `name` in notes) trained (see RunSetup), and notes on what
    could not be read.

    The maps and the evaluated stage come from metrics.json's "predictor" (the checkpoint as it
    was loaded); the seed, the edge loss and the grouping key from the config.yaml of the
    checkpoint's run folder (a relative checkpoint path is found as `_config_file` says).

    Raises:
        InputError: that config.yaml exists but cannot be read, or is not a YAML mapping.
    """
    if external.is_external(doc):  # another method: it has no prism configuration by nature
        return RunSetup(method=external.method_name(doc)), []
    predictor = doc.get("predictor") if isinstance(doc.get("predictor"), Mapping) else {}
    depth_maps, pose_maps = _maps(predictor.get("depth_maps")), _maps(predictor.get("pose_maps"))
    if depth_maps is None or pose_maps is None:  # another method's outputs: nothing recorded to group by
        return RunSetup(), []
    stage3 = str(predictor.get("stage")) == "3"
    preset = predictor.get("preset")
    checkpoint = predictor.get("checkpoint")
    config_file = _config_file(Path(checkpoint), folder) if checkpoint else None
    if config_file is None:
        configuration = _configuration_name(depth_maps, pose_maps) + ("+s3" if stage3 else "")
        where = f"beside its checkpoint {checkpoint}" if checkpoint else "(metrics.json names no checkpoint)"
        note = (f"{name or folder.name}: no config.yaml found {where}; its seed is unknown, so it is not averaged "
                "with other seeds")
        return RunSetup(depth_maps, pose_maps, stage3, None, configuration, preset), [note]
    try:
        config = yaml.safe_load(config_file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(config_file, f"cannot be read as YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(config, Mapping):
        raise InputError(config_file, "is not a training config (expected a mapping of sections)")
    run = config.get("run") if isinstance(config.get("run"), Mapping) else {}
    loss = config.get("loss") if isinstance(config.get("loss"), Mapping) else {}
    record = config.get("record") if isinstance(config.get("record"), Mapping) else {}
    joint = loss.get("edge_loss") == "joint"
    base = record.get("configuration") or _configuration_name(depth_maps, pose_maps)
    configuration = base + ("+s3" if stage3 else "") + ("+joint" if joint else "")
    seed = run.get("seed")
    trained = {name: {k: v for k, v in (config.get(name) or {}).items() if k not in _SPEED_KEYS.get(name, ())}
               for name in _RESULT_SECTIONS}
    evaluation = {k: v for k, v in doc["options"].items() if k != "batch_size"}
    test = (doc.get("inputs") or {}).get("manifest") if isinstance(doc.get("inputs"), Mapping) else None
    key = json.dumps({"trained": trained, "depth_maps": depth_maps, "pose_maps": pose_maps,
                      "stage": predictor.get("stage"), "evaluation": evaluation, "protocol": doc.get("protocol"),
                      "test": test}, sort_keys=True, default=str)
    return RunSetup(depth_maps, pose_maps, stage3, joint, configuration, preset or run.get("preset"),
                    seed if isinstance(seed, int) else None, config_file, key), []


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


def _run_names(folders: Sequence[Path], docs: Sequence[dict]) -> list[str]:
    """Each run's name: another method's recorded name, else the shortest path suffix that tells
    the folders apart; a name several runs share gets its path suffix in brackets."""
    paths = _unique_names(folders)
    names = [external.method_name(doc) or path for path, doc in zip(paths, docs)]
    return [f"{name} [{path}]" if names.count(name) > 1 else name for name, path in zip(names, paths)]


_POSE_KEYS = ("protocol", "align", "delta")
_SCORED = {"pose": "poses", "depth": "depth maps"}


def _scoring(doc: Mapping[str, Any], section: str) -> dict | None:
    """How a run's numbers of one section ("depth" or "pose") were scored: the depth options, or
    the pose protocol, alignment and delta; None when it measured nothing of that section (so that
    a depth-only method is not told apart from prism runs by a protocol it never used)."""
    columns = [c for c in TABLE_COLUMNS if (c in DEPTH_COLUMNS) == (section == "depth")]
    table = doc["overall"]["table"] or {}
    if all(table.get(c) is None for c in columns):
        return None
    options = doc["options"].get(section) if isinstance(doc["options"], Mapping) else None
    options = options if isinstance(options, Mapping) else {}
    if section == "depth":
        return dict(options)
    pose = {k: options.get(k) for k in _POSE_KEYS if options.get(k) is not None}
    return {**pose, "protocol": doc.get("protocol") or options.get("protocol")}


def _scoring_text(scoring: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in scoring.items()) or "options not recorded"


def _differences(docs: Sequence[dict], names: Sequence[str], folders: Sequence[Path],
                 allow_mixed: bool = False) -> list[str]:
    """Notes on what makes the runs less comparable.

    Raises:
        InputError: two runs whose depth (or pose) numbers were scored differently (another depth
            scaling or range; another pose protocol, alignment or delta), unless `allow_mixed`:
            best and second of one column would rank numbers that do not mean the same.
    """
    notes = []
    for section, label, columns in (("pose", "pose protocol, alignment or delta", "ATE/RTE/ROT"),
                                    ("depth", "depth options (scaling, range)", "depth metrics")):
        seen = [(n, f, _scoring(d, section)) for n, f, d in zip(names, folders, docs)]
        seen = [(n, f, v) for n, f, v in seen if v is not None]
        other = next(((n, f, v) for n, f, v in seen[1:] if json.dumps(v, sort_keys=True, default=str)
                      != json.dumps(seen[0][2], sort_keys=True, default=str)), None)
        if other is None:
            continue
        if not allow_mixed:
            first = seen[0]
            raise InputError(other[1], f"run {other[0]}'s {_SCORED[section]} were scored with "
                             f"{_scoring_text(other[2])}, run {first[0]}'s with {_scoring_text(first[2])}; their "
                             f"{columns} do not compare in one column (score them alike, or --allow-mixed to show "
                             "them side by side anyway)")
        notes.append(f"the runs differ in {label}: " + "; ".join(f"{n} {_scoring_text(v)}" for n, _, v in seen))
    for name, doc in zip(names, docs):  # prism.train.map_record: a result the user let through, said again here
        maps = (doc.get("inputs") or {}).get("maps")
        if isinstance(maps, dict) and maps.get("verified") is False:
            notes.append(f"{name} was scored on maps of another kind than its training maps (--allow-other-maps): "
                         + "; ".join(maps.get("problems") or ["see its metrics.json"]))
    return notes + _test_set_notes(docs, names)


def _test_set(doc: Mapping[str, Any]) -> dict[str, int] | None:
    """The clips a run scored, with their frame counts (None when it records none)."""
    clips = doc.get("per_clip")
    if not isinstance(clips, Mapping) or not clips:
        return None
    return {str(c): int(v.get("n_frames") or 0) if isinstance(v, Mapping) else 0 for c, v in clips.items()}


def _listed(names: Sequence[str], most: int = 3) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def _test_set_notes(docs: Sequence[dict], names: Sequence[str]) -> list[str]:
    """A note for each run scored on other clips (or other frame counts of a clip) than the first
    run that records its clips: its overall row averages other test data.

    A note and not a refusal: clip names are given by hand for another method's outputs
    (`prism-eval depth/traj --clip`) and may name the same clips otherwise."""
    sets = [(n, t) for n, t in zip(names, map(_test_set, docs)) if t is not None]
    if not sets:
        return []
    (first, reference), notes = sets[0], []
    for name, clips in sets[1:]:
        only = [c for c in clips if c not in reference]
        missing = [c for c in reference if c not in clips]
        frames = [f"{c} {reference[c]} vs {clips[c]}" for c in clips if c in reference and clips[c] != reference[c]]
        parts = ([f"clips only in {name}: {_listed(only)}"] if only else []) + (
            [f"clips only in {first}: {_listed(missing)}"] if missing else []) + (
            [f"frames of clip {_listed(frames)}"] if frames else [])
        if parts:
            notes.append(f"{name} was scored on other test data than {first} ({'; '.join(parts)}): their overall rows "
                         "average different frames (name another method's clips as the runs do with "
                         "`prism-eval depth/traj --clip`)")
    return notes


# --- the table -----------------------------------------------------------------------------------


def runs_frame(runs: Sequence[RunRow]) -> pd.DataFrame:
    """Long format, one row per run and metric: run, configuration, seed, metric, value, then
    depth_maps, pose_maps ("+"-joined, "" for RGB only), stage3, path (value NaN: not measured)."""
    records = []
    for run in runs:
        s = run.setup
        for metric in TABLE_COLUMNS:
            value = run.value(metric)
            records.append({
                "run": run.name, "configuration": s.configuration, "seed": s.seed, "metric": metric,
                "value": math.nan if value is None else value,
                "depth_maps": None if s.depth_maps is None else "+".join(s.depth_maps),
                "pose_maps": None if s.pose_maps is None else "+".join(s.pose_maps),
                "stage3": s.stage3, "path": str(run.path)})
    frame = pd.DataFrame.from_records(records, columns=["run", "configuration", "seed", "metric", "value",
                                                        "depth_maps", "pose_maps", "stage3", "path"])
    return frame.astype({"seed": "Int64", "value": "float64"})


def _groups(runs: Sequence[RunRow]) -> tuple[list[list[int]], list[str]]:
    """Indices of runs that differ only in the seed, in order of first appearance; notes on keys
    shared by runs of one seed (kept apart: their spread is not one over seeds)."""
    by_key: dict[str, list[int]] = {}
    groups: list[list[int]] = []
    for i, run in enumerate(runs):
        key = run.setup.key
        if key is None:
            groups.append([i])
        elif key in by_key:
            by_key[key].append(i)
        else:
            by_key[key] = [i]
            groups.append(by_key[key])
    notes = []
    split: list[list[int]] = []
    for group in groups:
        seeds = [runs[i].setup.seed for i in group]
        if len(group) > 1 and (None in seeds or len(set(seeds)) < len(seeds)):
            notes.append("runs " + ", ".join(runs[i].name for i in group) + " have the same configuration and seeds "
                         f"{seeds}: shown one by one, not averaged as if over seeds")
            split += [[i] for i in group]
        else:
            split.append(group)
    return split, notes


def _label(runs: Sequence[RunRow], group: Sequence[int]) -> str:
    """A run's name; for runs over seeds their configuration (dlpe+s3, dlpe+joint), with the preset
    in front where it names the row otherwise (prism (dlpe+s3))."""
    first = runs[group[0]].setup
    if len(group) == 1 or not first.configuration:
        return runs[group[0]].name
    presets = {runs[i].setup.preset for i in group}
    preset = first.preset if len(presets) == 1 else None
    plain = first.configuration.removesuffix("+joint").removesuffix("+s3")
    return first.configuration if preset in (None, first.configuration, plain) else f"{preset} ({first.configuration})"


def _table_rows(runs: Sequence[RunRow], groups: Sequence[Sequence[int]]) -> list[Row]:
    """The rows of `groups` (indices into `runs`): labels, and per column mean, std and count."""
    frame = runs_frame(runs)
    frame["row"] = frame["run"].map({runs[i].name: r for r, group in enumerate(groups) for i in group})
    stats = frame.groupby(["row", "metric"])["value"].agg(["mean", "std", "count"])

    def stat(r: int, what: str) -> tuple:
        values = (stats.loc[(r, metric), what] for metric in TABLE_COLUMNS)
        return tuple(None if pd.isna(v) else (int(v) if what == "count" else float(v)) for v in values)

    rows = [Row(_label(runs, group), tuple(group), runs[group[0]].setup, stat(r, "mean"), stat(r, "std"),
                stat(r, "count")) for r, group in enumerate(groups)]
    labels = [row.label for row in rows]
    # Two rows over seeds of one configuration that differ in something else: name their first runs.
    return [dataclasses.replace(row, label=f"{row.label} [{runs[row.runs[0]].name}]")
            if labels.count(row.label) > 1 and row.n > 1 else row for row in rows]


def compare_runs(paths: Sequence[str | Path], baseline: str | Path | None = None,
                 allow_mixed: bool = False) -> Comparison:
    """Read the runs, group them by configuration and rank every column.

    Args:
        paths: run folders, their metrics.json, or folders holding run folders (at least one).
        baseline: a run folder to measure changes against (added as the first run when it is
            not among `paths`); its row is the baseline row.
        allow_mixed: show runs scored with other depth options or pose protocols side by side
            (noted) instead of refusing them (see `_differences`).
    """
    found = find_runs(paths)
    loaded = [load_run(p) for p in found]
    folders = [f.resolve() for f, _ in loaded]
    base_folder = None
    if baseline is not None:
        base_folder, base_doc = load_run(baseline)
        base_folder = base_folder.resolve()
        if base_folder not in folders:
            loaded.insert(0, (base_folder, base_doc))
            folders.insert(0, base_folder)
    names = _run_names(folders, [d for _, d in loaded])
    notes: list[str] = []
    runs = []
    for name, folder, (_, doc) in zip(names, folders, loaded):
        setup, setup_notes = run_setup(folder, doc, name)
        notes += setup_notes
        runs.append(RunRow(name, folder, tuple(tables.table_values(doc["overall"]["table"])),
                           str(doc.get("protocol")), doc["options"], setup))
    groups, group_notes = _groups(runs)
    notes = _differences([d for _, d in loaded], names, folders, allow_mixed) + notes + group_notes

    rows = _table_rows(runs, groups)
    notes += [f"{row.label}: {name} was measured in {count} of its {row.n} runs; its mean is over those"
              for row in rows for name, count in zip(TABLE_COLUMNS, row.counts) if 0 < count < row.n]
    # Ranked as printed (4 decimals): means that print alike tie rather than differ by float noise.
    column_marks = [rank_marks([None if row.mean[c] is None else round(row.mean[c], 4) for row in rows],
                               tables.LOWER_IS_BETTER[name]) for c, name in enumerate(TABLE_COLUMNS)]
    marks = [[column_marks[c][r] for c in range(len(TABLE_COLUMNS))] for r in range(len(rows))]
    base_index = None
    deltas: list[list[float | None]] = []
    if base_folder is not None:
        run_index = folders.index(base_folder)
        base_index = next(r for r, row in enumerate(rows) if run_index in row.runs)
        base = rows[base_index].mean
        deltas = [[None if v is None or b is None else v - b for v, b in zip(row.mean, base)] for row in rows]
    return Comparison(runs, rows, marks, base_index, deltas, notes)


# --- formats -------------------------------------------------------------------------------------


def _change(delta: float, base: float, lower_is_better: bool) -> tuple[str, bool | None]:
    """("▼0.1892 (-3.0%)", better?) — better None when there is no change."""
    if delta == 0:
        return "±0", None
    arrow = "▼" if delta < 0 else "▲"
    percent = f" ({100.0 * delta / abs(base):+.1f}%)" if base != 0 else ""
    return f"{arrow}{abs(delta):.4f}{percent}", (delta < 0) == lower_is_better


def _number(row: Row, c: int) -> str:
    """"mean ± std" of column `c` (the mean alone for one run), MISSING when not measured."""
    mean, std = row.mean[c], row.std[c]
    text = tables.format_value(mean)
    if mean is not None and std is not None:
        text += " ± " + tables.format_value(std)
    return text


def _checks(comparison: Comparison, row: Row) -> list[str]:
    """The check-mark cells of a row: D.edge D.lum P.edge P.lum S3 (and joint): TICK, "" or "?";
    NOT_PRISM for another method's row."""
    s = row.setup
    if s.method is not None:  # another method: no prism configuration to mark
        return [NOT_PRISM] * (len(_CHECK_COLUMNS) + comparison.has_joint)
    cells = []
    for _, kind, name in _CHECK_COLUMNS:
        maps = s.depth_maps if kind == "depth" else s.pose_maps if kind == "pose" else None
        value = s.stage3 if kind == "stage3" else (None if maps is None else name in maps)
        cells.append("?" if value is None else TICK if value else "")
    if comparison.has_joint:
        cells.append("?" if s.joint is None else TICK if s.joint else "")
    return cells


def _check_names(comparison: Comparison) -> list[str]:
    if not comparison.has_setups:
        return []
    return [c[0] for c in _CHECK_COLUMNS] + (["joint"] if comparison.has_joint else [])


def _legend(comparison: Comparison, marks: str) -> list[str]:
    lines = [f"{marks}; lower is better except δ. Lengths in mm, ROT in degrees. "
             "Mean ± sample std (ddof 1) over the n runs of a row, which differ only in the seed."]
    if comparison.has_setups:
        lines.append("D.edge / D.lum: DepthNet takes the edge / luminance map after RGB; P.edge / P.lum: PoseNet "
                     "does; S3: the evaluated checkpoint is after stage 3 (PoseNet refined with the edge-guided loss)"
                     + ("; joint: trained with the joint edge loss" if comparison.has_joint else "")
                     + "; ? not recorded"
                     + ("; - another method (no prism configuration)." if any(r.setup.method for r in comparison.runs)
                        else "."))
    if comparison.baseline is not None:
        lines.append(f"Changes of the mean against {comparison.rows[comparison.baseline].label}: ▼ down, ▲ up.")
    return lines


def _header(comparison: Comparison) -> list[str]:
    return ["run", "n", *_check_names(comparison), *TABLE_COLUMNS]


def _rows(comparison: Comparison, decorate) -> list[list[str]]:
    """Every row's cells; `decorate(text, mark, change, better)` formats a metric cell."""
    body = []
    for r, row in enumerate(comparison.rows):
        label = row.label + (" (baseline)" if comparison.baseline == r else "")
        cells = [label, str(row.n)] + (_checks(comparison, row) if comparison.has_setups else [])
        for c, name in enumerate(TABLE_COLUMNS):
            change, better = None, None
            if comparison.baseline is not None and r != comparison.baseline:
                delta, base = comparison.deltas[r][c], comparison.rows[comparison.baseline].mean[c]
                if delta is not None and base is not None:
                    change, better = _change(delta, base, tables.LOWER_IS_BETTER[name])
            cells.append(decorate(_number(row, c), comparison.marks[r][c], change, better))
        body.append(cells)
    return body


def comparison_text(comparison: Comparison) -> str:
    """Aligned plain text for the terminal: best `*`, second `'`, no markup."""
    def decorate(text, mark, change, better):
        text += "*" if mark == BEST else "'" if mark == SECOND else " "  # the slot keeps the digits aligned
        return text + (f" {change}" if change else "")

    header = _header(comparison)
    body = _rows(comparison, decorate)
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]
    checks = len(_check_names(comparison))

    def line(cells: Sequence[str]) -> str:
        out = []
        for i, (cell, width) in enumerate(zip(cells, widths)):
            if i == 0:
                out.append(cell.ljust(width))
            elif 2 <= i < 2 + checks:
                out.append(cell.center(width))
            else:
                out.append(cell.rjust(width))
        return "  ".join(out)

    lines = [line(header), "  ".join("-" * w for w in widths), *(line(cells) for cells in body), ""]
    lines += _legend(comparison, "* best, ' second")
    lines += [f"Note: {note}." for note in comparison.notes]
    return "\n".join(lines) + "\n"


def comparison_markdown(comparison: Comparison) -> str:
    """The table in Markdown: best **bold**, second <u>underlined</u>, changes coloured."""
    def decorate(text, mark, change, better):
        text = f"**{text}**" if mark == BEST else f"<u>{text}</u>" if mark == SECOND else text
        if change:
            colour = GREEN if better else RED
            text += f' <span style="color:{colour}">{change}</span>' if better is not None else f" {change}"
        return text

    lines = [tables.markdown_table(_header(comparison), _rows(comparison, decorate)), ""]
    lines += _legend(comparison, "Best in bold, second underlined")
    lines += [f"Note: {note}." for note in comparison.notes]
    return "\n".join(lines) + "\n"


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
_LATEX_HEADER = {"δ<1.25": r"$\delta{<}1.25$", "δ<1.25²": r"$\delta{<}1.25^2$", "δ<1.25³": r"$\delta{<}1.25^3$"}


def _latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def comparison_latex(comparison: Comparison) -> str:
    """A booktabs tabular (\\toprule, \\midrule, \\bottomrule): best \\textbf, second \\underline,
    check marks as \\checkmark (amssymb), means as `m $\\pm$ s`."""
    checks = _check_names(comparison)
    depth = [c for c in TABLE_COLUMNS if c in DEPTH_COLUMNS]
    pose = [c for c in TABLE_COLUMNS if c not in DEPTH_COLUMNS]
    spec = "l" + "r" + "c" * len(checks) + "r" * len(TABLE_COLUMNS)
    top, rules, col = ["", ""], [], 3
    if checks:
        top += [r"\multicolumn{2}{c}{Depth maps}", r"\multicolumn{2}{c}{Pose maps}"] + [""] * (len(checks) - 4)
        rules += [rf"\cmidrule(lr){{{col}-{col + 1}}}", rf"\cmidrule(lr){{{col + 2}-{col + 3}}}"]
        col += len(checks)
    top += [rf"\multicolumn{{{len(depth)}}}{{c}}{{Depth}}", rf"\multicolumn{{{len(pose)}}}{{c}}{{Pose}}"]
    rules += [rf"\cmidrule(lr){{{col}-{col + len(depth) - 1}}}",
              rf"\cmidrule(lr){{{col + len(depth)}-{col + len(depth) + len(pose) - 1}}}"]
    sub = ["Run", "$n$"] + [{"S3": "Stage 3", "joint": "Joint"}.get(c) or c.split(".")[1].capitalize() for c in checks]
    sub += [_LATEX_HEADER.get(c, c) for c in TABLE_COLUMNS]

    def decorate(text, mark, change, better):
        # Numbers in text mode, so that \textbf makes their digits bold (it leaves math mode as it is).
        text = "--" if text == tables.MISSING else text.replace(" ± ", r" $\pm$ ")
        text = rf"\textbf{{{text}}}" if mark == BEST else rf"\underline{{{text}}}" if mark == SECOND else text
        if change:
            arrow = r"$\downarrow$" if change.startswith("▼") else r"$\uparrow$" if change.startswith("▲") else ""
            text += r" {\scriptsize " + arrow + _latex_escape(change.lstrip("▼▲")) + "}"
        return text

    body = []
    for cells in _rows(comparison, decorate):
        label = _latex_escape(cells[0])
        ticks = [r"\checkmark" if c == TICK else c for c in cells[2:2 + len(checks)]]
        body.append(" & ".join([label, cells[1], *ticks, *cells[2 + len(checks):]]) + r" \\")
    legend = [f"% {line}" for line in _legend(comparison, "Best in bold, second underlined")]
    lines = ["% prism-eval compare; needs \\usepackage{booktabs} and \\usepackage{amssymb} (\\checkmark)", *legend,
             *(f"% Note: {_latex_escape(n)}." for n in comparison.notes),
             rf"\begin{{tabular}}{{{spec}}}", r"\toprule", " & ".join(top) + r" \\", " ".join(rules),
             " & ".join(sub) + r" \\", r"\midrule", *body, r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def comparison_csv(comparison: Comparison) -> str:
    """Long format (see `runs_frame`): one line per run and metric, every run (not the means), so
    that any statistic can be taken again (`pandas.read_csv`, then groupby configuration)."""
    buffer = io.StringIO()
    runs_frame(comparison.runs).to_csv(buffer, index=False, lineterminator="\n")
    return buffer.getvalue()


def comparison_json(comparison: Comparison) -> dict:
    """The table as a JSON-able dict (for --json): its rows with means, stds and marks, and the runs."""
    def setup(s: RunSetup) -> dict:
        return {"configuration": s.configuration, "preset": s.preset, "seed": s.seed, "method": s.method,
                "depth_maps": None if s.depth_maps is None else list(s.depth_maps),
                "pose_maps": None if s.pose_maps is None else list(s.pose_maps), "stage3": s.stage3, "joint": s.joint,
                "config_file": None if s.config_file is None else str(s.config_file)}

    return {
        "columns": list(TABLE_COLUMNS),
        "lower_is_better": {c: tables.LOWER_IS_BETTER[c] for c in TABLE_COLUMNS},
        "std": "sample standard deviation (ddof 1) over the runs of a row",
        "baseline": None if comparison.baseline is None else comparison.rows[comparison.baseline].label,
        "rows": [
            {"label": row.label, "n": row.n, "runs": [comparison.runs[i].name for i in row.runs],
             "configuration": row.setup.configuration, "seeds": [comparison.runs[i].setup.seed for i in row.runs],
             "mean": dict(zip(TABLE_COLUMNS, row.mean)), "std": dict(zip(TABLE_COLUMNS, row.std)),
             "marks": dict(zip(TABLE_COLUMNS, comparison.marks[r])),
             **({"changes": dict(zip(TABLE_COLUMNS, comparison.deltas[r]))} if comparison.baseline is not None else {})}
            for r, row in enumerate(comparison.rows)
        ],
        "runs": [{"name": run.name, "path": str(run.path), "protocol": run.protocol, **setup(run.setup),
                  "values": {c: run.value(c) for c in TABLE_COLUMNS}} for run in comparison.runs],
        "notes": comparison.notes,
    }


# --- the chart -----------------------------------------------------------------------------------

CHART_METRICS = (("AbsRel", "AbsRel"), ("ATE", "ATE (mm)"))
CHART_DPI = 100


def chart_size(n_rows: int) -> tuple[int, int]:
    """(width, height) in pixels of the chart of `n_rows` rows: wider with more rows."""
    width_in = max(8.0, 2.0 + 2 * 0.6 * n_rows)
    return int(round(width_in * CHART_DPI)), int(round(4.5 * CHART_DPI))


def comparison_chart(comparison: Comparison, path: str | Path) -> Path:
    """A PNG of AbsRel and ATE per row: bars at the mean, error bars of one std over seeds, each
    run's value as a dot; a metric no run measured says so in its panel.

    Drawn on matplotlib's Agg canvas directly (no pyplot), so no display or global backend is
    touched. Returns the path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    width, height = chart_size(len(comparison.rows))
    figure = Figure(figsize=(width / CHART_DPI, height / CHART_DPI), dpi=CHART_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    labels = [f"{row.label}\nn={row.n}" for row in comparison.rows]
    for panel, (column, title) in enumerate(CHART_METRICS, start=1):
        axes = figure.add_subplot(1, len(CHART_METRICS), panel)
        c = TABLE_COLUMNS.index(column)
        means = [row.mean[c] for row in comparison.rows]
        x = range(len(labels))
        if all(m is None for m in means):
            axes.text(0.5, 0.5, f"{column}: not measured", ha="center", va="center", transform=axes.transAxes)
        else:
            axes.bar(x, [math.nan if m is None else m for m in means],
                     yerr=[math.nan if row.std[c] is None else row.std[c] for row in comparison.rows],
                     capsize=4, color="#4C72B0", ecolor="#222222")
            for i, row in enumerate(comparison.rows):
                values = [comparison.runs[k].value(column) for k in row.runs]
                values = [v for v in values if v is not None]
                if len(values) > 1:
                    axes.plot([i] * len(values), values, "o", color="#DD8452", markersize=3, zorder=3)
        axes.set_title(f"{title} (lower is better)")
        tilted = len(labels) > 3  # long rows of labels would overlap
        axes.set_xticks(list(x), labels, rotation=45 if tilted else 0, ha="right" if tilted else "center")
    figure.suptitle("mean over seeds, error bar ± 1 std (ddof 1), dots: runs")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=CHART_DPI, format="png")
    except OSError as exc:
        raise InputError(path, f"cannot be written ({exc.strerror or exc})") from None
    return path


# --- output --------------------------------------------------------------------------------------


def render(comparison: Comparison, fmt: str) -> str:
    """The table as text in `fmt` (one of FORMATS, or "json")."""
    if fmt == "json":
        from prism.train.eval_report import json_safe

        return json.dumps(json_safe(comparison_json(comparison)), indent=2, ensure_ascii=False) + "\n"
    writers = {"text": comparison_text, "markdown": comparison_markdown, "latex": comparison_latex,
               "csv": comparison_csv}
    if fmt not in writers:
        raise InputError("--format", f"expected one of {', '.join(FORMATS)}, got {fmt!r}")
    return writers[fmt](comparison)


def output_files(out: str | Path) -> list[tuple[Path, str]]:
    """(file, format) that `--out PATH` writes: the format its suffix names (OUT_SUFFIXES), or,
    for any other path, PATH.md, PATH.csv, PATH.tex and PATH.png."""
    out = Path(out)
    if out.suffix.lower() in OUT_SUFFIXES:
        return [(out, OUT_SUFFIXES[out.suffix.lower()])]
    return [(out.with_name(out.name + suffix), OUT_SUFFIXES[suffix]) for suffix in STEM_SUFFIXES]


def write_outputs(comparison: Comparison, outs: Sequence[str | Path]) -> list[Path]:
    """Write every file `outs` name (see `output_files`), each atomically; returns them."""
    from prism.train.eval_report import write_text_atomic

    written = []
    for out in outs:
        for file, fmt in output_files(out):
            if fmt == "chart":
                comparison_chart(comparison, file)
            else:
                try:
                    file.parent.mkdir(parents=True, exist_ok=True)
                    write_text_atomic(file, render(comparison, fmt))
                except OSError as exc:
                    raise InputError(file, f"cannot be written ({exc.strerror or exc})") from None
            written.append(file)
    return written
