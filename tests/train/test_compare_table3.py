"""`prism-eval compare` as the paper's Table 3: rows per configuration, mean ± std over seeds,
check marks from each run's recorded config, text / Markdown / LaTeX / CSV and the bar chart.

The evaluation folders are written by the real writers: `RunWriter.finish` of an `EvalResult`
whose depth and pose metrics are computed by prism.train.depth_metrics and .trajectory_metrics on
synthetic predictions, and
`config.save_yaml` of a preset's config (with its record) for the training run folder.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from prism.core.errors import InputError
from prism.train import compare as cmp
from prism.train import depth_metrics, trajectory_metrics
from prism.cli.eval import app
from prism.train.config import merge, save_yaml
from prism.train.eval_report import RunWriter
from prism.train.evaluate import ClipEvaluation, ClipSpec, EvalOptions, EvalResult
from prism.train.presets import configuration_of, preset_config, run_description
from tests.cli_errors import assert_only_error_line

runner = CliRunner()
SEEDS = (0, 1, 2)
N_FRAMES = 6
#: configuration -> (preset, evaluated stage, base noise): dlpe after stage 3 is the better one.
CONFIGS = {"dlpe+s3": ("dlpe+s3", "3", 0.12), "baseline": ("baseline", "2", 0.40)}
OTHER_NOISE = 0.25  # another method's outputs: between the two, so second where it is evaluated


def _trajectory(n: int) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses along a gently turning path, mm."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        angle = 0.05 * i
        poses[i, :3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
        poses[i, :3, 3] = [2.0 * i, 0.3 * i * i, 0.5 * i]
    return poses


def write_eval(folder: Path, noise: float, seed: int, predictor: dict) -> Path:
    """A `prism-eval run` folder: one clip whose predictions are the truth with `noise` (log-normal
    relative depth error; pose translation error, x10 mm) drawn from `seed`."""
    rng = np.random.default_rng(seed + int(noise * 1000))
    options = EvalOptions()
    gt_depth = rng.uniform(10.0, 60.0, size=(N_FRAMES, 16, 16))
    pred_depth = gt_depth * np.exp(noise * rng.standard_normal(gt_depth.shape))
    depth_frames = [depth_metrics.depth_frame_metrics(gt_depth[i], pred_depth[i], options.depth, clip="c", frame=i)
                    for i in range(N_FRAMES)]
    gt = _trajectory(N_FRAMES)
    est = gt.copy()
    est[:, :3, 3] += noise * 10 * rng.standard_normal((N_FRAMES, 3))
    pose = trajectory_metrics.trajectory_metrics(gt, est, protocol=options.protocol)
    clip = ClipEvaluation("c", np.arange(N_FRAMES), 25.0, depth_frames, np.tile(np.eye(4), (N_FRAMES - 1, 1, 1)),
                          est, gt, pose)
    writer = RunWriter(folder, [ClipSpec("c", tuple(range(N_FRAMES)))])
    writer.finish(EvalResult(options, [clip], predictor, {"manifest": "test.json"}))
    return folder


def write_training_run(folder: Path, preset: str, seed: int, **overrides) -> dict:
    """A training run folder's config.yaml (as the trainer writes it); returns the predictor entry of
    metrics.json for its checkpoint (as CheckpointPredictor.describe writes it)."""
    config = merge(preset_config(preset), {"run": {"seed": seed, "out": str(folder)}, **overrides})
    stage = CONFIGS.get(preset, (preset, "3" if config.run.stage == "all" else "2", 0))[1]
    folder.mkdir(parents=True, exist_ok=True)
    save_yaml(config, folder / "config.yaml", {"description": run_description(config),
                                               "configuration": configuration_of(config),
                                               "stages_run": ["2", "3"] if stage == "3" else ["2"]})
    return {"kind": "checkpoint", "checkpoint": str(folder / f"stage{stage}.pt"), "stage": stage, "step": 4,
            "preset": preset, "depth_maps": list(config.model.depth_maps), "pose_maps": list(config.model.pose_maps)}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """SWEEP/<run>/config.yaml for two configurations x three seeds, their evaluations in
    SWEEP_EVAL/<run>/, and SWEEP_EVAL/other/ (another method: nothing recorded of its training)."""
    root = tmp_path_factory.mktemp("compare")
    for name, (preset, _, noise) in CONFIGS.items():
        for seed in SEEDS:
            run = f"{name}-s{seed}"
            predictor = write_training_run(root / "SWEEP" / run, preset, seed)
            write_eval(root / "SWEEP_EVAL" / run, noise * (1 + 0.3 * seed), seed, predictor)
    write_eval(root / "SWEEP_EVAL" / "other", OTHER_NOISE, 7, {"kind": "depth folders"})
    return root


@pytest.fixture(scope="module")
def table(sweep: Path) -> cmp.Comparison:
    return cmp.compare_runs([sweep / "SWEEP_EVAL"])


def overall(folder: Path, column: str) -> float:
    return json.loads((folder / "metrics.json").read_text())["overall"]["table"][column]


def row(table: cmp.Comparison, label: str) -> cmp.Row:
    return next(r for r in table.rows if r.label == label)


def test_a_folder_of_evaluations_is_found_and_seeds_of_one_configuration_are_one_row(table):
    assert len(table.runs) == 7
    assert [(r.label, r.n) for r in table.rows] == [("baseline", 3), ("dlpe+s3", 3), ("other", 1)]
    assert sorted(table.runs[i].setup.seed for i in row(table, "dlpe+s3").runs) == [0, 1, 2]


@pytest.mark.parametrize("label", ["dlpe+s3", "baseline"])
@pytest.mark.parametrize("column", ["AbsRel", "RMSE", "ATE", "δ<1.25"])
def test_mean_and_std_over_seeds_agree_with_numpy(sweep, table, label, column):
    values = np.array([overall(sweep / "SWEEP_EVAL" / f"{label}-s{s}", column) for s in SEEDS])
    assert len(set(values)) == 3  # the seeds really differ
    c = cmp.TABLE_COLUMNS.index(column)
    assert row(table, label).mean[c] == pytest.approx(np.mean(values), rel=1e-12)
    assert row(table, label).std[c] == pytest.approx(np.std(values, ddof=1), rel=1e-12)
    assert row(table, "other").std[c] is None  # one run: no spread to show


def test_check_marks_come_from_the_recorded_maps_and_stage(table):
    dlpe, base, other = row(table, "dlpe+s3").setup, row(table, "baseline").setup, row(table, "other").setup
    assert (dlpe.depth_maps, dlpe.pose_maps, dlpe.stage3, dlpe.configuration) == (("lum",), ("edge",), True, "dlpe+s3")
    assert (base.depth_maps, base.pose_maps, base.stage3, base.configuration) == ((), (), False, "baseline")
    assert other.depth_maps is None and other.stage3 is None


def test_best_and_second_rank_the_means(table):
    marks = {r.label: dict(zip(cmp.TABLE_COLUMNS, table.marks[i])) for i, r in enumerate(table.rows)}
    for column in ("AbsRel", "RMSE", "ATE"):
        assert (marks["dlpe+s3"][column], marks["other"][column], marks["baseline"][column]) == ("best", "second", None)
    assert marks["dlpe+s3"]["δ<1.25"] == "best"  # higher is better: the least noisy still wins


def test_text_is_aligned_plain_text_with_star_and_prime_marks(table):
    text = cmp.comparison_text(table)
    for markup in ("<span", "**", "<u>", "|", "\\"):
        assert markup not in text
    lines = text.splitlines()
    assert lines[0].split()[:7] == ["run", "n", "D.edge", "D.lum", "P.edge", "P.lum", "S3"]
    assert len({len(line) for line in lines[2:5]} | {len(lines[1])}) == 1  # every row as wide as the rule
    dlpe = row(table, "dlpe+s3")
    c = cmp.TABLE_COLUMNS.index("AbsRel")
    best = f"{dlpe.mean[c]:.4f} ± {dlpe.std[c]:.4f}*"
    assert best in lines[3] and lines[3].startswith("dlpe+s3 ")
    assert f"{row(table, 'other').mean[c]:.4f}'" in lines[4]
    # check marks under D.lum, P.edge and S3 of the dlpe row; "?" for the method that records nothing
    header = lines[0]
    for column, expected in (("D.edge", " "), ("D.lum", "✓"), ("P.edge", "✓"), ("P.lum", " "), ("S3", "✓")):
        start = header.index(column)
        assert lines[3][start:start + len(column)].strip() == expected.strip(), column
        assert lines[4][start:start + len(column)].strip() == "?"
    assert "* best, ' second" in text and "ddof 1" in text


def test_markdown_bolds_the_best_mean_and_underlines_the_second(table):
    markdown = cmp.comparison_markdown(table)
    dlpe, other = row(table, "dlpe+s3"), row(table, "other")
    c = cmp.TABLE_COLUMNS.index("ATE")
    assert f"**{dlpe.mean[c]:.4f} ± {dlpe.std[c]:.4f}**" in markdown
    assert f"<u>{other.mean[c]:.4f}</u>" in markdown
    assert markdown.splitlines()[0].startswith("| run | n | D.edge | D.lum | P.edge | P.lum | S3 | RMSE |")


def test_latex_is_booktabs_with_textbf_on_the_best(table):
    latex = cmp.comparison_latex(table)
    lines = latex.splitlines()
    rules = [lines.index(rule) for rule in (r"\toprule", r"\midrule", r"\bottomrule")]
    assert rules == sorted(rules) and lines[rules[0] - 1].startswith(r"\begin{tabular}{lr")
    assert lines[rules[2] + 1] == r"\end{tabular}"
    dlpe, other = row(table, "dlpe+s3"), row(table, "other")
    c = cmp.TABLE_COLUMNS.index("AbsRel")
    body = next(line for line in lines if line.startswith(r"dlpe+s3 & 3 & "))
    assert rf"\textbf{{{dlpe.mean[c]:.4f} $\pm$ {dlpe.std[c]:.4f}}}" in body
    assert body.split(" & ")[2:7] == ["", r"\checkmark", r"\checkmark", "", r"\checkmark"]
    assert rf"\underline{{{other.mean[c]:.4f}}}" in latex
    assert r"\multicolumn{2}{c}{Depth maps}" in latex and r"$\delta{<}1.25$" in latex
    assert "<span" not in latex and "**" not in latex and "±" not in latex.split(r"\begin{tabular}")[1]


def test_csv_is_one_row_per_run_and_metric_and_round_trips_through_pandas(sweep, table):
    frame = pd.read_csv(io.StringIO(cmp.comparison_csv(table)))
    assert list(frame.columns[:5]) == ["run", "configuration", "seed", "metric", "value"]
    assert len(frame) == len(table.runs) * len(cmp.TABLE_COLUMNS)
    assert not frame.duplicated(["run", "metric"]).any()
    one = frame[(frame.run == "dlpe+s3-s1") & (frame.metric == "ATE")]
    assert one.value.item() == overall(sweep / "SWEEP_EVAL" / "dlpe+s3-s1", "ATE")
    assert one.seed.item() == 1 and one.configuration.item() == "dlpe+s3"
    means = frame[frame.metric == "AbsRel"].groupby("configuration").value.mean()
    assert means["baseline"] == pytest.approx(row(table, "baseline").mean[cmp.TABLE_COLUMNS.index("AbsRel")])


def test_the_chart_is_a_png_of_the_stated_size_and_not_blank(table, tmp_path):
    path = cmp.comparison_chart(table, tmp_path / "chart.png")
    image = cv2.imread(str(path))
    assert image is not None and image.shape[1::-1] == cmp.chart_size(len(table.rows))
    # the bars' blue (BGR 176, 114, 76) covers a good part of it; the picture is not one colour
    bars = np.all(np.abs(image.astype(int) - (176, 114, 76)) < 30, axis=-1).mean()
    assert bars > 0.02 and image.std() > 20


def test_cli_over_a_sweep_folder_prints_text_and_writes_every_format(sweep, tmp_path):
    result = runner.invoke(app, ["compare", str(sweep / "SWEEP_EVAL"), "--out", str(tmp_path / "t" / "table")])
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines()[0].split()[:2] == ["run", "n"] and "**" not in result.stdout
    assert sorted(p.name for p in (tmp_path / "t").iterdir()) == ["table.csv", "table.md", "table.png", "table.tex"]
    assert (tmp_path / "t" / "table.tex").read_text().count(r"\toprule") == 1
    assert "**" in (tmp_path / "t" / "table.md").read_text()


@pytest.mark.parametrize("fmt, mark", [("markdown", "| run | n |"), ("latex", r"\toprule"),
                                       ("csv", "run,configuration,seed")])
def test_cli_format_picks_what_is_printed(sweep, fmt, mark):
    result = runner.invoke(app, ["compare", str(sweep / "SWEEP_EVAL"), "--format", fmt])
    assert result.exit_code == 0, result.output
    assert mark in result.stdout


def test_cli_out_suffix_picks_the_format(sweep, tmp_path):
    outs = ["t.tex", "bars.png", "t.txt", "t.json"]
    args = [a for o in outs for a in ("--out", str(tmp_path / o))]
    result = runner.invoke(app, ["compare", str(sweep / "SWEEP_EVAL"), *args])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(outs)
    assert (tmp_path / "t.tex").read_text().startswith("% prism-eval compare")
    assert (tmp_path / "t.txt").read_text() == result.stdout  # the default print is the text table
    rows = json.loads((tmp_path / "t.json").read_text())["rows"]
    assert [r["label"] for r in rows] == ["baseline", "dlpe+s3", "other"]


def test_a_folder_without_any_evaluation_is_one_error_line(sweep):
    result = runner.invoke(app, ["compare", str(sweep / "SWEEP")])
    assert result.exit_code == 2
    assert_only_error_line(result, "SWEEP: has no metrics.json, nor any folder below it")


def test_a_run_reached_twice_is_refused(sweep):
    result = runner.invoke(app, ["compare", str(sweep / "SWEEP_EVAL"), str(sweep / "SWEEP_EVAL" / "other")])
    assert result.exit_code == 2
    assert_only_error_line(result, "is given twice")


def test_runs_of_one_seed_are_not_averaged(tmp_path):
    for name in ("a", "b"):
        write_eval(tmp_path / "eval" / name, 0.05, 0, write_training_run(tmp_path / "runs" / name, "dlpe+s3", 0))
    table = cmp.compare_runs([tmp_path / "eval"])
    assert [(r.label, r.n) for r in table.rows] == [("a", 1), ("b", 1)]
    assert any("same configuration and seeds [0, 0]" in note for note in table.notes)


def test_runs_that_differ_in_a_training_option_are_not_one_row(tmp_path):
    for seed, lr in ((0, 1e-4), (1, 1e-3)):
        predictor = write_training_run(tmp_path / "runs" / f"s{seed}", "dlpe+s3", seed, optim={"lr": lr})
        write_eval(tmp_path / "eval" / f"s{seed}", 0.05, seed, predictor)
    assert [r.n for r in cmp.compare_runs([tmp_path / "eval"]).rows] == [1, 1]
    # ... while the worker count (speed only) does not split them
    for seed, workers in ((0, 1), (1, 4)):
        predictor = write_training_run(tmp_path / "w" / f"s{seed}", "dlpe+s3", seed, data={"workers": workers})
        write_eval(tmp_path / "weval" / f"s{seed}", 0.05, seed, predictor)
    assert [r.n for r in cmp.compare_runs([tmp_path / "weval"]).rows] == [2]


def test_a_run_without_its_config_yaml_stands_alone_and_is_noted(tmp_path):
    predictor = write_training_run(tmp_path / "runs" / "gone", "dlpe+s3", 0)
    (tmp_path / "runs" / "gone" / "config.yaml").unlink()
    write_eval(tmp_path / "eval" / "gone", 0.05, 0, predictor)
    table = cmp.compare_runs([tmp_path / "eval"])
    assert table.rows[0].setup.configuration == "dlpe+s3" and table.rows[0].setup.seed is None
    assert any("gone: no config.yaml found beside its checkpoint" in note for note in table.notes)


def test_a_broken_config_yaml_is_refused_by_name(tmp_path):
    predictor = write_training_run(tmp_path / "runs" / "r", "dlpe+s3", 0)
    (tmp_path / "runs" / "r" / "config.yaml").write_text("run: [unclosed\n")
    write_eval(tmp_path / "eval" / "r", 0.05, 0, predictor)
    with pytest.raises(InputError, match=r"config.yaml: cannot be read as YAML"):
        cmp.compare_runs([tmp_path / "eval"])


def test_the_baseline_row_is_a_configuration_and_changes_are_of_its_mean(sweep, table):
    with_base = cmp.compare_runs([sweep / "SWEEP_EVAL"], baseline=sweep / "SWEEP_EVAL" / "baseline-s1")
    assert with_base.rows[with_base.baseline].label == "baseline"
    c = cmp.TABLE_COLUMNS.index("AbsRel")
    dlpe = next(i for i, r in enumerate(with_base.rows) if r.label == "dlpe+s3")
    assert with_base.deltas[dlpe][c] == pytest.approx(row(table, "dlpe+s3").mean[c] - row(table, "baseline").mean[c])
    assert "▼" in cmp.comparison_text(with_base) and "<span" not in cmp.comparison_text(with_base)


def test_rows_of_the_joint_edge_loss_and_of_prism_are_named_and_marked(tmp_path):
    for seed in (0, 1):
        for name, preset, extra in (("joint", "dlpe", {"loss": {"edge_loss": "joint"}}), ("plain", "dlpe", {}),
                                    ("prism", "prism", {})):
            predictor = write_training_run(tmp_path / "runs" / f"{name}_seed{seed}", preset, seed, **extra)
            write_eval(tmp_path / "eval" / f"{name}_seed{seed}", 0.1, seed, predictor)
    table = cmp.compare_runs([tmp_path / "eval"])
    assert [(r.label, r.n) for r in table.rows] == [("dlpe+joint", 2), ("dlpe", 2), ("prism (dlpe+s3)", 2)]
    text = cmp.comparison_text(table)
    header = text.splitlines()[0]
    assert header.split()[2:8] == ["D.edge", "D.lum", "P.edge", "P.lum", "S3", "joint"]
    start = header.index("joint")
    assert [line[start:start + 5].strip() for line in text.splitlines()[2:5]] == ["✓", "", ""]
    assert "joint: trained with the joint edge loss" in text


def test_a_relative_checkpoint_path_is_found_from_where_run_ran(tmp_path, monkeypatch):
    predictor = write_training_run(tmp_path / "runs" / "r", "dlpe+s3", 3)
    predictor["checkpoint"] = "runs/r/stage3.pt"  # as `prism-eval run` was given it, in tmp_path
    write_eval(tmp_path / "eval" / "r", 0.05, 0, predictor)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    table = cmp.compare_runs([Path("../eval")])
    assert table.runs[0].setup.seed == 3 and not table.notes


def test_a_metric_missing_in_some_seeds_is_averaged_over_the_others_and_noted(tmp_path):
    for seed in (0, 1, 2):
        write_eval(tmp_path / "eval" / f"s{seed}", 0.1, seed, write_training_run(tmp_path / "runs" / f"s{seed}",
                                                                                 "dlpe+s3", seed))
    doc = json.loads((tmp_path / "eval" / "s2" / "metrics.json").read_text())
    doc["overall"]["table"]["ATE"] = None
    (tmp_path / "eval" / "s2" / "metrics.json").write_text(json.dumps(doc))
    table = cmp.compare_runs([tmp_path / "eval"])
    c = cmp.TABLE_COLUMNS.index("ATE")
    values = [overall(tmp_path / "eval" / f"s{s}", "ATE") for s in (0, 1)]
    assert table.rows[0].mean[c] == pytest.approx(np.mean(values)) and table.rows[0].counts[c] == 2
    assert "dlpe+s3: ATE was measured in 2 of its 3 runs; its mean is over those" in table.notes


def test_a_folder_of_runs_is_searched_at_any_depth_but_not_inside_a_run(tmp_path):
    write_eval(tmp_path / "evals" / "a" / "deep", 0.1, 0, {"kind": "other"})
    write_eval(tmp_path / "evals" / "b", 0.2, 0, {"kind": "other"})
    write_eval(tmp_path / "evals" / "b" / "depth" / "copy", 0.3, 0, {"kind": "other"})  # inside run b: not a run
    assert cmp.find_runs([tmp_path / "evals"]) == [tmp_path / "evals" / "a" / "deep", tmp_path / "evals" / "b"]
