"""kill -9 of a running ingest at several points, then a rerun: the store equals an uninterrupted
run's, clip by clip, and no half-written clip ever looks complete."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path

import pytest

from prism.datasets.hyperkvasir import HyperKvasirClip
from prism.datasets.registry import enumerate_dataset
from prism.pipeline.ingest import IngestOptions, run_ingest
from prism.pipeline.store import Store
from tests.pipeline.ingest_fixtures import store_contents, write_layout

FRAMES = 40
CLIPS = 5
SIZE = 48


@pytest.fixture(scope="module")
def raw_and_reference(tmp_path_factory):
    base = tmp_path_factory.mktemp("interrupt")
    raw = base / "hk"
    write_layout("hyperkvasir", raw, clips=CLIPS, frames=FRAMES, size=(192, 160))
    reference = base / "reference.zarr"
    sources, _ = enumerate_dataset("hyperkvasir", raw)
    assert run_ingest(sources, reference, IngestOptions(size=SIZE)).ok
    return raw, store_contents(reference)


def _sorted_sources(raw: Path) -> list:
    sources, _ = enumerate_dataset("hyperkvasir", raw)
    return sorted(sources, key=lambda s: s.clip_id)


def _groups(out: Path) -> int:
    folder = out / "clips"
    return sum(1 for p in folder.iterdir() if (p / "zarr.json").is_file()) if folder.is_dir() else 0


def _start(raw: Path, out: Path, workers: int, stderr=subprocess.DEVNULL) -> subprocess.Popen:
    code = "import sys; from prism.cli.data import main; sys.argv[0] = 'prism-data'; main()"
    # SIGINT as a terminal delivers it, even when the tests run where it is ignored (a
    # background job inherits SIG_IGN, and Python then never raises KeyboardInterrupt).
    return subprocess.Popen([sys.executable, "-c", code, "ingest", "hyperkvasir", "--root", str(raw), "--out", str(out),
                             "--size", str(SIZE), "--workers", str(workers)],
                            stdout=subprocess.DEVNULL, stderr=stderr, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _kill_when(proc: subprocess.Popen, out: Path, groups: int, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None and _groups(out) < groups:
        time.sleep(0.002)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def _check_no_false_complete(out: Path) -> list[str]:
    """Every clip that says complete has all its frames; returns the unfinished ones."""
    if not (out / "zarr.json").is_file():
        return []
    store = Store(out)
    for clip in store.clips():
        assert clip.n_frames == FRAMES and clip.read("rgb").shape[0] == FRAMES
    return [c for c in store.all_clip_ids() if store.status(c) != "complete"]


@pytest.mark.parametrize("workers, kill_points", [(1, (1, 3, 5)), (2, (2,))])
def test_kill_9_then_rerun_gives_the_store_of_an_uninterrupted_run(raw_and_reference, tmp_path, workers, kill_points):
    raw, reference = raw_and_reference
    out = tmp_path / "s.zarr"
    unfinished_seen = 0
    for point in kill_points:
        _kill_when(_start(raw, out, workers), out, point)
        unfinished_seen += len(_check_no_false_complete(out))
    # Wait for orphaned workers, if any survived their parent, before rerunning.
    time.sleep(0.3)
    sources, _ = enumerate_dataset("hyperkvasir", raw)
    summary = run_ingest(sources, out, IngestOptions(size=SIZE))
    assert summary.ok and summary.count("ingested") + summary.count("skipped") == CLIPS
    assert store_contents(out) == reference
    if workers == 1:
        assert unfinished_seen >= 1  # at least one kill landed in the middle of a clip


def test_ctrl_c_stops_at_once_keeps_complete_clips_and_a_rerun_finishes(raw_and_reference, tmp_path):
    # Ctrl-C at several points of a one-process ingest: exit 130 with the one advice line, within
    # seconds (a lost wake-up in the writer thread once hung here), nothing false complete.
    raw, reference = raw_and_reference
    out = tmp_path / "s.zarr"
    for point in (1, 2, 4):
        proc = _start(raw, out, 1, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None and _groups(out) < point:
            time.sleep(0.002)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        if proc.returncode != 0:  # it may have finished before the signal
            assert proc.returncode == 130, err
            assert "interrupted: complete clips are kept" in err
        _check_no_false_complete(out)
    sources, _ = enumerate_dataset("hyperkvasir", raw)
    summary = run_ingest(sources, out, IngestOptions(size=SIZE))
    assert summary.ok
    assert store_contents(out) == reference


class _Interrupting:
    """A clip source whose frames stop with Ctrl-C (KeyboardInterrupt) after `after` frames."""

    def __init__(self, source, after: int):
        self._source, self._after = source, after

    def __getattr__(self, name):
        return getattr(self._source, name)

    def frames(self, threads: int = 0):
        for k, frame in enumerate(self._source.frames(threads=threads)):
            if k == self._after:
                raise KeyboardInterrupt
            yield frame


def test_ctrl_c_while_the_next_clip_decodes_still_completes_the_clip_being_finished(raw_and_reference, tmp_path):
    # In one process, a clip is finished on a thread while the next one decodes; Ctrl-C then must
    # not lose the clip whose frames are all stored.
    raw, reference = raw_and_reference
    sources = _sorted_sources(raw)
    out = tmp_path / "s.zarr"
    with pytest.raises(KeyboardInterrupt):
        run_ingest([sources[0], _Interrupting(sources[1], after=3)], out, IngestOptions(size=SIZE))
    store = Store(out)
    assert store.clip_ids() == [sources[0].clip_id]
    assert store_contents(out)[sources[0].clip_id] == reference[sources[0].clip_id]
    assert store.status(sources[1].clip_id) != "complete"
    # The rerun finishes the interrupted clip and leaves the complete one alone.
    summary = run_ingest(sources[:2], out, IngestOptions(size=SIZE))
    assert [r.status for r in summary.results] == ["skipped", "ingested"]
    assert store_contents(out) == {k: reference[k] for k in (sources[0].clip_id, sources[1].clip_id)}


def test_a_clip_that_fails_while_being_finished_fails_alone(raw_and_reference, tmp_path, monkeypatch):
    from prism.pipeline import valid_mask

    raw, reference = raw_and_reference
    sources = _sorted_sources(raw)[:3]
    real = valid_mask.ValidMaskAccumulator.finish
    calls = []

    def finish(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise OSError("No space left on device")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(valid_mask.ValidMaskAccumulator, "finish", finish)
    out = tmp_path / "s.zarr"
    summary = run_ingest(sources, out, IngestOptions(size=SIZE))
    assert [r.status for r in summary.results] == ["ingested", "failed", "ingested"]
    assert "No space left on device" in summary.results[1].message
    store = Store(out)
    assert store.clip_ids() == [sources[0].clip_id, sources[2].clip_id]
    assert sources[1].clip_id not in store.all_clip_ids()  # its partial group is removed
    assert store_contents(out) == {k: reference[k] for k in store.clip_ids()}


def test_the_next_clip_opens_while_this_one_streams(raw_and_reference, tmp_path, monkeypatch):
    # A clip's start-up (probing, the decoder's warm-up, creating its group) runs on a thread
    # while the clip before it streams: the first clip's streaming waits here until the second
    # clip's opening has begun, which happens only if the two overlap.
    import threading

    import prism.pipeline.ingest as ingest_module

    raw, reference = raw_and_reference
    sources = _sorted_sources(raw)[:3]
    opened = {s.clip_id: threading.Event() for s in sources}
    overlapped = []
    real_open, real_stream = ingest_module._ClipJob.open, ingest_module._ClipJob.stream

    def open_(self):
        opened[self.source.clip_id].set()
        return real_open(self)

    def stream(self, *args, **kwargs):
        k = [s.clip_id for s in sources].index(self.source.clip_id)
        if k + 1 < len(sources):
            overlapped.append(opened[sources[k + 1].clip_id].wait(timeout=10))
        return real_stream(self, *args, **kwargs)

    monkeypatch.setattr(ingest_module._ClipJob, "open", open_)
    monkeypatch.setattr(ingest_module._ClipJob, "stream", stream)
    out = tmp_path / "s.zarr"
    summary = run_ingest(sources, out, IngestOptions(size=SIZE))
    assert summary.ok and overlapped == [True, True]
    assert store_contents(out) == {s.clip_id: reference[s.clip_id] for s in sources}


def test_ctrl_c_drops_the_clip_opened_ahead_and_stops_its_threads(raw_and_reference, tmp_path):
    import threading

    raw, reference = raw_and_reference
    sources = _sorted_sources(raw)
    out = tmp_path / "s.zarr"
    with pytest.raises(KeyboardInterrupt):
        run_ingest([_Interrupting(sources[0], after=10), sources[1]], out, IngestOptions(size=SIZE))
    store = Store(out)
    assert store.status(sources[0].clip_id) != "complete"
    # The next clip had been opened (its group created, a frame stored): it is removed.
    assert sources[1].clip_id not in store.all_clip_ids()
    assert not [t.name for t in threading.enumerate() if t.name.startswith("prism-ingest")]
    summary = run_ingest(sources[:2], out, IngestOptions(size=SIZE))
    assert [r.status for r in summary.results] == ["ingested", "ingested"]
    assert store_contents(out) == {s.clip_id: reference[s.clip_id] for s in sources[:2]}


class _Unreadable:
    """A clip source that fails its check, as a file that vanished or is not a video."""

    def __init__(self, source):
        self._source = source

    def __getattr__(self, name):
        return getattr(self._source, name)

    def validate(self):
        from prism.core.errors import InputError

        raise InputError(self._source.path, "cannot open as a video (test)")


def test_a_clip_that_fails_while_opened_ahead_fails_alone_in_its_turn(raw_and_reference, tmp_path):
    raw, reference = raw_and_reference
    sources = _sorted_sources(raw)[:3]
    seen = []
    out = tmp_path / "s.zarr"
    summary = run_ingest([sources[0], _Unreadable(sources[1]), sources[2]], out, IngestOptions(size=SIZE),
                         on_result=lambda r: seen.append((r.clip_id, r.status)))
    assert seen == [(sources[0].clip_id, "ingested"), (sources[1].clip_id, "failed"),
                    (sources[2].clip_id, "ingested")]
    assert "cannot open as a video (test)" in summary.results[1].message
    assert Store(out).clip_ids() == [sources[0].clip_id, sources[2].clip_id]
    assert store_contents(out) == {k: reference[k] for k in Store(out).clip_ids()}


@dataclass(frozen=True)
class _SlowClip(HyperKvasirClip):
    """A Hyper-Kvasir clip whose frames come one every `delay_s` seconds: a long video in a short
    file (a module-level dataclass, so that worker processes can unpickle it)."""

    delay_s: float = 0.05
    #: The frame before which the clip stalls for a minute (a worker that cannot stop), or -1.
    stall_at: int = -1

    def frames(self, threads: int = 0):
        for k, frame in enumerate(super().frames(threads=threads)):
            time.sleep(60.0 if k == self.stall_at else self.delay_s)
            yield frame


def _slow(sources, **kwargs) -> list[_SlowClip]:
    return [_SlowClip(**{f.name: getattr(s, f.name) for f in fields(s)}, **kwargs) for s in sources]


def _interrupt_when_writing(out: Path, groups: int = 2) -> None:
    """Ctrl-C to this process (on a thread) once `groups` clip groups exist: both workers write."""
    import threading

    def run() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and _groups(out) < groups:
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=run, daemon=True).start()


def _wait_for_no_children(timeout: float = 30.0) -> bool:
    import multiprocessing

    deadline = time.monotonic() + timeout
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    return not multiprocessing.active_children()


def test_ctrl_c_stops_every_worker_at_once_and_starts_no_queued_clip(raw_and_reference, tmp_path):
    # With workers, Ctrl-C in the parent must stop the clips the workers are writing at their
    # next frame, and no clip queued for a worker may start: a worker used to finish its clip
    # and then take the queued ones, while the parent waited for them.
    raw, reference = raw_and_reference
    out = tmp_path / "s.zarr"  # each clip takes FRAMES x 50 ms = 2 s
    _interrupt_when_writing(out)
    with pytest.raises(KeyboardInterrupt):
        run_ingest(_slow(_sorted_sources(raw)), out, IngestOptions(size=SIZE), workers=2)
    assert _wait_for_no_children()
    store = Store(out)
    assert store.clip_ids() == []  # nothing ran to its end
    assert len(store.all_clip_ids()) <= 2  # the two clips being written, left unfinished
    summary = run_ingest(_sorted_sources(raw), out, IngestOptions(size=SIZE))
    assert summary.ok and store_contents(out) == reference


def test_ctrl_c_kills_a_worker_that_does_not_stop_within_the_grace_period(raw_and_reference, tmp_path,
                                                                         monkeypatch):
    from prism.core import worker_pool

    monkeypatch.setattr(worker_pool, "STOP_GRACE_SECONDS", 1.0)
    raw, reference = raw_and_reference
    out = tmp_path / "s.zarr"
    _interrupt_when_writing(out)
    start = time.monotonic()
    with pytest.raises(KeyboardInterrupt):  # each worker stalls a minute inside its clip's third frame
        run_ingest(_slow(_sorted_sources(raw), stall_at=3), out, IngestOptions(size=SIZE), workers=2)
    assert time.monotonic() - start < 40
    assert _wait_for_no_children(timeout=5)  # killed, not waited for
    assert Store(out).clip_ids() == []
    summary = run_ingest(_sorted_sources(raw), out, IngestOptions(size=SIZE))
    assert summary.ok and store_contents(out) == reference
