"""A full disk (ENOSPC) while ingest writes: one error line naming the store and "no space left",
and a store that stays consistent (complete clips untouched, no half-written clip visible).

A full disk cannot be made in a test without privileges, so the shard writer's low-level write
(`write_atomic`, which every frame shard goes through) is made to raise what the kernel raises.
"""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
import prism.pipeline.shard_files as shard_files
from prism.cli.app import app
from prism.pipeline.store import Store
from tests.cli_errors import assert_one_error_line
from tests.pipeline.ingest_fixtures import hyperkvasir_raw, write_layout

runner = CliRunner()


@pytest.fixture(scope="module")
def hk_raw(tmp_path_factory) -> Path:
    return hyperkvasir_raw(tmp_path_factory, clips=3, frames=6)


def _ingest(raw: Path, store: Path, *extra: str):
    return runner.invoke(app, ["ingest", "hyperkvasir", "--root", str(raw), "--out", str(store), "--size", "32",
                               "--workers", "1", *extra])


def test_a_full_disk_mid_ingest_names_the_store_and_keeps_it_consistent(hk_raw: Path, tmp_path: Path, monkeypatch):
    store = tmp_path / "s.zarr"
    first = sorted(p.stem for p in hk_raw.rglob("*.avi"))[0]
    # One clip complete before the disk fills: it must stay complete and readable.
    assert _ingest(hk_raw, store, "--max-frames", "6").exit_code == 0
    before = Store(store).clip(f"hyperkvasir-{first}").read("rgb")
    real = shard_files.write_atomic

    def full(path, *parts):
        if "hyperkvasir-" in str(path):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, *parts)

    monkeypatch.setattr(shard_files, "write_atomic", full)
    result = _ingest(hk_raw, store, "--max-frames", "6", "--overwrite")
    # Each clip's reason once, on its own line; a rerun can help once there is room again.
    assert_one_error_line(result, "3 failed of 3 clips (each named above); rerun the same command to retry "
                                  "the failed clips (complete clips are kept)")
    failed = [line for line in result.stderr.splitlines() if line.startswith("  failed  hyperkvasir-")]
    assert len(failed) == 3 and all(str(store) in line and "no space left on device" in line for line in failed)
    assert "OSError" not in result.output and "[Errno 28]" not in result.output
    opened = Store(store)
    # Every clip the full disk stopped was removed whole: none half-written, none complete.
    assert opened.all_clip_ids() == opened.clip_ids() == []
    monkeypatch.undo()
    assert _ingest(hk_raw, store, "--max-frames", "6").exit_code == 0
    assert (Store(store).clip(f"hyperkvasir-{first}").read("rgb") == before).all()


def test_a_full_disk_leaves_earlier_complete_clips_untouched(hk_raw: Path, tmp_path: Path, monkeypatch):
    store = tmp_path / "s.zarr"
    assert _ingest(hk_raw, store, "--max-frames", "3").exit_code == 0
    ids = Store(store).clip_ids()
    kept = {c: Store(store).clip(c).read("rgb") for c in ids}
    monkeypatch.setattr(shard_files, "write_atomic",
                        lambda path, *parts: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device",
                                                                           str(path))))
    # More frames for the last clip only would need a per-clip option; a second dataset does it.
    other = tmp_path / "c3vd"
    write_layout("c3vd", other, clips=1, frames=4, size=(135, 108))
    result = runner.invoke(app, ["ingest", "c3vd", "--root", str(other), "--out", str(store), "--size", "32",
                                 "--workers", "1"])
    assert_one_error_line(result, (str(store), "no space left on device", "c3vd-",
                                   "; rerun the same command to retry the failed clips"))
    opened = Store(store)
    assert opened.clip_ids() == ids == opened.all_clip_ids()
    for clip_id, rgb in kept.items():
        assert (opened.clip(clip_id).read("rgb") == rgb).all()
