"""The prism store: one Zarr v3 group per clip, frames chunked one per chunk inside shards.

Layout (the contract of `DESIGN.md`)::

    prism.zarr/
      zarr.json                attrs: schema "prism-store/1", created_by
      clips/<clip_id>/         one group per clip, written by exactly one process
        rgb         uint8 [N, H, W, 3]
        valid       uint8 [H, W]
        frame_index int64 [N]
        ...         depth, pose, edge_label, edge, lum
        attrs:      dataset, source, source_hash, fps, K, camera, crop, ..., status
      locks/                   ingest-<host>-<pid>-<token>.lock while an ingest writes
                               (`prism.pipeline.store_lock`); empty otherwise

A clip's recipe (`prism.pipeline.recipe`: what its attributes record of how its arrays were
made) is what `fingerprint` hashes and what a manifest keeps, clip by clip.

Why this shape: a clip group has one writer, so shards are never written concurrently (Zarr
silently loses data when two processes write one shard); frames are buffered and written a whole
shard at a time, so no shard is rewritten per frame; and a clip's `status` is set to "complete"
only after every array is flushed, so an interrupted writer leaves a clip that later stages
ignore and a rerun rewrites. Arrays added later (maps) carry their own status in
`attrs["arrays"][name]`, so an interrupted `maps` run leaves the clip's frames visible and its
maps invisible.
"""

from __future__ import annotations

import errno
import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from prism.core.errors import InputError, PrismError
from prism.pipeline.recipe import clip_recipe, recipes_digest
from prism.pipeline.shard_files import ShardFiles
from prism.core.version import __version__
from prism.pipeline.zarr_metadata import grow_array, set_group_attributes

log = logging.getLogger(__name__)

STORE_SCHEMA = "prism-store/1"
COMPLETE = "complete"
WRITING = "writing"
#: Frames per shard: large enough that a shard file is a few MB at 288x288 RGB, small enough to
#: buffer in memory while streaming.
DEFAULT_SHARD_FRAMES = 32


class StoreError(PrismError):
    """The store is missing, of another schema, or a clip or array in it cannot be read."""


def is_clip_name(clip_id: str) -> bool:
    """True when `clip_id` can only name a folder directly under the store's clips/ (one path
    component: no separator, not empty, not `.` or `..`)."""
    text = str(clip_id)
    return bool(text) and text not in (".", "..") and "/" not in text and "\\" not in text and "\0" not in text


def resolve_clip_id(store_path: str | Path, clip: str, option: str = "--clip") -> str:
    """The id of the clip of the store at `store_path` that `clip` names, refusing anything outside it.

    `clip` is a clip id (a folder name under `<store>/clips/`) or a path to such a folder
    (relative to the working directory). Whether the clip exists and is complete is the
    caller's question (`Store.clip`); this only guarantees that no path leads elsewhere.

    Raises:
        InputError: naming `option`, when `clip` is a path outside `<store>/clips/` (e.g.
            `../../other.zarr/clips/X`) or the clip folder is a link to a folder outside it.
    """
    clips_dir = (Path(store_path) / "clips").resolve()
    text = str(clip)
    if is_clip_name(text):
        clip_id = text
    else:
        given = Path(text).resolve()
        if given.parent != clips_dir:
            raise InputError(option, f"{text!r} is not a clip of {store_path}: give a clip id (a folder name "
                                     f"under {Path(store_path) / 'clips'}; see `prism-data inspect {store_path}`)")
        clip_id = given.name
    folder = clips_dir / clip_id
    if folder.exists() and folder.resolve().parent != clips_dir:
        raise InputError(option, f"{text!r}: {folder} links to {folder.resolve()}, outside the store {store_path}")
    return clip_id


#: Write errors that say the store's disk is full, in the words of the one-line error.
_DISK_FULL = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded"}


def disk_full_message(store_path: str | Path, exc: BaseException, what: str) -> str | None:
    """'STORE: no space left on device while writing WHAT (FILE)' when `exc` is a full disk
    (ENOSPC) or quota (EDQUOT) error; None for any other error."""
    if not isinstance(exc, OSError) or exc.errno not in _DISK_FULL:
        return None
    where = f" ({exc.filename})" if exc.filename else ""
    return f"{store_path}: {_DISK_FULL[exc.errno]} while writing {what}{where}"


def _compressor() -> BloscCodec:
    # lz4 decodes several times faster than zstd at a similar ratio on images; byte-shuffle
    # does nothing for uint8 data, so it is on only for wider types.
    return BloscCodec(cname="lz4", clevel=5, shuffle="noshuffle")


def _shuffled_compressor() -> BloscCodec:
    return BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars and arrays inside attrs to plain JSON types."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


class FrameArrayWriter:
    """Streams frames into one [N, ...] array, one shard at a time.

    The length of a video is known only after decoding it: the array's recorded length is set
    when it is closed (through Zarr, it grows as frames arrive); frames are buffered until a
    shard is full, so each shard file is written exactly once.
    """

    def __init__(self, array: zarr.Array, shard_frames: int):
        self._array = array
        self._shard_frames = shard_frames
        # Whole shards written directly (the same bytes as Zarr's, a fraction of its CPU), with
        # frames encoded as they arrive; None: an unusual layout, written through Zarr.
        self._files = ShardFiles.for_array(array)
        if self._files is not None and self._files.shard_frames != shard_frames:
            self._files = None
        self._buffer: list = []
        self._written = 0
        self.frame_shape = tuple(array.shape[1:])

    @property
    def length(self) -> int:
        """Frames appended so far (written or buffered)."""
        return self._written + len(self._buffer)

    def append(self, frame: np.ndarray) -> None:
        """Append one frame of shape `frame_shape`. The frame may be kept as it is (not
        copied) until its shard is written: the caller must not change it afterwards."""
        frame = np.asarray(frame)
        if frame.shape != self.frame_shape:
            raise PrismError(
                f"{self._array.path}: frame of shape {frame.shape}, expected {self.frame_shape}"
            )
        frame = frame.astype(self._array.dtype, copy=False)
        self._buffer.append(self._files.encode(frame) if self._files is not None else frame)
        if len(self._buffer) == self._shard_frames:
            self._flush()

    def _flush(self) -> None:
        if not self._buffer:
            return
        start, stop = self._written, self._written + len(self._buffer)
        if self._files is not None:
            # Shard files do not depend on the array's recorded shape, so the shape is written
            # once, at `close` (a resize through Zarr costs ~2 ms; a long video has hundreds of
            # shards). Until then the clip is not complete, and no reader looks at it.
            # start is a multiple of the shard length: only the last shard is ever partial.
            self._files.write(start // self._shard_frames, self._buffer)
        else:
            if self._array.shape[0] < stop:
                # Grow a whole shard at a time so resizing is rare.
                new_len = -(-stop // self._shard_frames) * self._shard_frames
                self._array.resize((new_len, *self.frame_shape))
            self._array[start:stop] = np.stack(self._buffer)
        self._written = stop
        self._buffer = []

    def close(self) -> int:
        """Flush the last partial shard and trim the array to its length; returns the length."""
        self._flush()
        if self._array.shape[0] != self._written:
            # Written directly where the shards were (a resize through Zarr costs ~2 ms).
            if self._files is None or not grow_array(self._array, self._written):
                self._array.resize((self._written, *self.frame_shape))
        return self._written


class ClipWriter:
    """Writes one clip group. Visible to readers only after `finish()`."""

    def __init__(self, store: "Store", clip_id: str, group: zarr.Group):
        self.store = store
        self.clip_id = clip_id
        self.group = group
        self._frame_arrays: dict[str, FrameArrayWriter] = {}

    def frame_array(
        self,
        name: str,
        frame_shape: Sequence[int],
        dtype: Any,
        shard_frames: int = DEFAULT_SHARD_FRAMES,
        compress: bool = True,
    ) -> FrameArrayWriter:
        """Create a per-frame array `name` of shape [N, *frame_shape]; returns its writer.

        `compress=False` stores the chunks' bytes as they are (for data lz4 cannot shrink)."""
        writer = _create_frame_array(self.group, name, frame_shape, dtype, shard_frames, compress=compress)
        self._frame_arrays[name] = writer
        return writer

    def static_array(self, name: str, data: np.ndarray) -> None:
        """Write a whole small array at once (the valid mask, frame_index, poses)."""
        _write_static(self.group, name, np.asarray(data))

    def finish(self, attrs: dict[str, Any] | None = None) -> int:
        """Flush every frame array, check their lengths agree, then mark the clip complete.

        Returns the number of frames. Raises PrismError when the frame arrays disagree.
        """
        lengths = {name: w.close() for name, w in self._frame_arrays.items()}
        if len(set(lengths.values())) > 1:
            raise PrismError(f"clip {self.clip_id}: frame arrays of unequal lengths {lengths}")
        n_frames = next(iter(lengths.values()), 0)
        final = dict(attrs or {})
        final["n_frames"] = n_frames
        final["arrays"] = {
            **self.group.attrs.get("arrays", {}),
            **{name: {"status": COMPLETE} for name in self._frame_arrays},
        }
        # The status comes last, once every array above is on disk: with the other attributes in
        # one atomic write of the group's zarr.json where it can be, else in a write of its own.
        merged = {**self.group.attrs.asdict(), **_jsonable(final)}
        merged["status"] = COMPLETE
        if not set_group_attributes(self.group, merged):
            self.group.update_attributes(_jsonable(final))
            self.group.attrs["status"] = COMPLETE
        return n_frames


def _create_frame_array(
    group: zarr.Group, name: str, frame_shape: Sequence[int], dtype: Any, shard_frames: int,
    expected_frames: int = 0, compress: bool = True,
) -> FrameArrayWriter:
    """A per-frame array; `expected_frames` (when the length is known, as for maps) sizes it
    up front, which saves a metadata rewrite per shard (each a few ms through Zarr)."""
    frame_shape = tuple(int(s) for s in frame_shape)
    dtype = np.dtype(dtype)
    array = group.create_array(
        name,
        shape=(max(0, int(expected_frames)), *frame_shape),
        dtype=dtype,
        chunks=(1, *frame_shape),
        shards=(shard_frames, *frame_shape),
        # Uncompressed: chunks of plain bytes, which the shard writer takes from the frames as
        # they are (Blosc at level 0 cost a copy and ~0.15 ms of Python a frame for nothing).
        compressors=(None if not compress else _compressor() if dtype.itemsize == 1
                     else _shuffled_compressor()),
        fill_value=0,
        overwrite=True,
        # Frames are never all fill value in practice; zarr's per-chunk "is it empty?" check
        # costs about as much as compressing the chunk (measured: shard writes twice as fast).
        config={"write_empty_chunks": True},
    )
    return FrameArrayWriter(array, shard_frames)


def _write_static(group: zarr.Group, name: str, data: np.ndarray) -> None:
    """A whole small array in one chunk: written directly (`small_arrays`), or through Zarr
    where that cannot (the same files either way)."""
    from prism.pipeline.small_arrays import write_whole_array

    if write_whole_array(group, name, data, _shuffled_compressor()):
        return
    array = group.create_array(
        name,
        shape=data.shape,
        dtype=data.dtype,
        chunks=data.shape if data.size else "auto",
        compressors=_shuffled_compressor(),
        fill_value=0,
        overwrite=True,
    )
    if data.size:
        array[...] = data


def _open_root(path: Path) -> zarr.Group:
    """The store's root group for reading; a damaged zarr.json is a StoreError naming the file."""
    try:
        return zarr.open_group(str(path), mode="r")
    except (ValueError, TypeError, KeyError) as exc:  # zarr raises these for unparsable metadata
        raise StoreError(f"{path / 'zarr.json'}: not a readable Zarr group ({type(exc).__name__}: {exc}); "
                         "expected a prism store") from None


@dataclass(frozen=True)
class Clip:
    """A read-only view of one complete clip.

    Attributes:
        clip_id: the clip's name in the store.
        group: the Zarr group (arrays are read lazily).
    """

    store_path: Path
    clip_id: str
    group: zarr.Group
    # Arrays opened so far: opening one through Zarr reads its metadata (about a millisecond),
    # which a reader of many blocks would otherwise pay per block.
    _opened: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def folder(self) -> Path:
        """The clip group's folder."""
        return self.store_path / "clips" / self.clip_id

    @property
    def attrs(self) -> dict[str, Any]:
        return dict(self.group.attrs)

    @property
    def n_frames(self) -> int:
        return int(self.group.attrs["n_frames"])

    @property
    def dataset(self) -> str:
        return str(self.group.attrs.get("dataset", ""))

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics in pixels of the stored image."""
        return np.asarray(self.group.attrs["K"], dtype=np.float64)

    def has(self, name: str) -> bool:
        """True when array `name` exists and its writer finished it."""
        # The array's metadata file, looked up directly: listing the group through Zarr costs a
        # few milliseconds a call, and readers ask per block.
        if not name or name in (".", "..") or "/" in name or not (self.folder / name / "zarr.json").is_file():
            return False
        status = self.group.attrs.get("arrays", {}).get(name, {}).get("status")
        # Arrays written whole by the clip writer (valid, frame_index) have no per-array status.
        return status in (None, COMPLETE)

    def array_names(self) -> list[str]:
        folder = self.folder
        names = [p.name for p in folder.iterdir() if p.is_dir()] if folder.is_dir() else []
        return sorted(n for n in names if self.has(n))

    def array(self, name: str) -> zarr.Array:
        if not self.has(name):
            raise StoreError(f"{self.store_path}: clip {self.clip_id} has no complete array {name!r}")
        if name not in self._opened:
            self._opened[name] = self.group[name]
        return self._opened[name]

    def read(self, name: str, index: int | slice | Sequence[int] | None = None) -> np.ndarray:
        """Read array `name` (all of it, or frames `index`); a corrupt chunk names clip and frame."""
        array = self.array(name)
        try:
            if index is None:
                return np.asarray(array[...])
            if isinstance(index, (list, tuple, np.ndarray)):
                return np.stack([np.asarray(array[int(i)]) for i in index])
            if isinstance(index, slice) and index.step in (None, 1) and array.ndim >= 2:
                # A run of frames: decoded straight from the shard files, without Zarr's per-chunk
                # task machinery (a large share of a fast map extractor's time otherwise).
                files = ShardFiles.for_array(array, for_writing=False)
                if files is not None:
                    start, stop, _ = index.indices(array.shape[0])
                    return files.read(start, max(start, stop), array.shape[0])
            return np.asarray(array[index])
        except Exception as exc:  # zarr raises codec-specific errors on corrupt chunks
            where = self.locate_unreadable(array, name, index)
            raise StoreError(
                f"{self.store_path}: clip {self.clip_id}, array {name}, {where}: "
                f"cannot be read ({type(exc).__name__}: {exc})"
            ) from exc

    def locate_unreadable(self, array: zarr.Array, name: str, index: Any) -> str:
        """'frame k' for the first frame of `index` that fails to read (found by reading them one
        by one: call it only after a read of `index` failed), so a corrupt chunk is named exactly.
        'whole array' for arrays that are not per frame; 'frames INDEX' when each frame reads."""
        per_frame = name != "valid" and array.ndim >= 1 and array.shape[0] == self.n_frames
        if not per_frame:
            return "whole array"
        if index is None:
            frames = range(array.shape[0])
        elif isinstance(index, slice):
            frames = range(*index.indices(array.shape[0]))
        elif isinstance(index, (list, tuple, np.ndarray)):
            frames = [int(i) for i in index]
        else:
            return f"frame {int(index)}"
        for k in frames:
            try:
                array[k]
            except Exception:
                return f"frame {k}"
        return f"frames {index}"


class Store:
    """A prism store on the local disk.

    Args:
        path: the store folder (e.g. data/prism.zarr).
        mode: "r" to read an existing store, "a" to create it if needed and write.
    """

    def __init__(self, path: str | Path, mode: str = "r"):
        self.path = Path(path)
        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', got {mode!r}")
        self.mode = mode
        if mode == "r":
            if not (self.path / "zarr.json").is_file():
                raise StoreError(f"{self.path}: no prism store here (no zarr.json); run `prism-data ingest` first")
            self.root = _open_root(self.path)
            schema = self.root.attrs.get("schema")
            if schema != STORE_SCHEMA:
                raise StoreError(f"{self.path}: store schema {schema!r}, expected {STORE_SCHEMA!r}")
        else:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.root = zarr.open_group(str(self.path), mode="a")
            except OSError as exc:
                raise StoreError(f"{self.path}: cannot create the store ({exc.strerror or exc})") from exc
            except (ValueError, TypeError, KeyError) as exc:
                raise StoreError(f"{self.path / 'zarr.json'}: not a readable Zarr group ({type(exc).__name__}: "
                                 f"{exc}); expected a prism store") from None
            schema = self.root.attrs.get("schema")
            if schema is None:
                self.root.update_attributes({"schema": STORE_SCHEMA, "created_by": f"prism-endo {__version__}"})
            elif schema != STORE_SCHEMA:
                raise StoreError(f"{self.path}: store schema {schema!r}, expected {STORE_SCHEMA!r}")
            self.root.require_group("clips")

    # --- reading -----------------------------------------------------------------------------

    def _clips_dir(self) -> Path:
        return self.path / "clips"

    def all_clip_ids(self) -> list[str]:
        """Every clip group present, complete or not, sorted."""
        folder = self._clips_dir()
        if not folder.is_dir():
            return []
        return sorted(p.name for p in folder.iterdir() if (p / "zarr.json").is_file())

    def status(self, clip_id: str) -> str | None:
        """'complete', 'writing' (or another unfinished state), or None when absent."""
        # The group's zarr.json read directly (Zarr v3 keeps a group's attributes in it): opening
        # the group through Zarr costs a millisecond or more, and every stage asks per clip.
        if not is_clip_name(clip_id):  # `../../other.zarr/clips/X` is no clip of this store
            return None
        path = self._clips_dir() / clip_id / "zarr.json"
        try:
            meta = json.loads(path.read_bytes())
        except FileNotFoundError:
            return None
        except (ValueError, UnicodeDecodeError) as exc:
            raise StoreError(f"{path}: not a readable Zarr group ({type(exc).__name__}: {exc}); "
                             "expected a clip group of a prism store") from None
        node_type = meta.get("node_type") if isinstance(meta, dict) else None
        if node_type != "group":
            raise StoreError(f"{path}: not a Zarr group (node_type {node_type!r}); "
                             "expected a clip group of a prism store")
        attrs = meta.get("attributes") or {}
        return str(attrs.get("status", WRITING))

    def clip_ids(self) -> list[str]:
        """The complete clips, sorted: the only ones later stages see."""
        return [c for c in self.all_clip_ids() if self.status(c) == COMPLETE]

    def clip(self, clip_id: str) -> Clip:
        """A complete clip; StoreError when it is absent or unfinished."""
        status = self.status(clip_id)
        if status != COMPLETE:
            what = "is not in the store" if status is None else f"is not complete (status {status!r})"
            raise StoreError(f"{self.path}: clip {clip_id!r} {what}")
        group_mode = "r" if self.mode == "r" else "r+"
        return Clip(self.path, clip_id, zarr.open_group(str(self._clips_dir() / clip_id), mode=group_mode))

    def clips(self) -> Iterable[Clip]:
        for clip_id in self.clip_ids():
            yield self.clip(clip_id)

    def recipes(self, clip_ids: Iterable[str] | None = None,
                modalities: Iterable[str] | None = None) -> dict[str, dict[str, Any]]:
        """{clip id: recipe} of the given (default: all complete) clips, sorted by id: every
        recorded fact that decides their stored arrays (`prism.pipeline.recipe.clip_recipe`;
        `modalities` limits the maps listed to those, None lists every map)."""
        ids = sorted(self.clip_ids() if clip_ids is None else clip_ids)
        names = None if modalities is None else tuple(modalities)
        return {clip_id: clip_recipe(self.clip(clip_id).attrs, names) for clip_id in ids}

    def fingerprint(self, clip_ids: Iterable[str] | None = None, modalities: Iterable[str] | None = None) -> str:
        """sha256 over the recipes (`recipes`) of the given (default: all complete) clips.

        A clip added or removed, re-ingested from a changed source or with another size, crop,
        camera, frame selection, valid-mask rules or ingest version, or whose maps (among
        `modalities`; None: all) were recomputed by another extractor, parameters or weights,
        changes it.
        """
        return recipes_digest(self.recipes(clip_ids, modalities))

    # --- writing -----------------------------------------------------------------------------

    def _require_writable(self) -> None:
        if self.mode != "a":
            raise StoreError(f"{self.path}: opened read-only")

    def begin_clip(self, clip_id: str, attrs: dict[str, Any], overwrite: bool = False) -> ClipWriter:
        """Start (or restart) writing clip `clip_id`.

        An unfinished group left by an interrupted writer, or one whose metadata is damaged, is
        removed and rewritten. A complete clip is an error unless `overwrite` (the caller decides
        whether it is unchanged).
        """
        self._require_writable()
        if "/" in clip_id or clip_id.startswith("."):
            raise InputError(clip_id, "a clip id may not contain '/' or start with '.'")
        try:
            status = self.status(clip_id)
        except StoreError:  # damaged metadata: nothing in the group can be trusted
            log.warning("%s: clip %s has damaged metadata; rewriting it", self.path, clip_id)
            status = None
        if status == COMPLETE and not overwrite:
            raise StoreError(f"{self.path}: clip {clip_id!r} is complete; pass overwrite to rewrite it")
        self.delete_clip(clip_id)
        initial = dict(attrs)
        initial["status"] = WRITING
        initial["written_by"] = f"prism-endo {__version__}"
        # Created with its attributes in one write, at the group's own path (as `clip` opens
        # it): a third of the time of opening "clips", creating the group, then setting them.
        group = zarr.create_group(str(self._clips_dir() / clip_id), attributes=_jsonable(initial))
        return ClipWriter(self, clip_id, group)

    def delete_clip(self, clip_id: str) -> None:
        self._require_writable()
        folder = self._clips_dir() / clip_id
        if folder.exists():
            shutil.rmtree(folder)

    def begin_array(
        self,
        clip_id: str,
        name: str,
        frame_shape: Sequence[int],
        dtype: Any,
        shard_frames: int = DEFAULT_SHARD_FRAMES,
    ) -> FrameArrayWriter:
        """Start writing a per-frame array into an existing complete clip (maps).

        The array is invisible (`Clip.has` is False) until `finish_array` marks it complete.
        """
        clip = self.clip(clip_id)
        arrays = dict(clip.group.attrs.get("arrays", {}))
        arrays[name] = {"status": WRITING}
        clip.group.attrs["arrays"] = arrays
        return _create_frame_array(clip.group, name, frame_shape, dtype, shard_frames, expected_frames=clip.n_frames)

    def finish_array(self, clip_id: str, name: str, writer: FrameArrayWriter, info: dict[str, Any]) -> None:
        """Flush `writer`, check its length equals the clip's, and mark array `name` complete."""
        clip = self.clip(clip_id)
        length = writer.close()
        if length != clip.n_frames:
            raise StoreError(f"{self.path}: clip {clip_id}, array {name}: {length} frames, expected {clip.n_frames}")
        arrays = dict(clip.group.attrs.get("arrays", {}))
        arrays[name] = _jsonable({**info, "status": COMPLETE})
        clip.group.attrs["arrays"] = arrays

    def set_clip_attrs(self, clip_id: str, attrs: dict[str, Any]) -> None:
        """Update attributes of a complete clip (statistics computed later)."""
        self._require_writable()
        self.clip(clip_id).group.update_attributes(_jsonable(attrs))
