"""Other methods' outputs in `prism-eval compare`: `prism-eval depth/traj --out DIR` record a
method's scores (prism.train.external), and compare shows them as rows of their own beside prism
runs, ranked with them, refusing runs scored differently.

The method's files are made as tests/train/test_cli_eval.py makes them (C3VD-style ground truth
with .npy predictions; TUM files); the prism run folder as tests/train/test_compare_table3.py does.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from prism.train import compare as cmp
from prism.train import trajectory_io as tio
from prism.cli.eval import app
from tests.cli_errors import assert_only_error_line
from tests.cli.test_cli_eval import trajectories, write_c3vd_clip
from tests.train.test_compare_table3 import N_FRAMES, write_eval, write_training_run

runner = CliRunner()
PRISM = "dlpe+s3-s0"
TICKS = ("D.edge", "D.lum", "P.edge", "P.lum", "S3")


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def write_predictions(folder: Path, depths, noise: float, seed: int) -> Path:
    """NNNN.npy predictions: the truth on another scale with log-normal relative error `noise`."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    for i, d in enumerate(depths):
        np.save(folder / f"{i:04d}.npy", (0.02 * d * np.exp(noise * rng.standard_normal(d.shape)) + 0.01)
                .astype(np.float32))
    return folder


def write_tum_pair(folder: Path, clip: str, seed: int, n: int = N_FRAMES) -> tuple[Path, Path]:
    """FOLDER/<clip>_gt.tum and FOLDER/<clip>.tum (a half-scale noisy estimate) of `n` poses, 30 fps."""
    gt, est = trajectories(n, seed=seed)
    stamps = np.arange(len(gt)) / 30.0
    folder.mkdir(parents=True, exist_ok=True)
    tio.write_tum(folder / f"{clip}_gt.tum", gt, stamps)
    tio.write_tum(folder / f"{clip}.tum", est, stamps + 0.002)
    return folder / f"{clip}_gt.tum", folder / f"{clip}.tum"


def json_of(result) -> dict:
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)  # --json with --out prints the JSON alone


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> dict:
    """EVAL/dlpe+s3-s0 (a prism run of clip c, its config.yaml in runs/), EVAL/mono (a method: depth
    and pose of clip c, the best depth and ATE) and EVAL/rough (depth only, the worst)."""
    root = tmp_path_factory.mktemp("external")
    write_eval(root / "EVAL" / PRISM, 0.12, 0, write_training_run(root / "runs" / PRISM, "dlpe+s3", 0))
    depths = write_c3vd_clip(root / "gt" / "c", n=N_FRAMES)  # the prism run's clip c, all its frames
    mono = write_predictions(root / "mono_pred", depths, 0.01, 1)
    rough = write_predictions(root / "rough_pred", depths, 0.5, 2)
    gt_tum, est_tum = write_tum_pair(root / "tum", "c", 0)
    printed = {
        "mono depth": json_of(invoke("depth", "--gt", root / "gt" / "c", "--pred", mono, "--json",
                                     "--out", root / "EVAL" / "mono", "--name", "mono")),
        # no --name: the method's name as the folder records it; the clip from c_gt.tum
        "mono traj": json_of(invoke("traj", "--gt", gt_tum, "--est", est_tum, "--json", "--out",
                                    root / "EVAL" / "mono")),
        # no --name and a new folder: the prediction folder's name
        "rough depth": json_of(invoke("depth", "--gt", root / "gt" / "c", "--pred", rough, "--json",
                                      "--out", root / "EVAL" / "rough")),
    }
    return {"root": root, "eval": root / "EVAL", "printed": printed, "depths": depths, "tum": (gt_tum, est_tum)}


@pytest.fixture(scope="module")
def table(setup) -> cmp.Comparison:
    return cmp.compare_runs([setup["eval"]])


def row(table: cmp.Comparison, label: str) -> cmp.Row:
    return next(r for r in table.rows if r.label == label)


def test_depth_then_traj_fill_one_method_result_in_the_run_schema(setup):
    folder, doc = cmp.load_run(setup["eval"] / "mono")  # compare's reader accepts it
    assert doc["schema"] == "prism-eval-run/1" and doc["protocol"] == "prism"
    assert doc["method"] == {"name": "mono", "external": True}
    assert doc["predictor"] == {"kind": "external method", "method": "mono"}
    assert doc["options"]["depth"] == {"scaling": "median", "min_depth": 1e-3, "max_depth": 100.0}
    assert {k: doc["options"]["pose"][k] for k in ("protocol", "align", "delta")} == {
        "protocol": "prism", "align": "sim3", "delta": 1}
    clip = doc["per_clip"]["c"]  # the clip named by the ground-truth folder, and by c_gt.tum
    assert clip["n_frames"] == N_FRAMES and len(clip["depth_frames"]) == N_FRAMES and clip["pose"]["n_poses"] == N_FRAMES
    assert doc["inputs"]["depth"]["c"]["pred"].endswith("mono_pred")
    assert doc["inputs"]["trajectories"]["c"]["est"].endswith("c.tum")
    assert doc["overall"]["table"]["ATE"] == setup["printed"]["mono traj"]["ate"]["rmse"]
    rough = json.loads((setup["eval"] / "rough" / "metrics.json").read_text())
    assert rough["method"]["name"] == "rough_pred" and rough["protocol"] is None and rough["options"]["pose"] is None
    assert "- pose: not measured" in (setup["eval"] / "rough" / "metrics.md").read_text()
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.json", "metrics.md"]


def test_each_method_is_a_row_of_its_own_with_the_values_depth_and_traj_print(setup, table):
    assert [(r.label, r.n) for r in table.rows] == [(PRISM, 1), ("mono", 1), ("rough_pred", 1)]
    assert not table.notes  # no "no config.yaml" note: a method has no prism config by nature
    printed = setup["printed"]
    for label, depth in (("mono", printed["mono depth"]), ("rough_pred", printed["rough depth"])):
        for column, key in (("AbsRel", "abs_rel"), ("RMSE", "rmse"), ("MedAE", "medae"), ("δ<1.25", "a1")):
            assert row(table, label).mean[cmp.TABLE_COLUMNS.index(column)] == depth["overall"][key], (label, column)
    for column, key in (("ATE", "ate"), ("RTE", "rte"), ("ROT", "rot")):
        assert row(table, "mono").mean[cmp.TABLE_COLUMNS.index(column)] == printed["mono traj"][key]["rmse"]
        assert row(table, "rough_pred").mean[cmp.TABLE_COLUMNS.index(column)] is None
    assert row(table, "mono").setup.method == "mono" and row(table, PRISM).setup.method is None


def test_methods_rank_with_the_prism_run(table):
    marks = {r.label: dict(zip(cmp.TABLE_COLUMNS, table.marks[i])) for i, r in enumerate(table.rows)}
    for column in ("AbsRel", "RMSE", "δ<1.25"):
        assert (marks["mono"][column], marks[PRISM][column], marks["rough_pred"][column]) == ("best", "second", None)
    assert (marks["mono"]["ATE"], marks[PRISM]["ATE"], marks["rough_pred"]["ATE"]) == ("best", "second", None)


def test_cli_text_has_dashes_for_a_methods_check_marks_and_no_markup(setup):
    result = invoke("compare", setup["eval"])
    assert result.exit_code == 0, result.output
    assert result.stderr == ""  # no warning: nothing is missing for a method
    text = result.stdout
    for markup in ("<span", "**", "<u>", "|", "\\"):
        assert markup not in text
    lines = text.splitlines()
    header = lines[0]
    cells = {line.split()[0]: line for line in lines[2:5]}
    for column, prism in zip(TICKS, ("", "✓", "✓", "", "✓")):
        start = header.index(column)
        assert cells[PRISM][start:start + len(column)].strip() == prism, column
        assert cells["mono"][start:start + len(column)].strip() == "-", column
        assert cells["rough_pred"][start:start + len(column)].strip() == "-", column
    assert "- another method (no prism configuration)" in text
    assert f"{setup['printed']['mono depth']['overall']['abs_rel']:.4f}*" in cells["mono"]
    assert "\\checkmark" in invoke("compare", setup["eval"], "--format", "latex").stdout


def test_a_depth_scored_otherwise_is_refused_naming_both_runs(setup, tmp_path):
    json_of(invoke("depth", "--gt", setup["root"] / "gt" / "c", "--pred", setup["root"] / "mono_pred", "--json",
                   "--scaling", "none", "--out", tmp_path / "flat"))
    result = invoke("compare", setup["eval"] / PRISM, tmp_path / "flat")
    assert_only_error_line(result, "flat: run mono_pred's depth maps were scored with scaling none",
                           f"run {PRISM}'s with scaling median", "--allow-mixed")


def test_poses_under_another_protocol_are_refused_unless_allow_mixed(setup, tmp_path):
    gt_tum, est_tum = setup["tum"]
    json_of(invoke("traj", "--gt", gt_tum, "--est", est_tum, "--protocol", "simcol", "--json",
                   "--out", tmp_path / "sc", "--name", "sc"))
    result = invoke("compare", setup["eval"] / PRISM, tmp_path / "sc")
    assert_only_error_line(result, "sc: run sc's poses were scored with protocol simcol",
                           f"run {PRISM}'s with protocol prism")
    mixed = invoke("compare", setup["eval"] / PRISM, tmp_path / "sc", "--allow-mixed")
    assert mixed.exit_code == 0, mixed.output
    assert [line for line in mixed.stderr.splitlines() if line] == [
        f"warning: the runs differ in pose protocol, alignment or delta: {PRISM} protocol prism, align sim3, "
        "delta 1; sc protocol simcol, delta 1"]


def test_clips_combine_into_one_overall_row(setup, tmp_path):
    root = setup["root"]
    write_c3vd_clip(tmp_path / "c2", seed=4)
    pred2 = write_predictions(tmp_path / "p2", write_c3vd_clip(tmp_path / "again" / "c2", seed=4), 0.2, 3)
    one = json_of(invoke("depth", "--gt", root / "gt" / "c", "--pred", root / "mono_pred", "--json",
                         "--out", tmp_path / "m"))
    two = json_of(invoke("depth", "--gt", tmp_path / "c2", "--pred", pred2, "--json", "--out", tmp_path / "m"))
    gt_a, est_a = write_tum_pair(tmp_path / "tum", "a", 1)
    gt_b, est_b = write_tum_pair(tmp_path / "tum", "b", 2)
    ta = json_of(invoke("traj", "--gt", gt_a, "--est", est_a, "--json", "--out", tmp_path / "m", "--clip", "c"))
    tb = json_of(invoke("traj", "--gt", gt_b, "--est", est_b, "--json", "--out", tmp_path / "m"))
    doc = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert list(doc["per_clip"]) == ["c", "c2", "b"] and doc["method"]["name"] == "mono_pred"
    overall = doc["overall"]
    assert overall["n_clips"] == 3 and overall["depth"]["n_frames"] == N_FRAMES + 3
    frames = one["per_frame"] + two["per_frame"]  # every frame weighs the same, as in a prism run
    assert overall["table"]["AbsRel"] == pytest.approx(np.mean([f["abs_rel"] for f in frames]), rel=1e-12)
    assert overall["table"]["ATE"] == pytest.approx((ta["ate"]["rmse"] + tb["ate"]["rmse"]) / 2, rel=1e-12)
    assert doc["per_clip"]["c"]["table"]["ATE"] == ta["ate"]["rmse"]
    # the same clip and kind again replaces it, and says so
    again = invoke("traj", "--gt", gt_b, "--est", est_a, "--out", tmp_path / "m", "--clip", "b")
    assert again.exit_code == 0, again.output
    assert "note: " in again.stderr and "clip b's trajectory scored before are replaced" in again.stderr
    assert json.loads((tmp_path / "m" / "metrics.json").read_text())["overall"]["n_clips"] == 3


def test_a_run_on_other_clips_or_frames_is_named_in_a_warning(setup, tmp_path):
    root = setup["root"]
    few = write_predictions(tmp_path / "p", write_c3vd_clip(tmp_path / "c", n=N_FRAMES - 2, seed=1), 0.01, 1)
    json_of(invoke("depth", "--gt", tmp_path / "c", "--pred", few, "--json", "--out", tmp_path / "few", "--name", "few"))
    json_of(invoke("depth", "--gt", root / "gt" / "c", "--pred", root / "mono_pred", "--json", "--clip", "c1",
                   "--out", tmp_path / "named", "--name", "named"))
    result = invoke("compare", setup["eval"] / PRISM, tmp_path / "few", tmp_path / "named")
    assert result.exit_code == 0, result.output
    assert [line for line in result.stderr.splitlines() if line] == [
        f"warning: few was scored on other test data than {PRISM} (frames of clip c {N_FRAMES} vs {N_FRAMES - 2}): "
        "their overall rows average different frames (name another method's clips as the runs do with "
        "`prism-eval depth/traj --clip`)",
        f"warning: named was scored on other test data than {PRISM} (clips only in named: c1; clips only in "
        f"{PRISM}: c): their overall rows average different frames (name another method's clips as the runs do "
        "with `prism-eval depth/traj --clip`)"]


def test_a_clip_scored_with_other_options_than_the_folders_others_is_refused(setup, tmp_path):
    root = setup["root"]
    json_of(invoke("depth", "--gt", root / "gt" / "c", "--pred", root / "mono_pred", "--json", "--out", tmp_path))
    before = (tmp_path / "metrics.json").read_bytes()
    result = invoke("depth", "--gt", root / "gt" / "c", "--pred", root / "mono_pred", "--clip", "c9",
                    "--max-depth", "80", "--out", tmp_path)
    assert_only_error_line(result, "metrics.json: scores the depth maps of clip c with scaling median, range "
                                   "[0.001, 100], this command with scaling median, range [0.001, 80]")
    gt_tum, est_tum = setup["tum"]
    json_of(invoke("traj", "--gt", gt_tum, "--est", est_tum, "--json", "--out", tmp_path))
    result = invoke("traj", "--gt", gt_tum, "--est", est_tum, "--clip", "c9", "--delta", "2", "--out", tmp_path)
    assert_only_error_line(result, "scores the trajectory of clip c with protocol prism, align sim3, delta 1, "
                                   "this command with protocol prism, align sim3, delta 2")
    assert json.loads((tmp_path / "metrics.json").read_bytes())["per_clip"].keys() == {"c"}
    assert json.loads(before)["overall"]["table"]["AbsRel"] is not None


def test_out_refuses_a_prism_run_another_method_and_name_without_out(setup):
    root, prism = setup["root"], setup["eval"] / PRISM
    before = (prism / "metrics.json").read_bytes()
    result = invoke("depth", "--gt", root / "gt" / "c", "--pred", root / "mono_pred", "--out", prism)
    assert_only_error_line(result, "metrics.json: is the result of a `prism-eval run`", "give another --out")
    assert (prism / "metrics.json").read_bytes() == before
    gt_tum, est_tum = setup["tum"]
    result = invoke("traj", "--gt", gt_tum, "--est", est_tum, "--out", setup["eval"] / "mono", "--name", "other")
    assert_only_error_line(result, "holds the scores of method 'mono', not 'other'")
    result = invoke("traj", "--gt", gt_tum, "--est", est_tum, "--name", "other")
    assert_only_error_line(result, "--name: --name names what --out records; give --out DIR with it")


def test_out_refuses_a_file_and_a_metrics_json_that_is_no_result(setup, tmp_path):
    root = setup["root"]
    (tmp_path / "file").write_text("x")
    args = ("depth", "--gt", root / "gt" / "c", "--pred", root / "mono_pred")
    assert_only_error_line(invoke(*args, "--out", tmp_path / "file"), "file: is a file; --out expects a folder")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "metrics.json").write_text('{"schema": "something/1"}')
    assert_only_error_line(invoke(*args, "--out", tmp_path / "other"), "is not a prism-eval run result")
    assert (tmp_path / "other" / "metrics.json").read_text() == '{"schema": "something/1"}'


def test_a_write_killed_as_metrics_json_is_swapped_in_leaves_the_earlier_result_whole(setup, tmp_path, monkeypatch):
    import os

    root = setup["root"]
    json_of(invoke("depth", "--gt", root / "gt" / "c", "--pred", root / "mono_pred", "--json", "--out", tmp_path))
    before = (tmp_path / "metrics.json").read_bytes()
    real_replace, replaced = os.replace, []

    def interrupted(src, dst):
        replaced.append(Path(dst).name)
        if Path(dst).name == "metrics.json":
            raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", interrupted)
    gt_tum, est_tum = setup["tum"]
    assert invoke("traj", "--gt", gt_tum, "--est", est_tum, "--out", tmp_path).exit_code != 0
    assert replaced == ["metrics.md", "metrics.json"]  # metrics.json last
    assert (tmp_path / "metrics.json").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "metrics.md"]  # no partial file
