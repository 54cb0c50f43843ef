"""Canonical split definitions shipped as package data (`manifests/data/`).

- `c3vd_split()`: the C3VD sequence split used by the PRISM paper (train 15, val 3, test 4).
- `paper_video_ids()`: the 31 Hyper-Kvasir videos (BBPS 2-3) the paper trained on.
- `paper_video_order()`: the order in which the paper's reference code concatenated those
  videos before its sequential frame-level split (what the `prism` scheme needs to put the
  same frames in the same splits).

The schemes that use them live in `prism.samplers.splits`; this module only reads the files
and matches store clips to their entries.
"""

from __future__ import annotations

import re
from functools import lru_cache
from importlib import resources
from typing import Any, Mapping

from prism.core.errors import InputError

#: The split names a manifest can hold ("all" is the union of the three).
SPLITS = ("train", "val", "test")

#: Names datasets use for their splits, mapped to ours (SegCol calls its validation set "valid").
_SPLIT_ALIASES = {
    "train": "train",
    "training": "train",
    "val": "val",
    "valid": "val",
    "validation": "val",
    "test": "test",
    "testing": "test",
}

_C3VD_SEQUENCE = re.compile(r"(cecum|desc|sigmoid|trans)_t[1-4]_[abc]")
_UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def _data_lines(name: str) -> list[str]:
    """Non-empty, non-comment lines of package data file `name`."""
    text = resources.files("prism.manifests").joinpath("data", name).read_text(encoding="utf-8")
    return [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]


def normalise_split(name: str | None) -> str | None:
    """Map a dataset's split name ("train", "valid", "validation", ...) to train/val/test.

    None stays None; an unknown name raises InputError (a dataset adapter wrote something new).
    """
    if name is None:
        return None
    key = str(name).strip().lower()
    if key not in _SPLIT_ALIASES:
        raise InputError("split", f"{name!r} is not a known split name; expected one of {sorted(_SPLIT_ALIASES)}")
    return _SPLIT_ALIASES[key]


@lru_cache(maxsize=None)
def c3vd_split() -> dict[str, str]:
    """C3VD sequence name (e.g. "cecum_t4_b") -> "train" | "val" | "test", as the paper used it."""
    table: dict[str, str] = {}
    for line in _data_lines("c3vd_split.txt"):
        sequence, split = line.split()
        table[sequence] = normalise_split(split)
    return table


@lru_cache(maxsize=None)
def paper_video_ids() -> tuple[str, ...]:
    """The 31 Hyper-Kvasir video ids (uuids, sorted) of the PRISM paper's training set."""
    return tuple(_data_lines("hyperkvasir_paper_videos.txt"))


@lru_cache(maxsize=None)
def paper_video_order() -> tuple[str, ...]:
    """The paper's 31 videos in the order its reference concatenated them for the frame-level split."""
    order = tuple(_data_lines("hyperkvasir_paper_order.txt"))
    # Both files ship together; a mismatch is a packaging bug worth failing loudly on.
    if sorted(order) != sorted(paper_video_ids()):
        raise InputError("hyperkvasir_paper_order.txt", "does not hold the same ids as hyperkvasir_paper_videos.txt")
    return order


def c3vd_sequence_name(name: str) -> str | None:
    """The C3VD sequence named inside `name` ("c3vd_cecum_t1_a", ".../trans_t4_b_under_review"), or None."""
    match = _C3VD_SEQUENCE.search(name)
    return match.group(0) if match else None


def hyperkvasir_video_id(name: str) -> str | None:
    """The Hyper-Kvasir uuid inside `name` (a clip id or a source path), or None."""
    match = _UUID.search(name.lower())
    return match.group(0) if match else None


def official_split(dataset: str, clip_id: str, attrs: Mapping[str, Any] | None = None) -> str | None:
    """The split the dataset itself gives a clip ("train", "val" or "test"), or None when it has none.

    The clip attr "split" (what the adapter recorded: C3VD's paper split, SegCol's train/valid)
    comes first; otherwise the canonical split of the clip's name or source path (C3VD's
    sequences). Both the samplers (which keep it under every scheme) and the manifest checks
    (which refuse official test clips in training) ask this one function.

    Raises:
        InputError: the attr holds a split name this project does not know.
    """
    attrs = attrs or {}
    try:
        split = normalise_split(attrs.get("split"))
    except InputError as exc:
        raise InputError(f"clip {clip_id}", f"attr split: {exc.problem}") from None
    if split is None:
        split = canonical_split(dataset, clip_id) or canonical_split(dataset, str(attrs.get("source", "")))
    return split


def canonical_split(dataset: str, name: str) -> str | None:
    """The split a canonical definition gives clip `name` of `dataset`, or None when it has none.

    Only C3VD has one (its sequence split); other datasets record their own split, or none.
    """
    if dataset.lower() == "c3vd":
        sequence = c3vd_sequence_name(name)
        return c3vd_split().get(sequence) if sequence else None
    return None
