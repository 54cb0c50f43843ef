"""`prism-data synth` writes a layout, says what it wrote, and turns bad input into one line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
from prism.datasets.synthetic.writers import plan_clips, render_clip_frame
from prism.cli.app import app

runner = CliRunner()
QUANTUM_MM = 100 / 65535


def invoke(*args: str):
    return runner.invoke(app, ["synth", *args])


def test_workers_0_renders_a_small_job_in_this_process(tmp_path, monkeypatch):
    # The quick demo's jobs are far below POOL_MIN_PIXELS: a pool would only cost its start-up.
    import prism.datasets.synthetic.writers as writers

    def no_pool(workers):
        raise AssertionError(f"a pool of {workers} was started")

    monkeypatch.setattr(writers, "PooledRenderer", no_pool)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    result = invoke("segcol", str(tmp_path / "OUT"), "--clips", "1", "--frames", "2", "--size", "48x40")
    assert result.exit_code == 0, result.output
    # The stand-in really is in the way of a pool: an explicit --workers 2 reaches it.
    result = invoke("segcol", str(tmp_path / "OUT2"), "--clips", "1", "--frames", "2", "--size", "48x40",
                    "--workers", "2")
    assert isinstance(result.exception, AssertionError) and "a pool of 2 was started" in str(result.exception)


def test_c3vd_depth_of_frame_5_is_the_rendered_depth_in_mm(tmp_path):
    # The acceptance check `prism-data synth c3vd OUT --clips 2 --frames 20`, at a small size
    # (the default 675x540 renders at ~3 s a frame on two cores; the format does not depend on it).
    out = tmp_path / "OUT"
    result = invoke("c3vd", str(out), "--clips", "2", "--frames", "20", "--size", "96x80")
    assert result.exit_code == 0, result.stderr
    planned = plan_clips("c3vd", 2, 20, (96, 80))
    assert sorted(p.name for p in out.iterdir()) == sorted(c.sequence for c in planned)
    for clip in planned:
        assert len((out / clip.sequence / "pose.txt").read_text().splitlines()) == 20
        raw = cv2.imread(str(out / clip.sequence / "0005_depth.tiff"), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == (80, 96)
        # Cast first: uint16 * 100 wraps around in NumPy 2 before the division.
        depth = raw.astype(np.float64) * 100 / 65535
        truth = render_clip_frame(clip.request, 5)
        valid = (truth.valid == 1) & (truth.depth < 100)
        assert valid.mean() > 0.3
        assert np.abs(depth - truth.depth)[valid].max() <= QUANTUM_MM / 2 + 1e-6
        assert (raw[truth.valid == 0] == 0).all()


def test_c3vd_default_size_is_half_the_real_frame():
    (clip,) = plan_clips("c3vd", 1, 20)
    assert clip.request.size == (675, 540) and clip.request.n_frames == 20


def test_summary_of_one_clip_says_clip(tmp_path):
    result = invoke("c3vd", str(tmp_path), "--clips", "1", "--frames", "1", "--size", "32x24")
    assert result.exit_code == 0, result.stderr
    assert result.stdout.startswith("wrote 1 c3vd clip, 1 frame at 32x24, ")


def test_summary_names_every_clip_and_file(tmp_path):
    result = invoke("endomapper", str(tmp_path), "--clips", "2", "--frames", "2", "--size", "64x48",
                    "--speed", "1.5", "--seed", "3")
    assert result.exit_code == 0, result.stderr
    out = result.stdout
    assert "wrote 2 endomapper clips, 4 frames at 64x48, 1.5 mm/frame, seed 3" in out
    for path in ("Sequences/Seq_001/Seq_001.mov", "Sequences/Seq_002/Seq_002.mov",
                 "Calibrations/Endoscope_03/Endoscope_03_geometrical.xml",
                 "Calibrations/Endoscope_01/Endoscope_01_geometrical.xml"):
        assert path in out
        assert (tmp_path / path).is_file()


def test_size_and_seed_options_reach_the_files(tmp_path):
    result = invoke("segcol", str(tmp_path), "--clips", "1", "--frames", "2", "--size", "80x64", "--seed", "9")
    assert result.exit_code == 0, result.stderr
    (clip,) = plan_clips("segcol", 1, 2, (80, 64), None, 9)
    img = cv2.imread(str(tmp_path / clip.split / clip.name / "imgs" / "frame_0001.png"))
    assert img.shape == (64, 80, 3)
    assert f"{clip.split}/{clip.name}" in result.stdout


@pytest.mark.parametrize("args, message", [
    (["kitti", "{out}"], "unknown layout 'kitti'; expected one of hyperkvasir, c3vd, segcol, endomapper"),
    (["c3vd", "{out}", "--frames", "0"], "--frames: must be a whole number of at least 1, got 0"),
    (["c3vd", "{out}", "--clips", "0"], "--clips: must be a whole number of at least 1, got 0"),
    (["c3vd", "{out}", "--size", "96by80"], "--size: expected WIDTHxHEIGHT in pixels"),
    (["c3vd", "{out}", "--size", "96x"], "--size: expected WIDTHxHEIGHT in pixels"),
    (["hyperkvasir", "{out}", "--size", "97x80"], "--size: this layout writes 4:2:0 video"),
    (["c3vd", "{out}", "--speed", "-1"], "--speed: expected mm per frame > 0"),
    (["c3vd", "{out}", "--workers", "-1"], "--workers: expected 0 (one per core) or more, got -1"),
    (["c3vd", "{blocked}"], "cannot write here"),
])
def test_bad_input_is_one_error_line_and_a_nonzero_exit(tmp_path, args, message):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    args = [a.format(out=tmp_path / "out", blocked=blocker / "out") for a in args]
    result = invoke(*args)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not (tmp_path / "out").exists()


def test_writing_twice_into_the_same_folder_is_refused(tmp_path):
    args = ("c3vd", str(tmp_path), "--clips", "1", "--frames", "1", "--size", "32x32")
    assert invoke(*args).exit_code == 0
    again = invoke(*args)
    assert again.exit_code == 2
    assert again.stderr.strip() == (f"error: {tmp_path / 'cecum_t1_a'}: already exists; synth writes only into "
                                    "new paths (choose an empty OUT folder or delete the old files)")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can write anywhere")
def test_read_only_output_folder_is_reported(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        result = invoke("c3vd", str(locked), "--frames", "1", "--size", "32x32")
    finally:
        locked.chmod(0o755)
    assert result.exit_code == 2 and result.stderr.startswith(f"error: {locked}: cannot write here")


def test_help_lists_the_layouts_and_options():
    result = runner.invoke(app, ["synth", "--help"])
    assert result.exit_code == 0
    for word in ("hyperkvasir", "c3vd", "segcol", "endomapper", "--clips", "--frames", "--size", "--speed", "--seed"):
        assert word in result.stdout


def _console_script() -> str | None:
    beside = Path(sys.executable).with_name("prism-data")
    return str(beside) if beside.exists() else shutil.which("prism-data")


def test_console_script_writes_a_dataset(tmp_path):
    script = _console_script()
    if script is None:
        pytest.skip("the prism-data console script is not installed")
    done = subprocess.run([script, "synth", "hyperkvasir", str(tmp_path), "--clips", "2", "--frames", "3",
                           "--size", "64x48"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert len(list(tmp_path.rglob("*.avi"))) == 2
    assert (tmp_path / "labeled-videos" / "video-labels.csv").is_file()
    assert "wrote 2 hyperkvasir clips" in done.stdout
    bad = subprocess.run([script, "synth", "hyperkvasir", str(tmp_path), "--frames", "0"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip() == "error: --frames: must be a whole number of at least 1, got 0"
