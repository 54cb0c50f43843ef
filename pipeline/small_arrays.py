"""Write a whole small array (one chunk) directly, byte for byte as Zarr writes it.

Why: a clip's small arrays (the valid mask, frame_index, poses) are written once each when
the clip is finished. Through Zarr, each is two trips through its event loop and thread pool
(creating the array, then writing it): measured by `bench/shard_writer.py` (a 288x288 mask,
256 frame indices and poses, 2-core VM), 7.6-9.7 ms of CPU for the three against 2.1-2.6 ms
written directly (3.3-3.7x), a clip's fixed cost that shows on short clips (when first
measured, the ingest of 16 clips of 50 frames took 12% less time). The files are simple: the
array's `zarr.json`, and one chunk holding the array's little-endian bytes through its Blosc
codec (none when every value is the fill value, as Zarr skips empty chunks).

The metadata comes from Zarr itself: one array made in memory per (rank, dtype, codec) gives
the template, whose shape is then set; `write_whole_array` writes directly only for the layout
it knows and returns False otherwise, and the caller writes through Zarr. Tests compare the
files with Zarr's (`tests/pipeline/test_small_arrays.py`, and a whole clip in
`test_store_is_zarr.py`), against the zarr release pinned in pyproject.toml.
"""

from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np
import zarr

from prism.pipeline.atomic import write_atomic
from prism.pipeline.zarr_metadata import document, local_folder

log = logging.getLogger(__name__)

_templates: dict[str, object] = {}


def _template(ndim: int, dtype: np.dtype, compressor):
    """Zarr's metadata of a one-chunk array of this rank, dtype and codec (cached)."""
    key = json.dumps([ndim, dtype.str, compressor.to_dict()], sort_keys=True, default=str)
    if key not in _templates:
        from zarr.storage import MemoryStore

        shape = (1,) * ndim
        array = zarr.create_array(store=MemoryStore(), shape=shape, chunks=shape, dtype=dtype,
                                  compressors=compressor, fill_value=0)
        _templates[key] = array.metadata
    return _templates[key]


def write_whole_array(group: zarr.Group, name: str, data: np.ndarray, compressor) -> bool:
    """Write `data` as a new array `name` of `group`, one chunk the size of the array, encoded
    with `compressor` (a zarr BloscCodec) and fill value 0: the files Zarr's
    `create_array(name, shape=data.shape, chunks=data.shape, ...)` then `array[...] = data`
    write. Returns False, writing nothing, where Zarr must do it: an empty array, an array of
    that name already there, a store that is not a local folder, or a layout other than bytes
    -> Blosc."""
    from zarr.codecs import BloscCodec, BytesCodec
    from zarr.core.chunk_grids import RegularChunkGrid

    data = np.asarray(data)
    group_folder = local_folder(group)
    if data.size == 0 or data.ndim == 0 or data.dtype.hasobject or group_folder is None:
        return False
    folder = group_folder / name
    if folder.exists():
        return False
    try:
        template = _template(data.ndim, data.dtype, compressor)
        codecs = tuple(template.codecs)
        if len(codecs) != 2 or not isinstance(codecs[0], BytesCodec) or not isinstance(codecs[1], BloscCodec):
            return False
        meta = dataclasses.replace(template, shape=tuple(data.shape),
                                   chunk_grid=RegularChunkGrid(chunk_shape=tuple(data.shape)))
        meta_bytes = document(meta)
        chunk_key = meta.encode_chunk_key((0,) * data.ndim)
        blosc = codecs[1]._blosc_codec
    except (AttributeError, ImportError, TypeError, ValueError, KeyError):
        # A Zarr whose internals moved: write through Zarr rather than guess.
        log.debug("direct small-array writes unavailable for %s", name, exc_info=True)
        return False
    folder.mkdir(parents=True)
    write_atomic(folder / "zarr.json", meta_bytes)
    if np.any(data != 0):  # Zarr writes no chunk that is all fill value
        raw = np.ascontiguousarray(data, dtype=data.dtype.newbyteorder("<")).reshape(-1).view(np.uint8)
        chunk = folder / chunk_key
        chunk.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(chunk, blosc.encode(raw))
    return True
