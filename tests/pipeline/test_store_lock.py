"""The ingest lock: a second run writing the same clips is refused with one line naming the store
and the lock; runs on other clips (--shard jobs) go on side by side; a dead run's lock is stale."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
from prism.datasets.registry import enumerate_dataset
from prism.cli.app import app
from prism.pipeline.shards import select_shard
from prism.pipeline.store import Store
from prism.pipeline.store_lock import StoreLockedError, ingest_lock
from tests.cli_errors import assert_one_error_line
from tests.conftest import REPO
from tests.pipeline.ingest_fixtures import hyperkvasir_raw

runner = CliRunner()

#: Holds the ingest lock on the clip ids given as arguments, as a running ingest does, until
#: its stdin closes (or it is killed).
HOLDER = """
import sys
from prism.pipeline.store import Store
from prism.pipeline.store_lock import ingest_lock
Store(sys.argv[1], "a")  # as ingest opens (creates) the store before it locks
with ingest_lock(sys.argv[1], sys.argv[2:]) as lock:
    print(lock, flush=True)
    sys.stdin.read()
"""


@pytest.fixture(scope="module")
def hk_raw(tmp_path_factory) -> Path:
    return hyperkvasir_raw(tmp_path_factory, clips=4, frames=4)


def _ids(raw: Path, shard=(0, 1)) -> list[str]:
    sources, _ = enumerate_dataset("hyperkvasir", raw)
    return [s.clip_id for s in select_shard(sources, shard, key=lambda s: s.clip_id)]


def _refused(result, *fragments: str) -> str:
    """The one error line of a run refused as bad input (exit 2); the enumeration's notes may
    come before it."""
    assert result.exit_code == 2, result.output
    return assert_one_error_line(result, fragments)


def _ingest(raw: Path, store: Path, *extra: str):
    return runner.invoke(app, ["ingest", "hyperkvasir", "--root", str(raw), "--out", str(store), "--size", "32",
                               "--workers", "1", *extra])


class _Holder:
    """Another process holding the lock on `clip_ids` of `store` (a run in progress)."""

    def __init__(self, store: Path, clip_ids: list[str]):
        self.proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(store), *clip_ids], cwd=REPO,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.lock = Path(self.proc.stdout.readline().strip())
        assert self.lock.is_file(), "the holder did not take its lock"

    def kill(self) -> None:  # kill -9: no cleanup runs, the lock file stays behind
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)

    def release(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


def test_a_second_ingest_of_the_same_clips_is_refused_naming_the_store_and_the_lock(hk_raw, tmp_path):
    store = tmp_path / "s.zarr"
    holder = _Holder(store, _ids(hk_raw))
    try:
        result = _ingest(hk_raw, store)
        line = _refused(result, str(store), "another ingest", f"pid {holder.proc.pid}",
                                      str(holder.lock), "4 of the same clips")
        assert "wait for it to finish" in line
        assert Store(store).all_clip_ids() == []  # refused before anything was written
    finally:
        holder.release()
    assert not holder.lock.exists()  # a run that ends removes its lock
    assert _ingest(hk_raw, store).exit_code == 0
    assert Store(store).clip_ids() == _ids(hk_raw)
    assert list((store / "locks").iterdir()) == []


def test_the_lock_of_a_killed_run_is_stale_and_removed_by_the_next_run(hk_raw, tmp_path):
    store = tmp_path / "s.zarr"
    holder = _Holder(store, _ids(hk_raw))
    holder.kill()
    assert holder.lock.is_file()  # left behind by kill -9
    result = _ingest(hk_raw, store)
    assert result.exit_code == 0, result.output
    assert not holder.lock.exists() and Store(store).clip_ids() == _ids(hk_raw)


def test_shard_jobs_write_one_store_side_by_side_and_a_repeated_shard_is_refused(hk_raw, tmp_path):
    store = tmp_path / "s.zarr"
    holder = _Holder(store, _ids(hk_raw, (0, 2)))  # job 0/2, still running
    try:
        other = _ingest(hk_raw, store, "--shard", "1/2")
        assert other.exit_code == 0, other.output
        assert Store(store).clip_ids() == _ids(hk_raw, (1, 2))
        same = _ingest(hk_raw, store, "--shard", "0/2")
        _refused(same, str(store), "2 of the same clips", str(holder.lock))
        # A run of every clip overlaps job 0/2 too: its clips of shard 1/2 are complete and
        # skipped, the rest are the running job's.
        _refused(_ingest(hk_raw, store), str(holder.lock))
    finally:
        holder.release()
    assert _ingest(hk_raw, store, "--shard", "0/2").exit_code == 0
    assert Store(store).clip_ids() == _ids(hk_raw)


def test_locks_on_other_clips_coexist_and_overlapping_ones_do_not(tmp_path):
    store = tmp_path / "s.zarr"
    with ingest_lock(store, ["a", "b"]) as first:
        with ingest_lock(store, ["c"]) as second:
            assert first.is_file() and second.is_file() and first != second
            record = json.loads(first.read_text())
            assert record["pid"] == os.getpid() and record["clips"] == ["a", "b"]
        with pytest.raises(StoreLockedError) as info:
            with ingest_lock(store, ["b", "z"]):
                pass
        message = str(info.value)
        assert message.startswith(str(store)) and str(first) in message and "1 of the same clips (first b)" in message
        assert sorted(p.name for p in (store / "locks").iterdir()) == [first.name]  # the refused run left nothing
    assert list((store / "locks").iterdir()) == []


def test_an_unreadable_live_lock_is_taken_to_cover_every_clip(tmp_path):
    store = tmp_path / "s.zarr"
    with ingest_lock(store, ["a"]) as lock:
        lock.write_text("{garbled")
        with pytest.raises(StoreLockedError, match="1 of the same clips"):
            with ingest_lock(store, ["q"]):
                pass
