"""prism-eval traj / depth, run in-process with typer's CliRunner."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from prism.datasets.c3vd_depth import decode_depth
from prism.train import depth_metrics, trajectory_metrics
from prism.train import trajectory_io as tio
from prism.cli.eval import app
from tests.conftest import shared_data_dir
from tests.cli_errors import assert_only_error_line as assert_one_error_line

# The real sample files, wherever they are (../shared/data or $PRISM_SHARED_DATA); absent: tests skip.
EVO_DATA = (shared_data_dir() or Path("/nonexistent")) / "trajectories" / "evo"
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])




def trajectories(n=40, seed=0):
    rng = np.random.default_rng(seed)
    gt = np.tile(np.eye(4), (n, 1, 1))
    for i in range(1, n):
        step = np.eye(4)
        step[:3, :3] = tio.quat_to_matrix(np.r_[rng.normal(scale=0.02, size=3), 1.0])
        step[:3, 3] = [0.1, 0.0, 1.0] + rng.normal(scale=0.3, size=3)
        gt[i] = gt[i - 1] @ step
    est = gt.copy()
    est[:, :3, 3] = 0.5 * gt[:, :3, 3] + rng.normal(scale=0.05, size=(n, 3))
    return gt, est


# --- traj ---------------------------------------------------------------------------------------


def test_traj_on_tum_files_prints_the_library_result(tmp_path):
    gt, est = trajectories()
    stamps = np.arange(len(gt)) / 30.0
    tio.write_tum(tmp_path / "gt.txt", gt, stamps)
    tio.write_tum(tmp_path / "est.txt", est, stamps + 0.004)
    result = invoke("traj", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt", "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    expected = trajectory_metrics.trajectory_metrics(gt, est)
    assert data["protocol"] == "prism" and data["alignment"] == "sim3"
    assert data["files"]["format"] == "tum" and data["files"]["n_matched"] == len(gt)
    for key in ("ate", "rte", "rot"):
        assert data[key]["rmse"] == pytest.approx(expected[key]["rmse"], rel=1e-9)
    table = invoke(
        "traj", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt", "--protocol", "simcol"
    )
    assert table.exit_code == 0, table.output
    assert (
        "protocol simcol" in table.stdout and "ATE" in table.stdout and "ROT (deg)" in table.stdout
    )


def test_traj_detects_kitti_and_applies_the_chosen_alignment(tmp_path):
    gt, est = trajectories(seed=1)
    tio.write_kitti(tmp_path / "gt.txt", gt)
    tio.write_kitti(tmp_path / "est.txt", est)
    result = invoke(
        "traj",
        "--gt",
        tmp_path / "gt.txt",
        "--est",
        tmp_path / "est.txt",
        "--align",
        "se3",
        "--delta",
        "2",
        "--json",
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    expected = trajectory_metrics.trajectory_metrics(gt, est, align="se3", delta=2)
    assert data["files"]["format"] == "kitti" and data["delta_frames"] == 2
    assert data["ate"]["median"] == pytest.approx(expected["ate"]["median"], rel=1e-9)
    assert data["rte"]["n"] == expected["rte"]["n"]


def test_traj_sfmlearner_protocol_reports_snippet_ate(tmp_path):
    gt, est = trajectories(seed=2)
    tio.write_kitti(tmp_path / "gt.txt", gt)
    tio.write_kitti(tmp_path / "est.txt", est)
    result = invoke(
        "traj",
        "--gt",
        tmp_path / "gt.txt",
        "--est",
        tmp_path / "est.txt",
        "--protocol",
        "sfmlearner",
        "--json",
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["protocol"] == "sfmlearner" and "rte" not in data
    assert data["ate"]["mean"] == pytest.approx(trajectory_metrics.sfmlearner_ate(gt, est)["ate"]["mean"], rel=1e-9)


def test_traj_kitti_files_of_different_lengths_fail_clearly(tmp_path):
    gt, est = trajectories()
    tio.write_kitti(tmp_path / "gt.txt", gt)
    tio.write_kitti(tmp_path / "est.txt", est[:-3])
    result = invoke("traj", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt")
    assert_one_error_line(result, "est.txt", f"has {len(gt) - 3} poses", f"has {len(gt)}")


def test_traj_timestamps_that_do_not_associate_fail_clearly(tmp_path):
    gt, est = trajectories()
    tio.write_tum(tmp_path / "gt.txt", gt, np.arange(len(gt)) * 0.1)
    tio.write_tum(tmp_path / "est.txt", est, 1000 + np.arange(len(gt)) * 0.1)
    result = invoke("traj", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt")
    assert_one_error_line(result, "est.txt", "no timestamp is within 0.01 s")


def test_traj_bad_tum_line_names_file_and_line(tmp_path):
    (tmp_path / "gt.txt").write_text(
        "# ts tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 1 0 0 0 0 1\n"
    )
    (tmp_path / "est.txt").write_text("0.0 0 0 0 0 0 0 1\n")
    result = invoke("traj", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt")
    assert_one_error_line(result, f"{tmp_path / 'gt.txt'}:3", "expected 8 numbers")


def test_traj_rejects_an_alignment_the_protocol_does_not_take(tmp_path):
    gt, est = trajectories()
    tio.write_kitti(tmp_path / "gt.txt", gt)
    tio.write_kitti(tmp_path / "est.txt", est)
    result = invoke(
        "traj",
        "--gt",
        tmp_path / "gt.txt",
        "--est",
        tmp_path / "est.txt",
        "--protocol",
        "simcol",
        "--align",
        "se3",
    )
    assert_one_error_line(result, "--align", "simcol")


def test_traj_on_real_kitti_00_reproduces_evos_ape():
    if not EVO_DATA.is_dir():
        pytest.skip("evo test data absent")
    result = invoke(
        "traj",
        "--gt",
        EVO_DATA / "KITTI_00_gt.txt",
        "--est",
        EVO_DATA / "KITTI_00_ORB.txt",
        "--align",
        "se3",
        "--json",
    )
    assert result.exit_code == 0, result.output
    ate = json.loads(result.stdout)["ate"]
    assert ate["rmse"] == pytest.approx(1.3034497, rel=1e-7)
    assert ate["mean"] == pytest.approx(1.1569971, rel=1e-7)
    assert ate["median"] == pytest.approx(1.0656248, rel=1e-7)


# --- depth --------------------------------------------------------------------------------------


def write_c3vd_clip(folder: Path, n=3, shape=(12, 16), seed=0):
    """C3VD-style ground truth (NNNN_depth.tiff, uint16) and the decoded depth in mm."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    depths = []
    for i in range(n):
        raw = rng.integers(1000, 60000, size=shape).astype(np.uint16)
        raw[0, :4] = 0
        raw[1, :2] = 65535
        assert cv2.imwrite(str(folder / f"{i:04d}_depth.tiff"), raw)
        (folder / f"{i:04d}_color.png").write_bytes(b"not read")
        depths.append(decode_depth(raw, dtype=np.float64))
    return depths


def test_depth_pairs_c3vd_tiffs_with_npy_predictions(tmp_path):
    depths = write_c3vd_clip(tmp_path / "cecum_t1_a")
    (tmp_path / "pred").mkdir()
    rng = np.random.default_rng(5)
    preds = [d * 0.02 * np.exp(rng.normal(scale=0.1, size=d.shape)) + 0.01 for d in depths]
    for i, p in enumerate(preds):
        np.save(tmp_path / "pred" / f"{i:04d}.npy", p.astype(np.float32))
    result = invoke("depth", "--gt", tmp_path / "cecum_t1_a", "--pred", tmp_path / "pred", "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    options = depth_metrics.DepthOptions(max_depth=100.0)
    frames = [
        depth_metrics.depth_frame_metrics(d, p.astype(np.float32), options, clip="x")
        for d, p in zip(depths, preds)
    ]
    expected = depth_metrics.aggregate_depth(frames, options)["overall"]
    for key in depth_metrics.DEPTH_METRICS:
        assert data["overall"][key] == pytest.approx(expected[key], rel=1e-9)
    assert data["options"] == {"scaling": "median", "min_depth": 1e-3, "max_depth": 100.0}
    assert list(data["per_clip"]) == ["cecum_t1_a"]
    assert [f["frame"] for f in data["per_frame"]] == [0, 1, 2]
    table = invoke(
        "depth", "--gt", tmp_path / "cecum_t1_a", "--pred", tmp_path / "pred", "--scaling", "none"
    )
    assert table.exit_code == 0, table.output
    assert "scaling none" in table.stdout and "abs_rel" in table.stdout


def test_depth_reads_16_bit_png_predictions_with_the_stated_scale(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt")
    (tmp_path / "pred").mkdir()
    for i, d in enumerate(depths):
        cv2.imwrite(
            str(tmp_path / "pred" / f"frame_{i:04d}.png"), np.round(d * 500).astype(np.uint16)
        )
    result = invoke(
        "depth",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "pred",
        "--png-scale",
        0.002,
        "--scaling",
        "none",
        "--json",
    )
    assert result.exit_code == 0, result.output
    overall = json.loads(result.stdout)["overall"]
    assert overall["mae"] < 0.002 and overall["a1"] == 1.0
    missing = invoke("depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred")
    assert_one_error_line(missing, "--png-scale")


def test_depth_empty_prediction_folder_fails_clearly(tmp_path):
    write_c3vd_clip(tmp_path / "gt")
    (tmp_path / "pred").mkdir()
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred")
    assert_one_error_line(result, str(tmp_path / "pred"), "no prediction files")


def test_depth_unpaired_frames_fail_clearly(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt")
    (tmp_path / "pred").mkdir()
    for i in (0, 2, 7):
        np.save(tmp_path / "pred" / f"{i:04d}.npy", np.ones_like(depths[0]))
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred")
    assert_one_error_line(result, "no prediction for 1 of 3 ground-truth frames (1)")
    (tmp_path / "pred" / "0001.npy").write_bytes((tmp_path / "pred" / "0000.npy").read_bytes())
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred")
    assert_one_error_line(result, "1 predictions have no ground-truth frame", "(7)")


def test_depth_refuses_a_prediction_of_another_aspect_ratio(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt", n=1)
    (tmp_path / "pred").mkdir()
    np.save(tmp_path / "pred" / "0000.npy", np.ones((8, 8)))
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred")
    assert_one_error_line(result, "0000.npy", f"shape (8, 8) differs from the ground truth's {depths[0].shape} "
                          "(0000_depth.tiff) in aspect ratio", "no resize maps it onto the ground truth",
                          "evaluate with `prism-eval run` on a store ingested with the ground truth")


def test_depth_resizes_a_prediction_of_the_same_aspect_ratio_bilinearly_and_says_so(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt")
    (tmp_path / "pred").mkdir()
    rng = np.random.default_rng(3)
    small = [rng.uniform(1.0, 2.0, size=(6, 8)).astype(np.float32) for _ in depths]
    for i, p in enumerate(small):
        np.save(tmp_path / "pred" / f"{i:04d}.npy", p)
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred", "--json")
    assert result.exit_code == 0, result.output
    assert "note: 3 predictions of (6, 8) resized to the ground truth's (12, 16) (bilinear" in result.stderr
    data = json.loads(result.stdout)
    assert data["files"]["resized"] == {"from": [6, 8], "to": [12, 16], "interpolation": "bilinear",
                                        "n_frames": 3}
    options = depth_metrics.DepthOptions(max_depth=100.0)
    expected = depth_metrics.aggregate_depth([depth_metrics.depth_frame_metrics(d, cv2.resize(p.astype(np.float64), (16, 12),
                                                                      interpolation=cv2.INTER_LINEAR), options)
                                  for d, p in zip(depths, small)], options)["overall"]
    assert data["overall"]["abs_rel"] == pytest.approx(expected["abs_rel"], rel=1e-9)


def write_predict_folder(out: Path, depths, fmt="png16", frames=None, max_depth=100.0) -> Path:
    """A folder as `prism-eval predict` writes it: depth/NNNN.{png,npy} and predict.json."""
    from prism.train.predict import PREDICT_SCHEMA, depth_to_png16

    (out / "depth").mkdir(parents=True)
    for i, d in enumerate(depths):
        if fmt == "npy":
            np.save(out / "depth" / f"{i:04d}.npy", d.astype(np.float32))
        else:
            assert cv2.imwrite(str(out / "depth" / f"{i:04d}.png"), depth_to_png16(d, max_depth))
    doc = {"schema": PREDICT_SCHEMA, "depth_format": fmt, "frames": frames or {}}
    if fmt == "png16":
        doc["depth_png"] = {"max_depth": max_depth, "units_per_value": max_depth / 65535}
    (out / "predict.json").write_text(json.dumps(doc))
    return out


def test_depth_reads_a_predict_folder_with_the_scale_of_its_predict_json(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt")
    out = write_predict_folder(tmp_path / "p", [np.clip(d * 0.4, 0, 50) for d in depths], max_depth=50.0)
    for pred in (out, out / "depth"):  # the output folder or its depth/ subfolder
        result = invoke("depth", "--gt", tmp_path / "gt", "--pred", pred, "--scaling", "2.5", "--json")
        assert result.exit_code == 0, result.output
        assert result.stderr.strip() == (f"note: {out / 'predict.json'}: 0.000762951 units per PNG value, in the "
                                         "network's depth units (--scaling 2.5 takes them as mm)")
        data = json.loads(result.stdout)
        assert data["files"]["png_scale"] == pytest.approx(50.0 / 65535)
        assert data["files"]["predict_json"] == str(out / "predict.json")
        assert data["overall"]["mae"] < 0.01 and data["overall"]["a1"] == 1.0
    agreeing = invoke("depth", "--gt", tmp_path / "gt", "--pred", out, "--png-scale", 50.0 / 65535)
    assert agreeing.exit_code == 0, agreeing.output
    assert "median scaling makes the unit irrelevant" in agreeing.stderr


def test_depth_refuses_a_png_scale_that_contradicts_predict_json(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt", n=1)
    out = write_predict_folder(tmp_path / "p", depths)
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", out, "--png-scale", 0.002)
    assert_one_error_line(result, "--png-scale: 0.002 contradicts", str(out / "predict.json"),
                          "which records 0.0015259 units per PNG value", "leave --png-scale out")


def test_depth_without_a_sidecar_says_where_the_png_scale_comes_from(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt", n=1)
    (tmp_path / "pred").mkdir()
    cv2.imwrite(str(tmp_path / "pred" / "0000.png"), np.round(depths[0] * 500).astype(np.uint16))
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred")
    assert_one_error_line(result, "--png-scale: 16-bit PNG depth (0000.png) needs --png-scale (mm per unit)",
                          "prism-eval predict records it in predict.json beside depth/",
                          "C3VD's encoding is 100/65535")


def test_depth_cuts_the_ground_truth_to_predicts_crop_of_an_undistorted_source(tmp_path):
    """predict without --camera on frames twice the ground truth's size: crop [4, 0, 24, 24] of
    a 24x32 source is the ground truth's box (2, 0, 12, 12)."""
    depths = write_c3vd_clip(tmp_path / "gt")
    preds = [cv2.resize(d[:, 2:14], (6, 6), interpolation=cv2.INTER_AREA) * 0.5 for d in depths]
    out = write_predict_folder(tmp_path / "p", preds, fmt="npy",
                               frames={"size": [6, 6], "source_size": [24, 32], "crop": [4, 0, 24, 24],
                                       "undistorted": False})
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", out, "--json")
    assert result.exit_code == 0, result.output
    assert ("note: ground truth cut to [2, 0, 12, 12] (x, y, w, h), the source's crop [4, 0, 24, 24] that the "
            "predictions show (predict.json)") in result.stderr
    assert "note: 3 predictions of (6, 6) resized to the ground truth's (12, 12) (bilinear" in result.stderr
    data = json.loads(result.stdout)
    assert data["files"]["gt_crop"] == [2, 0, 12, 12] and data["files"]["resized"]["to"] == [12, 12]
    options = depth_metrics.DepthOptions(max_depth=100.0)
    expected = depth_metrics.aggregate_depth([depth_metrics.depth_frame_metrics(d[:, 2:14], cv2.resize(p.astype(np.float32).astype(np.float64),
                                                                               (12, 12)), options)
                                  for d, p in zip(depths, preds)], options)["overall"]
    assert data["overall"]["abs_rel"] == pytest.approx(expected["abs_rel"], rel=1e-9)


def test_depth_refuses_a_predict_json_that_is_not_predicts(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt", n=1)
    out = write_predict_folder(tmp_path / "p", depths)
    (out / "predict.json").write_text('{"schema": "prism-run/1"}')
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", out)
    assert_one_error_line(result, f"{out / 'predict.json'}: is not a prism-eval predict record")
    (out / "predict.json").write_text("{")
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", out / "depth")
    assert_one_error_line(result, f"{out / 'predict.json'}: cannot be read as JSON")


def test_depth_reads_a_predict_folder_of_float_npy_depth(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt")
    out = write_predict_folder(tmp_path / "p", [d * 0.01 for d in depths], fmt="npy")
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", out, "--json")
    assert result.exit_code == 0, result.output
    assert "float32 .npy depth, in the network's depth units (median scaling" in result.stderr
    data = json.loads(result.stdout)
    assert data["files"]["pred_format"] == "npy" and data["overall"]["a1"] == 1.0
    assert data["overall"]["abs_rel"] < 1e-6


def test_depth_refuses_to_resize_predictions_of_undistorted_frames(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt", n=1)
    out = write_predict_folder(tmp_path / "p", [cv2.resize(depths[0], (8, 6))], fmt="npy",
                               frames={"size": [6, 8], "crop": [0, 0, 16, 12], "undistorted": True})
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", out)
    assert_one_error_line(result, "0000.npy", "shape (6, 8) differs from the ground truth's (12, 16)",
                          "predict.json says its frames were undistorted",
                          "evaluate with `prism-eval run` on a store ingested with the ground truth")


def test_depth_refuses_predicts_square_crop_against_full_frames_naming_the_crop(tmp_path):
    depths = write_c3vd_clip(tmp_path / "gt", n=1)
    out = write_predict_folder(tmp_path / "p", [depths[0][:, 2:14]], frames={"size": [12, 12], "crop": [2, 0, 12, 12],
                                                                              "undistorted": False})
    result = invoke("depth", "--gt", tmp_path / "gt", "--pred", out)
    assert_one_error_line(result, "0000.png", "in aspect ratio (it shows the source's crop [2, 0, 12, 12]")


def test_depth_bad_scaling_option_fails_clearly(tmp_path):
    write_c3vd_clip(tmp_path / "gt", n=1)
    (tmp_path / "pred").mkdir()
    np.save(tmp_path / "pred" / "0000.npy", np.ones((12, 16)))
    result = invoke(
        "depth", "--gt", tmp_path / "gt", "--pred", tmp_path / "pred", "--scaling", "mean"
    )
    assert_one_error_line(result, "--scaling")


def test_traj_refuses_a_negative_max_diff(tmp_path):
    from typer.testing import CliRunner

    from prism.cli.eval import app

    (tmp_path / "a.tum").write_text("0 0 0 0 0 0 0 1\n")
    result = CliRunner().invoke(app, ["traj", "--gt", str(tmp_path / "a.tum"), "--est", str(tmp_path / "a.tum"),
                                      "--max-diff", "-1"])
    assert result.exit_code == 2 and "--max-diff" in result.output


# --- bad input (issue 16, section 10) -------------------------------------------------------------


def test_traj_warns_about_repeated_timestamps_and_uses_the_last_pose(tmp_path):
    gt, est = trajectories(n=20, seed=4)
    stamps = np.arange(len(gt)) / 30.0
    tio.write_tum(tmp_path / "gt.txt", gt, stamps)
    # Line 6 (after the header) has a pose rotated by 90 degrees, and line 7 the same timestamp.
    turned = est[4].copy()
    turned[:3, :3] = turned[:3, :3] @ tio.quat_to_matrix([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    doubled = np.concatenate([est[:4], turned[None], est[4:]])
    tio.write_tum(tmp_path / "est.txt", doubled, np.concatenate([stamps[:4], stamps[4:5], stamps[4:]]))
    result = invoke("traj", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt", "--json")
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1, result.stderr
    assert warnings[0].startswith(f"warning: {tmp_path / 'est.txt'}: 1 pose has the timestamp of a later line (line ")
    assert "(line 6)" in warnings[0] and "the last pose of each timestamp is used" in warnings[0]
    data = json.loads(result.stdout)
    assert data["files"]["n_matched"] == len(gt) and data["files"]["repeated_timestamps"] == {
        str(tmp_path / "est.txt"): [6]}
    # The rotated pose was left out: the scores are those of the file without it.
    assert data["rot"]["max"] == pytest.approx(trajectory_metrics.trajectory_metrics(gt, est)["rot"]["max"], rel=1e-9)


def test_traj_given_a_folder_is_one_error_line(tmp_path):
    gt, est = trajectories()
    tio.write_tum(tmp_path / "est.txt", est, np.arange(len(est)) / 30.0)
    (tmp_path / "gt").mkdir()
    result = invoke("traj", "--gt", tmp_path / "gt", "--est", tmp_path / "est.txt")
    assert_one_error_line(result, str(tmp_path / "gt"), "is a folder", "trajectory file")


@pytest.mark.parametrize("args", [
    ("run", "--checkpoint", "c.pt", "--manifest", "m.json", "--max-depth", "nan"),
    ("run", "--checkpoint", "c.pt", "--manifest", "m.json", "--min-depth", "-inf"),
    ("depth", "--gt", "g", "--pred", "p", "--max-depth", "inf"),
    ("predict", "--checkpoint", "c.pt", "--images", "i", "--out", "o", "--fps", "inf"),
    ("traj", "--gt", "g", "--est", "e", "--max-diff", "inf"),  # min=0 alone lets inf through
])
def test_float_options_refuse_nan_and_infinity(args):
    option, value = args[-2], args[-1]
    result = invoke(*args)
    assert_one_error_line(result, option, f"expected a finite number, got {float(value)}")
