"""`prism-data sample` and `prism-data stats` in-process, as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from prism.manifests.schema import load_manifest
from prism.pipeline import plotting
from prism.cli.data import app
from prism.pipeline.store import Store
from tests.sampling_stores import make_store, moving_texture, write_clip

runner = CliRunner()


@pytest.fixture
def data_dir(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv("PRISM_DATA", str(tmp_path / "data"))
    make_store(tmp_path / "data" / "prism.zarr", {"h1": 20, "h2": 14}, dataset="hyperkvasir")
    make_store(tmp_path / "data" / "prism.zarr", {"c3vd_cecum_t4_b": 40, "c3vd_cecum_t1_a": 30}, dataset="c3vd")
    return tmp_path / "data"


def test_sample_writes_the_default_manifest_and_a_summary(data_dir: Path):
    result = runner.invoke(app, ["sample", "--interval", "10", "--dataset", "c3vd", "--scheme", "dataset", "--split", "test"])
    assert result.exit_code == 0, result.output
    path = data_dir / "manifests" / "c3vd_k10_dataset_test.json"
    manifest = load_manifest(path)
    assert set(manifest.clips) == {"c3vd_cecum_t4_b"} and len(manifest.samples) == 20
    assert "samples per split: train 10 (1 clip), val 0 (0 clips), test 20 (1 clip)" in result.output
    assert f"wrote 20 triplets of 1 clip to {path}" in result.output
    assert manifest.created_with["command"] == "prism-data sample"


def test_sample_without_dataset_writes_the_all_name_its_help_gives(data_dir: Path):
    shown = " ".join(runner.invoke(app, ["sample", "--help"], env={"COLUMNS": "200"}).stdout.split())
    assert "<datasets>_k<interval>_<split>.json, <datasets> being the --dataset names or `all`: all_k10_train.json" in shown
    result = runner.invoke(app, ["sample", "--interval", "10"])
    assert result.exit_code == 0, result.output
    path = data_dir / "manifests" / "all_k10_train.json"
    assert path.is_file() and result.output.splitlines()[-1].endswith(f" to {path}")


def test_sample_twice_gives_the_same_bytes(data_dir: Path, tmp_path: Path):
    args = ["sample", "--interval", "hyperkvasir=1,c3vd=10", "--split", "all", "--skip-frozen"]
    assert runner.invoke(app, args + ["--out", str(tmp_path / "a.json")]).exit_code == 0
    assert runner.invoke(app, args + ["--out", str(tmp_path / "b.json")]).exit_code == 0
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


def test_bad_input_is_one_error_line_and_exit_code_2(data_dir: Path, tmp_path: Path):
    result = runner.invoke(app, ["sample", "--interval", "2", "--modalities", "rgb,depth"])
    assert result.exit_code == 2
    assert "error: --modalities:" in result.output and "'depth'" in result.output
    missing = runner.invoke(app, ["sample", "--interval", "2", "--store", str(tmp_path / "none.zarr")])
    assert missing.exit_code == 2 and "no prism store" in missing.output
    assert not (tmp_path / "none.zarr").exists()


def test_an_empty_result_is_refused(data_dir: Path, tmp_path: Path):
    result = runner.invoke(app, ["sample", "--interval", "30", "--split", "all", "--out", str(tmp_path / "m.json")])
    assert result.exit_code == 2 and "no samples" in result.output
    assert "too few for interval 30" in result.output
    assert not (tmp_path / "m.json").exists()


def test_stats_stores_prints_and_plots_motion(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    for name, speed in (("slow", 0.5), ("fast", 2.0)):
        frames, valid = moving_texture(24, speed)
        write_clip(store, name, frames=frames, valid=valid, dataset=name)
    args = ["stats", "--store", str(tmp_path / "s.zarr"), "--pairs", "3"]
    table = runner.invoke(app, args + ["--plot", str(tmp_path / "motion.png")])
    assert table.exit_code == 0, table.output
    lines = table.output.splitlines()
    header = next(line[line.index("clip  ") :] for line in lines if "clip  " in line)  # after the progress bar
    assert header.split() == ["clip", "dataset", "frames", "k=1", "k=2", "k=5", "k=10", "k=20", "k=30"]
    fast = next(line for line in lines if line.startswith("fast "))
    assert fast.split()[-1] == "-"  # 24 frames: no interval 30
    assert "stats: 2 clips, 2 measured, 0 already current" in lines and (tmp_path / "motion.png").is_file()
    assert next(line for line in lines if line.startswith("[fast]")).split()[:3] == ["[fast]", "1", "clip"]
    assert Store(tmp_path / "s.zarr").clip("fast").attrs["motion"]["intervals"]["5"]["median"] == pytest.approx(10, rel=0.05)
    doc = json.loads(runner.invoke(app, args + ["--json"]).output)
    assert doc["clips"]["slow"]["motion"]["intervals"]["10"]["median"] == pytest.approx(5, rel=0.05)
    assert doc["datasets"]["fast"]["1"]["median"] == pytest.approx(2, rel=0.05)


def test_stats_plot_draws_the_lost_intervals_hollow_where_the_figure_puts_them(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    frames, valid = moving_texture(24, 6.0)  # 6 px a frame in a 96 px field: pixels leave by k=10
    write_clip(store, "quick", frames=frames, valid=valid, dataset="quick")
    args = ["stats", "--store", str(tmp_path / "s.zarr"), "--pairs", "2"]
    result = runner.invoke(app, args + ["--plot", str(tmp_path / "motion.png")])
    assert result.exit_code == 0, result.output
    assert "lost*" in next(line for line in result.output.splitlines() if line.startswith("[quick]"))
    summary = {d: {int(k): v for k, v in per_k.items()}
               for d, per_k in json.loads(runner.invoke(app, args + ["--json"]).output)["datasets"].items()}
    lost_ks = sorted(k for k, v in summary["quick"].items() if v["median"] is None)
    assert lost_ks and min(lost_ks) <= 10
    figure = plotting.motion_figure(summary)
    figure.canvas.draw()
    (axes,) = [a for a in figure.axes if a.lines]
    markers = [line for line in axes.lines if line.get_gid() == "lost"]
    assert sorted(int(line.get_xdata()[0]) for line in markers) == lost_ks
    assert {line.get_markerfacecolor() for line in markers} == {"none"} and axes.get_title()
    image = cv2.imread(str(tmp_path / "motion.png"))[..., ::-1].astype(int)
    blue = np.array([int(plotting.PALETTE[0][i:i + 2], 16) for i in (1, 3, 5)])
    for line in markers:  # the ring is drawn in the dataset's colour, white inside
        x, y = axes.transData.transform((line.get_xdata()[0], line.get_ydata()[0]))
        row, column = int(round(image.shape[0] - y)), int(round(x))  # display y runs upwards
        patch = image[row - 8:row + 9, column - 8:column + 9]
        assert (np.abs(patch - blue).max(axis=-1) < 40).sum() > 5 and (patch.min(axis=-1) > 230).any()


def test_stats_on_a_missing_store_or_with_a_bad_plot_name_is_a_clear_error(tmp_path: Path):
    missing = runner.invoke(app, ["stats", "--store", str(tmp_path / "none.zarr")])
    assert missing.exit_code == 2 and "no prism store" in missing.output
    assert not (tmp_path / "none.zarr").exists()
    make_store(tmp_path / "s.zarr", {"a": 5})
    bad = runner.invoke(app, ["stats", "--store", str(tmp_path / "s.zarr"), "--plot", str(tmp_path / "m.jpg")])
    assert bad.exit_code == 2 and "PNG" in bad.output


# --- official splits (issue 16, section 1) ------------------------------------------------------


@pytest.fixture
def split_store(tmp_path: Path) -> Path:
    """C3VD clips named after the paper's test, train and val sequences, SegCol clips recording
    train/valid, and Hyper-Kvasir-like videos without a split."""
    path = tmp_path / "splits.zarr"
    make_store(path, {"c3vd_cecum_t4_b": 40, "c3vd_cecum_t1_a": 30, "c3vd_trans_t4_a": 30}, dataset="c3vd")
    make_store(path, {"Seq_011_100": 20}, dataset="segcol", attrs={"split": "valid"})
    make_store(path, {"Seq_003_35920": 20}, dataset="segcol", attrs={"split": "train"})
    make_store(path, {f"h{i}": 20 for i in range(6)}, dataset="hyperkvasir")
    return path


def _sample(store: Path, out: Path, *extra: str):
    result = runner.invoke(app, ["sample", "--store", str(store), "--interval", "1", "--out", str(out), *extra])
    assert result.exit_code == 0, result.output
    return result, load_manifest(out)


@pytest.mark.parametrize("scheme", ["video", "prism", "dataset"])
def test_official_test_and_valid_clips_stay_in_their_split_under_every_scheme(split_store: Path, tmp_path: Path, scheme):
    owner: dict[str, set[str]] = {}
    for split in ("train", "val", "test"):
        _, manifest = _sample(split_store, tmp_path / f"{split}.json", "--scheme", scheme, "--split", split)
        for clip_id in manifest.clips:
            owner.setdefault(clip_id, set()).add(split)
        assert manifest.created_with["options"]["allow_test_clips_in_train"] is False
    assert owner["c3vd_cecum_t4_b"] == {"test"}
    assert owner["c3vd_trans_t4_a"] == {"val"}
    assert owner["c3vd_cecum_t1_a"] == {"train"}
    assert owner["Seq_011_100"] == {"val"} and owner["Seq_003_35920"] == {"train"}


def test_the_default_sample_keeps_c3vds_test_sequence_out_of_train(split_store: Path, tmp_path: Path):
    # The case: `prism-data sample --interval 10` put c3vd cecum_t4_b into train.
    result = runner.invoke(app, ["sample", "--store", str(split_store), "--interval", "10", "--dataset", "c3vd",
                                 "--out", str(tmp_path / "train.json")])
    assert result.exit_code == 0, result.output
    assert set(load_manifest(tmp_path / "train.json").clips) == {"c3vd_cecum_t1_a"}


def test_allow_test_clips_in_train_lets_the_scheme_place_them_and_the_manifest_records_it(split_store: Path, tmp_path: Path):
    result, manifest = _sample(split_store, tmp_path / "train.json", "--dataset", "c3vd", "--allow-test-clips-in-train")
    # Of C3VD only cecum_t4_b is left to the video hash, and one video goes to train.
    assert set(manifest.clips) == {"c3vd_cecum_t1_a", "c3vd_cecum_t4_b"}
    assert manifest.created_with["options"]["allow_test_clips_in_train"] is True
    rule = "official split (2 clips); video hash, seed 0 for 1 clip of its official test split (--allow-test-clips-in-train)"
    assert manifest.created_with["split_rules"] == {"c3vd": rule}
    assert f"split of c3vd: {rule}" in result.output


def test_the_summary_says_per_dataset_which_rule_gave_its_split(split_store: Path, tmp_path: Path):
    result, manifest = _sample(split_store, tmp_path / "all.json", "--split", "all", "--seed", "3")
    lines = [line for line in result.output.splitlines() if line.startswith("split of ")]
    assert lines == [
        "split of c3vd: official split (3 clips)",
        "split of hyperkvasir: video hash, seed 3 (6 clips without an official split)",
        "split of segcol: official split (2 clips)",
    ]
    assert manifest.created_with["split_rules"] == {line[9:].split(": ")[0]: line.split(": ", 1)[1] for line in lines}
    prism, _ = _sample(split_store, tmp_path / "prism.json", "--scheme", "prism", "--dataset", "hyperkvasir")
    assert [line for line in prism.output.splitlines() if line.startswith("split of ")] == [
        "split of hyperkvasir: prism frame-level rule (6 clips without an official split)"
    ]
