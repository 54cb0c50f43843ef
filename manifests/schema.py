"""The manifest: which frames of which store clips a training or evaluation run uses.

File format (JSON, schema "prism-manifest/1", the contract of `DESIGN.md`)::

    {
      "schema": "prism-manifest/1",
      "kind": "triplets" | "frames" | "sequence",
      "store": "<store path, relative to the manifest's folder when possible>",
      "store_fingerprint": "<Store.fingerprint over the manifest's clips and modalities>",
      "store_recipe": {"<clip_id>": {"size": [288, 288], "crop": [...], "camera": {...}, ...,
                                     "maps": {"edge": {"extractor": "...", ...}}}},
      "frame_offsets": [-10, 0, 10],          # or null when clips differ (see below)
      "modalities": ["rgb", "edge", "lum"],   # store arrays every clip must have
      "split": "train" | "val" | "test" | "all",
      "created_with": {"version": "...", "command": "...", "options": {...}},
      "clips": {"<clip_id>": {"dataset": "...", "n_frames": 500, "K": [[...]], "fps": 25.0,
                              "frame_offsets": [-1, 0, 1]}},   # per-clip offsets: optional
      "samples": [["<clip_id>", 123], ...]    # target frame t of each sample
    }

Frame offsets: with one interval for every clip the offsets are the top-level
"frame_offsets" and clip entries carry none. With several (per-dataset or automatic
intervals) the top-level value is null and every clip entry has its own "frame_offsets".
`Manifest.frame_offsets_for(clip_id)` hides the difference.

Store recipe: per clip, every recorded fact that decides its stored arrays (source hash,
length, size, crop, cameras, frame selection, valid mask, ingest version, and the extractor,
parameters and weights of each map among the modalities; `prism.pipeline.recipe`); the
fingerprint is their sha256. A store whose recipe changed is refused naming the clip and what
changed ("clip X: size 288x288 -> 160x160"). A manifest without `store_recipe` (written before
it was recorded) is refused by the store check with the advice to run `prism-data sample`
again: its fingerprint covered only ids, lengths and source hashes, so it cannot tell a clip
re-ingested at another size from the one it was built on.

Sample t of clip c stands for frames t + o for o in the clip's offsets; every such frame
lies in [0, n_frames). Loading validates the file and, by default, the store it points at:
schema version, store present, fingerprint equal, every clip, frame and modality present,
each clip of the length the file says. Numbers a hand edit can break are checked too: a frame
too large for int64 is the same "leaves the clip" error as any other, fps must be positive.
Any problem is one ManifestError naming the file and what is wrong.

Files are deterministic: keys sorted, no timestamps, samples one per line, so the same
store and options give a byte-identical manifest.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from prism.core.errors import InputError
from prism.pipeline.recipe import changes_text, recipes_digest, store_changes
from prism.pipeline.store import COMPLETE, Store, StoreError

log = logging.getLogger(__name__)

MANIFEST_SCHEMA = "prism-manifest/1"
KINDS = ("triplets", "frames", "sequence")
SPLIT_NAMES = ("train", "val", "test", "all")
_REQUIRED = ("schema", "kind", "store", "store_fingerprint", "frame_offsets", "modalities", "split", "created_with", "clips", "samples")


class ManifestError(InputError):
    """A manifest file is unreadable, of another schema, inconsistent, or out of step with its store.

    The message names the manifest file and the problem (`InputError(source, problem)`).
    `reason` classifies it for tools: "unreadable", "schema", "invalid", "store missing",
    "clips missing", "changed", "outdated" (no store recipe: written by an older version) or
    "modality missing".
    """

    def __init__(self, source, problem: str, reason: str = "invalid"):
        super().__init__(source, problem)
        self.reason = reason


@dataclass(frozen=True)
class ClipEntry:
    """What a manifest records about one clip.

    Attributes:
        dataset: the clip's dataset.
        n_frames: the clip's length when the manifest was written.
        K: 3x3 intrinsics in pixels of the stored image (rows).
        fps: frame rate of the stored frames, or None when unknown.
        frame_offsets: this clip's offsets, or None to use the manifest's.
    """

    dataset: str
    n_frames: int
    K: tuple[tuple[float, ...], ...]
    fps: float | None = None
    frame_offsets: tuple[int, ...] | None = None

    @property
    def K_array(self) -> np.ndarray:
        """K as a 3x3 float64 array (pixels of the stored image)."""
        return np.asarray(self.K, dtype=np.float64)

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "dataset": self.dataset,
            "n_frames": self.n_frames,
            "K": [list(row) for row in self.K],
            "fps": self.fps,
        }
        if self.frame_offsets is not None:
            data["frame_offsets"] = list(self.frame_offsets)
        return data


@dataclass(frozen=True)
class Manifest:
    """A typed, validated manifest (see the module doc for the file format).

    Attributes:
        kind: "triplets", "frames" or "sequence".
        store_path: the store, absolute.
        store_fingerprint: Store.fingerprint over the clips below and the modalities, when written.
        frame_offsets: offsets shared by every clip, or None when each clip has its own.
        modalities: store arrays the run reads for every frame ("rgb", "edge", "lum", ...).
        split: "train", "val", "test" or "all".
        clips: clip id -> ClipEntry (only clips that have samples).
        samples: (clip id, target frame t) per sample, in file order.
        created_with: {"version", "command", "options"}: how it was made.
        store_recipe: clip id -> `Store.recipes` of the clips (what their arrays were made
            with), when written; None in manifests of older versions.
        path: the file it was loaded from or last saved to (not part of the file).
    """

    kind: str
    store_path: Path
    store_fingerprint: str
    frame_offsets: tuple[int, ...] | None
    modalities: tuple[str, ...]
    split: str
    clips: Mapping[str, ClipEntry]
    samples: tuple[tuple[str, int], ...]
    created_with: Mapping[str, Any] = field(default_factory=dict)
    store_recipe: Mapping[str, Mapping[str, Any]] | None = None
    path: Path | None = field(default=None, compare=False)
    schema: str = MANIFEST_SCHEMA

    # --- queries -----------------------------------------------------------------------------

    def frame_offsets_for(self, clip_id: str) -> tuple[int, ...]:
        """The frame offsets of clip `clip_id`'s samples (its own, else the manifest's)."""
        entry = self.clips.get(clip_id)
        if entry is None:
            raise ManifestError(self._source, f"clip {clip_id!r} is not in the manifest")
        offsets = entry.frame_offsets if entry.frame_offsets is not None else self.frame_offsets
        if offsets is None:  # excluded by validation; kept for manifests built in memory
            raise ManifestError(self._source, f"clip {clip_id!r} has no frame_offsets and the manifest none")
        return offsets

    def interval_for(self, clip_id: str) -> int:
        """The largest |offset| of the clip's samples (the triplet interval; 0 for frames)."""
        return max(abs(o) for o in self.frame_offsets_for(clip_id))

    def samples_per_clip(self) -> dict[str, int]:
        """Clip id -> number of samples, sorted by clip id."""
        counts: dict[str, int] = {}
        for clip_id, _ in self.samples:
            counts[clip_id] = counts.get(clip_id, 0) + 1
        return dict(sorted(counts.items()))

    @property
    def _source(self) -> str:
        return str(self.path) if self.path is not None else "manifest"

    # --- file --------------------------------------------------------------------------------

    def to_json(self, manifest_dir: Path | None = None) -> dict[str, Any]:
        """The file's JSON object; "store" is relative to `manifest_dir` when possible."""
        store = _store_field(self.store_path, manifest_dir)
        recipe = {} if self.store_recipe is None else {"store_recipe": _plain(self.store_recipe)}
        return {
            **recipe,
            "schema": self.schema,
            "kind": self.kind,
            "store": store,
            "store_fingerprint": self.store_fingerprint,
            "frame_offsets": None if self.frame_offsets is None else list(self.frame_offsets),
            "modalities": list(self.modalities),
            "split": self.split,
            "created_with": _plain(self.created_with),
            "clips": {clip_id: self.clips[clip_id].to_json() for clip_id in sorted(self.clips)},
            "samples": [[clip_id, int(t)] for clip_id, t in self.samples],
        }

    def dumps(self, manifest_dir: Path | None = None) -> str:
        """The file's text: sorted keys, two-space indent, one sample per line, final newline."""
        return _dumps(self.to_json(manifest_dir))

    def save(self, path: str | Path) -> "Manifest":
        """Write atomically to `path` (see `save_manifest`); returns the manifest with `path` set."""
        return save_manifest(self, path)

    @classmethod
    def load(cls, path: str | Path, check_store: bool = True) -> "Manifest":
        """Read and validate `path` (see `load_manifest`)."""
        return load_manifest(path, check_store=check_store)

    # --- validation --------------------------------------------------------------------------

    def check(self) -> None:
        """Check the manifest on its own: kind, split, offsets and every sample's frames."""
        source = self._source
        if self.schema != MANIFEST_SCHEMA:
            raise ManifestError(source, f"schema {self.schema!r} is not supported; expected {MANIFEST_SCHEMA!r}")
        if self.kind not in KINDS:
            raise ManifestError(source, f"kind {self.kind!r}; expected one of {', '.join(KINDS)}")
        if self.split not in SPLIT_NAMES:
            raise ManifestError(source, f"split {self.split!r}; expected one of {', '.join(SPLIT_NAMES)}")
        if not self.modalities:
            raise ManifestError(source, "modalities is empty; expected at least one store array such as rgb")
        if self.store_recipe is not None:
            if recipes_digest(self.store_recipe) != self.store_fingerprint:
                raise ManifestError(source, "store_fingerprint is not the sha256 of store_recipe (edited by hand?); "
                                            "run `prism-data sample` again")
        for clip_id, entry in self.clips.items():
            offsets = entry.frame_offsets if entry.frame_offsets is not None else self.frame_offsets
            if offsets is None:
                raise ManifestError(source, f"clip {clip_id!r} has no frame_offsets and the manifest has none")
            if 0 not in offsets:
                raise ManifestError(source, f"clip {clip_id!r}: frame_offsets {list(offsets)} must include 0 (the target)")
        by_clip: dict[str, list[int]] = {}
        for clip_id, t in self.samples:
            by_clip.setdefault(clip_id, []).append(t)
        unknown = sorted(set(by_clip) - set(self.clips))
        if unknown:
            raise ManifestError(source, f"samples refer to clip(s) not listed under clips: {_few(unknown)}")
        for clip_id, targets in by_clip.items():
            offsets = self.frame_offsets_for(clip_id)
            n = self.clips[clip_id].n_frames
            lo, hi = min(offsets), max(offsets)
            # Python integers, not int64: a frame such as 10**30 in a hand-edited file must be
            # this one error, not an OverflowError from numpy.
            bad = [t for t in targets if t + lo < 0 or t + hi >= n]
            if bad:
                raise ManifestError(
                    source,
                    f"clip {clip_id!r}: sample frame {bad[0]} with offsets {list(offsets)} "
                    f"leaves the clip's {n} frames ({len(bad)} such samples)",
                )

    def check_store(self) -> Store:
        """Check the store: present, fingerprint equal, every clip complete, of the length the file
        records (`clips[id].n_frames`) and with every modality.

        Returns the opened store. Raises ManifestError naming the manifest and the problem.
        """
        source = self._source
        try:
            store = Store(self.store_path)
        except StoreError as exc:
            raise ManifestError(source, f"its store cannot be opened: {exc}", "store missing") from None
        missing = [c for c in sorted(self.clips) if store.status(c) is None]
        if missing:
            raise ManifestError(source, f"clip(s) {_few(missing)} are not in the store {self.store_path}", "clips missing")
        unfinished = [c for c in sorted(self.clips) if store.status(c) != COMPLETE]
        if unfinished:
            raise ManifestError(
                source, f"clip(s) {_few(unfinished)} in the store {self.store_path} are not complete", "clips missing"
            )
        self._check_recipe(store)
        opened = {c: store.clip(c) for c in sorted(self.clips)}
        # The fingerprint hashes the store's lengths, not the file's: an edited n_frames would
        # otherwise let samples past the clip's end through check().
        for clip_id, clip in opened.items():
            if self.clips[clip_id].n_frames != clip.n_frames:
                raise ManifestError(
                    source,
                    f"clips[{clip_id!r}].n_frames is {self.clips[clip_id].n_frames}, but the clip has "
                    f"{clip.n_frames} frames in the store {self.store_path}; run `prism-data sample` again",
                )
        for modality in self.modalities:
            lacking = [c for c, clip in opened.items() if not clip.has(modality)]
            if lacking:
                raise ManifestError(
                    source,
                    f"modality {modality!r} is missing from clip(s) {_few(lacking)} of the store {self.store_path}",
                    "modality missing",
                )
        return store

    def _check_recipe(self, store: Store) -> None:
        """Refuse a store whose clips were made otherwise than the manifest records, naming the
        first changed clip and what changed; and a manifest without a recorded recipe."""
        if self.store_recipe is None:
            raise ManifestError(
                self._source, "was written before manifests recorded the store's recipe (no store_recipe): it "
                f"cannot tell whether the clips of {self.store_path} were re-ingested with another size, crop "
                "or camera, or their maps recomputed; run `prism-data sample` again", "outdated")
        unrecorded = sorted(set(self.clips) - set(self.store_recipe))
        if unrecorded:
            raise ManifestError(self._source, f"clip(s) {_few(unrecorded)} have no entry in store_recipe (edited by "
                                              "hand?); run `prism-data sample` again")
        recorded = {c: self.store_recipe[c] for c in self.clips}
        changes = store_changes(recorded, store.recipes(self.clips, self.modalities))
        if changes:
            raise ManifestError(
                self._source, f"the store {self.store_path} changed since the manifest was written: "
                f"{changes_text(changes)}; run `prism-data sample` again", "changed")


# --- reading -------------------------------------------------------------------------------------


def load_manifest(path: str | Path, check_store: bool = True) -> Manifest:
    """Read, parse and validate a manifest file.

    Args:
        path: the manifest (.json).
        check_store: also check the store (present, fingerprint, clips, modalities).
    Returns:
        The Manifest, with `store_path` absolute and `path` set.
    Raises:
        ManifestError naming the file and the first problem found.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ManifestError(path, "does not exist", "unreadable") from None
    except IsADirectoryError:
        raise ManifestError(path, "is a folder, not a manifest file", "unreadable") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(path, f"cannot be read ({exc})", "unreadable") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        hint = " (the file ends early: truncated?)" if exc.pos >= len(text.rstrip()) else ""
        raise ManifestError(
            path, f"is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}{hint}", "unreadable"
        ) from None
    manifest = manifest_from_json(doc, path)
    manifest.check()
    if check_store:
        manifest.check_store()
    return manifest


def manifest_from_json(doc: Any, path: str | Path) -> Manifest:
    """Build a Manifest from a parsed file; ManifestError on a wrong schema, field or type."""
    path = Path(path)
    if not isinstance(doc, dict):
        raise ManifestError(path, f"holds a JSON {type(doc).__name__}; expected an object")
    schema = doc.get("schema")
    if schema != MANIFEST_SCHEMA:
        what = "has no schema field" if schema is None else f"has schema {schema!r}"
        raise ManifestError(path, f"{what}; this version of prism-endo reads {MANIFEST_SCHEMA!r} only", "schema")
    absent = [key for key in _REQUIRED if key not in doc]
    if absent:
        raise ManifestError(path, f"lacks field(s) {', '.join(absent)}")

    def need(ok: bool, what: str) -> None:
        if not ok:
            raise ManifestError(path, what)

    need(isinstance(doc["kind"], str), "field kind must be a string")
    need(isinstance(doc["store"], str) and doc["store"] != "", "field store must be a non-empty path string")
    need(isinstance(doc["store_fingerprint"], str), "field store_fingerprint must be a string")
    recipe = doc.get("store_recipe")
    need(recipe is None or (isinstance(recipe, dict) and all(isinstance(r, dict) for r in recipe.values())),
         "field store_recipe must be an object of clip id -> recipe")
    need(isinstance(doc["split"], str), "field split must be a string")
    need(isinstance(doc["created_with"], dict), "field created_with must be an object")
    need(
        isinstance(doc["modalities"], list) and all(isinstance(m, str) and m for m in doc["modalities"]),
        "field modalities must be a list of array names",
    )
    frame_offsets = None if doc["frame_offsets"] is None else _offsets(doc["frame_offsets"], path, "frame_offsets")
    need(isinstance(doc["clips"], dict), "field clips must be an object of clip id -> entry")
    clips = {str(clip_id): _clip_entry(entry, path, clip_id) for clip_id, entry in doc["clips"].items()}
    need(isinstance(doc["samples"], list), "field samples must be a list of [clip_id, frame]")
    samples = []
    for i, sample in enumerate(doc["samples"]):
        ok = (
            isinstance(sample, list)
            and len(sample) == 2
            and isinstance(sample[0], str)
            and isinstance(sample[1], int)
            and not isinstance(sample[1], bool)
        )
        need(ok, f"samples[{i}] is {sample!r}; expected [clip_id, frame]")
        samples.append((sample[0], sample[1]))
    store = Path(doc["store"])
    store_path = store if store.is_absolute() else path.parent / store
    return Manifest(
        kind=doc["kind"],
        store_path=Path(os.path.abspath(store_path)),
        store_fingerprint=doc["store_fingerprint"],
        frame_offsets=frame_offsets,
        modalities=tuple(doc["modalities"]),
        split=doc["split"],
        clips=clips,
        samples=tuple(samples),
        created_with=doc["created_with"],
        store_recipe=recipe,
        path=path,
        schema=schema,
    )


def _offsets(value: Any, path: Path, where: str) -> tuple[int, ...]:
    ok = isinstance(value, list) and value and all(isinstance(o, int) and not isinstance(o, bool) for o in value)
    if not ok:
        raise ManifestError(path, f"{where} is {value!r}; expected a list of integers such as [-10, 0, 10]")
    return tuple(value)


def _clip_entry(entry: Any, path: Path, clip_id: str) -> ClipEntry:
    where = f"clips[{clip_id!r}]"
    if not isinstance(entry, dict):
        raise ManifestError(path, f"{where} must be an object")
    for key in ("dataset", "n_frames", "K"):
        if key not in entry:
            raise ManifestError(path, f"{where} lacks field {key}")
    n_frames = entry["n_frames"]
    if not isinstance(n_frames, int) or isinstance(n_frames, bool) or n_frames < 0:
        raise ManifestError(path, f"{where}.n_frames is {n_frames!r}; expected a frame count")
    try:
        K = np.asarray(entry["K"], dtype=np.float64)
    except (TypeError, ValueError):
        K = np.zeros(0)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ManifestError(path, f"{where}.K must be a finite 3x3 matrix (pixels of the stored image)")
    fps = entry.get("fps")
    if fps is not None and not _positive_finite(fps):
        raise ManifestError(path, f"{where}.fps is {fps!r}; expected a positive frame rate (frames per second) or null")
    offsets = entry.get("frame_offsets")
    return ClipEntry(
        dataset=str(entry["dataset"]),
        n_frames=n_frames,
        K=tuple(tuple(float(v) for v in row) for row in entry["K"]),
        fps=None if fps is None else float(fps),
        frame_offsets=None if offsets is None else _offsets(offsets, path, f"{where}.frame_offsets"),
    )


def _positive_finite(value: Any) -> bool:
    """True for a number > 0 that a float holds (not a bool, NaN, an infinity or an int beyond floats)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value)) and value > 0
    except OverflowError:  # an int such as 10**400
        return False


# --- writing -------------------------------------------------------------------------------------


def store_record(store: Store, clip_ids, modalities) -> dict[str, Any]:
    """The manifest fields that pin `store` down for clips `clip_ids` read as `modalities`:
    {"store_fingerprint", "store_recipe"}, to pass to `Manifest(...)`."""
    recipe = store.recipes(clip_ids, modalities)
    return {"store_fingerprint": recipes_digest(recipe), "store_recipe": recipe}


def save_manifest(manifest: Manifest, path: str | Path) -> Manifest:
    """Write `manifest` to `path` atomically (temporary file in the same folder, then rename).

    A reader never sees a half-written manifest, and an interrupted write leaves the old one.
    Returns the manifest with `path` set.
    """
    path = Path(path)
    manifest.check()
    text = manifest.dumps(Path(os.path.abspath(path.parent)))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ManifestError(path, f"its folder cannot be created ({exc.strerror or exc})") from None
    _remove_stale_temporaries(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        raise ManifestError(path, f"cannot be written ({exc.strerror or exc})") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return replace(manifest, path=path)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by someone else
        return True
    return True


def _remove_stale_temporaries(path: Path) -> None:
    """Remove `.NAME.PID.tmp` files left beside `path` by writers that were killed (kill -9 skips
    the `finally` that removes them); a live writer's file is left alone."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid_text = tmp.name[len(path.name) + 2 : -len(".tmp")]
        if pid_text.isdigit() and not _pid_alive(int(pid_text)):
            try:
                tmp.unlink()
            except OSError:
                pass


def is_manifest_file(path: str | Path) -> bool:
    """True when `path` is a file that declares itself a prism manifest (a store is a folder).

    Reads only the start of the file; for dispatching `prism-data inspect STORE|MANIFEST`.
    """
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with open(path, "rb") as handle:
            head = handle.read(4096)
    except OSError:
        return False
    return path.suffix.lower() == ".json" or b"prism-manifest/" in head


def _store_field(store_path: Path, manifest_dir: Path | None) -> str:
    store_path = Path(os.path.abspath(store_path))
    if manifest_dir is None:
        return store_path.as_posix()
    try:
        return Path(os.path.relpath(store_path, manifest_dir)).as_posix()
    except ValueError:  # another drive (Windows): no relative path exists
        return store_path.as_posix()


def _plain(value: Any) -> Any:
    """Options as plain JSON types (tuples to lists, paths to strings)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return value.as_posix()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _dumps(doc: Mapping[str, Any]) -> str:
    lines = []
    for key in sorted(doc):
        value = doc[key]
        if key == "samples":
            if value:
                body = ",\n    ".join(json.dumps(s, separators=(", ", ": ")) for s in value)
                text = "[\n    " + body + "\n  ]"
            else:
                text = "[]"
        elif key == "store_recipe" and value:
            # One line per clip: a recipe holds two cameras and a mask record, ~50 lines indented.
            body = ",\n    ".join(f"{json.dumps(c)}: {json.dumps(value[c], sort_keys=True, ensure_ascii=False)}"
                                  for c in sorted(value))
            text = "{\n    " + body + "\n  }"
        else:
            text = json.dumps(value, sort_keys=True, indent=2, ensure_ascii=False).replace("\n", "\n  ")
        lines.append(f"  {json.dumps(key)}: {text}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _few(items: Sequence[str], shown: int = 5) -> str:
    head = ", ".join(repr(i) for i in items[:shown])
    return head + (f" and {len(items) - shown} more" if len(items) > shown else "")
