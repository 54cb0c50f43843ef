"""Clips that would look complete but hold nothing are refused, each alone (issue 16, section 8):
a camera that leaves (almost) no valid pixel, non-finite poses and depth, a file that is not a
video, and what the dataset adapters skip (folders named like videos, looping links, other
files), which is listed one line each.

A refused clip fails with one line naming its file and what was expected, the run exits 1, the
other clips of the run are ingested, and the store holds no trace of the refused clip. A
`--camera` file applies to every clip, so it is refused once, before any clip is read (exit 2).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
from prism.datasets.source import ClipSource, SourceFrame, SourceInfo
from prism.cli.app import app
from prism.pipeline.ingest import MIN_CAMERA_COVERAGE, IngestOptions, run_ingest
from prism.pipeline.store import Store
from tests.cli_errors import assert_one_error_line, assert_only_error_line
from tests.pipeline.ingest_fixtures import write_layout

runner = CliRunner()
SIZE = 32
#: The official C3VD calibration line (1350x1080; the synthetic frames are a scaled copy).
C3VD_VALUES = ("1350 1080 679.544839263292 543.975887548343 {a0} -0.000812770624150226 6.25674244578925e-07 "
               "-1.19662182144280e-09 0.999986882249990 0.00288273829525059 -0.00296316513429569\n")


def ingest(*args):
    return runner.invoke(app, ["ingest", *map(str, args), "--size", SIZE, "--workers", 1])


#: folder: (layout, clips, frames, size) of the raw datasets the cases break copies of.
LAYOUTS = {"hk": ("hyperkvasir", 3, 4, (96, 80)), "c3vd": ("c3vd", 2, 3, (135, 108)),
           "em": ("endomapper", 2, 4, (128, 96))}


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("raw")
    for folder, (layout, clips, frames, size) in LAYOUTS.items():
        write_layout(layout, root / folder, clips=clips, frames=frames, size=size)
    return root


def copy_of(raw: Path, tmp_path: Path, layout: str) -> Path:
    target = tmp_path / layout
    shutil.copytree(raw / layout, target, symlinks=True)
    return target


@pytest.fixture
def begun(monkeypatch) -> list[str]:
    """The clip ids whose group ingest began writing, in order."""
    seen: list[str] = []
    original = Store.begin_clip

    def spy(self, clip_id, *args, **kwargs):
        seen.append(clip_id)
        return original(self, clip_id, *args, **kwargs)

    monkeypatch.setattr(Store, "begin_clip", spy)
    return seen


def failed_line(result, clip_id: str) -> str:
    """The one line giving a failed clip's reason: the `error:` line when it is the only bad
    clip, else its line of the list above it. The reason is printed nowhere else."""
    heads = (f"  failed  {clip_id}: ", f"error: clip {clip_id} failed: ")
    lines = [line for line in result.stderr.splitlines() if line.startswith(heads)]
    assert len(lines) == 1, result.stderr
    reason = lines[0].split(": ", 1)[1] if lines[0].startswith("  ") else lines[0].split(" failed: ", 1)[1]
    assert result.output.count(reason) == 1, result.output
    return lines[0]


# ------------------------------------------------------------------------------ cameras
PINHOLE = "model: pinhole\nwidth: 96\nheight: 80\nfx: {fx}\nfy: {fx}\ncx: {cx}\ncy: {cy}\nk1: {k1}\n"


@pytest.mark.parametrize("params", [
    dict(fx=60, cx=99999, cy=-5000, k1=0),  # the principal point far outside the frame
    dict(fx=1e308, cx=48, cy=40, k1=0),  # a focal length no lens has
    dict(fx=60, cx=48, cy=40, k1=1e30),  # a distortion that throws every ray out
], ids=["principal-point-outside", "focal-length-1e308", "k1-1e30"])
def test_a_camera_file_that_leaves_no_valid_pixel_is_refused_before_any_clip_is_read(raw, tmp_path, params, begun):
    camera = tmp_path / "camera.yaml"
    camera.write_text(PINHOLE.format(**params))
    out = tmp_path / "s.zarr"
    result = ingest("hyperkvasir", "--root", raw / "hk", "--out", out, "--camera", camera)
    assert_only_error_line(result, f"{camera}: the camera maps only 0.0% of the stored {SIZE}x{SIZE} frame",
                           f"at least {MIN_CAMERA_COVERAGE:.0%} expected", "not a calibration of these frames")
    assert begun == [] and not out.exists()  # refused before the store or any clip group was made


def test_a_calibration_file_that_leaves_no_valid_pixel_fails_its_sequences_only(raw, tmp_path, begun):
    """EndoMapper: each sequence's endoscope has its own calibration file. One that maps the
    stored frame outside the source fails that sequence, before its group is made; the other
    sequence, on another endoscope, is ingested."""
    root = copy_of(raw, tmp_path, "em")
    xml = root / "Calibrations" / "Endoscope_01" / "Endoscope_01_geometrical.xml"
    text = xml.read_text()
    params = text.split("<params> [")[1].split("]")[0].split(";")
    params[2] = " 99999"  # cx
    xml.write_text(text.replace(text.split("<params> [")[1].split("]")[0], ";".join(params)))
    out = tmp_path / "s.zarr"
    result = ingest("endomapper", "--root", root, "--out", out)
    assert result.exit_code == 1, result.output
    bad, good = "endomapper-Seq_002", "endomapper-Seq_001"  # Seq_002 is on Endoscope_01
    line = failed_line(result, bad)
    assert f"{root / 'Sequences' / 'Seq_002' / 'Seq_002.mov'}: the camera of {xml} maps only 0.0%" in line
    assert f"at least {MIN_CAMERA_COVERAGE:.0%} expected" in line
    assert bad not in begun
    store = Store(out)
    assert store.all_clip_ids() == store.clip_ids() == [good] and store.clip(good).n_frames == 4


def test_a_c3vd_calibration_file_that_leaves_no_valid_pixel_is_named_by_every_sequence(raw, tmp_path, begun):
    root = copy_of(raw, tmp_path, "c3vd")
    calibration = root / "calibration" / "cfhq190l_omnidirectional_values.txt"
    calibration.parent.mkdir()
    calibration.write_text(C3VD_VALUES.format(a0=7.69243600037458e6))  # a0 x 10^4: every ray lands outside
    out = tmp_path / "s.zarr"
    result = ingest("c3vd", "--root", root, "--out", out)
    line = assert_one_error_line(result, "2 failed of 2 clips (each named above)")
    assert "rerun" not in line  # a rerun would fail the same way: the calibration is at fault
    for clip_id in ("c3vd-cecum_t1_a", "c3vd-cecum_t4_b"):
        assert f"the camera of {calibration} maps only 0.0%" in failed_line(result, clip_id)
    assert begun == [] and Store(out).all_clip_ids() == []
    calibration.write_text(C3VD_VALUES.format(a0=769.243600037458))  # the real calibration ingests
    assert ingest("c3vd", "--root", root, "--out", out).exit_code == 0


# ------------------------------------------------------------------------------ poses and depth
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_non_finite_c3vd_pose_fails_its_sequence_alone(raw, tmp_path, value):
    root = copy_of(raw, tmp_path, "c3vd")
    pose = root / "cecum_t1_a" / "pose.txt"
    lines = pose.read_text().splitlines()
    parts = lines[1].split(",")
    parts[12] = value  # the x translation
    lines[1] = ",".join(parts)
    pose.write_text("\n".join(lines) + "\n")
    out = tmp_path / "s.zarr"
    result = ingest("c3vd", "--root", root, "--out", out)
    assert_one_error_line(result, (f"clip c3vd-cecum_t1_a failed: {pose}: line 2: {value} in the pose; "
                                   "expected 16 finite numbers"))
    store = Store(out)
    assert store.all_clip_ids() == store.clip_ids() == ["c3vd-cecum_t4_b"]
    assert np.isfinite(store.clip("c3vd-cecum_t4_b").read("pose")).all()


@dataclass(frozen=True)
class GroundTruthClip(ClipSource):
    """Three grey frames with depth and pose; `bad` puts a non-finite value into frame 1's
    "depth" or "pose" (any adapter, not only C3VD's files)."""

    bad: str | None = None
    value: float = float("nan")

    def info(self) -> SourceInfo:
        return SourceInfo(30.0, 3)

    def frames(self, threads: int = 0) -> Iterator[SourceFrame]:
        for i in range(3):
            depth = np.full((40, 40), 20.0, np.float32)
            pose = np.eye(4)
            if i == 1 and self.bad == "depth":
                depth[7, 5] = self.value
            if i == 1 and self.bad == "pose":
                pose[1, 3] = self.value
            yield SourceFrame(i, np.full((40, 40, 3), 90 + 40 * i, np.uint8), depth=depth, pose=pose)


@pytest.mark.parametrize("bad, value, expect", [
    ("depth", float("nan"), "frame 1: depth is nan at pixel (5, 7) and 0 other pixels; expected finite millimetres"),
    ("depth", float("inf"), "frame 1: depth is inf at pixel (5, 7)"),
    ("pose", float("nan"), "frame 1: the pose holds nan; expected a finite camera-to-world 4x4 matrix"),
    ("pose", float("-inf"), "frame 1: the pose holds -inf"),
])
def test_non_finite_depth_or_pose_from_any_source_fails_that_clip_alone(tmp_path, bad, value, expect):
    for name in ("good", "bad"):
        (tmp_path / name).write_text(name)  # the file the source's content hash reads
    good = GroundTruthClip("test-good", "test", tmp_path / "good")
    broken = GroundTruthClip("test-bad", "test", tmp_path / "bad", bad=bad, value=value)
    out = tmp_path / "s.zarr"
    summary = run_ingest([good, broken], out, IngestOptions(size=SIZE))
    results = {r.clip_id: r for r in summary.results}
    assert results["test-good"].status == "ingested" and results["test-good"].frames == 3
    assert results["test-bad"].status == "failed"
    assert results["test-bad"].message.startswith(f"{tmp_path / 'bad'}: {expect}")
    store = Store(out)
    assert store.all_clip_ids() == store.clip_ids() == ["test-good"]


# ------------------------------------------------------------------------------ files that are not videos
def test_an_image_or_a_text_file_named_like_a_video_fails_alone(raw, tmp_path):
    import cv2

    root = copy_of(raw, tmp_path, "hk")
    videos = sorted(root.rglob("*.avi"))
    picture, notes = videos[0], videos[1]
    assert cv2.imwrite(str(tmp_path / "frame.png"), np.full((80, 96, 3), 120, np.uint8))
    picture.write_bytes((tmp_path / "frame.png").read_bytes())  # a PNG renamed .avi
    notes.write_text("what I saw in this video\n" * 20)  # notes saved over a video
    out = tmp_path / "s.zarr"
    result = ingest("hyperkvasir", "--root", root, "--out", out)
    assert_one_error_line(result, "2 failed of 3 clips")
    assert (f"{picture}: is an image (piped png sequence), not a video; expected a video file"
            in failed_line(result, f"hyperkvasir-{picture.stem}"))
    assert f"{notes}: cannot open as a video" in failed_line(result, f"hyperkvasir-{notes.stem}")
    store = Store(out)
    assert store.all_clip_ids() == store.clip_ids() == [f"hyperkvasir-{videos[2].stem}"]


def test_what_the_video_adapters_skip_is_listed_one_line_each(raw, tmp_path):
    """A folder named like a video, a link that loops, a link to nothing, a link to a folder
    above (not followed: no endless walk) and a text file among the videos: each one note
    line, and the videos beside them are ingested."""
    root = copy_of(raw, tmp_path, "hk")
    folder = next(root.rglob("*.avi")).parent
    (folder / "folder.avi").mkdir()
    os.symlink("loop.avi", folder / "loop.avi")
    os.symlink("nowhere.avi", folder / "gone.mp4")
    os.symlink("..", folder / "up")
    (folder / "notes.txt").write_text("BBPS looked fine\n")
    out = tmp_path / "s.zarr"
    result = ingest("hyperkvasir", "--root", root, "--out", out)
    assert result.exit_code == 0, result.output
    notes = [line for line in result.stderr.splitlines() if line.startswith("note: skipped ")]
    assert notes == [
        f"note: skipped {folder / 'folder.avi'}: a folder, not a video file",
        f"note: skipped {folder / 'gone.mp4'}: a symbolic link to nothing (nowhere.avi)",
        f"note: skipped {folder / 'loop.avi'}: a symbolic link that loops",
        f"note: skipped {folder / 'notes.txt'}: not a video file (expected one of .avi, .mp4, .mov, .mkv, .mpg, "
        ".mpeg, .m4v, .wmv, .webm, .ts, .mts)",
        f"note: skipped {folder / 'up'}: a symbolic link to a folder (not followed)",
    ]
    assert "video-labels.csv" not in result.stderr  # the layout's own files are not "skipped"
    assert len(Store(out).clip_ids()) == 3


def test_a_video_folder_lists_what_it_skips(raw, tmp_path):
    folder = tmp_path / "videos"
    folder.mkdir()
    shutil.copy(next((raw / "hk").rglob("*.avi")), folder / "a.avi")
    (folder / "b.avi").mkdir()
    os.symlink(".", folder / "here")
    result = ingest("videos", "--root", folder, "--out", tmp_path / "s.zarr", "--camera", "none")
    assert result.exit_code == 0, result.output
    assert f"note: skipped {folder / 'b.avi'}: a folder, not a video file" in result.stderr
    assert f"note: skipped {folder / 'here'}: a symbolic link to a folder (not followed)" in result.stderr
    assert Store(tmp_path / "s.zarr").clip_ids() == ["videos-a"]


def test_endomapper_lists_what_it_skips_but_not_its_info_files(raw, tmp_path):
    root = copy_of(raw, tmp_path, "em")
    (root / "Sequences" / "Seq_001" / "Seq_009.mov").mkdir()
    result = ingest("endomapper", "--root", root, "--out", tmp_path / "s.zarr")
    assert result.exit_code == 0, result.output
    notes = [line for line in result.stderr.splitlines() if line.startswith("note: skipped ")]
    assert notes == [f"note: skipped {root / 'Sequences' / 'Seq_001' / 'Seq_009.mov'}: a folder, not a video file"]


def test_c3vd_lists_folders_without_frames_and_looping_links(raw, tmp_path):
    root = copy_of(raw, tmp_path, "c3vd")
    (root / "cecum_t2_a").mkdir()  # a sequence not downloaded yet
    (root / "calibration").mkdir()
    (root / "calibration" / "cfhq190l_omnidirectional_values.txt").write_text(C3VD_VALUES.format(a0=769.243600037458))
    os.symlink("loop", root / "loop")
    os.symlink("..", root / "cecum_t1_a" / "up")  # followed one level only: no endless walk
    result = ingest("c3vd", "--root", root, "--out", tmp_path / "s.zarr")
    assert result.exit_code == 0, result.output
    notes = [line for line in result.stderr.splitlines() if line.startswith("note: skipped ")]
    assert f"note: skipped {root / 'cecum_t2_a'}: no NNNN_color.png frames" in notes
    assert f"note: skipped {root / 'loop'}: a symbolic link that loops or leads nowhere" in notes
    assert not any("calibration" in line for line in notes)  # the calibration folder is expected
    assert Store(tmp_path / "s.zarr").clip_ids() == ["c3vd-cecum_t1_a", "c3vd-cecum_t4_b"]


# ------------------------------------------------------------------------------ a camera that changed
def test_a_clip_undistorted_with_an_older_camera_is_stale_not_skipped(raw, tmp_path):
    """Same files, same options, but the camera ingest now reads from them differs from the one
    the clip was made with (C3VD's stretch matrix was read as the example loader's [[c, d], [e, 1]]
    before 4d28814): a rerun says so instead of keeping the clip as "complete and unchanged"."""
    out = tmp_path / "s.zarr"
    assert ingest("c3vd", "--root", raw / "c3vd", "--out", out).exit_code == 0
    again = ingest("c3vd", "--root", raw / "c3vd", "--out", out)
    assert again.exit_code == 0 and "2 skipped" in again.stdout
    store = Store(out, "a")
    for clip_id in store.clip_ids():
        old = {k: v for k, v in store.clip(clip_id).attrs["camera"].items() if k != "stretch_order"}
        store.set_clip_attrs(clip_id, {"camera": old})  # what the earlier code recorded
    stale = ingest("c3vd", "--root", raw / "c3vd", "--out", out)
    assert stale.exit_code == 1
    assert ("  stale   c3vd-cecum_t1_a: ingested with another camera (stretch_order: None -> 'column-major'); "
            "pass --overwrite to re-ingest") in stale.stderr.splitlines()
    redone = ingest("c3vd", "--root", raw / "c3vd", "--out", out, "--overwrite")
    assert redone.exit_code == 0 and "2 ingested" in redone.stdout
    assert Store(out).clip("c3vd-cecum_t1_a").attrs["camera"]["stretch_order"] == "column-major"


def test_a_clip_of_another_ingest_format_is_stale_not_skipped(raw, tmp_path):
    """Same files and options, but written by ingest code that stored other bytes (an older
    INGEST_FORMAT, or none recorded): a rerun says so and --overwrite redoes it."""
    from prism.pipeline.ingest import INGEST_FORMAT

    out = tmp_path / "s.zarr"
    assert ingest("c3vd", "--root", raw / "c3vd", "--out", out).exit_code == 0
    store = Store(out, "a")
    store.set_clip_attrs("c3vd-cecum_t1_a", {"ingest_format": None})  # what code before the number recorded
    stale = ingest("c3vd", "--root", raw / "c3vd", "--out", out)
    assert stale.exit_code == 1 and "1 skipped" in stale.stdout
    assert stale.stderr.splitlines()[-1] == (
        f"error: clip c3vd-cecum_t1_a stale: ingested by code of another ingest format (None -> {INGEST_FORMAT}); "
        "pass --overwrite to re-ingest")
    redone = ingest("c3vd", "--root", raw / "c3vd", "--out", out, "--overwrite")
    assert redone.exit_code == 0
    assert Store(out).clip("c3vd-cecum_t1_a").attrs["ingest_format"] == INGEST_FORMAT


def test_a_rerun_keeps_clips_whose_camera_comes_from_each_sequences_file(raw, tmp_path):
    out = tmp_path / "s.zarr"
    assert ingest("endomapper", "--root", raw / "em", "--out", out).exit_code == 0
    again = ingest("endomapper", "--root", raw / "em", "--out", out)
    assert again.exit_code == 0 and "0 ingested (0 frames), 2 skipped" in again.stdout
