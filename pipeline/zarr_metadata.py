"""Zarr v3 metadata documents (`zarr.json`) written directly, byte for byte as Zarr writes them.

Why: at the end of a clip, Zarr rewrites each frame array's `zarr.json` to set its length and
the group's to set its attributes, each a trip through its event loop and thread pool, several
a clip. Measured by `bench/shard_writer.py` (2-core VM): a length 0.3-0.6 ms of CPU against
0.7-0.9 ms for `array.resize`; the final attributes and status in one write 0.25-0.44 ms
against 1.0-2.6 ms for Zarr's two (`update_attributes`, then the status). The documents come
from Zarr's own metadata objects (only the shape or the attributes replaced), serialised by
Zarr, and are written atomically (temporary file, then rename), as Zarr's local store writes
them; a reader sees the old document or the new one, never a mix. Tests compare the files with
Zarr's (`tests/pipeline/test_zarr_metadata.py`, and a whole clip in `test_store_is_zarr.py`),
against the zarr release pinned in pyproject.toml.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import zarr

from prism.pipeline.atomic import write_atomic


def document(metadata) -> bytes:
    """The `zarr.json` bytes Zarr writes for an array's or a group's metadata object."""
    from zarr.core.buffer import default_buffer_prototype

    return metadata.to_buffer_dict(default_buffer_prototype())["zarr.json"].to_bytes()


def local_folder(node) -> Path | None:
    """The folder of a Zarr array or group on the local disk, or None for another store."""
    from zarr.storage import LocalStore

    if not isinstance(node.store, LocalStore):
        return None
    return Path(node.store.root) / node.path


def grow_array(array: zarr.Array, length: int) -> bool:
    """Set the length (first dimension) of a v3 `array` that has no chunk beyond it yet, as
    `array.resize` does when growing; False, writing nothing, where Zarr must do it (another
    store, a smaller length, not v3)."""
    folder = local_folder(array)
    metadata = array.metadata
    if folder is None or getattr(metadata, "zarr_format", None) != 3 or length < array.shape[0]:
        return False
    write_atomic(folder / "zarr.json", document(dataclasses.replace(metadata, shape=(length, *array.shape[1:]))))
    return True


def set_group_attributes(group: zarr.Group, attributes: dict[str, Any]) -> bool:
    """Replace the attributes of a v3 `group` in one write of its `zarr.json` (the group's
    object in memory is not updated); False, writing nothing, where Zarr must do it."""
    from zarr.core.group import GroupMetadata

    folder = local_folder(group)
    metadata = group.metadata
    if folder is None or not isinstance(metadata, GroupMetadata) or metadata.zarr_format != 3 \
            or metadata.consolidated_metadata is not None:
        return False
    write_atomic(folder / "zarr.json", document(dataclasses.replace(metadata, attributes=dict(attributes))))
    return True
