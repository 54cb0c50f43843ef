"""A clip's recipe: every recorded fact that decides what its stored arrays hold.

The store's fingerprint (`Store.fingerprint`) is a sha256 over these recipes, and a manifest
keeps them clip by clip (`store_recipe`), so a clip that was re-ingested with another size,
crop, camera or frame selection, whose valid mask came from other rules, or whose maps were
recomputed by another extractor, parameters or weights, is refused by name: "clip X: size
288x288 -> 160x160; edge maps: extractor 'classical-edges' -> 'dexined'".

What a recipe holds, all taken from the clip's attributes as ingest and maps record them:

- `n_frames`, `source_hash`: the clip's length and the sha256 of its source files;
- `size`, `crop`, `crop_rule`: stored side (pixels), the crop of the source frame
  ([x, y, w, h] in source pixels of the full frame, so inside any `--region`) and the `--crop`
  rule that chose it;
- `camera`, `target_camera`: the source camera the frames were undistorted with (the
  dataset's or `--camera`) and the stored image's pinhole (what `--target` chose), as
  `camera.to_dict()`;
- `max_frames`, `target_fps`: the frame selection (`--max-frames`, `--target-fps`);
- `valid_mask`: what the valid-mask rules found (field and overlay fractions) and, where
  recorded, the rules' thresholds;
- `ingest_version`, `ingest_format`: the prism-endo version whose ingest code wrote the clip,
  and the version of what that code stores (`prism.pipeline.ingest.INGEST_FORMAT`, bumped with
  every change of the stored content; the package version alone changes with releases only);
- `maps`: per map array the manifest reads (edge, lum), its extractor, parameters, weights'
  sha256 and output.

Where a fact is not recorded (clips written by older versions), the recipe holds None for it:
such a clip still compares equal to itself, and any later change shows.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Iterable, Mapping

from prism.core.errors import plural

#: The recipe's ingest facts: key -> (where in the clip's attributes, the name in messages).
_INGEST_FACTS = (
    ("n_frames", ("n_frames",), "frames"),
    ("source_hash", ("source_hash",), "source sha256"),
    ("size", ("size",), "size"),
    ("crop", ("crop",), "crop"),
    ("crop_rule", ("options", "crop"), "--crop"),
    ("camera", ("camera",), "camera"),
    ("target_camera", ("target_camera",), "target camera"),
    ("max_frames", ("options", "max_frames"), "--max-frames"),
    ("target_fps", ("options", "target_fps"), "--target-fps"),
    ("valid_mask", ("valid_mask",), "valid mask"),
    ("ingest_version", ("version",), "ingest version"),
    ("ingest_format", ("ingest_format",), "ingest format"),
)
#: What of a map's record (`attrs["arrays"][name]`) decides its values.
_MAP_FACTS = ("extractor", "parameters", "weights_sha256", "output")
#: Arrays written by `prism-data maps`, the ones a recipe lists under "maps".
MAP_ARRAYS = ("edge", "lum")
#: Facts of a record named first when they change.
_FIRST = ("extractor", "weights_sha256", "model")
#: Shown per changed record (a camera, a map's maker) before "and N more".
_DETAILS_SHOWN = 3


def _get(attrs: Mapping[str, Any], path: tuple[str, ...]) -> Any:
    value: Any = attrs
    for key in path:
        if not isinstance(value, Mapping):
            return None
        value = value.get(key)
    return value


def clip_recipe(attrs: Mapping[str, Any], modalities: Iterable[str] | None = None) -> dict[str, Any]:
    """The recipe of a complete clip from its attributes (JSON types only).

    Args:
        attrs: the clip group's attributes (`Clip.attrs`).
        modalities: the arrays that count (a manifest's modalities); the maps among them that
            the clip has complete are listed. None: every complete map.
    """
    recipe = {key: _get(attrs, path) for key, path, _ in _INGEST_FACTS}
    arrays = attrs.get("arrays") or {}
    names = MAP_ARRAYS if modalities is None else [m for m in modalities if m in MAP_ARRAYS]
    maps = {}
    for name in sorted(names):
        info = arrays.get(name)
        if isinstance(info, Mapping) and info.get("status") == "complete":
            maps[name] = {k: info[k] for k in _MAP_FACTS if k in info}
    recipe["maps"] = maps
    return recipe


def recipes_digest(recipes: Mapping[str, Mapping[str, Any]]) -> str:
    """sha256 over the canonical JSON of {clip id: recipe}: the store fingerprint."""
    text = json.dumps({str(k): recipes[k] for k in sorted(recipes)}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _text(key: str, value: Any) -> str:
    if value is None:
        return "none"
    if key == "size" and isinstance(value, list) and len(value) == 2:
        return f"{value[0]}x{value[1]}"
    if key in ("source_hash", "weights_sha256") and isinstance(value, str):
        return value[:12]
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=True, separators=(",", ":"))
    return repr(value) if isinstance(value, str) else str(value)


def _pair(key: str, old: Any, new: Any) -> str:
    """'a -> b', short where that still tells them apart (floats to 6 digits, hashes to 12)."""
    a, b = _text(key, old), _text(key, new)
    if a == b:
        a, b = repr(old), repr(new)
    return f"{a} -> {b}"


def _flat(record: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"rules.field_threshold": 20, ...}: nested records as dotted keys, so a change names the
    value that changed rather than the whole record."""
    flat = {}
    for key, value in record.items():
        if isinstance(value, Mapping) and value:
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _record_changes(label: str, old: Any, new: Any) -> str:
    """'LABEL: k a -> b, ...' for two records (dicts), or 'LABEL a -> b' otherwise."""
    if not (isinstance(old, Mapping) and isinstance(new, Mapping)):
        return f"{label} {_pair('', old, new)}"
    old, new = _flat(old), _flat(new)
    # What made a map or a camera first (the extractor, the weights, the model), then the rest.
    keys = sorted((k for k in set(old) | set(new) if old.get(k) != new.get(k)),
                  key=lambda k: (k not in _FIRST, _FIRST.index(k) if k in _FIRST else 0, k))
    shown = ", ".join(f"{k} {_pair(k, old.get(k), new.get(k))}" for k in keys[:_DETAILS_SHOWN])
    more = f" and {len(keys) - _DETAILS_SHOWN} more" if len(keys) > _DETAILS_SHOWN else ""
    return f"{label}: {shown}{more}"


def recipe_changes(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """What differs from recipe `old` (a manifest's) to `new` (the store's now), in words.

    A map that `old` records but `new` lacks is not listed: a missing array is the
    manifest check's "modality missing", named as such.
    """
    changes = []
    for key, _, label in _INGEST_FACTS:
        a, b = old.get(key), new.get(key)
        if a == b:
            continue
        if isinstance(a, Mapping) or isinstance(b, Mapping):
            changes.append(_record_changes(label, a, b))
        else:
            changes.append(f"{label} {_pair(key, a, b)}")
    old_maps, new_maps = old.get("maps") or {}, new.get("maps") or {}
    for name in sorted(set(old_maps) & set(new_maps)):
        if old_maps[name] != new_maps[name]:
            changes.append(_record_changes(f"{name} maps", old_maps[name], new_maps[name]))
    for name in sorted(set(new_maps) - set(old_maps)):
        changes.append(f"{name} maps: none -> {_text('', new_maps[name].get('extractor'))}")
    return changes



def store_changes(recorded: Mapping[str, Mapping[str, Any]],
                  now: Mapping[str, Mapping[str, Any]]) -> dict[str, list[str]]:
    """{clip id: what changed} for each clip of `recorded` (a manifest's `store_recipe`) whose
    recipe `now` (the store's, same clips) differs, in clip order; empty when none does."""
    changes = {}
    for clip_id in sorted(recorded):
        found = recipe_changes(recorded[clip_id], now.get(clip_id) or {})
        if found:
            changes[clip_id] = found
    return changes


def changes_text(changes: Mapping[str, list[str]], shown: int = 1) -> str:
    """'clip X: size 288x288 -> 160x160; crop ...' for the first `shown` changed clips, and how
    many more changed."""
    ids = list(changes)
    text = "; ".join(f"clip {c}: " + "; ".join(changes[c]) for c in ids[:shown])
    if len(ids) > shown:
        text += f" (and {plural(len(ids) - shown, 'more clip')} changed)"
    return text
