"""Metadata written directly is the file Zarr writes."""

from __future__ import annotations

import numpy as np
import zarr

from prism.pipeline.zarr_metadata import grow_array, set_group_attributes


def _pair(tmp_path, make):
    return make(zarr.open_group(str(tmp_path / "direct.zarr"), mode="w")), \
        make(zarr.open_group(str(tmp_path / "zarr.zarr"), mode="w"))


def test_growing_an_array_writes_what_zarr_resize_writes(tmp_path):
    def make(group):
        return group.create_array("rgb", shape=(0, 6, 5, 3), dtype=np.uint8, chunks=(1, 6, 5, 3), shards=(4, 6, 5, 3),
                                  fill_value=0)

    direct, through_zarr = _pair(tmp_path, make)
    assert grow_array(direct, 41)
    through_zarr.resize((41, 6, 5, 3))
    assert (tmp_path / "direct.zarr/rgb/zarr.json").read_bytes() == (tmp_path / "zarr.zarr/rgb/zarr.json").read_bytes()
    assert zarr.open_array(str(tmp_path / "direct.zarr/rgb"), mode="r").shape == (41, 6, 5, 3)
    assert not grow_array(zarr.open_array(str(tmp_path / "direct.zarr/rgb"), mode="r+"), 3)  # shrinking: Zarr's job


def test_group_attributes_in_one_write_are_what_zarr_writes_in_two(tmp_path):
    first = {"status": "writing", "dataset": "c3vd", "options": {"size": 288}}
    direct, through_zarr = _pair(tmp_path, lambda g: g.create_group("clip", attributes=first))
    final = {"n_frames": 10, "K": [[1.0, 0.0], [0.0, 1.0]], "arrays": {"rgb": {"status": "complete"}}}
    assert set_group_attributes(direct, {**first, **final, "status": "complete"})
    through_zarr.update_attributes(final)
    through_zarr.attrs["status"] = "complete"
    assert (tmp_path / "direct.zarr/clip/zarr.json").read_bytes() == \
        (tmp_path / "zarr.zarr/clip/zarr.json").read_bytes()
    assert dict(zarr.open_group(str(tmp_path / "direct.zarr/clip"), mode="r").attrs)["status"] == "complete"
    assert not set_group_attributes(zarr.open_group(zarr.storage.MemoryStore(), mode="w"), {})
