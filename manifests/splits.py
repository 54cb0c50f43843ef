"""Split names, and the split a dataset itself gives a clip.

`SPLITS` and `normalise_split` are the vocabulary (a dataset's "valid" is our "val");
`official_split` answers, for the samplers and the manifest checks alike, which split a clip
belongs to by its dataset's own definition. The definitions are dataset facts and live with
the datasets: the C3VD paper split in `prism.datasets.c3vd` (`paper_split`), the paper's
Hyper-Kvasir videos and their order in `prism.datasets.hyperkvasir`.

The schemes that use them live in `prism.samplers.splits`.
"""

from __future__ import annotations

from typing import Any, Mapping

from prism.core.errors import InputError
from prism.datasets import registry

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
    """The split a dataset's own definition gives clip `name` of `dataset`, or None when it has none.

    The definitions live with the datasets (`prism.datasets.registry.canonical_split`): only C3VD
    has one (the paper's sequence split); other datasets record their own split, or none.
    """
    return registry.canonical_split(dataset, name)
