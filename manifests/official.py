"""Official test clips in a manifest used for training: found, refused, or allowed on the record.

A dataset that defines its own split (C3VD's paper split, SegCol's train/valid, any dataset
whose adapter records a clip attr "split") reserves its test clips for evaluation. `prism-data
sample` keeps them in test under every scheme unless it is given `--allow-test-clips-in-train`,
which the manifest records in ``created_with.options.allow_test_clips_in_train``. A manifest
can still hold official test clips without that record: one sampled with ``--split all`` or
``--split test``, one written by hand or by another tool. `check_test_clips` is what
`prism-train` asks of its train and val manifests before training:

- no official test clip: nothing to say;
- official test clips and the record: allowed, and the caller says so out loud
  (`warning_for_test_clips`, and the run's record);
- official test clips without the record: refused with one ManifestError naming the manifest,
  the clips and the flag.

The manifest's own split label does not change the rule, only the hint: what matters is that
the clips would train (or select the checkpoint, for a val manifest), and a manifest labelled
``test`` or ``all`` holding test clips is the plainest case of test data in training. Which
clips are official test clips is `prism.manifests.splits.official_split`'s answer, the one the
samplers use, read from each clip's store attributes (its recorded split and source) when the
store opens, else from its name alone (C3VD's canonical split).
"""

from __future__ import annotations

from typing import Any, Mapping

from prism.manifests.schema import Manifest, ManifestError, _few
from prism.manifests.splits import official_split
from prism.core.errors import plural
from prism.pipeline.store import Store, StoreError

#: The option `prism-data sample` records in created_with.options when test clips may train.
ALLOW_OPTION = "allow_test_clips_in_train"
#: The flag that sets it.
ALLOW_FLAG = "--allow-test-clips-in-train"


def official_test_clips(manifest: Manifest) -> list[str]:
    """Sorted ids of the manifest's clips that their dataset's official split puts in test.

    Each clip's store attributes (attr "split", "source") are read when the store opens, so a
    split a dataset adapter recorded counts; without the store, the clip id alone decides
    (C3VD's canonical split of its sequence name).

    Raises:
        InputError: a clip records a split name this project does not know.
    """
    attrs = _store_attrs(manifest)
    return sorted(
        clip_id
        for clip_id, entry in manifest.clips.items()
        if official_split(entry.dataset, clip_id, attrs.get(clip_id)) == "test"
    )


def allows_test_clips(manifest: Manifest) -> bool:
    """True when the manifest records that `prism-data sample` was given --allow-test-clips-in-train."""
    options = manifest.created_with.get("options")
    return isinstance(options, Mapping) and options.get(ALLOW_OPTION) is True


def check_test_clips(manifest: Manifest, role: str = "train") -> list[str]:
    """Refuse a manifest that would train on official test clips without the record.

    Args:
        manifest: a loaded manifest.
        role: how the run uses it: "train" (--manifest) or "val" (--val-manifest, which picks
            the best checkpoint and so also learns from its clips).
    Returns:
        The official test clips it holds (sorted ids): empty, or allowed by its record.
    Raises:
        ManifestError: it holds official test clips and does not record --allow-test-clips-in-train.
    """
    clips = official_test_clips(manifest)
    if clips and not allows_test_clips(manifest):
        datasets = sorted({manifest.clips[c].dataset for c in clips})
        raise ManifestError(
            manifest.path if manifest.path is not None else "manifest",
            f"holds {plural(len(clips), 'clip')} of the official test split of {', '.join(datasets)} ({_few(clips)}), "
            f"which a {role} manifest must not hold: {_hint(manifest, role)}, or pass {ALLOW_FLAG} to "
            "`prism-data sample` to train on them on the record",
        )
    return clips


def warning_for_test_clips(manifest: Manifest, clips: list[str], role: str = "train") -> str:
    """The one line `prism-train` prints when a manifest's record allows its official test clips."""
    return (
        f"{manifest.path}: the {role} manifest holds {plural(len(clips), 'clip')} of an official test split "
        f"({_few(clips)}), allowed by its {ALLOW_FLAG} record; results on these clips are not test results"
    )


def record_of_test_clips(manifests: Mapping[str, Manifest | None]) -> dict[str, Any]:
    """What a run records about the official test clips it uses (its record's "official_test_clips").

    Args:
        manifests: role ("train", "val") -> the manifest of that role, or None when absent.
    Returns:
        {role: [sorted clip ids], ..., "allowed_by": "prism-data sample --allow-test-clips-in-train"}
        for the roles holding official test clips; {} when none does. Refusing them is
        `check_test_clips`'s job; this only describes.
    """
    record: dict[str, Any] = {}
    for role, manifest in sorted(manifests.items()):
        clips = official_test_clips(manifest) if manifest is not None else []
        if clips:
            record[role] = clips
    if record:
        record["allowed_by"] = f"prism-data sample {ALLOW_FLAG}"
    return record


def _store_attrs(manifest: Manifest) -> dict[str, Mapping[str, Any]]:
    """Clip id -> store attributes, for the manifest's clips the store holds (empty without a store)."""
    try:
        store = Store(manifest.store_path)
    except StoreError:
        return {}
    out: dict[str, Mapping[str, Any]] = {}
    for clip_id in manifest.clips:
        try:
            out[clip_id] = store.clip(clip_id).attrs
        except StoreError:  # not in the store: its name alone decides
            continue
    return out


def _hint(manifest: Manifest, role: str) -> str:
    if manifest.split in ("all", "test"):
        return f"it is a --split {manifest.split} manifest; sample one with --split {role}"
    # Today's `prism-data sample` keeps them in test: this manifest is older, or made by hand.
    return "sample it again (`prism-data sample` now keeps official test clips in test)"
