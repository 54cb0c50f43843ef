"""prism-data maps: resumable per clip and map, provenance recorded, masked by the valid mask."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from prism.cli.data import app
from prism.core.errors import PrismError
from prism.pipeline.maps.extractors import Extractor
from prism.pipeline.maps.run import (
    MapsRequest,
    build_extractors,
    maps_for_clip,
    quantised_maps,
    run_maps,
    valid_scale,
)
from prism.pipeline.store import Store


def _store(tmp_path: Path, n_clips: int = 2, n_frames: int = 5) -> Path:
    path = tmp_path / "s.zarr"
    store = Store(path, mode="a")
    rng = np.random.default_rng(0)
    valid = np.zeros((48, 64), np.uint8)
    valid[4:44, 6:58] = 1
    for c in range(n_clips):
        writer = store.begin_clip(f"clip{c}", {"K": np.eye(3), "source_hash": str(c)})
        rgb = writer.frame_array("rgb", (48, 64, 3), np.uint8)
        base = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        for i in range(n_frames):
            rgb.append(np.roll(base, i, axis=1) * valid[..., None])
        writer.static_array("valid", valid)
        writer.finish()
    return path


def test_maps_are_written_masked_with_provenance(tmp_path: Path):
    path = _store(tmp_path)
    results = run_maps(path, MapsRequest(), Store(path).clip_ids())
    assert [r.written for r in results] == [["edge", "lum"], ["edge", "lum"]]
    clip = Store(path).clip("clip0")
    edge, lum, valid = clip.read("edge"), clip.read("lum"), clip.read("valid")
    assert edge.shape == lum.shape == (5, 48, 64) and edge.dtype == np.uint8
    assert not edge[:, valid == 0].any() and not lum[:, valid == 0].any()
    assert lum[:, valid == 1].max() > 200  # normalised: the brightest shading is near 1
    info = clip.attrs["arrays"]["edge"]
    assert info["extractor"] == "classical-edges/2" and info["learned"] is False
    assert info["encoding"].startswith("uint8")


def _plain_rule(extractor, frames, valid) -> np.ndarray:
    """The stored encoding step by step: the extractor's masked [0, 1] maps, x 255, round half to even."""
    scaled = np.multiply(extractor(frames, valid), 255.0, dtype=np.float32)
    return np.rint(scaled, out=scaled).astype(np.uint8)


def test_quantised_maps_equal_the_plain_rule_byte_for_byte():
    """The fused masking and quantisation give what clip -> mask -> x 255 -> round gives, on
    values outside [0, 1], exact halves (0.5 / 255 rounds to even) and float64 output."""
    rng = np.random.default_rng(3)
    valid = (rng.random((20, 24)) > 0.3).astype(np.uint8)
    raw = rng.normal(0.5, 0.6, (3, 20, 24))
    raw[0, :4, :4] = (np.arange(16).reshape(4, 4) + 0.5) / 255.0  # exact halves at 1/255 steps
    frames = np.zeros((3, 20, 24, 3), np.uint8)
    for dtype in (np.float32, np.float64):
        output = raw.astype(dtype)  # the same array every call, as a caching extractor might return
        extractor = Extractor("edge", {}, lambda f, v, out=output: out)
        expected = _plain_rule(extractor, frames, valid)
        got = quantised_maps(extractor, frames, valid, valid_scale(valid))
        assert got.dtype == np.uint8 and np.array_equal(got, expected)
        assert not got[:, valid == 0].any() and got.max() == 255
        assert np.array_equal(output, raw.astype(dtype))  # the extractor's output is not changed


def test_rerun_skips_what_is_done_and_other_extractor_needs_overwrite(tmp_path: Path):
    path = _store(tmp_path)
    run_maps(path, MapsRequest(), Store(path).clip_ids())
    again = run_maps(path, MapsRequest(), Store(path).clip_ids())
    assert all(r.skipped == ["edge", "lum"] and not r.written for r in again)

    constant = Extractor("edge", {"extractor": "constant/1"}, lambda f, v: np.full(f.shape[:3], 0.5, np.float32))
    store = Store(path, mode="a")
    with pytest.raises(PrismError, match="--overwrite"):
        maps_for_clip(store, "clip0", [constant], batch_size=2, overwrite=False)
    maps_for_clip(store, "clip0", [constant], batch_size=2, overwrite=True)
    clip = Store(path).clip("clip0")
    assert clip.attrs["arrays"]["edge"]["extractor"] == "constant/1"
    assert set(np.unique(clip.read("edge"))) == {0, 128}  # 0.5 inside the valid mask, 0 outside


def test_interrupted_map_is_invisible_and_rerun_completes_it(tmp_path: Path):
    path = _store(tmp_path, n_clips=1)
    store = Store(path, mode="a")
    writer = store.begin_array("clip0", "edge", (48, 64), np.uint8)
    writer.append(np.zeros((48, 64), np.uint8))  # killed here
    assert not Store(path).clip("clip0").has("edge")
    run_maps(path, MapsRequest(lum=None), ["clip0"])
    straight = _store(tmp_path / "other", n_clips=1)
    run_maps(straight, MapsRequest(lum=None), ["clip0"])
    np.testing.assert_array_equal(Store(path).clip("clip0").read("edge"), Store(straight).clip("clip0").read("edge"))


def test_two_workers_give_the_same_maps_as_one(tmp_path: Path):
    one, two = _store(tmp_path / "a", n_clips=3), _store(tmp_path / "b", n_clips=3)
    run_maps(one, MapsRequest(), Store(one).clip_ids(), workers=1)
    run_maps(two, MapsRequest(), Store(two).clip_ids(), workers=2)
    for clip_id in Store(one).clip_ids():
        for name in ("edge", "lum"):
            np.testing.assert_array_equal(Store(one).clip(clip_id).read(name), Store(two).clip(clip_id).read(name))


def test_learned_extractor_without_weights_is_refused_before_any_work(tmp_path: Path):
    with pytest.raises(PrismError, match="needs weights"):
        build_extractors(MapsRequest(edges="dexined"))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--edges", "sobel"], "unknown extractor 'sobel'"),
        (["--lum", "lumnet:/nonexistent/w.pth"], "weights file for --lum not found"),
        (["--edge-output", "max"], "expected mean or fused"),
        (["--shard", "2/2"], "need 0 <= K < N"),
    ],
)
def test_cli_bad_options_give_one_clear_line(tmp_path: Path, args: list[str], message: str):
    path = _store(tmp_path, n_clips=1)
    result = CliRunner().invoke(app, ["maps", "--store", str(path), *args])
    assert result.exit_code == 2
    assert message in result.output


def _failing_maps(monkeypatch, error: Exception) -> None:
    from prism.pipeline.maps import run as run_module

    def fail(store, clip_id, *args):
        raise error

    monkeypatch.setattr(run_module, "maps_for_clip", fail)


def test_cli_names_each_failed_clip_once_and_advises_no_rerun_for_bad_input(tmp_path: Path, monkeypatch):
    from prism.core.errors import InputError

    path = _store(tmp_path, n_clips=2)
    _failing_maps(monkeypatch, InputError("rgb", "frame 3: cannot be read"))
    result = CliRunner().invoke(app, ["maps", "--store", str(path)])
    assert result.exit_code == 1
    assert result.stdout.splitlines()[-1] == "maps: 2 clips, 0 written, 0 already done, 2 failed"
    assert [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("maps:")] == [
        "  failed clip0: rgb: frame 3: cannot be read", "  failed clip1: rgb: frame 3: cannot be read",
        "error: 2 of 2 clips failed (each named above)"]  # the bar's lines start with maps:
    assert result.output.count("cannot be read") == 2


def test_cli_puts_one_failed_clips_reason_in_the_error_line_and_advises_a_rerun_after_io(tmp_path: Path,
                                                                                           monkeypatch):
    path = _store(tmp_path, n_clips=1)
    _failing_maps(monkeypatch, OSError(28, "No space left on device"))
    result = CliRunner().invoke(app, ["maps", "--store", str(path)])
    assert result.exit_code == 1
    assert result.stdout.splitlines()[-1] == "maps: 1 clip, 0 written, 0 already done, 1 failed"
    error = f"error: clip clip0: {path}: cannot write the maps (No space left on device); rerun the same command"
    assert result.stderr.splitlines()[-1] == error + " to retry (finished maps are kept)"
    assert result.output.count("No space left on device") == 1


def test_cli_shards_cover_the_store_once(tmp_path: Path):
    path = _store(tmp_path, n_clips=3)
    for k in range(2):
        result = CliRunner().invoke(app, ["maps", "--store", str(path), "--shard", f"{k}/2", "--lum", "none"])
        assert result.exit_code == 0, result.output
    store = Store(path)
    assert all(store.clip(c).has("edge") and not store.clip(c).has("lum") for c in store.clip_ids())


def _long_clip(tmp_path: Path, n_frames: int) -> Path:
    path = tmp_path / "long.zarr"
    store = Store(path, mode="a")
    writer = store.begin_clip("clip0", {"K": np.eye(3), "source_hash": "0"})
    rgb = writer.frame_array("rgb", (4, 6, 3), np.uint8)
    for i in range(n_frames):
        rgb.append(np.full((4, 6, 3), i, np.uint8))  # each frame holds its own index
    writer.finish()
    return path


@pytest.mark.parametrize("device", ["cpu", "cuda"])  # "cuda" (a label here) takes the I/O-thread path
def test_maps_of_a_clip_longer_than_a_read_block_stay_in_frame_order(tmp_path: Path, device: str):
    path = _long_clip(tmp_path, 70)  # 2 blocks of 33 frames (batch 3) plus a partial one
    echo = Extractor("edge", {"extractor": "echo/1", "device": device}, lambda f, v: f[..., 0] / np.float32(255))
    seen: list[int] = []
    result = maps_for_clip(Store(path, mode="a"), "clip0", [echo], batch_size=3, overwrite=False, on_frames=seen.append)
    assert result.written == ["edge"] and sum(seen) == 70 and max(seen) == 3
    edge = Store(path).clip("clip0").read("edge")
    np.testing.assert_array_equal(edge[:, 0, 0], np.arange(70))


@pytest.mark.parametrize("device", ["cpu", "cuda"])
def test_an_extractor_failing_mid_clip_leaves_no_visible_map(tmp_path: Path, device: str):
    path = _long_clip(tmp_path, 70)

    def fails_late(frames, valid):
        if frames[0, 0, 0, 0] >= 40:
            raise PrismError("extractor broke at frame 40")
        return np.zeros(frames.shape[:3], np.float32)

    broken = Extractor("edge", {"extractor": "x", "device": device}, fails_late)
    with pytest.raises(PrismError, match="frame 40"):
        maps_for_clip(Store(path, mode="a"), "clip0", [broken], 4, False)
    assert not Store(path).clip("clip0").has("edge")


def test_ctrl_c_stops_the_workers_at_their_next_block_and_no_map_looks_complete(tmp_path: Path):
    # 3 clips x 96 frames of 288x288: seconds of classical maps per clip; Ctrl-C (to this
    # process) as the first map array appears. Workers stop within a block of frames, start no
    # queued clip, and leave no map that says complete.
    import multiprocessing
    import os
    import signal
    import threading
    import time

    path = tmp_path / "s.zarr"
    store = Store(path, mode="a")
    rng = np.random.default_rng(3)
    for c in range(3):
        writer = store.begin_clip(f"clip{c}", {"K": np.eye(3), "source_hash": str(c)})
        rgb = writer.frame_array("rgb", (288, 288, 3), np.uint8)
        base = rng.integers(0, 256, (288, 288, 3), dtype=np.uint8)
        for i in range(96):
            rgb.append(np.roll(base, i, axis=1))
        writer.finish()

    def interrupt_when_a_map_begins() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any((path / "clips").glob("*/edge/zarr.json")):
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=interrupt_when_a_map_begins, daemon=True).start()
    frames = []
    with pytest.raises(KeyboardInterrupt):
        run_maps(path, MapsRequest(), Store(path).clip_ids(), workers=2, on_frames=frames.append)
    deadline = time.monotonic() + 30
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not multiprocessing.active_children()
    after = Store(path)
    assert not [c for c in after.clip_ids() if after.clip(c).has("edge") or after.clip(c).has("lum")]
    assert sum(frames) < 3 * 96


def test_with_workers_progress_arrives_per_batch_not_per_clip(tmp_path: Path):
    path = _store(tmp_path, n_clips=2, n_frames=20)
    counts: list[int] = []
    run_maps(path, MapsRequest(batch_size=4), Store(path).clip_ids(), workers=2, on_frames=counts.append)
    assert counts == [4] * 10  # 2 clips x 20 frames, in batches of 4 (was one count per worker's share)
    again: list[int] = []
    run_maps(path, MapsRequest(batch_size=4), Store(path).clip_ids(), workers=2, on_frames=again.append)
    assert again == [20, 20]  # maps already made: each clip's frames at once, the bar still ends full
