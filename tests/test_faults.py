"""Fault injection: kill -9 in the middle of maps, sample and train, writes that fail partway,
and a corrupt chunk. After each, the data on disk is either complete and right or visibly
unfinished, the user gets one clear `error:` line, and rerunning the same command finishes the
job with the result of an uninterrupted run.

Kills hit real processes (`python -c` running the console scripts' entry points); everything
else runs in-process. Fixtures are the project's own (tests/sampling_stores.py,
tests/train/fixtures.py, tests/pipeline/ingest_fixtures.py), a few frames each.
(kill -9 of a running ingest is tests/pipeline/test_ingest_interrupt.py.)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import prism.cli.data.ingest  # noqa: F401  (registers the command)
from prism.datasets import registry
from prism.manifests.schema import load_manifest
from prism.cli.data import app as data_app
from prism.pipeline.maps.run import MapsRequest, run_maps
from prism.pipeline.store import Store, StoreError
from prism.cli.train import app as train_app
from prism.train.data import ManifestDataset
from tests.cli_errors import assert_one_error_line
from tests.pipeline.ingest_fixtures import write_layout
from tests.sampling_stores import make_store as make_sampling_store
from tests.train.fixtures import make_manifest, make_store

runner = CliRunner()
PRISM_DATA = "import sys; from prism.cli.data import main; sys.argv[0] = 'prism-data'; main()"


def _start(code: str, *argv: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads())}  # the same arithmetic as here
    return subprocess.Popen([sys.executable, "-c", code, *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env, **kwargs)


def _kill_when(proc: subprocess.Popen, ready: Callable[[], bool], timeout: float = 60.0) -> bool:
    """SIGKILL `proc` as soon as `ready()`; True when it was still running at that moment."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None and not ready():
        time.sleep(0.002)
    alive = proc.poll() is None
    if alive:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    if alive:
        assert proc.returncode == -signal.SIGKILL
    return alive


# --- kill -9 during maps --------------------------------------------------------------------------


def _maps_of(path: Path) -> dict[str, dict[str, np.ndarray]]:
    store = Store(path)
    return {c: {m: store.clip(c).read(m) for m in ("edge", "lum")} for c in store.clip_ids()}


def _children(pid: int) -> list[int]:
    """The child processes of `pid` (Linux /proc; [] where it cannot say)."""
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _spawned_workers(pids: list[int]) -> list[int]:
    """Those of `pids` still alive that are multiprocessing workers (not its resource tracker)."""
    alive = []
    for pid in pids:
        try:
            if b"multiprocessing.spawn" in Path(f"/proc/{pid}/cmdline").read_bytes():
                alive.append(pid)
        except OSError:  # gone
            pass
    return alive


@pytest.mark.parametrize("workers", [1, 2])
def test_kill_9_during_maps_then_rerun_gives_the_maps_of_an_uninterrupted_run(tmp_path: Path, workers: int):
    # 3 clips x 48 frames of 96x96: about a second of classical maps, time to be killed twice.
    # With workers, none may outlive its parent: an orphan would go on writing a clip's maps
    # while the rerun rewrites them.
    clean = tmp_path / "clean.zarr"
    make_sampling_store(clean, {"a": 48, "b": 48, "c": 48}, maps=(), size=(96, 96))
    reference = tmp_path / "reference.zarr"
    shutil.copytree(clean, reference)
    run_maps(reference, MapsRequest(), Store(reference).clip_ids())
    expected = _maps_of(reference)

    store = tmp_path / "s.zarr"
    shutil.copytree(clean, store)
    interrupted = 0
    workers_seen: list[int] = []
    for clip in ("a", "b"):  # killed as clip a's maps start, then as clip b's do
        proc = _start(PRISM_DATA, "maps", "--store", str(store), "--workers", str(workers))

        def ready() -> bool:
            if not (store / "clips" / clip / "edge" / "zarr.json").is_file():
                return False
            workers_seen.extend(_children(proc.pid))
            return True

        if _kill_when(proc, ready):
            deadline = time.monotonic() + 10
            while _spawned_workers(workers_seen) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not _spawned_workers(workers_seen), "a maps worker outlived its killed parent"
            after = Store(store)
            done = [c for c in after.clip_ids() if after.clip(c).has("edge") and after.clip(c).has("lum")]
            interrupted += len(done) < 3
            for c in done:  # a map that says complete is the whole, right map
                assert all(np.array_equal(after.clip(c).read(m), expected[c][m]) for m in ("edge", "lum"))
    assert interrupted, "no kill landed before maps finished: the test did not interrupt anything"
    result = runner.invoke(data_app, ["maps", "--store", str(store)])
    assert result.exit_code == 0, result.output
    got = _maps_of(store)
    assert got.keys() == expected.keys()
    for clip_id in expected:
        for name in ("edge", "lum"):
            assert np.array_equal(got[clip_id][name], expected[clip_id][name]), (clip_id, name)
        assert Store(store).clip(clip_id).attrs["arrays"] == Store(reference).clip(clip_id).attrs["arrays"]


# --- kill -9 during sample ------------------------------------------------------------------------

# fsync is the last step before the atomic rename: pausing there holds the process with the
# whole manifest written to its temporary file, the moment a crash would hurt most.
PAUSED_AT_FSYNC = "import os, time; os.fsync = lambda fd: time.sleep(120); " + PRISM_DATA


def _long_clip_store(path: Path, n_frames: int = 3000) -> None:
    """One clip of `n_frames` 1x1 frames (sampling reads attrs only): a manifest of ~60 KB."""
    store = Store(path, mode="a")
    writer = store.begin_clip("long", {"dataset": "synthetic", "K": np.eye(3), "fps": 25.0, "source_hash": "h"})
    rgb = writer.frame_array("rgb", (1, 1, 3), np.uint8, shard_frames=1024)
    for i in range(n_frames):
        rgb.append(np.full((1, 1, 3), i % 256, np.uint8))
    writer.static_array("valid", np.ones((1, 1), np.uint8))
    writer.finish()


def test_kill_9_during_sample_leaves_no_partial_manifest_and_rerun_is_byte_identical(tmp_path: Path):
    store = tmp_path / "s.zarr"
    _long_clip_store(store)
    out = tmp_path / "manifests" / "train.json"
    args = ["sample", "--store", str(store), "--interval", "2", "--split", "all", "--modalities", "rgb",
            "--out", str(out)]
    assert runner.invoke(data_app, args).exit_code == 0
    reference = out.read_bytes()
    out.unlink()
    temporary = lambda: any(p.name.startswith(".train.json.") for p in out.parent.iterdir())  # noqa: E731

    # 1. No manifest yet: killed while the new one sits complete in its temporary file.
    assert _kill_when(_start(PAUSED_AT_FSYNC, *args), temporary)
    assert not out.exists()
    # 2. An older manifest in place (another interval): the kill leaves it untouched, byte for byte.
    older = args.copy()
    older[older.index("--interval") + 1] = "3"
    assert runner.invoke(data_app, older).exit_code == 0
    previous = out.read_bytes()
    assert _kill_when(_start(PAUSED_AT_FSYNC, *args), temporary)
    assert out.read_bytes() == previous

    assert runner.invoke(data_app, args).exit_code == 0
    assert out.read_bytes() == reference
    assert not temporary()  # the killed writers' temporary files are cleaned up by the next save


# --- kill -9 during train -------------------------------------------------------------------------


def _train_args(manifest: Path, out: Path, *extra: str) -> list[str]:
    return ["--manifest", str(manifest), "--preset", "baseline", "--out", str(out), "--size", "64",
            "--batch-size", "2", "--epochs", "2", "--workers", "0", "--device", "cpu", "--seed", "0",
            "--log-every", "1", *extra]


def _losses_by_step(run: Path) -> dict[int, float]:
    """The last logged loss of each step (a resumed run logs its re-done steps again)."""
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return {r["step"]: r["loss"] for r in records if r["kind"] == "train"}


@pytest.fixture
def one_thread():
    """One intra-op thread here and in the child: the same arithmetic in both, and on a busy
    two-core machine several times faster than two threads fighting over the cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_kill_9_during_train_then_resume_logs_the_losses_of_an_uninterrupted_run(tmp_path: Path, one_thread):
    # 1 clip x 4 triplets, batch 2: 2 steps an epoch, 2 epochs, checkpoints after each (the epoch
    # file's weights, then last.pt with Adam's state: 430 MB, the expensive part on a small machine).
    # The epoch file is written before last.pt, so a last.pt means its epoch's weights are there.
    manifest = make_manifest(make_store(tmp_path / "s.zarr", n_clips=1, n_frames=6, size=64), tmp_path / "m.json").path
    straight = tmp_path / "straight"
    assert runner.invoke(train_app, _train_args(manifest, straight)).exit_code == 0
    expected = _losses_by_step(straight)
    assert sorted(expected) == [1, 2, 3, 4]

    run = tmp_path / "run"
    code = "import sys; from prism.cli.train import main; sys.argv[0] = 'prism-train'; main()"
    proc = _start(code, *_train_args(manifest, run))
    killed = _kill_when(proc, lambda: (run / "last.pt").is_file(), timeout=120)
    assert killed, f"training finished before the kill: {proc.stderr.read().decode()[-2000:]}"
    assert (run / "checkpoints" / "stage2_epoch001.pt").is_file()
    before = _losses_by_step(run)
    assert before and max(before) < 4

    result = runner.invoke(train_app, _train_args(manifest, run, "--resume"))
    assert result.exit_code == 0, result.output
    resumed = _losses_by_step(run)
    assert sorted(resumed) == [1, 2, 3, 4]
    assert resumed == expected
    assert Store(tmp_path / "s.zarr").clip_ids() == ["clip0"]


# --- writes that fail partway ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def hk_raw(tmp_path_factory) -> Path:
    """One Hyper-Kvasir clip of 40 frames: stored at 96x96, more than one 32-frame shard."""
    raw = tmp_path_factory.mktemp("faults") / "hk"
    write_layout("hyperkvasir", raw, clips=1, frames=40, size=(160, 128))
    return raw


def _ingest_args(raw: Path, store: Path) -> list[str]:
    return ["ingest", "hyperkvasir", "--root", str(raw), "--out", str(store), "--size", "96", "--workers", "1"]


def _mount_tmpfs(folder: Path, size: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip() or done.returncode}); "
                    "the file-size-limit test covers failing writes without privileges")


def _umount(folder: Path) -> None:
    subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def _read_only_after(n_frames: int, store: Path, make_read_only: Callable[[], None], monkeypatch) -> None:
    """Make the ingest CLI's sources call `make_read_only()` after yielding `n_frames` frames,
    once the clip's frames are being written (frames may be decoded ahead of the writer)."""
    real = registry.enumerate_dataset

    def enumerate_breaking(*args, **kwargs):
        sources, notes = real(*args, **kwargs)
        cls = type(sources[0])
        original = cls.frames

        def frames(self, *a, **k):
            for i, frame in enumerate(original(self, *a, **k)):
                if i == n_frames:
                    started = store / "clips" / self.clip_id / "rgb" / "zarr.json"
                    deadline = time.monotonic() + 10
                    while not started.is_file() and time.monotonic() < deadline:
                        time.sleep(0.005)
                    make_read_only()
                yield frame

        monkeypatch.setattr(cls, "frames", frames)
        return sources, notes

    monkeypatch.setattr(registry, "enumerate_dataset", enumerate_breaking)


def _permission_bits_bind(tmp: Path) -> bool:
    """False where a read-only folder can still be written (root, with CAP_DAC_OVERRIDE)."""
    probe = tmp / "probe"
    probe.mkdir()
    os.chmod(probe, 0o555)
    try:
        (probe / "file").write_text("x")
        return False
    except PermissionError:
        return True
    finally:
        os.chmod(probe, 0o755)


def _chmod_tree(root: Path, mode: int) -> None:
    for folder in [root, *(p for p in root.rglob("*") if p.is_dir())]:
        os.chmod(folder, mode)


@pytest.mark.parametrize("how", ["chmod", "remount"])
def test_store_turning_read_only_mid_ingest_is_one_error_and_an_unfinished_clip(how, hk_raw, tmp_path, monkeypatch):
    if how == "chmod" and not _permission_bits_bind(tmp_path):
        pytest.skip("running as root: permission bits do not stop root's writes (the remount case covers it)")
    if how == "remount" and os.geteuid() != 0:
        pytest.skip("remounting read-only needs root (the chmod case covers it)")
    base = tmp_path / "mnt"
    if how == "remount":
        _mount_tmpfs(base, "64m")
    store = base / "s.zarr"
    Store(store, mode="a")  # an existing, empty store: the clip is the new thing written

    def make_read_only():
        if how == "chmod":
            _chmod_tree(store, 0o555)
        else:
            subprocess.run(["mount", "-o", "remount,ro", str(base)], check=True)

    def writable_again():
        if how == "chmod":
            _chmod_tree(store, 0o755)
        else:
            subprocess.run(["mount", "-o", "remount,rw", str(base)], check=True)

    _read_only_after(4, store, make_read_only, monkeypatch)
    try:
        result = runner.invoke(data_app, _ingest_args(hk_raw, store))
        line = assert_one_error_line(result, "failed")
        assert ("Read-only file system" if how == "remount" else "Permission denied") in line
        assert result.exit_code == 1
        opened = Store(store)
        assert opened.clip_ids() == []  # nothing that looks complete
        # The half-written group cannot be removed from a read-only store: it stays, unfinished.
        (clip_id,) = opened.all_clip_ids()
        assert opened.status(clip_id) == "writing"
        shown = runner.invoke(data_app, ["inspect", str(store), "--json"])
        assert shown.exit_code == 0, shown.output
        info = json.loads(shown.stdout)
        assert [(r["clip"], r["status"], r["frames"]) for r in info["clips"]] == [(clip_id, "writing", None)]
        assert info["complete"] == 0
        writable_again()
        monkeypatch.undo()
        rerun = runner.invoke(data_app, _ingest_args(hk_raw, store))
        assert rerun.exit_code == 0, rerun.output
        assert [Store(store).clip(c).n_frames for c in Store(store).clip_ids()] == [40]
    finally:
        if how == "chmod":
            _chmod_tree(store, 0o755)
        else:
            _umount(base)


def test_file_size_limit_mid_ingest_is_one_error_and_no_complete_clip(hk_raw, tmp_path: Path):
    # RLIMIT_FSIZE binds root too and needs no privilege: the first 32-frame shard (~200 KB) is
    # refused with EFBIG, as a full disk or quota would refuse it, after the clip was begun.
    resource = pytest.importorskip("resource")
    store = tmp_path / "s.zarr"

    def limit_file_size():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of being killed
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, resource.RLIM_INFINITY))

    proc = _start(PRISM_DATA, *_ingest_args(hk_raw, store), preexec_fn=limit_file_size)
    _, stderr = proc.communicate(timeout=120)
    lines = [line for line in stderr.decode().splitlines() if line.strip()]
    assert proc.returncode == 1, stderr.decode()
    assert lines[-1].startswith("error: clip hyperkvasir-") and "File too large" in lines[-1], lines[-3:]
    assert sum(line.startswith("error:") for line in lines) == 1 and "Traceback" not in stderr.decode()
    assert Store(store).clip_ids() == []


def test_full_disk_during_maps_keeps_the_clip_and_hides_the_half_written_maps(tmp_path: Path):
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    base = tmp_path / "mnt"
    _mount_tmpfs(base, "4m")
    try:
        store = base / "s.zarr"
        make_sampling_store(store, {"a": 48}, maps=(), size=(96, 96))
        filler = base / "filler"
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
        try:  # fill the file system to the last block
            while os.write(fd, b"\0" * 4096):
                pass
        except OSError:
            pass
        finally:
            os.close(fd)
        result = runner.invoke(data_app, ["maps", "--store", str(store)])
        line = assert_one_error_line(result, str(base))
        assert "No space left on device" in line and result.exit_code == 1
        clip = Store(store).clip("a")  # the clip's frames are untouched and still complete
        assert not clip.has("edge") and not clip.has("lum")
        assert Store(store).clip_ids() == ["a"] and clip.read("rgb").shape == (48, 96, 96, 3)
        filler.unlink()
        assert runner.invoke(data_app, ["maps", "--store", str(store)]).exit_code == 0
        assert Store(store).clip("a").has("edge") and Store(store).clip("a").has("lum")
    finally:
        _umount(base)


# --- a corrupt chunk ------------------------------------------------------------------------------


def _corrupt_frame(store: Path, clip_id: str, name: str, frame: int, shard_frames: int = 32) -> None:
    """Overwrite the compressed bytes of one frame's chunk inside its shard (index at the end)."""
    shard = store / "clips" / clip_id / name / "c" / str(frame // shard_frames)
    while shard.is_dir():  # c/<shard>/0/0[/0]: the other axes have one shard each
        shard = shard / "0"
    data = bytearray(shard.read_bytes())
    index = np.frombuffer(bytes(data[-(16 * shard_frames + 4):-4]), dtype="<u8").reshape(shard_frames, 2)
    offset, nbytes = (int(v) for v in index[frame % shard_frames])
    data[offset:offset + nbytes] = b"\xff" * nbytes
    shard.write_bytes(bytes(data))


@pytest.fixture
def corrupt_store(tmp_path: Path) -> tuple[Path, Path]:
    store = make_store(tmp_path / "s.zarr", n_clips=1, n_frames=6, size=64)
    manifest = make_manifest(store, tmp_path / "m.json").path
    _corrupt_frame(store.path, "clip0", "rgb", 3)
    return store.path, manifest


def test_a_corrupt_chunk_is_named_by_export_maps_and_the_training_dataset(corrupt_store, tmp_path: Path):
    store, manifest = corrupt_store
    where = "clip clip0, array rgb, frame 3: cannot be read"
    exported = runner.invoke(data_app, ["export", "--store", str(store), "--out", str(tmp_path / "x.h5")])
    assert exported.exit_code == 2 and where in assert_one_error_line(exported, str(store))
    assert not (tmp_path / "x.h5").exists() and not list(tmp_path.glob("x.h5*"))
    dataset = ManifestDataset(load_manifest(manifest), maps=("edge", "lum"))
    dataset[0]  # frames 0, 1, 2: readable
    # The dataset reads a sample's frames together and names the damaged one.
    with pytest.raises(StoreError, match=re.escape(where)) as caught:
        dataset[1]  # frames 1, 2, 3
    assert "\n" not in str(caught.value)
    # Last: a failed maps run leaves its half-made arrays invisible, so the manifest no longer loads.
    maps = runner.invoke(data_app, ["maps", "--store", str(store), "--overwrite"])
    assert maps.exit_code == 1 and where in assert_one_error_line(maps, "clip clip0")
    assert not Store(store).clip("clip0").has("edge")


def test_a_corrupt_chunk_read_in_a_dataloader_worker_is_still_one_line(corrupt_store, tmp_path: Path):
    # torch re-raises a worker's exception with the worker's traceback inside its message, and
    # an unclosed worker makes multiprocessing warn at exit: neither may follow the error line.
    _, manifest = corrupt_store
    code = "import sys; from prism.cli.train import main; sys.argv[0] = 'prism-train'; main()"
    proc = _start(code, "--manifest", str(manifest), "--preset", "baseline", "--out", str(tmp_path / "run"),
                  "--batch-size", "2", "--epochs", "1", "--workers", "1", "--device", "cpu")
    _, stderr = proc.communicate(timeout=180)
    text = stderr.decode()
    lines = [line for line in text.splitlines() if line.strip()]
    assert proc.returncode == 2, text[-3000:]
    assert lines[-1].startswith("error: ") and "clip clip0, array rgb, frame" in lines[-1], text[-3000:]
    assert sum(line.startswith("error:") for line in lines) == 1 and "Traceback" not in text, text[-3000:]
