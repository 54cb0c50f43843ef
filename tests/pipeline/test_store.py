"""The store: round trips, visibility of unfinished clips and arrays, fingerprints, corrupt chunks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from prism.pipeline.store import STORE_SCHEMA, Store, StoreError


def _write_clip(store: Store, clip_id: str, n: int, source_hash: str = "h", shard_frames: int = 4) -> np.ndarray:
    rng = np.random.default_rng(abs(hash(clip_id)) % 2**32)
    frames = rng.integers(0, 256, size=(n, 12, 10, 3), dtype=np.uint8)
    writer = store.begin_clip(
        clip_id, {"dataset": "synthetic", "K": np.eye(3), "source_hash": source_hash}, overwrite=True
    )
    rgb = writer.frame_array("rgb", (12, 10, 3), np.uint8, shard_frames=shard_frames)
    for frame in frames:
        rgb.append(frame)
    writer.static_array("frame_index", np.arange(n, dtype=np.int64))
    writer.finish({"fps": 25.0})
    return frames


def test_frames_round_trip_across_partial_shards(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    frames = _write_clip(store, "a", n=10, shard_frames=4)  # 2 full shards + a partial one
    clip = Store(tmp_path / "s.zarr").clip("a")
    assert clip.n_frames == 10
    assert clip.array("rgb").shape == (10, 12, 10, 3)
    np.testing.assert_array_equal(clip.read("rgb"), frames)
    np.testing.assert_array_equal(clip.read("rgb", [9, 0, 4]), frames[[9, 0, 4]])
    np.testing.assert_array_equal(clip.read("frame_index"), np.arange(10))


def test_a_streamed_array_records_its_length_once_when_closed(tmp_path: Path, monkeypatch):
    # Each shape change is a metadata rewrite (milliseconds through Zarr); a long video has
    # hundreds of shards, so the length is written once, at the end, directly.
    import prism.pipeline.store as store_module

    resizes = []
    original = zarr.Array.resize
    monkeypatch.setattr(zarr.Array, "resize", lambda self, shape: (resizes.append(shape), original(self, shape))[1])
    real_grow = store_module.grow_array
    monkeypatch.setattr(store_module, "grow_array", lambda array, n: (resizes.append((n, *array.shape[1:])),
                                                                      real_grow(array, n))[1])
    store = Store(tmp_path / "s.zarr", mode="a")
    writer = store.begin_clip("a", {}, overwrite=True)
    rgb = writer.frame_array("rgb", (6, 5, 3), np.uint8, shard_frames=4, compress=False)
    frames = np.random.default_rng(1).integers(0, 256, size=(41, 6, 5, 3), dtype=np.uint8)
    for frame in frames:
        rgb.append(frame)
    assert resizes == []
    writer.finish({})
    assert resizes == [(41, 6, 5, 3)]
    clip = Store(tmp_path / "s.zarr").clip("a")
    assert clip.array("rgb").shape == (41, 6, 5, 3)
    np.testing.assert_array_equal(clip.read("rgb"), frames)
    np.testing.assert_array_equal(clip.read("rgb", [40, 3, 4]), frames[[40, 3, 4]])


def test_uncompressed_frames_are_stored_as_their_bytes(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    writer = store.begin_clip("a", {}, overwrite=True)
    flat = np.full((1, 16, 16, 3), 9, np.uint8)  # lz4 would shrink this to a few bytes
    for name, compress in (("raw", False), ("packed", True)):
        array = writer.frame_array(name, (16, 16, 3), np.uint8, shard_frames=4, compress=compress)
        array.append(flat[0])
    writer.finish({})
    folder = Store(tmp_path / "s.zarr").clip("a").folder
    sizes = {name: sum(p.stat().st_size for p in (folder / name / "c").rglob("*") if p.is_file())
             for name in ("raw", "packed")}
    index = 4 * 16 + 4  # (offset, length) uint64 per chunk of the shard, and its crc32c
    assert sizes["raw"] == flat.nbytes + index  # the frame's bytes, then the shard's index
    shard = next(p for p in (folder / "raw" / "c").rglob("*") if p.is_file()).read_bytes()
    assert shard[:flat.nbytes] == flat.tobytes()
    assert sizes["packed"] < flat.nbytes // 4
    np.testing.assert_array_equal(Store(tmp_path / "s.zarr").clip("a").read("raw"), flat)


def test_root_records_schema_and_reader_rejects_other_schemas(tmp_path: Path):
    Store(tmp_path / "s.zarr", mode="a")
    assert zarr.open_group(str(tmp_path / "s.zarr"), mode="r").attrs["schema"] == STORE_SCHEMA
    zarr.open_group(str(tmp_path / "other.zarr"), mode="w").attrs["schema"] = "something/9"
    with pytest.raises(StoreError, match="something/9"):
        Store(tmp_path / "other.zarr")


def test_missing_store_is_a_clear_error(tmp_path: Path):
    with pytest.raises(StoreError, match="no prism store"):
        Store(tmp_path / "nowhere.zarr")


def test_unfinished_clip_is_invisible_and_restarting_replaces_it(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    writer = store.begin_clip("a", {"source_hash": "h"})
    rgb = writer.frame_array("rgb", (4, 4, 3), np.uint8, shard_frames=2)
    for _ in range(5):
        rgb.append(np.ones((4, 4, 3), np.uint8))
    # Interrupted here: nothing finished.
    assert store.status("a") == "writing"
    assert store.clip_ids() == []
    with pytest.raises(StoreError, match="not complete"):
        store.clip("a")
    _write_clip(store, "a", n=3)
    assert store.clip_ids() == ["a"]
    assert store.clip("a").n_frames == 3


def test_complete_clip_is_not_rewritten_without_overwrite(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=3)
    with pytest.raises(StoreError, match="overwrite"):
        store.begin_clip("a", {})
    writer = store.begin_clip("a", {}, overwrite=True)
    assert store.clip_ids() == []  # the old one is gone until the new one is finished
    writer.frame_array("rgb", (2, 2, 3), np.uint8).append(np.zeros((2, 2, 3), np.uint8))
    writer.finish()
    assert store.clip("a").n_frames == 1


def test_frame_arrays_of_unequal_length_refuse_to_finish(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    writer = store.begin_clip("a", {})
    writer.frame_array("rgb", (2, 2, 3), np.uint8).append(np.zeros((2, 2, 3)))
    writer.frame_array("depth", (2, 2), np.float32)
    with pytest.raises(Exception, match="unequal lengths"):
        writer.finish()
    assert store.clip_ids() == []


def test_frame_of_wrong_shape_names_the_array(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    rgb = store.begin_clip("a", {}).frame_array("rgb", (2, 2, 3), np.uint8)
    with pytest.raises(Exception, match=r"rgb.*expected \(2, 2, 3\)"):
        rgb.append(np.zeros((3, 2, 3)))


def test_added_array_is_invisible_until_finished(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=5)
    writer = store.begin_array("a", "edge", (12, 10), np.uint8)
    for i in range(5):
        writer.append(np.full((12, 10), i, np.uint8))
    assert not store.clip("a").has("edge")
    assert "edge" not in store.clip("a").array_names()
    store.finish_array("a", "edge", writer, {"extractor": "classical"})
    clip = Store(tmp_path / "s.zarr").clip("a")
    assert clip.has("edge")
    assert clip.attrs["arrays"]["edge"]["extractor"] == "classical"
    np.testing.assert_array_equal(clip.read("edge", 3), np.full((12, 10), 3))


def test_status_and_has_read_the_metadata_files_and_name_a_damaged_one(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=5)
    _write_clip(store, "b", n=3)
    assert store.status("a") == "complete" and store.status("nope") is None
    clip = store.clip("a")
    assert clip.has("rgb") and clip.has("frame_index") and not clip.has("depth") and not clip.has("rgb/c")
    assert not any(clip.has(odd) for odd in ("", ".", ".."))  # '..' would be the clips group itself
    assert clip.array_names() == ["frame_index", "rgb"]
    assert clip.array("rgb") is clip.array("rgb")  # opened once
    meta = tmp_path / "s.zarr" / "clips" / "b" / "zarr.json"
    meta.write_text("{oops")
    with pytest.raises(StoreError, match=r"clips/b/zarr.json: not a readable Zarr group"):
        store.status("b")
    meta.write_text('{"zarr_format": 3, "node_type": "array"}')
    with pytest.raises(StoreError, match=r"clips/b/zarr.json: not a Zarr group \(node_type 'array'\)"):
        store.clip("b")
    assert store.status("a") == "complete"  # the other clip is untouched
    _write_clip(store, "b", n=2)  # a writer (ingest's rerun) replaces the damaged group
    assert store.status("b") == "complete" and store.clip("b").n_frames == 2


def test_added_array_of_wrong_length_is_refused(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=5)
    writer = store.begin_array("a", "edge", (12, 10), np.uint8)
    writer.append(np.zeros((12, 10)))
    with pytest.raises(StoreError, match="1 frames, expected 5"):
        store.finish_array("a", "edge", writer, {})
    assert not store.clip("a").has("edge")


def test_fingerprint_tracks_ids_lengths_and_source_hashes(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=4, source_hash="x")
    _write_clip(store, "b", n=4, source_hash="y")
    first = store.fingerprint()
    assert first == Store(tmp_path / "s.zarr").fingerprint()
    assert store.fingerprint(["a"]) != first
    store.begin_clip("b", {}, overwrite=True)
    assert store.fingerprint() != first  # b unfinished: not counted
    _write_clip(store, "b", n=4, source_hash="z")  # same length, changed source
    assert store.fingerprint() != first
    _write_clip(store, "b", n=5, source_hash="y")  # same source, other length
    assert store.fingerprint() != first
    _write_clip(store, "b", n=4, source_hash="y")
    assert store.fingerprint() == first


_PINHOLE = {"model": "pinhole", "width": 10, "height": 12, "fx": 6.4, "fy": 6.4, "cx": 4.5, "cy": 5.5, "k1": 0.0}
#: What ingest records of a clip's recipe (the attribute names of `pipeline/ingest.py`).
_RECIPE_ATTRS = {
    "size": [12, 10], "crop": [0, 0, 20, 24], "camera": {**_PINHOLE, "k1": -0.42}, "target_camera": _PINHOLE,
    "options": {"size": 12, "crop": "center", "max_frames": None, "target_fps": None, "camera": None,
                "target": "paper"},
    "valid_mask": {"field_fraction": 0.9, "overlays": "detected", "rules": {"field_threshold": 20}},
    "version": "0.1.0",
    "ingest_format": 1,
}


@pytest.mark.parametrize("attr, value, named", [
    ("size", [8, 8], "size 12x10 -> 8x8"),
    ("crop", [2, 2, 16, 20], "crop [0,0,20,24] -> [2,2,16,20]"),
    ("camera", {**_PINHOLE, "k1": -0.3}, "camera: k1 -0.42 -> -0.3"),
    ("target_camera", {**_PINHOLE, "fx": 7.0, "fy": 7.0}, "target camera: fx 6.4 -> 7, fy 6.4 -> 7"),
    ("options", {**_RECIPE_ATTRS["options"], "crop": "auto"}, "--crop 'center' -> 'auto'"),
    ("options", {**_RECIPE_ATTRS["options"], "target_fps": 25.0}, "--target-fps none -> 25"),
    ("options", {**_RECIPE_ATTRS["options"], "max_frames": 3}, "--max-frames none -> 3"),
    ("valid_mask", {**_RECIPE_ATTRS["valid_mask"], "rules": {"field_threshold": 30}},
     "valid mask: rules.field_threshold 20 -> 30"),
    ("version", "0.2.0", "ingest version '0.1.0' -> '0.2.0'"),
    ("ingest_format", 2, "ingest format 1 -> 2"),
])
def test_fingerprint_covers_every_fact_of_the_recipe_and_names_the_change(tmp_path: Path, attr, value, named):
    from prism.pipeline.recipe import recipe_changes

    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=4)
    store.set_clip_attrs("a", _RECIPE_ATTRS)
    before, recipe = store.fingerprint(), store.recipes()["a"]
    store.set_clip_attrs("a", {attr: value})  # as a re-ingest with another recipe would record
    assert store.fingerprint() != before
    assert recipe_changes(recipe, store.recipes()["a"]) == [named]
    store.set_clip_attrs("a", {attr: _RECIPE_ATTRS[attr]})
    assert store.fingerprint() == before


def test_fingerprint_covers_the_maps_among_the_modalities_only(tmp_path: Path):
    from prism.pipeline.recipe import recipe_changes

    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=4)

    def edges(info):
        writer = store.begin_array("a", "edge", (12, 10), np.uint8)
        for _ in range(4):
            writer.append(np.zeros((12, 10), np.uint8))
        store.finish_array("a", "edge", writer, info)

    edges({"extractor": "classical-edges/2", "parameters": {"scales": [2.0, 4.0]}, "device": "cpu"})
    with_maps, rgb_only = store.fingerprint(modalities=("rgb", "edge")), store.fingerprint(modalities=("rgb",))
    recipe = store.recipes(modalities=("rgb", "edge"))["a"]
    assert recipe["maps"] == {"edge": {"extractor": "classical-edges/2", "parameters": {"scales": [2.0, 4.0]}}}
    edges({"extractor": "classical-edges/2", "parameters": {"scales": [2.0, 4.0]}, "device": "cuda"})
    assert store.fingerprint(modalities=("rgb", "edge")) == with_maps  # the device does not make other maps
    edges({"extractor": "dexined", "weights_sha256": "f" * 64, "parameters": {"output": "mean"}})
    assert store.fingerprint(modalities=("rgb", "edge")) != with_maps
    assert store.fingerprint(modalities=("rgb",)) == rgb_only
    assert recipe_changes(recipe, store.recipes(modalities=("edge",))["a"]) == [
        "edge maps: extractor 'classical-edges/2' -> 'dexined', weights_sha256 none -> ffffffffffff, "
        "parameters.output none -> 'mean' and 1 more"]


def test_corrupt_chunk_names_clip_array_and_frame(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    _write_clip(store, "a", n=8, shard_frames=4)
    shard = tmp_path / "s.zarr" / "clips" / "a" / "rgb" / "c" / "1" / "0" / "0" / "0"
    data = bytearray(shard.read_bytes())
    # Clobber the compressed frames, keeping the shard index at the end (4 x 16 bytes + crc).
    data[: len(data) - 80] = b"\x00" * (len(data) - 80)
    shard.write_bytes(bytes(data))
    clip = Store(tmp_path / "s.zarr").clip("a")
    with pytest.raises(StoreError, match=r"clip a, array rgb, frame 5"):
        clip.read("rgb", 5)
    clip.read("rgb", 1)  # the other shard is intact


def test_read_only_store_refuses_writes(tmp_path: Path):
    Store(tmp_path / "s.zarr", mode="a")
    with pytest.raises(StoreError, match="read-only"):
        Store(tmp_path / "s.zarr").begin_clip("a", {})
