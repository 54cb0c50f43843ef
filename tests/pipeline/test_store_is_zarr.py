"""A store written directly (shard files, small arrays, metadata documents) is the store Zarr
writes: every file byte for byte, and every array, read back with Zarr's own reader, has Zarr's
metadata and the values written. Kept beside the zarr pin in pyproject.toml: these tests are
what a wider pin must pass."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import zarr
from packaging.specifiers import SpecifierSet
from packaging.version import Version

import prism.pipeline.small_arrays as small_arrays
import prism.pipeline.store as store_module
from prism.pipeline.shard_files import ShardFiles
from prism.pipeline.store import Store
from tests.conftest import REPO

H, W, N, SHARD = 12, 10, 10, 4  # 10 frames in shards of 4: two full shards and a partial one
EMPTY_FRAME = 5  # all zero (the fill value) in every frame array: a chunk Zarr still writes


def _frames(shape, dtype, seed) -> np.ndarray:
    rng = np.random.default_rng(seed)
    values = rng.uniform(5, 90, (N, *shape)) if np.dtype(dtype).kind == "f" else rng.integers(0, 4, (N, *shape)) * 60
    values = values.astype(dtype)
    values[EMPTY_FRAME] = 0
    return values


def _write_store(path: Path) -> dict[tuple[str, str], np.ndarray]:
    """Every kind of array the store writes, as ingest and maps write them; returns {(clip, array): values}."""
    store = Store(path, "a")
    written: dict[tuple[str, str], np.ndarray] = {}
    # A clip as ingest writes it: colour uncompressed, depth float32 through shuffled lz4, label
    # maps uint8 through lz4, then its small arrays; the lengths and attributes at finish.
    writer = store.begin_clip("full", {"dataset": "c3vd", "K": np.eye(3), "source_hash": "h", "fps": 25.0})
    frame_arrays = {"rgb": ((H, W, 3), np.uint8, False), "depth": ((H, W), np.float32, True),
                    "occlusion": ((H, W), np.uint8, True), "edge_label": ((H, W), np.uint8, True)}
    for seed, (name, (shape, dtype, compress)) in enumerate(frame_arrays.items()):
        values = _frames(shape, dtype, seed)
        array = writer.frame_array(name, shape, dtype, shard_frames=SHARD, compress=compress)
        for frame in values:
            array.append(frame)
        written["full", name] = values
    valid = np.ones((H, W), np.uint8)
    valid[:2] = 0
    poses = np.random.default_rng(9).normal(size=(N, 4, 4))
    for name, values in (("valid", valid), ("frame_index", np.arange(3, 3 + N, dtype=np.int64)), ("pose", poses)):
        writer.static_array(name, values)
        written["full", name] = values
    writer.finish({"frozen": [EMPTY_FRAME], "valid_mask": {"rule": "test"}})
    # Maps added to the complete clip, sized up front: one finished, one interrupted after its
    # first shard (its other shards never written: they read as the fill value).
    edge = _frames((H, W), np.uint8, 7)
    maps = store.begin_array("full", "edge", (H, W), np.uint8, shard_frames=SHARD)
    for frame in edge:
        maps.append(frame)
    store.finish_array("full", "edge", maps, {"extractor": "classical"})
    written["full", "edge"] = edge
    lum = _frames((H, W), np.uint8, 8)
    interrupted = store.begin_array("full", "lum", (H, W), np.uint8, shard_frames=SHARD)
    for frame in lum[:SHARD + 1]:  # one shard written, one frame still buffered when it stopped
        interrupted.append(frame)
    written["full", "lum"] = np.concatenate([lum[:SHARD], np.zeros_like(lum[SHARD:])])
    # A clip of no frames: arrays that are metadata only (no chunk, or no chunk because every
    # value is the fill value).
    bare = store.begin_clip("bare", {"dataset": "synthetic", "K": np.eye(3)})
    for name, (shape, dtype, compress) in frame_arrays.items():
        bare.frame_array(name, shape, dtype, shard_frames=SHARD, compress=compress)
        written["bare", name] = np.zeros((0, *shape), dtype)
    for name, values in (("valid", np.zeros((H, W), np.uint8)), ("frame_index", np.zeros(0, np.int64)),
                         ("pose", np.zeros((0, 4, 4)))):
        bare.static_array(name, values)
        written["bare", name] = values
    bare.finish({})
    return written


def _spy(monkeypatch, module, name: str, calls: list) -> None:
    real = getattr(module, name)

    def wrapper(*args, **kwargs):
        result = real(*args, **kwargs)
        calls.append((name, result))
        return result

    monkeypatch.setattr(module, name, wrapper)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """The same store written twice: directly where the store can (the default), and only
    through Zarr's API (every direct path turned off)."""
    root = tmp_path_factory.mktemp("stores")
    with pytest.MonkeyPatch.context() as patch:
        direct_calls: list = []
        for module, name in ((store_module, "grow_array"), (store_module, "set_group_attributes"),
                             (small_arrays, "write_whole_array")):
            _spy(patch, module, name, direct_calls)
        _spy(patch, ShardFiles, "write", direct_calls)
        written = _write_store(root / "direct.zarr")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ShardFiles, "for_array", classmethod(lambda cls, array, for_writing=True: None))
        for module, name in ((store_module, "grow_array"), (store_module, "set_group_attributes"),
                             (small_arrays, "write_whole_array")):
            patch.setattr(module, name, lambda *args, **kwargs: False)
        assert _write_store(root / "zarr.zarr").keys() == written.keys()
    return root / "direct.zarr", root / "zarr.zarr", written, direct_calls


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_every_direct_path_was_taken(stores):
    *_, calls = stores
    taken = {name for name, result in calls if result is not False}
    assert taken == {"write", "grow_array", "set_group_attributes", "write_whole_array"}
    # 4 frame arrays x 3 shards, 3 of the finished map, 1 of the interrupted one
    assert sum(1 for name, _ in calls if name == "write") == 4 * 3 + 3 + 1
    # Written directly: the 3 small arrays of the full clip and the bare clip's all-fill-value
    # valid mask; its empty frame_index and pose are Zarr's to write.
    assert [result for name, result in calls if name == "write_whole_array"] == [True] * 4 + [False] * 2


def test_every_file_is_byte_for_byte_the_file_zarr_writes(stores):
    direct, through_zarr, written, _ = stores
    ours, theirs = _files(direct), _files(through_zarr)
    assert sorted(ours) == sorted(theirs)
    assert [key for key in ours if ours[key] != theirs[key]] == []
    # What the comparison covered: shards (full, partial, of an interrupted map), one-chunk
    # small arrays, and metadata documents of arrays with no chunk at all.
    shards = {key.rsplit("/c/", 1)[0] for key in ours if "/c/" in key}
    assert shards == {f"clips/full/{name}" for clip, name in written if clip == "full"}
    assert sum(1 for key in ours if key.startswith("clips/full/lum/c/")) == 1
    assert not any(key.startswith("clips/bare/") and "/c/" in key for key in ours)


def _node(path: Path) -> dict:
    return json.loads((path / "zarr.json").read_bytes())


@pytest.mark.parametrize("clip, name", [
    ("full", "rgb"), ("full", "depth"), ("full", "occlusion"), ("full", "edge_label"), ("full", "valid"),
    ("full", "frame_index"), ("full", "pose"), ("full", "edge"), ("full", "lum"),
    ("bare", "rgb"), ("bare", "depth"), ("bare", "valid"), ("bare", "frame_index"), ("bare", "pose"),
])
def test_zarr_reads_each_array_with_its_own_metadata_and_the_values_written(stores, clip, name):
    direct, through_zarr, written, _ = stores
    ours = zarr.open_array(str(direct / "clips" / clip / name), mode="r")
    theirs = zarr.open_array(str(through_zarr / "clips" / clip / name), mode="r")
    assert ours.metadata.to_dict() == theirs.metadata.to_dict()
    expected = written[clip, name]
    assert (ours.shape, ours.dtype, ours.fill_value) == (expected.shape, expected.dtype, 0)
    assert (ours.chunks, ours.shards) == (theirs.chunks, theirs.shards)
    document = _node(direct / "clips" / clip / name)
    assert document == _node(through_zarr / "clips" / clip / name)
    assert (document["zarr_format"], document["node_type"], document["shape"]) == (3, "array", list(expected.shape))
    values = ours[...]
    assert values.dtype == expected.dtype
    np.testing.assert_array_equal(values, expected)
    np.testing.assert_array_equal(theirs[...], expected)
    if ours.ndim >= 2 and ours.shards is not None:
        # The store's own reader of shard files agrees with Zarr's on every run of frames.
        files = ShardFiles.for_array(ours, for_writing=False)
        assert files is not None
        for start, stop in [(0, len(expected)), (SHARD - 1, SHARD + 2), (len(expected) - 1, len(expected))]:
            if 0 <= start < stop <= len(expected):
                np.testing.assert_array_equal(files.read(start, stop, len(expected)), ours[start:stop])


def test_group_attributes_read_by_zarr_are_the_ones_zarr_writes(stores):
    direct, through_zarr, _, _ = stores
    for clip in ("full", "bare"):
        ours = dict(zarr.open_group(str(direct / "clips" / clip), mode="r").attrs)
        assert ours == dict(zarr.open_group(str(through_zarr / "clips" / clip), mode="r").attrs)
        assert ours["status"] == "complete"
    attrs = dict(zarr.open_group(str(direct / "clips" / "full"), mode="r").attrs)
    assert attrs["n_frames"] == N and attrs["frozen"] == [EMPTY_FRAME]
    assert attrs["arrays"]["edge"] == {"extractor": "classical", "status": "complete"}
    assert attrs["arrays"]["lum"] == {"status": "writing"}


def test_the_zarr_these_tests_ran_against_is_inside_the_pin():
    # The direct writer's format was checked against the zarr versions in the pin; a zarr
    # outside it must first pass these tests (then widen the pin).
    dependencies = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    (pin,) = [d for d in dependencies if d.replace(" ", "").startswith("zarr") and not d.startswith("zarr-")]
    spec = SpecifierSet(pin.removeprefix("zarr"))
    assert Version(zarr.__version__) in spec, f"zarr {zarr.__version__} is outside the tested pin {pin!r}"
    upper = [s for s in spec if s.operator == "<"]
    assert upper, f"{pin!r}: the pin needs an upper bound (the next minor release is untested)"
    lower = [s for s in spec if s.operator == ">="]
    assert lower and Version(upper[0].version) <= Version(
        f"{Version(lower[0].version).major}.{Version(lower[0].version).minor + 1}"), pin
