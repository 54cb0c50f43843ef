"""`prism-eval run` and `prism-eval predict` end to end, on a tiny checkpoint trained for one step."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from prism.pipeline import plotting
from prism.core.errors import InputError, plural
from prism.pipeline.maps import classical
from prism.pipeline.store import Store
from prism.train import trajectory_io
from prism.train.checkpoint import load_checkpoint, save_checkpoint
from prism.cli.eval import app
from prism.train.evaluate import RUN_SCHEMA, FrameBatch
from prism.train.loop import Trainer
from prism.train.predict import VideoWriter
from prism.train.predictor import CheckpointPredictor
from prism.train.presets import preset_config
from prism.train.tables import COLUMN_NAMES
from tests.train.eval_fixtures import FPS, SIZE, make_manifest, make_synthetic_store
from tests.cli_errors import assert_only_error_line as assert_one_error_line

runner = CliRunner()
N_FRAMES = 6
BAR = plotting.BAR_WIDTH  # the colour bar beside each coloured depth frame


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])




@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A 2-clip synthetic C3VD store, a test manifest, and a dlpe checkpoint after one step."""
    root = tmp_path_factory.mktemp("run")
    store = make_synthetic_store(root / "s.zarr", n_clips=2, n_frames=N_FRAMES)
    train = make_manifest(store, root / "train.json", kind="triplets", clip_ids=store.clip_ids()[:1])
    make_manifest(store, root / "test.json", kind="sequence")
    config = preset_config("dlpe")
    config = replace(config, data=replace(config.data, workers=0),
                     optim=replace(config.optim, batch_size=2, epochs=1, max_steps=1),
                     run=replace(config.run, out=str(root / "train"), device="cpu", log_every=1, seed=1)).validate()
    Trainer(config, train).run()
    # The real checkpoint for `run`; the other tests load a copy of it (stage checkpoints are
    # weights-only, all evaluation reads), which they may rewrite.
    payload = load_checkpoint(root / "train" / "stage2.pt")
    assert "optimizer" not in payload
    save_checkpoint(payload, root / "weights.pt")
    yield {"root": root, "store": store, "manifest": root / "test.json", "trained": root / "train" / "stage2.pt",
           "checkpoint": root / "weights.pt"}
    # last.pt holds Adam's state (~300 MB): do not leave it in pytest's kept temp folders.
    shutil.rmtree(root / "train", ignore_errors=True)
    (root / "weights.pt").unlink(missing_ok=True)


@pytest.fixture(scope="module")
def evaluated(setup):
    out = setup["root"] / "eval"
    result = invoke("run", "--checkpoint", setup["trained"], "--manifest", setup["manifest"], "--out", out,
                    "--device", "cpu", "--strips", 3, "--batch-size", 4)
    assert result.exit_code == 0, result.output
    return out, result


def test_run_writes_metrics_json_per_clip_and_overall_with_options(setup, evaluated):
    out, _ = evaluated
    doc = json.loads((out / "metrics.json").read_text())
    clips = setup["store"].clip_ids()
    assert doc["schema"] == RUN_SCHEMA and doc["protocol"] == "prism"
    assert doc["options"]["depth"] == {"scaling": "median", "min_depth": 0.001, "max_depth": 100.0}
    assert doc["options"]["pose"]["align"] == "sim3" and doc["options"]["batch_size"] == 4
    assert doc["predictor"]["checkpoint"] == str(setup["trained"])
    assert doc["predictor"]["depth_maps"] == ["lum"] and doc["predictor"]["pose_maps"] == ["edge"]
    assert list(doc["per_clip"]) == clips
    assert doc["overall"]["n_frames"] == 2 * N_FRAMES and doc["overall"]["depth"]["n_frames"] == 2 * N_FRAMES
    for table in [doc["overall"]["table"], *(c["table"] for c in doc["per_clip"].values())]:
        assert list(table) == list(COLUMN_NAMES)
        assert all(isinstance(v, float) and v >= 0 for v in table.values())
    maps = doc["inputs"]["maps"]
    assert maps["verified"] and not maps["allow_other_maps"] and maps["problems"] == []
    assert {name: [g["extractor"] for g in groups] for name, groups in maps["used"].items()} == {
        "lum": [classical.LUM_EXTRACTOR], "edge": [classical.EDGE_EXTRACTOR]}
    assert maps["used"]["edge"][0]["clips"] == clips and maps["trained_on"]["edge"]["n_clips"] == 1
    frames = doc["per_clip"][clips[0]]["depth_frames"]
    assert [f["frame"] for f in frames] == list(range(N_FRAMES)) and all(f["n_valid"] > 0 for f in frames)
    ate = [doc["per_clip"][c]["pose"]["ate"]["rmse"] for c in clips]
    assert doc["overall"]["table"]["ATE"] == pytest.approx(np.mean(ate))


def test_run_writes_the_paper_shaped_markdown_table(setup, evaluated):
    out, result = evaluated
    markdown = (out / "metrics.md").read_text()
    header = next(line for line in markdown.splitlines() if line.startswith("| clip"))
    assert header.split("|")[3:10] == [" RMSE ", " LogRMSE ", " MAE ", " MedAE ", " AbsRel ", " SqRel ", " ATE "]
    assert "RTE" in header and "ROT" in header
    rows = [line for line in markdown.splitlines() if line.startswith("| ") and not line.startswith("| clip")]
    assert len(rows) == 1 + 2 + 1  # alignment row, two clips, overall
    assert "| **overall** |" in markdown
    assert header in result.stdout


def test_run_writes_tum_trajectories_timed_by_frame_index_over_fps(setup, evaluated):
    out, _ = evaluated
    for clip_id in setup["store"].clip_ids():
        est = trajectory_io.read_tum(out / "trajectories" / f"{clip_id}_est.tum")
        gt = trajectory_io.read_tum(out / "trajectories" / f"{clip_id}_gt.tum")
        np.testing.assert_allclose(est.timestamps, np.arange(N_FRAMES) / FPS)
        np.testing.assert_allclose(gt.poses, setup["store"].clip(clip_id).read("pose"), atol=1e-6)
        np.testing.assert_allclose(est.poses[0], gt.poses[0], atol=1e-6)  # chained from the gt first pose


def test_run_writes_coloured_depth_for_every_frame_strips_and_trajectory_pictures(setup, evaluated):
    out, _ = evaluated
    for clip_id in setup["store"].clip_ids():
        folder = out / "depth" / clip_id
        frames = sorted(p.name for p in folder.glob("[0-9]*.png"))
        assert frames == [f"{i:04d}.png" for i in range(N_FRAMES)]
        image = cv2.imread(str(folder / "0000.png"), cv2.IMREAD_UNCHANGED)
        assert image.shape == (SIZE, SIZE + BAR, 3) and image.dtype == np.uint8  # the frame, then its colour bar
        strips = sorted(p.name for p in folder.glob("strip_*.png"))
        assert strips == ["strip_0000.png", "strip_0002.png", "strip_0005.png"]  # 3 spread over 6 frames
        strip = cv2.imread(str(folder / strips[0]))
        assert strip.shape[1] > 3 * plotting.MIN_ROW_PX and strip.shape[0] > plotting.MIN_ROW_PX
        picture = cv2.imread(str(out / f"trajectory_{clip_id}.png"))
        assert picture.shape == (540, 720, 3)


def test_run_json_prints_the_metrics_document(setup, tmp_path: Path):
    result = invoke("run", "--checkpoint", setup["checkpoint"], "--manifest", setup["manifest"],
                    "--out", tmp_path / "e", "--device", "cpu", "--protocol", "sfmlearner", "--strips", 0, "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["protocol"] == "sfmlearner" and doc["overall"]["table"]["RTE"] is None
    assert doc == json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert not list((tmp_path / "e" / "depth").rglob("strip_*.png"))


def test_checkpoint_predictor_depth_lies_in_the_configs_range(setup):
    predictor = CheckpointPredictor.from_checkpoint(setup["checkpoint"], "cpu")
    clip = setup["store"].clip(setup["store"].clip_ids()[0])
    batch = FrameBatch(clip.clip_id, np.arange(2), clip.read("rgb", slice(0, 2)),
                       {"lum": clip.read("lum", slice(0, 2)), "edge": clip.read("edge", slice(0, 2))},
                       clip.read("valid"), clip.K)
    depth = predictor.predict_depth(batch)
    assert depth.shape == (2, SIZE, SIZE) and np.all((depth >= 0.1 - 1e-4) & (depth <= 100.0 + 1e-3))
    T = predictor.predict_relative_pose(batch.take(slice(0, 1)), batch.take(slice(1, 2)))
    assert T.shape == (1, 4, 4) and np.allclose(T[0, 3], [0, 0, 0, 1])
    np.testing.assert_allclose(T[0, :3, :3] @ T[0, :3, :3].T, np.eye(3), atol=1e-5)


# --- predict --------------------------------------------------------------------------------------


def check_predict_folder(out: Path, n: int, side: int) -> dict:
    info = json.loads((out / "predict.json").read_text())
    assert info["n_frames"] == n
    names = [f"{i:04d}.png" for i in range(n)]
    assert sorted(p.name for p in (out / "depth").iterdir()) == names
    assert sorted(p.name for p in (out / "depth_color").iterdir()) == names
    depth = cv2.imread(str(out / "depth" / names[0]), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (side, side)
    colour = cv2.imread(str(out / "depth_color" / names[0]))
    assert colour.shape == (side, side + BAR, 3)  # the frame, then its colour bar
    trajectory = trajectory_io.read_tum(out / "trajectory.tum")
    assert len(trajectory) == n
    np.testing.assert_allclose(trajectory.poses[0], np.eye(4), atol=1e-9)
    relative = trajectory_io.read_tum(out / "poses_relative.tum")
    assert len(relative) == n - 1
    # Chaining the relative poses gives the trajectory.
    np.testing.assert_allclose(trajectory.poses[1], relative.poses[0], atol=1e-6)
    with av.open(str(out / "video.mp4")) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == n and frames[0].shape == (side, 2 * side + BAR, 3)
    return info


def test_predict_on_a_store_clip_writes_depth_pngs_poses_and_video(setup, tmp_path: Path):
    clip_id = setup["store"].clip_ids()[1]
    out = tmp_path / "p"
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--store", setup["store"].path, "--clip", clip_id,
                    "--out", out, "--device", "cpu")
    assert result.exit_code == 0, result.output
    info = check_predict_folder(out, N_FRAMES, SIZE)
    assert info["depth_png"]["max_depth"] == 100.0 and info["fps"] == FPS
    # The PNG holds the model's depth at 100 / 65535 units per step.
    predictor = CheckpointPredictor.from_checkpoint(setup["checkpoint"], "cpu")
    clip = setup["store"].clip(clip_id)
    batch = FrameBatch(clip_id, np.arange(1), clip.read("rgb", slice(0, 1)),
                       {"lum": clip.read("lum", slice(0, 1)), "edge": clip.read("edge", slice(0, 1))},
                       clip.read("valid"), clip.K)
    png = cv2.imread(str(out / "depth" / "0000.png"), cv2.IMREAD_UNCHANGED).astype(np.float64)
    np.testing.assert_allclose(png * 100.0 / 65535, predictor.predict_depth(batch)[0], atol=100.0 / 65535)


def test_predict_on_an_image_folder_ingests_like_a_video(setup, tmp_path: Path):
    images = tmp_path / "images"
    images.mkdir()
    clip = setup["store"].clip(setup["store"].clip_ids()[0])
    for i, frame in enumerate(clip.read("rgb", slice(0, 5))):
        wide = cv2.copyMakeBorder(frame, 0, 0, 8, 8, cv2.BORDER_CONSTANT)  # 80x64: centre-square crop
        cv2.imwrite(str(images / f"frame_{i + 1}.png"), cv2.cvtColor(wide, cv2.COLOR_RGB2BGR))
    out = tmp_path / "p"
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--images", images, "--out", out,
                    "--size", SIZE, "--fps", 10, "--device", "cpu")
    assert result.exit_code == 0, result.output
    info = check_predict_folder(out, 5, SIZE)
    assert info["fps"] == 10.0 and info["source"]["images"] == str(images)
    np.testing.assert_allclose(trajectory_io.read_tum(out / "trajectory.tum").timestamps, np.arange(5) / 10.0)
    assert not any(p.name.startswith(".prism-predict-") for p in out.iterdir())  # the staging store is gone


def test_predict_on_a_video_decodes_crops_and_resizes(setup, tmp_path: Path):
    clip = setup["store"].clip(setup["store"].clip_ids()[0])
    video = tmp_path / "clip.mp4"
    writer = VideoWriter(video, 25.0)
    for frame in clip.read("rgb", slice(0, 4)):
        writer.write(cv2.resize(frame, (96, 80)))
    writer.close()
    out = tmp_path / "p"
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--video", video, "--out", out,
                    "--size", SIZE, "--device", "cpu", "--keep-store")
    assert result.exit_code == 0, result.output
    info = check_predict_folder(out, 4, SIZE)
    assert info["fps"] == pytest.approx(25.0) and info["source"]["video"] == str(video)
    kept = Store(out / "store.zarr")
    (clip_id,) = kept.clip_ids()
    assert kept.clip(clip_id).attrs["crop"] == [8, 0, 80, 80] and kept.clip(clip_id).has("edge")


def test_depth_scores_what_predict_wrote_without_extra_flags(setup, tmp_path: Path):
    """predict -> depth in one step: the PNGs' scale from predict.json, another resolution resized."""
    clip_id = setup["store"].clip_ids()[1]
    clip = setup["store"].clip(clip_id)
    gt, big = tmp_path / "gt", tmp_path / "gt_big"
    gt.mkdir(), big.mkdir()
    for i, d in enumerate(clip.read("depth")):
        np.save(gt / f"{i:04d}.npy", d)
        np.save(big / f"{i:04d}.npy", np.kron(d, np.ones((2, 2), d.dtype)))  # the same view at twice the size
    results = {}
    for fmt in ("png16", "npy"):
        out = tmp_path / fmt
        made = invoke("predict", "--checkpoint", setup["checkpoint"], "--store", setup["store"].path, "--clip",
                      clip_id, "--out", out, "--device", "cpu", "--no-video", "--depth-format", fmt)
        assert made.exit_code == 0, made.output
        info = json.loads((out / "predict.json").read_text())
        assert info["depth_format"] == fmt and info["files"]["depth"] == f"depth/NNNN.{'png' if fmt == 'png16' else 'npy'}"
        assert info["frames"] == {"size": [SIZE, SIZE], "source_size": None, "crop": None, "undistorted": False}
        assert sorted(p.name for p in (out / "depth").iterdir())[0] == f"0000.{'png' if fmt == 'png16' else 'npy'}"
        result = invoke("depth", "--gt", gt, "--format", "npy", "--pred", out, "--json")
        assert result.exit_code == 0, result.output
        assert f"note: {out / 'predict.json'}: " in result.stderr and "resized" not in result.stderr
        results[fmt] = json.loads(result.stdout)
        assert results[fmt]["files"]["n_pairs"] == N_FRAMES and results[fmt]["files"]["resized"] is None
    assert results["png16"]["files"]["png_scale"] == pytest.approx(100.0 / 65535)
    npy = np.load(tmp_path / "npy" / "depth" / "0000.npy")
    assert npy.dtype == np.float32 and npy.shape == (SIZE, SIZE)
    png = cv2.imread(str(tmp_path / "png16" / "depth" / "0000.png"), cv2.IMREAD_UNCHANGED) * 100.0 / 65535
    np.testing.assert_allclose(png, npy, atol=100.0 / 65535)  # the same depth, quantised or not
    assert results["png16"]["overall"]["abs_rel"] == pytest.approx(results["npy"]["overall"]["abs_rel"], abs=1e-3)
    resized = invoke("depth", "--gt", big, "--format", "npy", "--pred", tmp_path / "npy", "--json")
    assert resized.exit_code == 0, resized.output
    assert (f"note: {plural(N_FRAMES, 'prediction')} of ({SIZE}, {SIZE}) resized to the ground truth's "
            f"({2 * SIZE}, {2 * SIZE}) (bilinear") in resized.stderr
    assert json.loads(resized.stdout)["files"]["resized"]["to"] == [2 * SIZE, 2 * SIZE]


def test_depth_scores_predict_on_wide_images_against_the_full_ground_truth(setup, tmp_path: Path):
    """Images 80x64 (the store's frames with 8 px borders): predict crops the centre square, and
    depth cuts the 64x80 ground truth to that crop, as predict.json records it."""
    clip = setup["store"].clip(setup["store"].clip_ids()[0])
    images, gt = tmp_path / "images", tmp_path / "gt"
    images.mkdir(), gt.mkdir()
    for i, (frame, d) in enumerate(zip(clip.read("rgb", slice(0, 3)), clip.read("depth", slice(0, 3)))):
        wide = cv2.copyMakeBorder(frame, 0, 0, 8, 8, cv2.BORDER_CONSTANT)
        cv2.imwrite(str(images / f"frame_{i}.png"), cv2.cvtColor(wide, cv2.COLOR_RGB2BGR))
        np.save(gt / f"{i:04d}.npy", cv2.copyMakeBorder(d, 0, 0, 8, 8, cv2.BORDER_CONSTANT))  # 0 = unknown
    out = tmp_path / "p"
    made = invoke("predict", "--checkpoint", setup["checkpoint"], "--images", images, "--out", out, "--size", SIZE,
                  "--device", "cpu", "--no-video")
    assert made.exit_code == 0, made.output
    frames = json.loads((out / "predict.json").read_text())["frames"]
    assert frames["crop"] == [8, 0, 64, 64] and frames["source_size"] == [64, 80] and not frames["undistorted"]
    result = invoke("depth", "--gt", gt, "--format", "npy", "--pred", out, "--json")
    assert result.exit_code == 0, result.output
    assert "note: ground truth cut to [8, 0, 64, 64] (x, y, w, h)" in result.stderr
    data = json.loads(result.stdout)
    assert data["files"]["gt_crop"] == [8, 0, 64, 64] and data["files"]["resized"] is None


# --- bad input ------------------------------------------------------------------------------------


def test_an_edgenet_checkpoint_is_one_error_line(setup, tmp_path: Path):
    edge = tmp_path / "edge.pt"
    save_checkpoint({"config": preset_config("edgenet").to_dict(), "task": "edgenet", "stage": "1",
                     "models": {"edgenet": {}}}, edge)
    result = invoke("run", "--checkpoint", edge, "--manifest", setup["manifest"], "--out", tmp_path / "e")
    assert_one_error_line(result, str(edge), "'edgenet' checkpoint", "depth_pose")


def test_a_store_without_the_checkpoints_maps_is_one_error_line(setup, tmp_path: Path):
    store = make_synthetic_store(tmp_path / "bare.zarr", n_clips=1, n_frames=3, maps=())
    manifest = make_manifest(store, tmp_path / "bare.json", modalities=("rgb",))
    out = tmp_path / "e"
    result = invoke("run", "--checkpoint", setup["checkpoint"], "--manifest", manifest.path, "--out", out,
                    "--device", "cpu")
    assert_one_error_line(result, "bare.zarr/clips/c3vd-synth0", "'lum' (model.depth_maps)", "'edge' (model.pose_maps)",
                          "prism-data maps")
    assert not out.exists()  # nothing written before the inputs were checked


def test_an_empty_image_folder_is_one_error_line(setup, tmp_path: Path):
    (tmp_path / "none").mkdir()
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--images", tmp_path / "none",
                    "--out", tmp_path / "p", "--device", "cpu")
    assert_one_error_line(result, "none", "holds no image file")


def test_predict_needs_exactly_one_source(setup, tmp_path: Path):
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--out", tmp_path / "p")
    assert_one_error_line(result, "give exactly one of")
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--store", setup["store"].path,
                    "--out", tmp_path / "p")
    assert_one_error_line(result, "--store needs --clip")
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--store", setup["store"].path,
                    "--clip", "nope", "--out", tmp_path / "p")
    assert_one_error_line(result, "has no complete clip 'nope'", "c3vd-synth0")


def test_asking_for_cuda_without_it_is_one_error_line(setup, tmp_path: Path, monkeypatch):
    monkeypatch.setattr("torch.cuda.is_available", lambda: False)
    result = invoke("run", "--checkpoint", setup["checkpoint"], "--manifest", setup["manifest"],
                    "--out", tmp_path / "e", "--device", "cuda")
    assert_one_error_line(result, "--device", "no CUDA device")


# --- maps of the training kind (issue 16, section 4) ---------------------------------------------


def rewrite_record(setup, path: Path, maps) -> Path:
    """A copy of the test checkpoint whose maps record is `maps` (None: a checkpoint from before
    checkpoints recorded their maps)."""
    payload = load_checkpoint(setup["checkpoint"])
    if maps is None:
        payload.pop("maps", None)
    else:
        payload["maps"] = maps
    save_checkpoint(payload, path)
    return path


@pytest.fixture(scope="module")
def dexined(setup):
    """A DexiNed weights file (random EdgeNet weights: what matters is which file made the maps)
    and a copy of the checkpoint whose record says its edge maps came from it."""
    import torch

    from prism.pipeline.maps.extractors import file_sha256
    from prism.pipeline.maps.learned import DEXINED_EXTRACTOR
    from prism.models.dexined import EdgeNet

    root = setup["root"]
    weights = root / "dexined" / "10_model.pth"
    weights.parent.mkdir()
    torch.manual_seed(0)
    torch.save(EdgeNet().state_dict(), weights)
    record = dict(load_checkpoint(setup["checkpoint"])["maps"])
    trained = {"extractor": DEXINED_EXTRACTOR, "parameters": {"output": "mean"},
               "weights_sha256": file_sha256(weights), "weights": str(weights.resolve()), "n_clips": 1}
    checkpoint = rewrite_record(setup, root / "dexined.pt", {**record, "edge": trained})
    yield {"weights": weights, "checkpoint": checkpoint, "record": {**record, "edge": trained}}
    checkpoint.unlink(missing_ok=True)
    weights.unlink(missing_ok=True)


def test_the_trained_checkpoint_records_the_stores_maps(setup):
    record = load_checkpoint(setup["trained"])["maps"]
    stored = setup["store"].clip(setup["store"].clip_ids()[0]).attrs["arrays"]
    assert set(record) == {"edge", "lum"}  # dlpe: DepthNet takes lum, PoseNet edge
    for name in record:
        for key in ("extractor", "parameters"):
            assert record[name][key] == stored[name][key]
        assert record[name]["n_clips"] == 1


def test_run_refuses_maps_of_another_extractor_than_the_training_maps(setup, dexined, tmp_path: Path):
    out = tmp_path / "e"
    result = invoke("run", "--checkpoint", dexined["checkpoint"], "--manifest", setup["manifest"], "--out", out,
                    "--device", "cpu")
    weights = dexined["weights"].resolve()
    assert_one_error_line(result, "s.zarr/clips/c3vd-synth0", "'edge' maps made by classical-edges/2",
                          f"{dexined['checkpoint']} was trained on dexined/official-architecture (weights 10_model.pth",
                          f"prism-data maps --store {setup['store'].path} --edges dexined:{weights} --overwrite",
                          "or pass --allow-other-maps")
    assert not out.exists()  # refused before anything is written


def test_run_with_allow_other_maps_warns_and_records_it_in_metrics_json(setup, dexined, tmp_path: Path):
    out = tmp_path / "e"
    result = invoke("run", "--checkpoint", dexined["checkpoint"], "--manifest", setup["manifest"], "--out", out,
                    "--device", "cpu", "--strips", 0, "--batch-size", 8, "--allow-other-maps")
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "'edge' maps made by classical-edges/2" in warnings[0]
    assert warnings[0].endswith("(--allow-other-maps)")
    maps = json.loads((out / "metrics.json").read_text())["inputs"]["maps"]
    assert maps["allow_other_maps"] and not maps["verified"] and len(maps["problems"]) == 1
    assert maps["trained_on"]["edge"]["extractor"] == "dexined/official-architecture"
    assert maps["used"]["edge"][0]["extractor"] == classical.EDGE_EXTRACTOR
    assert "maps not of the kind the model was trained on" in (out / "metrics.md").read_text()


def test_a_checkpoint_without_a_maps_record_is_refused_unless_allowed(setup, tmp_path: Path):
    old = rewrite_record(setup, tmp_path / "old.pt", None)
    result = invoke("predict", "--checkpoint", old, "--store", setup["store"].path, "--clip", "c3vd-synth0",
                    "--out", tmp_path / "p", "--device", "cpu", "--no-video")
    assert_one_error_line(result, str(old), "records no map extractors", "'lum', 'edge'", "--allow-other-maps")
    allowed = invoke("predict", "--checkpoint", old, "--store", setup["store"].path, "--clip", "c3vd-synth0",
                     "--out", tmp_path / "p", "--device", "cpu", "--no-video", "--allow-other-maps")
    assert allowed.exit_code == 0, allowed.output
    maps = json.loads((tmp_path / "p" / "predict.json").read_text())["maps"]
    assert maps["trained_on"] is None and not maps["verified"] and maps["allow_other_maps"]


def test_predict_on_a_store_clip_refuses_maps_of_another_kind_and_records_the_flag(setup, dexined, tmp_path: Path):
    args = ("predict", "--checkpoint", dexined["checkpoint"], "--store", setup["store"].path, "--clip", "c3vd-synth1",
            "--out", tmp_path / "p", "--device", "cpu", "--no-video")
    assert_one_error_line(invoke(*args), "clips/c3vd-synth1", "'edge' maps made by classical-edges/2",
                          "trained on dexined/official-architecture", "--allow-other-maps")
    maps = allowed_with_one_warning(args, tmp_path / "p")
    assert maps["used"]["edge"][0]["clips"] == ["c3vd-synth1"]
    # A store clip's maps are its own: an extractor option with --store would be ignored, so it is refused.
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--store", setup["store"].path,
                    "--clip", "c3vd-synth1", "--out", tmp_path / "q", "--edges", "classical")
    assert_one_error_line(result, "--edges", "a stored clip's own maps are used")


def allowed_with_one_warning(args, out: Path) -> dict:
    """A predict refused by its maps: nothing written; with --allow-other-maps it runs, warns once and
    records the flag. Returns predict.json's "maps"."""
    assert not out.exists()
    allowed = invoke(*args, "--allow-other-maps")
    assert allowed.exit_code == 0, allowed.output
    assert sum(line.startswith("warning:") for line in allowed.stderr.splitlines()) == 1
    maps = json.loads((out / "predict.json").read_text())["maps"]
    assert maps["allow_other_maps"] and not maps["verified"] and len(maps["problems"]) == 1
    return maps


def write_images(setup, folder: Path, n: int = 3) -> Path:
    folder.mkdir()
    for i, frame in enumerate(setup["store"].clip("c3vd-synth0").read("rgb", slice(0, n))):
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    return folder


def test_predict_on_new_images_makes_the_maps_with_the_checkpoints_extractor(setup, dexined, tmp_path: Path):
    from prism.pipeline.maps.learned import DEXINED_EXTRACTOR

    images = write_images(setup, tmp_path / "images")
    out = tmp_path / "p"
    result = invoke("predict", "--checkpoint", dexined["checkpoint"], "--images", images, "--out", out,
                    "--size", SIZE, "--device", "cpu", "--no-video", "--keep-store")
    assert result.exit_code == 0, result.output
    assert "warning:" not in result.stderr
    (clip_id,) = Store(out / "store.zarr").clip_ids()
    arrays = Store(out / "store.zarr").clip(clip_id).attrs["arrays"]
    # Not the classical maps predict made before, whatever the checkpoint had learned from.
    assert arrays["edge"]["extractor"] == DEXINED_EXTRACTOR
    assert arrays["edge"]["weights_sha256"] == dexined["record"]["edge"]["weights_sha256"]
    assert arrays["lum"]["extractor"] == classical.LUM_EXTRACTOR
    maps = json.loads((out / "predict.json").read_text())["maps"]
    assert maps["verified"] and not maps["allow_other_maps"] and maps["problems"] == []


def test_predict_refuses_missing_or_changed_extractor_weights_naming_the_option(setup, dexined, tmp_path: Path):
    images = write_images(setup, tmp_path / "images", n=2)
    gone = {**dexined["record"], "edge": {**dexined["record"]["edge"], "weights": str(tmp_path / "gone.pth")}}
    result = invoke("predict", "--checkpoint", rewrite_record(setup, tmp_path / "gone.pt", gone), "--images", images,
                    "--out", tmp_path / "p", "--size", SIZE, "--device", "cpu")
    assert_one_error_line(result, f"{tmp_path / 'gone.pth'}: not found", "'edge' maps made with these weights",
                          "pass --edges dexined:PATH")
    changed = {**dexined["record"], "edge": {**dexined["record"]["edge"], "weights_sha256": "0" * 64}}
    result = invoke("predict", "--checkpoint", rewrite_record(setup, tmp_path / "changed.pt", changed),
                    "--images", images, "--out", tmp_path / "p", "--size", SIZE, "--device", "cpu")
    assert_one_error_line(result, str(dexined["weights"].resolve()), "has sha256", "weights of sha256 000000000000",
                          "pass --edges dexined:PATH")
    assert not (tmp_path / "p").exists()


def test_the_checkpoints_lumnet_folder_is_found_again_by_the_hash_maps_recorded(tmp_path: Path):
    from prism.pipeline.maps.learned import LUMNET_EXTRACTOR, SHADES_FILES, files_sha256, shades_files
    from prism.train.predict import checkpoint_spec

    folder = tmp_path / "shades"
    folder.mkdir()
    for i, name in enumerate(SHADES_FILES):  # only their hash is read here
        (folder / name).write_bytes(bytes([i]) * 64)
    trained = {"extractor": LUMNET_EXTRACTOR, "weights": str(folder), "parameters": {"output": "shading"},
               "weights_sha256": files_sha256(shades_files(folder))[0]}
    assert checkpoint_spec("ckpt.pt", "lum", trained) == f"lumnet:{folder}"
    (folder / SHADES_FILES[0]).write_bytes(b"other weights")
    with pytest.raises(InputError, match=r"has sha256 .* pass --lum lumnet:PATH to those weights"):
        checkpoint_spec("ckpt.pt", "lum", trained)


def test_predict_refuses_another_given_extractor_unless_allowed(setup, dexined, tmp_path: Path):
    images = write_images(setup, tmp_path / "images", n=2)
    args = ("predict", "--checkpoint", dexined["checkpoint"], "--images", images, "--out", tmp_path / "p",
            "--size", SIZE, "--device", "cpu", "--no-video", "--edges", "classical")
    assert_one_error_line(invoke(*args), f"{images} with --edges classical", "'edge' maps made by classical-edges/2",
                          "trained on dexined/official-architecture",
                          "leave --edges out to make them as its training maps were "
                          f"(dexined:{dexined['weights'].resolve()})",
                          "or pass --allow-other-maps")
    maps = allowed_with_one_warning(args, tmp_path / "p")
    assert maps["used"]["edge"][0]["extractor"] == classical.EDGE_EXTRACTOR


# --- other holes (issue 16, section 10) -----------------------------------------------------------


def test_predict_refuses_a_clip_path_outside_the_store(setup, tmp_path: Path):
    other = make_synthetic_store(tmp_path / "other.zarr", n_clips=1, n_frames=2, maps=())
    outside = os.path.relpath(other.path / "clips" / "c3vd-synth0")  # ../../tmp/.../other.zarr/clips/c3vd-synth0
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--store", setup["store"].path,
                    "--clip", outside, "--out", tmp_path / "p", "--device", "cpu")
    assert_one_error_line(result, "--clip", f"'{outside}' is not a clip of {setup['store'].path}")
    assert not (tmp_path / "p").exists()
    # A path to one of the store's own clips names that clip.
    inside = setup["store"].path / "clips" / "c3vd-synth1"
    result = invoke("predict", "--checkpoint", setup["checkpoint"], "--store", setup["store"].path,
                    "--clip", inside, "--out", tmp_path / "q", "--device", "cpu", "--no-video")
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "q" / "predict.json").read_text())["clip"] == "c3vd-synth1"


def test_run_writes_metrics_json_last_and_whole(setup, tmp_path: Path, monkeypatch):
    out = tmp_path / "e"
    args = ("run", "--checkpoint", setup["checkpoint"], "--manifest", setup["manifest"], "--out", out,
            "--device", "cpu", "--strips", 0, "--batch-size", 8)
    out.mkdir()
    (out / "metrics.json").write_text('{"an earlier": "run"}')
    (out / "metrics.md").write_text("an earlier run")
    replaced = []
    real_replace = os.replace

    def interrupted(src, dst):  # killed as metrics.json is swapped in
        replaced.append(Path(dst).name)
        if Path(dst).name == "metrics.json":
            raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", interrupted)
    result = invoke(*args)
    assert result.exit_code != 0
    assert replaced == ["metrics.md", "metrics.json"]  # the table first, the result document last
    # The earlier run's metrics.json is gone, this run's never appeared, and no partial file is left.
    assert not (out / "metrics.json").exists()
    assert not [p.name for p in out.iterdir() if p.name.startswith("metrics.json")]
    monkeypatch.setattr(os, "replace", real_replace)
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    assert json.loads((out / "metrics.json").read_text())["schema"] == RUN_SCHEMA


def test_a_pickled_checkpoint_is_refused_without_torchs_warning(setup, tmp_path: Path, recwarn):
    import pickle

    import torch

    path = tmp_path / "pickled.pt"
    path.write_bytes(pickle.dumps({"models": {"depth": torch.zeros(2)}}))
    result = invoke("run", "--checkpoint", path, "--manifest", setup["manifest"], "--out", tmp_path / "e")
    assert_one_error_line(result, str(path), "refused: not a plain weights file")
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)], [str(w.message) for w in recwarn]


def test_compare_reads_what_a_real_run_trained_from_its_checkpoints_config_yaml(setup, evaluated):
    """The predictor entry `run` writes and the config.yaml the trainer writes are what compare reads."""
    from prism.train import compare as cmp

    out, _ = evaluated
    table = cmp.compare_runs([out])
    setup_ = table.runs[0].setup
    assert setup_.config_file == setup["trained"].parent / "config.yaml" and setup_.seed == 1
    assert (setup_.depth_maps, setup_.pose_maps, setup_.stage3, setup_.configuration) == (("lum",), ("edge",), False,
                                                                                          "dlpe")
    assert not table.notes
