"""`prism-data inspect MANIFEST`: what a manifest holds and whether its store still matches.

`inspect_manifest(path)` reads the file (a broken file is a ManifestError, as for loading)
and reports the store's state instead of failing on it, so a user can see *why* a manifest
no longer loads. `format_manifest_table(info)` renders the result for the terminal; the
`prism-data inspect` command picks this or the store inspector by the path it is given.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from prism.manifests.official import ALLOW_FLAG, allows_test_clips, official_test_clips
from prism.manifests.schema import ManifestError, load_manifest
from prism.core.errors import InputError
from prism.pipeline.recipe import store_changes
from prism.pipeline.store import COMPLETE, Store, StoreError

log = logging.getLogger(__name__)


def _clip_states(manifest, store: Store | None) -> tuple[dict[str, str], dict[str, list[str]]]:
    """(clip id -> "ok", "missing", "not complete", "damaged" or "changed", for every clip of the
    manifest; changed clip id -> what changed, in words). "changed": its recipe in the store
    differs from the manifest's record (`prism.pipeline.recipe`)."""
    states = {}
    for clip_id in sorted(manifest.clips):
        try:
            status = None if store is None else store.status(clip_id)
        except StoreError:
            status = "damaged"
        states[clip_id] = ("missing" if status is None else "ok" if status == COMPLETE
                           else "damaged" if status == "damaged" else "not complete")
    recorded = {c: manifest.store_recipe[c] for c, state in states.items()
                if state == "ok" and c in (manifest.store_recipe or {})}
    changes = store_changes(recorded, store.recipes(recorded, manifest.modalities)) if recorded else {}
    states.update({c: "changed" for c in changes})
    return states, changes


def _store_status(manifest) -> dict[str, Any]:
    """The store's state ("ok" or a ManifestError reason), its message, its fingerprint now, each
    clip's state and, per changed clip, what changed (`_clip_states`)."""
    try:
        store = Store(manifest.store_path)
    except StoreError:
        store = None
    states, changes = _clip_states(manifest, store)
    current = None
    if store is not None and all(state in ("ok", "changed") for state in states.values()):
        current = store.fingerprint(manifest.clips, manifest.modalities)
    found = {"clips": states, "changes": changes}
    try:
        manifest.check_store()
    except ManifestError as exc:
        return {"status": exc.reason, "message": exc.problem, "fingerprint_now": current, **found}
    return {
        "status": "ok",
        "message": "store present, recipe unchanged, every clip and modality present",
        "fingerprint_now": manifest.store_fingerprint,
        **found,
    }


def inspect_manifest(path: str | Path) -> dict[str, Any]:
    """Describe a manifest file: kind, split, intervals, modalities, counts, store status.

    Returns a JSON-ready dict: {"path", "schema", "kind", "split", "store", "store_exists",
    "store_fingerprint", "store_status": {"status", "message", "fingerprint_now", "clips": {clip id:
    "ok" | "missing" | "not complete" | "changed"}, "changes": {clip id: [what changed]}},
    "modalities", "frame_offsets", "intervals": {dataset: [k, ...]}, "samples",
    "samples_per_split": {split: n}, "datasets": {dataset: {"clips", "samples"}},
    "clips": [{"clip_id", "dataset", "n_frames", "samples", "frame_offsets", "store"}] ("store": the
    clip's state in the store, as in store_status["clips"]),
    "created_with", "official_test_clips": [clip ids of an official test split], "allows_test_clips":
    whether the manifest records --allow-test-clips-in-train}. Raises ManifestError when the file
    itself is unreadable or invalid.
    """
    manifest = load_manifest(path, check_store=False)
    status = _store_status(manifest)
    per_clip = manifest.samples_per_clip()
    clips = []
    datasets: dict[str, dict[str, int]] = {}
    intervals: dict[str, set[int]] = {}
    for clip_id in sorted(manifest.clips):
        entry = manifest.clips[clip_id]
        offsets = manifest.frame_offsets_for(clip_id)
        n = per_clip.get(clip_id, 0)
        clips.append(
            {"clip_id": clip_id, "dataset": entry.dataset, "n_frames": entry.n_frames, "samples": n,
             "frame_offsets": list(offsets), "store": status["clips"][clip_id]}
        )
        d = datasets.setdefault(entry.dataset, {"clips": 0, "samples": 0})
        d["clips"] += 1
        d["samples"] += n
        if manifest.kind == "triplets":
            intervals.setdefault(entry.dataset, set()).add(manifest.interval_for(clip_id))
    return {
        "path": str(path),
        "schema": manifest.schema,
        "kind": manifest.kind,
        "split": manifest.split,
        "store": str(manifest.store_path),
        "store_exists": os.path.isdir(manifest.store_path),
        "store_fingerprint": manifest.store_fingerprint,
        "store_status": status,
        "modalities": list(manifest.modalities),
        "frame_offsets": None if manifest.frame_offsets is None else list(manifest.frame_offsets),
        "intervals": {d: sorted(ks) for d, ks in sorted(intervals.items())},
        "samples": len(manifest.samples),
        "samples_per_split": {manifest.split: len(manifest.samples)},
        "datasets": dict(sorted(datasets.items())),
        "clips": clips,
        "created_with": dict(manifest.created_with),
        "official_test_clips": _official_test_clips(manifest),
        "allows_test_clips": allows_test_clips(manifest),
    }


def _official_test_clips(manifest) -> list[str]:
    try:
        return official_test_clips(manifest)
    except InputError as exc:  # a clip records an unknown split name: say so, do not fail the report
        log.warning("%s", exc)
        return []


def format_manifest_table(info: dict[str, Any]) -> str:
    """`inspect_manifest`'s result as text: a header block, then one row per clip."""
    status = info["store_status"]
    offsets = info["frame_offsets"] if info["frame_offsets"] is not None else "per clip"
    intervals = ", ".join(f"{d} {'/'.join(map(str, ks))}" for d, ks in info["intervals"].items()) or "-"
    lines = [
        f"manifest     {info['path']}  ({info['schema']})",
        f"kind         {info['kind']}   split {info['split']}   samples {info['samples']}",
        f"intervals    {intervals}   frame offsets {offsets}",
        f"modalities   {', '.join(info['modalities'])}",
        f"store        {info['store']}",
        f"fingerprint  {info['store_fingerprint'][:16]}  {status['status']}: {status['message']}",
    ]
    created = info.get("created_with") or {}
    if created:
        lines.append(f"created with {created.get('command', '?')} (prism-endo {created.get('version', '?')})")
    for dataset, rule in sorted((created.get("split_rules") or {}).items()):
        lines.append(f"split of {dataset}: {rule}")
    test_clips = info.get("official_test_clips") or []
    if test_clips and info["split"] != "test":
        verdict = (f"allowed by its {ALLOW_FLAG} record" if info.get("allows_test_clips")
                   else f"prism-train refuses it (no {ALLOW_FLAG} record)")
        shown = ", ".join(test_clips[:5]) + (f" and {len(test_clips) - 5} more" if len(test_clips) > 5 else "")
        lines.append(f"test clips   {len(test_clips)} of an official test split ({shown}): {verdict}")
    lines.append("")
    rows = [["clip", "dataset", "frames", "samples", "offsets", "store"]]
    for clip in info["clips"]:
        rows.append([clip["clip_id"], clip["dataset"], str(clip["n_frames"]), str(clip["samples"]),
                     json.dumps(clip["frame_offsets"]), clip["store"]])
    for dataset, d in info["datasets"].items():
        rows.append([f"[{dataset}]", f"{d['clips']} clips", "", str(d["samples"]), "", ""])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i in (0, 1, 4, 5) else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip())
    for clip_id, changed in status.get("changes", {}).items():
        lines.append(f"changed      clip {clip_id}: " + "; ".join(changed))
    return "\n".join(lines)
