"""The direct shard writer: its files are byte for byte Zarr's own, and any other layout is
left to Zarr."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from zarr.codecs import BloscCodec

from prism.pipeline.shard_files import ShardFiles
from prism.pipeline.store import FrameArrayWriter, Store


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _frames(dtype, shape, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if np.dtype(dtype).kind == "f":
        # Smooth depth-like values with some zeros (unknown), so lz4 has something to find.
        base = rng.uniform(5, 90, size=(n, *shape)).astype(dtype)
        base[:, ::3] = 0
        return base
    return (rng.integers(0, 8, size=(n, *shape)) * 30).astype(dtype)


@pytest.mark.parametrize("name, shape, dtype, n, compress", [
    ("rgb", (12, 10, 3), np.uint8, 10, True),     # two full shards of 4 and a partial one
    ("rgb", (12, 10, 3), np.uint8, 10, False),    # stored as they are (chunks of plain bytes)
    ("depth", (12, 10), np.float32, 6, False),    # plain little-endian float32 bytes
    ("depth", (12, 10), np.float32, 8, True),     # full shards only, shuffled compressor
    ("edge_label", (7, 9), np.uint8, 3, True),    # one partial shard
])
def test_direct_shards_are_byte_for_byte_the_files_zarr_writes(tmp_path, name, shape, dtype, n, compress):
    frames = _frames(dtype, shape, n)
    for kind in ("direct", "zarr"):
        writer = Store(tmp_path / f"{kind}.zarr", "a").begin_clip("c", {})
        array = writer.frame_array(name, shape, dtype, shard_frames=4, compress=compress)
        assert array._files is not None  # the store's layout is the one written directly
        if kind == "zarr":
            array._files = None
        for frame in frames:
            array.append(frame)
        writer.finish({})
    direct, through_zarr = _files(tmp_path / "direct.zarr"), _files(tmp_path / "zarr.zarr")
    assert sorted(direct) == sorted(through_zarr)
    assert any("/c/" in k for k in direct)
    for key in direct:
        assert direct[key] == through_zarr[key], key
    read = Store(tmp_path / "direct.zarr").clip("c").read(name)
    np.testing.assert_array_equal(read, frames)


def test_frames_of_another_dtype_are_cast_as_zarr_casts_them(tmp_path):
    writer = Store(tmp_path / "s.zarr", "a").begin_clip("c", {})
    array = writer.frame_array("rgb", (2, 2, 3), np.uint8, shard_frames=2)
    array.append(np.full((2, 2, 3), 7.0))
    writer.finish({})
    np.testing.assert_array_equal(Store(tmp_path / "s.zarr").clip("c").read("rgb"), np.full((1, 2, 2, 3), 7))


def test_other_layouts_are_left_to_zarr_and_still_round_trip(tmp_path):
    from zarr.codecs import BytesCodec, ShardingCodec

    group = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    lz4 = BloscCodec(cname="lz4", clevel=5, shuffle="noshuffle")
    every_chunk = {"write_empty_chunks": True}
    same = group.create_array("same", shape=(0, 4, 4), dtype=np.uint8, chunks=(1, 4, 4), shards=(2, 4, 4),
                              compressors=lz4, fill_value=0, config=every_chunk)
    others = {
        "unsharded": group.create_array("unsharded", shape=(0, 4, 4), dtype=np.uint8, chunks=(1, 4, 4),
                                        compressors=lz4, fill_value=0, config=every_chunk),
        "index first": group.create_array(
            "index_first", shape=(0, 4, 4), dtype=np.uint8, chunks=(2, 4, 4), compressors=None, fill_value=0,
            serializer=ShardingCodec(chunk_shape=(1, 4, 4), codecs=[BytesCodec(), lz4], index_location="start"),
            config=every_chunk),
        "empty chunks skipped": group.create_array("skips", shape=(0, 4, 4), dtype=np.uint8, chunks=(1, 4, 4),
                                                   shards=(2, 4, 4), compressors=lz4, fill_value=0,
                                                   config={"write_empty_chunks": False}),
        "two frames a chunk": group.create_array("pairs", shape=(0, 4, 4), dtype=np.uint8, chunks=(2, 4, 4),
                                                 shards=(4, 4, 4), compressors=lz4, fill_value=0, config=every_chunk),
    }
    assert ShardFiles.for_array(same) is not None
    for what, array in others.items():
        assert ShardFiles.for_array(array) is None, what
    frames = _frames(np.uint8, (4, 4), 3)
    for name in ("unsharded", "index_first"):
        writer = FrameArrayWriter(group[name], shard_frames=2)
        assert writer._files is None
        for frame in frames:
            writer.append(frame)
        assert writer.close() == 3
        np.testing.assert_array_equal(group[name][...], frames)


def test_a_shard_holds_one_to_shard_frames_chunks(tmp_path):
    writer = Store(tmp_path / "s.zarr", "a").begin_clip("c", {})
    files = writer.frame_array("rgb", (2, 2, 3), np.uint8, shard_frames=2)._files
    with pytest.raises(ValueError, match="1 to 2 chunks"):
        files.write(0, [])
    with pytest.raises(ValueError, match="1 to 2 chunks"):
        files.write(0, [b"x"] * 3)


@pytest.mark.parametrize("dtype, n", [(np.uint8, 10), (np.float32, 7), (np.uint8, 4)])
def test_direct_reads_equal_zarr_reads_for_any_run_of_frames(tmp_path, dtype, n):
    from prism.pipeline.store import Store

    store = Store(tmp_path / "s.zarr", mode="a")
    writer = store.begin_clip("a", {"K": np.eye(3), "source_hash": "h"})
    shape = (6, 5, 3) if dtype == np.uint8 else (6, 5)
    frames = writer.frame_array("x", shape, dtype, shard_frames=4)
    rng = np.random.default_rng(n)
    data = (rng.random((n, *shape)) * 200).astype(dtype)
    data[2] = 0  # an all-fill-value frame
    for f in data:
        frames.append(f)
    writer.finish()
    clip = Store(tmp_path / "s.zarr").clip("a")
    array = clip.array("x")
    assert ShardFiles.for_array(array, for_writing=False) is not None  # the direct path is the one tested
    for start, stop in [(0, n), (1, 3), (3, 5), (n - 1, n), (2, 2), (0, n + 5)]:
        expected = np.asarray(array[start:stop])
        got = clip.read("x", slice(start, stop))
        assert got.dtype == expected.dtype and got.shape == expected.shape
        np.testing.assert_array_equal(got, expected)


def test_direct_read_of_a_damaged_shard_names_the_frame(tmp_path):
    from prism.pipeline.store import Store, StoreError

    store = Store(tmp_path / "s.zarr", mode="a")
    writer = store.begin_clip("a", {"K": np.eye(3), "source_hash": "h"})
    frames = writer.frame_array("rgb", (8, 8, 3), np.uint8, shard_frames=4)
    for i in range(8):
        frames.append(np.random.default_rng(i).integers(0, 255, (8, 8, 3), dtype=np.uint8))
    writer.finish()
    shard = tmp_path / "s.zarr" / "clips" / "a" / "rgb" / "c" / "1" / "0" / "0" / "0"
    data = bytearray(shard.read_bytes())
    data[: len(data) - 80] = b"\x00" * (len(data) - 80)
    shard.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=r"array rgb, frame 4"):
        Store(tmp_path / "s.zarr").clip("a").read("rgb", slice(2, 8))
