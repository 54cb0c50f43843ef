"""Write whole shards of a per-frame Zarr array directly, byte for byte as Zarr writes them.

Why: ingest writes one chunk per frame inside shards of tens of frames. Through
`array[a:b] = stack`, Zarr encodes each chunk as an asyncio task handed to a thread pool and
then assembles the shard; on a small machine that machinery costs more CPU than the
compression itself. Measured by `bench/shard_writer.py` (288x288, 256 frames an array, shards
of 32, 2-core VM): colour (raw) 0.08-0.09 ms of CPU a frame against 0.26-0.37 through Zarr,
depth (float32, lz4) 0.23-0.27 against 0.56-0.63, a map (uint8, lz4) 0.06-0.08 against
0.36-0.45: 2.9-3.5x less CPU for the three together, the same files. For the one layout the
store uses, the shard file is simple: the chunks' encoded
bytes one after another (in chunk order, which for a grid of (n, 1, 1, ...) chunks is the
frame order), then the index (little-endian uint64 (offset, length) per chunk, 2**64 - 1 for
a missing chunk) and its crc32c. `ShardFiles` writes exactly that, with the array's own
Blosc codec or, for an array stored uncompressed (chunks of plain bytes), the frames' bytes
themselves, atomically (temporary file, then rename) as Zarr's local store does.

It is used only when the array's metadata is the layout above (`ShardFiles.for_array` returns
None otherwise, and the caller writes through Zarr). Array metadata (the length) is written by
`zarr_metadata`. What keeps it right: zarr is pinned in pyproject.toml to the minor release
these files were checked against, and `tests/pipeline/test_store_is_zarr.py` writes every
kind of array the store holds both ways (full and partial shards, chunks of fill value,
shards never written, arrays with no chunk) and compares the files byte for byte and what
Zarr's own reader makes of them.
"""

from __future__ import annotations

import logging
import sys

import numpy as np
import zarr

from prism.pipeline.atomic import write_atomic
from prism.pipeline.zarr_metadata import local_folder

log = logging.getLogger(__name__)

MISSING = np.uint64(2**64 - 1)


#: `_codec_layout`'s answer for chunks of plain bytes (no compressor).
RAW = "raw"


def _codec_layout(array: zarr.Array, for_writing: bool = True):
    """The array's Blosc codec when its chunks are bytes -> blosc inside shards of whole
    frames with a crc32c'd index at the end (and, to write, every chunk written); `RAW` for
    the same layout with chunks of plain bytes; None otherwise."""
    from zarr.codecs import BloscCodec, BytesCodec, Crc32cCodec, ShardingCodec
    from zarr.codecs.sharding import ShardingCodecIndexLocation
    from zarr.core.chunk_key_encodings import DefaultChunkKeyEncoding
    from zarr.storage import LocalStore

    metadata = array.metadata
    if getattr(metadata, "zarr_format", None) != 3 or not isinstance(array.store, LocalStore):
        return None
    if not isinstance(metadata.chunk_key_encoding, DefaultChunkKeyEncoding):
        return None
    codecs = tuple(metadata.codecs)
    if len(codecs) != 1 or not isinstance(codecs[0], ShardingCodec):
        return None
    sharding = codecs[0]
    frame_shape = tuple(array.shape[1:])
    if tuple(sharding.chunk_shape) != (1, *frame_shape):
        return None
    if sharding.index_location != ShardingCodecIndexLocation.end:
        return None
    inner, index = tuple(sharding.codecs), tuple(sharding.index_codecs)
    if not inner or not isinstance(inner[0], BytesCodec):
        return None
    if len(inner) == 2 and isinstance(inner[1], BloscCodec):
        compressor = inner[1]
    elif len(inner) == 1:
        compressor = RAW
    else:
        return None
    if len(index) != 2 or not isinstance(index[0], BytesCodec) or not isinstance(index[1], Crc32cCodec):
        return None
    little = sys.byteorder == "little"
    if index[0].endian is None or index[0].endian.value != "little" or not little:
        return None
    dtype = np.dtype(array.dtype)
    if dtype.itemsize > 1 and (inner[0].endian is None or inner[0].endian.value != "little"):
        return None
    if dtype.byteorder not in ("=", "|", "<") or dtype.hasobject:
        return None
    config = array.config  # public from zarr 3.1.6 (before: a private attribute of its AsyncArray)
    if config.order != "C" or (for_writing and not config.write_empty_chunks):
        return None
    return compressor


class ShardFiles:
    """Encodes frames of one array and writes each shard file once.

    Build with `for_array`. Frames are encoded on arrival (`encode`, which releases the GIL
    while compressing), and a shard is written from the encoded chunks of its frames
    (`write`); a shard given fewer chunks than it holds (the last one) records the rest as
    missing, as Zarr does for a partial shard.
    """

    def __init__(self, array: zarr.Array, blosc) -> None:
        self._array = array
        # The numcodecs object Zarr itself encodes with; None: chunks are the frames' bytes.
        self._blosc = None if blosc is RAW else blosc._blosc_codec
        self._dtype = np.dtype(array.dtype)
        self._frame_shape = tuple(array.shape[1:])
        self._root = local_folder(array)
        shard_shape = tuple(array.metadata.chunk_grid.chunk_shape)
        self.shard_frames = int(shard_shape[0])
        self._index_shape = (self.shard_frames, *(1 for _ in self._frame_shape), 2)

    @classmethod
    def for_array(cls, array: zarr.Array, for_writing: bool = True) -> "ShardFiles | None":
        """A writer (or, `for_writing=False`, a reader) for `array`, or None when its layout is
        not the one this module handles. Reading does not care how empty chunks were written."""
        try:
            blosc = _codec_layout(array, for_writing)
            return None if blosc is None else cls(array, blosc)
        except (AttributeError, ImportError, TypeError):
            # A Zarr whose internals moved: write through Zarr rather than guess.
            log.debug("direct shard writes unavailable for %s", array.path, exc_info=True)
            return None

    def encode(self, frame: np.ndarray):
        """One frame (shape of the array's frames, cast to its dtype) -> its encoded chunk
        (bytes, or for an uncompressed array a byte view of the frame, which is not copied:
        the caller must not change the frame until the shard is written)."""
        data = np.ascontiguousarray(frame, dtype=self._dtype).reshape(-1).view(np.uint8)
        if self._blosc is None:
            return data
        return self._blosc.encode(data)

    def write(self, shard: int, chunks: list[bytes]) -> None:
        """Write shard number `shard` holding `chunks` (its first len(chunks) frames)."""
        if not 0 < len(chunks) <= self.shard_frames:
            raise ValueError(f"a shard holds 1 to {self.shard_frames} chunks, got {len(chunks)}")
        import google_crc32c

        index = np.full(self._index_shape, MISSING, dtype="<u8")
        flat = index.reshape(self.shard_frames, 2)
        lengths = np.array([len(c) for c in chunks], dtype=np.uint64)
        flat[:len(chunks), 1] = lengths
        flat[:len(chunks), 0] = np.concatenate(([0], np.cumsum(lengths[:-1], dtype=np.uint64)))
        index_bytes = index.tobytes()
        checksum = np.array([google_crc32c.value(index_bytes)], dtype=np.uint32).tobytes()
        key = self._array.metadata.encode_chunk_key((shard, *(0 for _ in self._frame_shape)))
        path = self._root / key
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, *chunks, index_bytes, checksum)

    def read(self, start: int, stop: int, length: int) -> np.ndarray:
        """Frames [start, stop) of an array of `length` frames, decoded straight from its shard
        files (the inverse of `write`; missing chunks and shards read as the fill value 0).

        Raises:
            ValueError: a shard's index fails its crc32c check or points outside the file (a
                damaged file; the caller reports which frame).
        """
        import google_crc32c

        if not 0 <= start <= stop <= length:
            raise ValueError(f"frames [{start}, {stop}) outside an array of {length}")
        out = np.zeros((stop - start, *self._frame_shape), dtype=self._dtype)
        frame_bytes = out[0].nbytes if len(out) else 0
        index_size = self.shard_frames * 16
        for shard in range(start // self.shard_frames, -(-stop // self.shard_frames)):
            first = shard * self.shard_frames
            lo, hi = max(start, first), min(stop, first + self.shard_frames)
            key = self._array.metadata.encode_chunk_key((shard, *(0 for _ in self._frame_shape)))
            try:
                data = (self._root / key).read_bytes()
            except FileNotFoundError:
                continue  # a shard never written holds the fill value
            if len(data) < index_size + 4:
                raise ValueError(f"shard {key} is {len(data)} bytes, shorter than its index")
            index_bytes = data[-index_size - 4 : -4]
            crc = np.frombuffer(data[-4:], dtype="<u4")[0]
            if google_crc32c.value(index_bytes) != int(crc):
                raise ValueError(f"shard {key}: index checksum mismatch")
            index = np.frombuffer(index_bytes, dtype="<u8").reshape(self.shard_frames, 2)
            body = len(data) - index_size - 4
            for frame in range(lo, hi):
                offset, size = index[frame - first]
                if offset == MISSING:
                    continue
                if int(offset) + int(size) > body:
                    raise ValueError(f"shard {key}: chunk {frame - first} points outside the file")
                chunk = data[int(offset) : int(offset) + int(size)]
                decoded = chunk if self._blosc is None else self._blosc.decode(chunk)
                if len(decoded) != frame_bytes:
                    raise ValueError(f"shard {key}: chunk {frame - first} decodes to {len(decoded)} bytes")
                out[frame - start] = np.frombuffer(decoded, dtype=self._dtype).reshape(self._frame_shape)
        return out
