"""Small arrays written directly are the files Zarr writes, and read back through Zarr."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from prism.pipeline.small_arrays import write_whole_array
from prism.pipeline.store import _shuffled_compressor

_rng = np.random.default_rng(0)
CASES = {
    "valid mask": (_rng.random((288, 288)) > 0.2).astype(np.uint8),
    "frame_index": np.arange(3, 153, dtype=np.int64),
    "poses": _rng.normal(size=(7, 4, 4)),
    "all fill value": np.zeros((5, 6), np.uint8),
    "float32": _rng.normal(size=(9,)).astype(np.float32),
}


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", sorted(CASES))
def test_direct_writes_are_byte_for_byte_the_files_zarr_writes(tmp_path, case):
    data = CASES[case]
    direct = zarr.open_group(str(tmp_path / "direct.zarr"), mode="w")
    assert write_whole_array(direct, "a", data, _shuffled_compressor())
    through_zarr = zarr.open_group(str(tmp_path / "zarr.zarr"), mode="w")
    array = through_zarr.create_array("a", shape=data.shape, chunks=data.shape, dtype=data.dtype,
                                      compressors=_shuffled_compressor(), fill_value=0)
    array[...] = data
    ours, theirs = _files(tmp_path / "direct.zarr" / "a"), _files(tmp_path / "zarr.zarr" / "a")
    assert sorted(ours) == sorted(theirs)
    assert ("c/0" in "".join(ours)) == bool(data.any())  # no chunk when all is fill value
    for key in ours:
        assert ours[key] == theirs[key], key
    back = zarr.open_group(str(tmp_path / "direct.zarr"), mode="r")["a"]
    assert back.dtype == data.dtype
    np.testing.assert_array_equal(back[...], data)


def test_what_it_does_not_handle_is_left_to_zarr(tmp_path):
    group = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    assert not write_whole_array(group, "empty", np.zeros((0, 4, 4)), _shuffled_compressor())
    assert write_whole_array(group, "a", np.ones(3), _shuffled_compressor())
    assert not write_whole_array(group, "a", np.ones(4), _shuffled_compressor())  # already there
    np.testing.assert_array_equal(group["a"][...], np.ones(3))
    in_memory = zarr.open_group(zarr.storage.MemoryStore(), mode="w")
    assert not write_whole_array(in_memory, "a", np.ones(3), _shuffled_compressor())
    assert not (tmp_path / "g.zarr" / "empty").exists()
