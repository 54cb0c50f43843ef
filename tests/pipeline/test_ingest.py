"""`prism-data ingest` end to end on synthetic datasets in every real layout: exact counts,
provenance, undistortion correctness, resumption, failure isolation and shards."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
from prism.core.cameras import load_endomapper_xml, save_camera_yaml
from prism.datasets.hyperkvasir import paper_target_pinhole
from prism.cli.app import app
from prism.pipeline.provenance import content_hash
from prism.pipeline.store import Store
from prism.core.version import __version__
from tests.cli_errors import assert_one_error_line
from tests.pipeline.ingest_fixtures import render_tube, store_contents, tube_pose, write_layout

runner = CliRunner()
SIZE = 48


def ingest(*args):
    return runner.invoke(app, ["ingest", *map(str, args)])


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    """Small synthetic datasets in the four real layouts (written once for the module)."""
    root = tmp_path_factory.mktemp("raw")
    write_layout("hyperkvasir", root / "hk", clips=4, frames=8, size=(96, 80))
    write_layout("c3vd", root / "c3vd", clips=2, frames=4, size=(135, 108))
    write_layout("segcol", root / "segcol", clips=2, frames=3, size=(160, 120))
    write_layout("endomapper", root / "em", clips=2, frames=10, size=(128, 96))
    return root


@pytest.fixture(scope="module")
def hk_store(raw, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("hk_store") / "prism.zarr"
    result = ingest("hyperkvasir", "--root", raw / "hk", "--out", out, "--size", SIZE, "--workers", 1)
    assert result.exit_code == 0, result.stderr
    return out


def _hk_videos(raw: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted((raw / "hk").rglob("*.avi"))}


def test_hyperkvasir_stores_every_decoded_frame_with_its_provenance(raw, hk_store):
    from prism.core.decode import decode_frames

    store = Store(hk_store)
    videos = _hk_videos(raw)
    assert store.clip_ids() == sorted(f"hyperkvasir-{uuid}" for uuid in videos)
    for uuid, video in videos.items():
        clip = store.clip(f"hyperkvasir-{uuid}")
        decoded = [f.index for f in decode_frames(video)]
        assert clip.n_frames == len(decoded) == 8
        np.testing.assert_array_equal(clip.read("frame_index"), decoded)
        assert clip.read("rgb").shape == (8, SIZE, SIZE, 3)
        assert clip.read("valid").shape == (SIZE, SIZE) and clip.read("valid").mean() > 0.5
        np.testing.assert_allclose(clip.K, paper_target_pinhole(SIZE).K)
        a = clip.attrs
        assert a["dataset"] == "hyperkvasir" and a["source"] == str(video.resolve())
        assert a["source_hash"] == content_hash([video])
        assert a["fps"] == 25.0 and a["crop"] == [8, 0, 80, 80] and a["size"] == [SIZE, SIZE]
        assert a["camera"]["model"] == "pinhole" and a["camera"]["k1"] == pytest.approx(-0.42234)
        assert a["options"]["size"] == SIZE and a["version"] == __version__ and a["frozen"] == []
        assert a["bbps"]["category"] in ("0-1", "2-3") and a["source_frames_decoded"] == 8


def test_max_frames_stores_the_first_frames_only(raw, tmp_path):
    out = tmp_path / "s.zarr"
    assert ingest("hyperkvasir", "--root", raw / "hk", "--out", out, "--size", 32, "--max-frames", 5,
                  "--workers", 1).exit_code == 0
    for clip in Store(out).clips():
        assert clip.n_frames == 5 and clip.read("frame_index").tolist() == [0, 1, 2, 3, 4]


def test_in_process_ingest_runs_opencv_on_one_thread_and_restores_its_setting(raw, tmp_path, monkeypatch):
    import cv2

    import prism.pipeline.ingest as ingest_module
    from prism.datasets.registry import enumerate_dataset

    seen = []
    real = ingest_module._ClipJob.stream
    monkeypatch.setattr(ingest_module._ClipJob, "stream",
                        lambda *a, **k: (seen.append(cv2.getNumThreads()), real(*a, **k))[1])
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        sources, _ = enumerate_dataset("hyperkvasir", raw / "hk")
        summary = ingest_module.run_ingest(sources[:2], tmp_path / "s.zarr", ingest_module.IngestOptions(size=SIZE))
        assert summary.ok and seen == [1, 1]
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)


def test_exact_score_filter_keeps_known_scores_and_says_how_many_it_dropped(raw, tmp_path):
    out = tmp_path / "s.zarr"
    result = ingest("hyperkvasir", "--root", raw / "hk", "--out", out, "--size", 32, "--bbps", "2", "--workers", 1)
    assert result.exit_code == 0, result.stderr
    # Clips 0-3 are: BBPS 2-3 score 2, 0-1, cecum (2-3 in Finding 2, no score), 2-3 from the folder.
    assert ("note: --bbps 2: kept 1 of 4 videos, left out 1 of other BBPS scores, dropped 2 whose exact BBPS score "
            "is not known") in result.stderr.splitlines()
    assert result.stdout.startswith(f"ingest hyperkvasir: 1 clip from {raw / 'hk'} into {out}\n")
    assert "ingest hyperkvasir: 1 clip: 1 ingested (8 frames), 0 skipped (complete) in " in result.stdout
    (clip,) = Store(out).clips()
    assert clip.attrs["bbps"] == {"category": "2-3", "score": 2, "source": "labels"}


def test_rerun_skips_complete_clips_and_a_changed_option_needs_overwrite(raw, tmp_path):
    root = tmp_path / "hk"
    shutil.copytree(raw / "hk", root)
    out = tmp_path / "s.zarr"
    args = ("hyperkvasir", "--root", root, "--out", out, "--size", 32, "--workers", 1)
    assert ingest(*args).exit_code == 0
    before = store_contents(out)
    again = ingest(*args)
    assert again.exit_code == 0 and "0 ingested (0 frames), 4 skipped" in again.stdout
    assert store_contents(out) == before
    changed = ingest(*args[:-4], "--size", 40, "--workers", 1)
    assert changed.exit_code == 1 and "4 stale" in changed.stdout
    assert "size: 32 -> 40" in changed.stderr and "--overwrite" in changed.stderr
    error = [line for line in changed.stderr.splitlines() if line.startswith("error:")]
    assert len(error) == 1 and error[0].count("--overwrite") == 1, error
    assert "ingest:" not in changed.stderr  # nothing to ingest: no progress bar
    assert store_contents(out) == before  # nothing rewritten without --overwrite
    video = next(iter(_hk_videos(tmp_path).values()))
    os.utime(video, None)  # touched, not changed: the hash says it is the same
    assert "4 skipped" in ingest(*args).stdout
    video.write_bytes(video.read_bytes() + b"\0")  # changed
    stale = ingest(*args)
    assert stale.exit_code == 1 and "the source changed" in stale.stderr
    redo = ingest(*args, "--overwrite")
    assert redo.exit_code == 0 and "4 ingested" in redo.stdout


def test_truncated_video_fails_alone_and_a_rerun_retries_only_it(raw, tmp_path):
    root = tmp_path / "hk"
    shutil.copytree(raw / "hk", root)
    videos = _hk_videos(tmp_path)
    bad_id, bad = sorted(videos.items())[1]
    original = bad.read_bytes()
    bad.write_bytes(original[: len(original) // 2])
    out = tmp_path / "s.zarr"
    args = ("hyperkvasir", "--root", root, "--out", out, "--size", 32, "--workers", 1)
    result = ingest(*args)
    assert result.exit_code == 1
    # The reason once, in the one error line; no rerun advice: the same file would fail again.
    reason = f"{bad}: truncated: the header says 8 frames, only 2 could be decoded"
    assert result.stderr.splitlines()[-1] == f"error: clip hyperkvasir-{bad_id} failed: {reason}"
    assert result.output.count(reason) == 1
    store = Store(out)
    assert store.all_clip_ids() == sorted(f"hyperkvasir-{u}" for u in videos if u != bad_id)
    assert all(c.n_frames == 8 for c in store.clips())
    bad.write_bytes(original)
    retry = ingest(*args)
    assert retry.exit_code == 0 and "1 ingested (8 frames), 3 skipped" in retry.stdout


def test_a_clip_with_damaged_metadata_is_named_by_readers_and_rewritten_by_a_rerun(raw, hk_store, tmp_path):
    out = tmp_path / "s.zarr"
    shutil.copytree(hk_store, out)
    before = store_contents(out)
    damaged = sorted((out / "clips").iterdir())[2]
    (damaged / "zarr.json").write_text("{oops")
    listed = runner.invoke(app, ["inspect", str(out)])
    # The listing goes on: the damaged clip is a row of its own and the one error line names it.
    assert listed.exit_code == 1 and "3 of 4 clips complete" in listed.stdout
    assert f"{damaged.name}  " in listed.stdout and "damaged" in listed.stdout
    error = assert_one_error_line(listed, (str(damaged / "zarr.json"), "not a readable Zarr group"))
    assert "rerun the ingest" in error
    as_json = runner.invoke(app, ["inspect", str(out), "--json"])
    assert as_json.exit_code == 1
    rows = {r["clip"]: r for r in json.loads(as_json.stdout)["clips"]}
    assert rows[damaged.name]["status"] == "damaged" and "zarr.json" in rows[damaged.name]["problem"]
    assert sum(r["status"] == "complete" for r in rows.values()) == 3
    rerun = ingest("hyperkvasir", "--root", raw / "hk", "--out", out, "--size", SIZE, "--workers", 1)
    assert rerun.exit_code == 0 and "1 ingested (8 frames), 3 skipped" in rerun.stdout, rerun.output
    assert store_contents(out) == before


def test_label_file_with_a_missing_column_is_one_clear_error_and_the_store_is_untouched(raw, hk_store, tmp_path):
    root = tmp_path / "hk"
    shutil.copytree(raw / "hk", root)
    labels = root / "labeled-videos" / "video-labels.csv"
    lines = labels.read_text().splitlines()
    labels.write_text("\n".join(",".join(line.split(",")[:5]) for line in lines))  # drop Finding 2 onwards
    before = Store(hk_store).fingerprint()
    result = ingest("hyperkvasir", "--root", root, "--out", hk_store, "--size", SIZE, "--workers", 1)
    assert result.exit_code == 2
    assert result.stderr.strip() == (f"error: {labels}: missing column(s) ['Finding 2']; expected a header with "
                                     "['Video file', 'Finding 1', 'Detailed description of finding', 'Finding 2']")
    assert Store(hk_store).fingerprint() == before


def test_c3vd_stores_depth_pose_occlusion_and_the_papers_split(raw, tmp_path):
    out = tmp_path / "s.zarr"
    assert ingest("c3vd", "--root", raw / "c3vd", "--out", out, "--size", 32, "--workers", 1).exit_code == 0
    store = Store(out)
    assert store.clip_ids() == ["c3vd-cecum_t1_a", "c3vd-cecum_t4_b"]
    for clip_id, split, index in (("c3vd-cecum_t1_a", "train", 0), ("c3vd-cecum_t4_b", "test", 1)):
        clip = store.clip(clip_id)
        assert clip.attrs["split"] == split and clip.attrs["camera"]["model"] == "omnidirectional"
        assert clip.attrs["fps"] == pytest.approx(29.97, abs=1e-3)
        assert set(clip.array_names()) == {"rgb", "depth", "pose", "occlusion", "valid", "frame_index"}
        np.testing.assert_allclose(clip.read("pose"), np.stack([tube_pose(i, index) for i in range(4)]), atol=1e-12)
        depth = clip.read("depth")
        assert depth.dtype == np.float32 and depth.shape == (4, 32, 32) and 0 < depth.max() < 100


def test_undistorted_c3vd_equals_the_scene_rendered_through_the_target_pinhole(tmp_path):
    size = 96
    write_layout("c3vd", tmp_path / "raw", clips=1, frames=3, size=(405, 324))
    out = tmp_path / "s.zarr"
    assert ingest("c3vd", "--root", tmp_path / "raw", "--out", out, "--size", size, "--workers", 1).exit_code == 0
    clip = Store(out).clip("c3vd-cecum_t1_a")
    target = paper_target_pinhole(size)
    valid = clip.read("valid").astype(bool)
    assert valid.mean() > 0.6
    for i in range(clip.n_frames):
        truth = render_tube(target, tube_pose(i, 0), field="none")
        rgb = clip.read("rgb", i).astype(np.float64)
        inside = valid & (truth.depth > 0)
        psnr = 10 * np.log10(255.0 ** 2 / np.mean((rgb - truth.rgb)[inside] ** 2))
        assert psnr >= 30.0, (i, psnr)
        depth = clip.read("depth", i)
        known = inside & (depth > 0)
        assert known.sum() >= 0.98 * inside.sum()
        err = np.abs(depth - truth.depth)[known]
        assert np.mean(err < 1.0) >= 0.99, (i, np.mean(err < 1.0))
        # At depth edges every stored value is one of the two surfaces, never a blend.
        t = truth.depth
        pad = np.pad(t, 1, mode="edge")
        neighbours = np.stack([pad[1 + dy:1 + dy + size, 1 + dx:1 + dx + size]
                               for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        edges = known & (neighbours.max(0) - neighbours.min(0) > 5.0)
        assert edges.sum() > 20
        nearest_side = np.abs(neighbours - depth[None]).min(0)
        assert np.mean(nearest_side[edges] < 1.0) >= 0.98


def test_c3vd_missing_depth_file_and_bad_pose_line_fail_their_clips_only(raw, tmp_path):
    root = tmp_path / "c3vd"
    shutil.copytree(raw / "c3vd", root)
    (root / "cecum_t1_a" / "0002_depth.tiff").unlink()
    out = tmp_path / "s.zarr"
    result = ingest("c3vd", "--root", root, "--out", out, "--size", 32, "--workers", 1)
    assert result.exit_code == 1
    assert (f"error: clip c3vd-cecum_t1_a failed: {root / 'cecum_t1_a' / '0002_depth.tiff'}: missing depth file"
            in result.stderr)
    assert Store(out).clip_ids() == ["c3vd-cecum_t4_b"]
    shutil.copy(raw / "c3vd" / "cecum_t1_a" / "0002_depth.tiff", root / "cecum_t1_a")
    pose = root / "cecum_t1_a" / "pose.txt"
    good_pose = pose.read_text()
    lines = good_pose.splitlines()
    lines[2] = lines[2].rsplit(",", 1)[0]
    pose.write_text("\n".join(lines) + "\n")
    again = ingest("c3vd", "--root", root, "--out", out, "--size", 32, "--workers", 1)
    assert again.exit_code == 1
    assert f"error: clip c3vd-cecum_t1_a failed: {pose}: line 3: 15 values, expected 16" in again.stderr
    assert "1 skipped" in again.stdout and Store(out).clip_ids() == ["c3vd-cecum_t4_b"]
    pose.write_text(good_pose)
    fixed = ingest("c3vd", "--root", root, "--out", out, "--size", 32, "--workers", 1)
    assert fixed.exit_code == 0 and "1 ingested (4 frames), 1 skipped" in fixed.stdout


def test_segcol_keeps_fold_edges_and_its_split_without_undistortion(raw, tmp_path):
    out = tmp_path / "s.zarr"
    result = ingest("segcol", "--root", raw / "segcol", "--out", out, "--size", 32, "--workers", 1)
    assert result.exit_code == 0 and "not undistorted" in result.stderr
    store = Store(out)
    splits = sorted(store.clip(c).attrs["split"] for c in store.clip_ids())
    assert splits == ["train", "valid"]
    for clip in store.clips():
        edges = clip.read("edge_label")
        assert edges.shape == (3, 32, 32) and set(np.unique(edges)) == {0, 1}
        assert clip.attrs["camera"] is None and clip.attrs["K_nominal"] is True and clip.attrs["fps"] is None


def test_endomapper_uses_each_sequences_endoscope_and_subsamples_to_the_target_fps(raw, tmp_path):
    out = tmp_path / "s.zarr"
    result = ingest("endomapper", "--root", raw / "em", "--out", out, "--size", 32, "--target-fps", 25,
                    "--workers", 1)
    assert result.exit_code == 0, result.stderr
    store = Store(out)
    for seq, scope in (("Seq_001", "03"), ("Seq_002", "01")):
        clip = store.clip(f"endomapper-{seq}")
        xml = raw / "em" / "Calibrations" / f"Endoscope_{scope}" / f"Endoscope_{scope}_geometrical.xml"
        assert clip.attrs["camera"] == load_endomapper_xml(xml).to_dict()
        assert clip.attrs["source_fps"] == 50.0 and clip.attrs["fps"] == 25.0
        assert clip.read("frame_index").tolist() == [0, 2, 4, 6, 8]


def test_videos_needs_a_camera_and_an_unknown_model_is_a_clear_error(raw, tmp_path):
    folder = tmp_path / "videos"
    folder.mkdir()
    shutil.copy(raw / "em" / "Sequences" / "Seq_001" / "Seq_001.mov", folder / "a.mov")
    out = tmp_path / "s.zarr"
    missing = ingest("videos", "--root", folder, "--out", out, "--workers", 1)
    assert missing.exit_code == 2 and "--camera" in missing.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: fisheye62\nwidth: 128\nheight: 96\nfx: 60\n")
    unknown = ingest("videos", "--root", folder, "--out", out, "--camera", bad, "--workers", 1)
    assert unknown.exit_code == 2 and "unknown camera model 'fisheye62'" in unknown.stderr
    assert not out.exists()
    camera = load_endomapper_xml(raw / "em" / "Calibrations" / "Endoscope_03" / "Endoscope_03_geometrical.xml")
    yaml_path = save_camera_yaml(camera.scaled(2.0, 2.0), tmp_path / "cam.yaml")  # a calibration at 2x the size
    good = ingest("videos", "--root", folder, "--out", out, "--camera", yaml_path, "--size", 32, "--workers", 1)
    assert good.exit_code == 0, good.stderr
    clip = Store(out).clip("videos-a")
    assert clip.n_frames == 10 and clip.attrs["camera"] == camera.to_dict()
    assert clip.attrs["options"]["camera"] == camera.scaled(2.0, 2.0).to_dict()


def test_frozen_frames_are_recorded_by_stored_index(tmp_path):
    import cv2

    from prism.datasets.synthetic.writers.video import VideoWriter

    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur(rng.integers(0, 255, (80, 200, 3), dtype=np.uint8), (0, 0), 2)
    order = [0, 1, 2, 2, 2, 3, 4, 4, 5]  # frames 3, 4 and 7 repeat their predecessor
    folder = tmp_path / "v"
    folder.mkdir()
    with VideoWriter(folder / "frozen.avi", 96, 80, 25) as video:
        for k in order:
            video.write(np.ascontiguousarray(base[:, 8 * k:8 * k + 96]))
    out = tmp_path / "s.zarr"
    result = ingest("videos", "--root", folder, "--out", out, "--camera", "none", "--size", 32, "--workers", 1)
    assert result.exit_code == 0, result.stderr
    assert Store(out).clip("videos-frozen").attrs["frozen"] == [3, 4, 7]


def test_two_shards_into_one_store_equal_one_run_with_two_workers(raw, hk_store, tmp_path):
    sharded = tmp_path / "sharded.zarr"
    for k in (0, 1):
        result = ingest("hyperkvasir", "--root", raw / "hk", "--out", sharded, "--size", SIZE, "--shard", f"{k}/2",
                        "--workers", 1)
        assert result.exit_code == 0 and "2 ingested" in result.stdout
    pooled = tmp_path / "pooled.zarr"
    result = ingest("hyperkvasir", "--root", raw / "hk", "--out", pooled, "--size", SIZE, "--workers", 2)
    assert result.exit_code == 0, result.stderr
    reference = store_contents(hk_store)
    assert store_contents(sharded) == reference
    assert store_contents(pooled) == reference


def test_inspect_prints_a_table_and_json(hk_store):
    table = runner.invoke(app, ["inspect", str(hk_store)])
    assert table.exit_code == 0
    lines = table.stdout.splitlines()
    assert "4 of 4 clips complete, 32 frames" in lines[0]
    assert lines[1].split() == ["clip", "dataset", "frames", "size", "fps", "BBPS", "split", "arrays", "status"]
    assert any("2-3 (2)" in line and "frame_index,rgb,valid" in line and line.endswith("complete") for line in lines)
    info = json.loads(runner.invoke(app, ["inspect", str(hk_store), "--json"]).stdout)
    assert info["complete"] == 4 and {r["frames"] for r in info["clips"]} == {8}
    assert runner.invoke(app, ["inspect", str(hk_store.parent)]).exit_code == 2


def test_export_hdf5_and_png_hold_the_same_frames(hk_store, tmp_path):
    import cv2
    import h5py

    from prism.pipeline.export import read_hdf5_attrs

    h5 = tmp_path / "out.h5"
    assert runner.invoke(app, ["export", "--store", str(hk_store), "--format", "hdf5", "--out", str(h5)]).exit_code == 0
    png = tmp_path / "png"
    assert runner.invoke(app, ["export", "--store", str(hk_store), "--format", "png", "--out", str(png)]).exit_code == 0
    one = runner.invoke(app, ["export", "--store", str(hk_store), "--format", "png", "--out", str(tmp_path / "one"),
                              "--clip", Store(hk_store).clip_ids()[0]])
    assert one.exit_code == 0 and one.stdout.splitlines()[-1] == f"export: 1 clip, 8 frames -> {tmp_path / 'one'}"
    store = Store(hk_store)
    with h5py.File(h5, "r") as f:
        assert f.attrs["schema"] == "prism-store/1" and f.attrs["store_fingerprint"] == store.fingerprint()
        for clip in store.clips():
            group = f["clips"][clip.clip_id]
            np.testing.assert_array_equal(group["rgb"][...], clip.read("rgb"))
            np.testing.assert_array_equal(group["valid"][...], clip.read("valid"))
            attrs = read_hdf5_attrs(group)
            assert attrs["bbps"] == clip.attrs["bbps"] and attrs["K"] == clip.attrs["K"]
            frames = sorted((png / clip.clip_id).glob("*.png"))
            frames = [p for p in frames if p.name != "valid.png"]
            assert len(frames) == clip.n_frames
            np.testing.assert_array_equal(cv2.imread(str(frames[3]))[..., ::-1], clip.read("rgb", 3))
            meta = json.loads((png / clip.clip_id / "intrinsics.json").read_text())
            assert meta["K_normalised"][0][0] == pytest.approx(clip.K[0, 0] / SIZE)
    assert len((png / "files.txt").read_text().splitlines()) == 4 * (8 - 2)


def test_auto_crop_is_a_square_inside_the_frame_and_keeps_every_frame(raw, tmp_path):
    out = tmp_path / "s.zarr"
    result = ingest("hyperkvasir", "--root", raw / "hk", "--out", out, "--size", 32, "--crop", "auto", "--workers", 1)
    assert result.exit_code == 0, result.stderr
    for clip in Store(out).clips():
        x0, y0, w, h = clip.attrs["crop"]
        assert w == h and 0 <= x0 <= 96 - w and 0 <= y0 <= 80 - h and w >= 70
        assert clip.n_frames == 8 and clip.attrs["options"]["crop"] == "auto"


def test_inspect_hands_a_json_file_to_the_manifest_inspector(tmp_path):
    bogus = tmp_path / "m.json"
    bogus.write_text('{"schema": "something-else"}')
    result = runner.invoke(app, ["inspect", str(bogus)])
    assert result.exit_code == 2 and str(bogus) in result.stderr


def test_ingest_refuses_to_write_a_store_into_an_unrelated_folder(raw, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    result = ingest("hyperkvasir", "--root", raw / "hk", "--out", tmp_path, "--workers", 1)
    assert result.exit_code == 2 and "is a non-empty folder that is not a prism store" in result.stderr
    assert not (tmp_path / "zarr.json").exists()


def test_inspect_lists_an_unfinished_clip_as_such(hk_store, tmp_path):
    copy = tmp_path / "s.zarr"
    shutil.copytree(hk_store, copy)
    writer = Store(copy, "a").begin_clip("hyperkvasir-unfinished", {"dataset": "hyperkvasir"})
    writer.frame_array("rgb", (SIZE, SIZE, 3), np.uint8).append(np.zeros((SIZE, SIZE, 3), np.uint8))
    info = json.loads(runner.invoke(app, ["inspect", str(copy), "--json"]).stdout)
    row = next(r for r in info["clips"] if r["clip"] == "hyperkvasir-unfinished")
    assert row["status"] == "writing" and row["frames"] is None and info["complete"] == 4


@pytest.mark.parametrize("dataset, folder, extra", [
    ("hyperkvasir", "hk", {}),
    ("endomapper", "em", {"target_fps": 25}),   # 50 fps sources, every other frame
    ("c3vd", "c3vd", {"max_frames": 3}),
    ("segcol", "segcol", {}),
])
def test_the_progress_total_is_the_frames_ingest_then_stores(raw, tmp_path, dataset, folder, extra):
    from prism.datasets.registry import enumerate_dataset
    from prism.pipeline.ingest import IngestOptions, run_ingest

    sources, _ = enumerate_dataset(dataset, raw / folder)
    options = IngestOptions(size=SIZE, **extra)
    starts = []
    summary = run_ingest(sources, tmp_path / "s.zarr", options, on_start=lambda *a: starts.append(a))
    assert summary.ok and summary.frames > 0
    assert starts == [(len(sources), summary.frames)]
    starts.clear()
    run_ingest(sources, tmp_path / "s.zarr", options, on_start=lambda *a: starts.append(a))
    assert starts == [(0, 0)]  # everything skipped: nothing to do


@pytest.mark.parametrize("workers", [1, 2])
def test_the_cli_progress_bar_counts_towards_the_total(raw, tmp_path, workers):
    # With workers the counts come from other processes: the last ones must arrive too.
    result = ingest("hyperkvasir", "--root", raw / "hk", "--out", tmp_path / "s.zarr", "--size", SIZE,
                    "--workers", workers)
    assert result.exit_code == 0, result.stderr
    assert "32/32" in result.stderr and "4/4 clips" in result.stderr  # 4 clips x 8 frames
    # Made once the total is known: no line without one ("0frame [00:00, ?frame/s]") first.
    bars = [line for line in re.split(r"[\r\n]", result.stderr) if line.startswith("ingest:")]
    assert bars and all("/32 " in line for line in bars), bars
