"""Rendering in worker processes writes the same files as one process, and leaves no workers."""

from __future__ import annotations

import hashlib
import multiprocessing
import time
from pathlib import Path

import pytest

from prism.datasets.synthetic.writers import plan_clips, render_clip_frame, write_dataset
from prism.datasets.synthetic.writers.pooled import AHEAD_PER_WORKER, POOL_MIN_PIXELS, PooledRenderer, auto_workers
from prism.core.errors import InputError, PrismError


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_two_workers_write_the_files_of_one_byte_for_byte(tmp_path: Path):
    # C3VD: PNG colour and occlusion, TIFF depth and pose.txt, per frame: any frame handed to
    # the writer out of order, or rendered differently, changes a file.
    one = write_dataset("c3vd", tmp_path / "one", clips=2, frames=3, size=(64, 52), seed=4, workers=1)
    two = write_dataset("c3vd", tmp_path / "two", clips=2, frames=3, size=(64, 52), seed=4, workers=2)
    assert one.frames == two.frames == 6
    digests = _digests(tmp_path / "one")
    assert len(digests) == 2 * (3 * 3 + 1)
    assert _digests(tmp_path / "two") == digests


def test_frames_come_in_order_and_equal_frames_rendered_alone():
    request = plan_clips("segcol", 1, 5, (48, 40), None, 7)[0].request
    with PooledRenderer(2) as render:
        frames = list(render(request))
    assert len(frames) == 5
    for i in (0, 3, 4):
        alone = render_clip_frame(request, i)
        assert (frames[i].rgb == alone.rgb).all() and (frames[i].depth == alone.depth).all()
        assert (frames[i].pose == alone.pose).all()


def test_no_more_than_the_window_is_rendered_ahead_of_the_writer():
    request = plan_clips("segcol", 1, 12, (32, 32), None, 1)[0].request
    window = AHEAD_PER_WORKER * 2
    with PooledRenderer(2) as render:
        frames = render(request)
        for taken in (1, 2, 3):
            next(frames)
            # Each frame taken lets one more be queued: never more than the window ahead.
            assert frames.gi_frame.f_locals["submitted"] == window + taken - 1
            assert len(frames.gi_frame.f_locals["ahead"]) == window - 1
        frames.close()


def test_an_error_in_the_writer_kills_the_workers_at_once():
    # The reference renderer at 360x288: a frame costs ~0.5-2 s of a core, so the window of
    # frames queued ahead (AHEAD_PER_WORKER a worker) is seconds of work a clean shutdown
    # would wait for. Timed from the error, not from the start: starting the pool is no part
    # of it (several seconds on a loaded machine).
    request = plan_clips("c3vd", 1, 40, (360, 288), None, 2, renderer="reference")[0].request
    with pytest.raises(RuntimeError, match="the writer failed"):
        with PooledRenderer(2) as render:
            frames = render(request)
            start = time.monotonic()
            next(frames)
            one_frame = time.monotonic() - start  # at least one frame's rendering
            failed = time.monotonic()
            raise RuntimeError("the writer failed")
    deadline = time.monotonic() + 10
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not multiprocessing.active_children()
    # Both workers were mid-frame with more queued: waiting for them would take a frame or more.
    assert time.monotonic() - failed < min(1.0, 0.5 * one_frame)


def test_a_worker_killed_mid_clip_is_one_error_naming_the_clip():
    request = plan_clips("c3vd", 1, 20, (64, 52), None, 3)[0].request
    with pytest.raises(PrismError, match=rf"^{request.name}: a rendering worker died \(.*\); rerun with fewer"):
        with PooledRenderer(2) as render:
            frames = render(request)
            next(frames)
            next(iter(render._pool._processes.values())).kill()  # as the OOM killer would
            list(frames)


def test_workers_must_be_a_whole_number_of_at_least_one(tmp_path: Path):
    for bad in (0, -2, 1.5, True):
        with pytest.raises(InputError, match=r"--workers: must be a whole number of at least 1, got"):
            write_dataset("segcol", tmp_path / "x", clips=1, frames=1, size=(32, 32), workers=bad)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="at least 2 workers"):
        PooledRenderer(1)


def test_auto_workers_is_one_process_below_the_measured_job_size_and_one_per_core_above():
    # 240 frames at 360x288 is where the pool broke even on the 2-core VM (pooled.py).
    assert POOL_MIN_PIXELS["fast"] == 25_000_000
    assert auto_workers(240 * 360 * 288, "fast", 2) == 1  # 24.9 million
    assert auto_workers(25_000_000, "fast", 2) == 2
    assert auto_workers(25_000_000, "fast", 8) == 8
    assert auto_workers(10**9, "fast", 1) == 1  # one core: never a pool
    # The reference spends ~10x the CPU a pixel: a tenth of the pixels.
    assert auto_workers(2_499_999, "reference", 2) == 1
    assert auto_workers(2_500_000, "reference", 2) == 2
