"""Which extractor made the maps a model was trained on, and whether its test maps are the same.

A model that takes edge or luminance maps learned what DexiNed's (or the classical fallback's)
edges look like; scored on another extractor's maps it gives numbers that look valid and are
not. So every checkpoint records, per map it reads, the map's provenance as `prism-data maps`
wrote it into the store (`attrs["arrays"][name]` of each clip):

    {"extractor": "dexined/official-architecture", "parameters": {"output": "mean"},
     "weights_sha256": "9a…", "weights": "/abs/path/10_model.pth", "n_clips": 31}

and `prism-eval run` / `predict` compare the maps they feed the model with it. Two maps are of
one kind when their extractor (name and version), parameters and weights' sha256 agree. The
weights' path is recorded (so `predict` can find the file again) but not compared, and neither
are the device and the precision the maps ran at. Maps stored before parameters were recorded
compare by extractor, weights and output alone.

A checkpoint's record is its payload's "maps" entry: {map name: provenance}, {} for a task
that reads no map; checkpoints written before the record existed have none (`None` here).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from prism.core.errors import InputError

__all__ = ["RECORD_KEY", "ALLOW_FLAG", "MAP_OPTIONS", "provenance", "clip_provenance", "describe", "differences",
           "extractor_kind", "extractor_spec", "maps_options", "training_record", "MapsCheck", "check_maps",
           "store_maps"]

#: The checkpoint payload's key.
RECORD_KEY = "maps"
#: The one flag that lets evaluation use maps of another kind than the training maps.
ALLOW_FLAG = "--allow-other-maps"
#: The `prism-data maps` option that makes each map.
MAP_OPTIONS = {"edge": "--edges", "lum": "--lum"}


def provenance(info: Mapping[str, Any] | None) -> dict[str, Any]:
    """The compared facts of a stored map's info (`attrs["arrays"][name]`), plus its weights' path.

    Unknown facts are None: `extractor` None means the store does not say what made the map
    (an array written by another tool, or a store made before maps recorded it).
    """
    info = info if isinstance(info, Mapping) else {}
    parameters = info.get("parameters")
    if parameters is None and info.get("output") is not None:
        parameters = {"output": info["output"]}  # stored before parameters were recorded
    return {"extractor": info.get("extractor"), "parameters": parameters,
            "weights_sha256": info.get("weights_sha256"), "weights": info.get("weights")}


def clip_provenance(clip: Any, name: str) -> dict[str, Any]:
    """`provenance` of map `name` of a store clip."""
    return provenance(clip.attrs.get("arrays", {}).get(name))


def describe(prov: Mapping[str, Any] | None) -> str:
    """One phrase naming a provenance, e.g. `dexined/official-architecture (weights 10_model.pth,
    sha256 9a3f…, output mean)`."""
    if not prov or prov.get("extractor") is None:
        return "an extractor the store does not name"
    parts = []
    if prov.get("weights") or prov.get("weights_sha256"):
        name = Path(str(prov["weights"])).name if prov.get("weights") else "?"
        parts.append(f"weights {name}, sha256 {str(prov.get('weights_sha256'))[:12]}")
    parameters = prov.get("parameters")
    if isinstance(parameters, Mapping) and parameters:
        parts.append(", ".join(f"{k} {v}" for k, v in parameters.items()))
    return str(prov["extractor"]) + (f" ({'; '.join(parts)})" if parts else "")


def extractor_kind(prov: Mapping[str, Any] | None) -> str | None:
    """"classical", "dexined" or "lumnet": the extractor family of a provenance, None when unknown."""
    kind = str((prov or {}).get("extractor") or "").split("/")[0]
    if kind.startswith("classical"):
        return "classical"
    return kind if kind in ("dexined", "lumnet") else None


def extractor_spec(prov: Mapping[str, Any] | None) -> str:
    """The `--edges` / `--lum` value (as `prism-data maps` and `prism-eval predict` take it) of the
    extractor that made `prov`: `classical`, `dexined:/w/10_model.pth`, `lumnet:/w/shades/`, or
    `SPEC` when the store does not say."""
    kind = extractor_kind(prov)
    if kind in ("dexined", "lumnet"):
        return f"{kind}:{(prov or {}).get('weights') or ('WEIGHTS.pth' if kind == 'dexined' else 'FOLDER')}"
    return kind or "SPEC"


def maps_options(name: str, prov: Mapping[str, Any] | None) -> str:
    """The `prism-data maps` options that make map `name` as `prov` was made, e.g.
    `--edges dexined:/w/10_model.pth --edge-output fused`."""
    text = f"{MAP_OPTIONS.get(name, f'--{name}')} {extractor_spec(prov)}"
    output = ((prov or {}).get("parameters") or {}).get("output")
    fused = extractor_kind(prov) == "dexined" and output not in (None, "mean")
    return text + (f" --edge-output {output}" if fused else "")


def differences(expected: Mapping[str, Any], found: Mapping[str, Any]) -> list[str]:
    """The compared fields (extractor, parameters, weights_sha256) in which two provenances differ.

    Parameters are compared only when both sides recorded them.
    """
    out = [key for key in ("extractor", "weights_sha256") if expected.get(key) != found.get(key)]
    a, b = expected.get("parameters"), found.get("parameters")
    if a is not None and b is not None and dict(a) != dict(b):
        out.append("parameters")
    return out


def _known(prov: Mapping[str, Any] | None) -> bool:
    return bool(prov) and prov.get("extractor") is not None


# --- training --------------------------------------------------------------------------------------


def training_record(manifest: Any, names: Iterable[str], store: Any = None) -> dict[str, dict[str, Any]]:
    """The record of maps `names` over a training manifest's clips, for its checkpoints.

    Raises:
        InputError (naming the manifest and two clips that differ): the clips' maps of one
            name come from different extractors, parameters or weights.
    """
    from prism.pipeline.store import Store

    store = store if store is not None else Store(manifest.store_path)
    clip_ids = list(manifest.clips)
    record: dict[str, dict[str, Any]] = {}
    for name in (n for n in names if n in MAP_OPTIONS):  # edge_label (EdgeNet's target) is no map
        first_clip, first = None, None
        for clip_id in clip_ids:
            prov = clip_provenance(store.clip(clip_id), name)
            if first is None:
                first_clip, first = clip_id, prov
                continue
            if differences(first, prov):
                raise InputError(
                    manifest.path,
                    f"clips {first_clip} and {clip_id} have {name!r} maps of different kinds ({describe(first)} vs "
                    f"{describe(prov)}); a model trains on one kind of map: recompute them with `prism-data maps "
                    f"{MAP_OPTIONS.get(name, '--' + name)} SPEC --overwrite` or sample the clips apart",
                )
        if first is not None:
            record[name] = {**first, "n_clips": len(clip_ids)}
    return record


# --- evaluation ------------------------------------------------------------------------------------


class MapsCheck:
    """The outcome of `check_maps`, as recorded in metrics.json and predict.json.

    Attributes:
        doc: {"allow_other_maps": bool, "verified": bool, "trained_on": record or None,
              "used": {name: [provenance + "clips"]}, "problems": [str]}.
        warnings: one line per problem that the flag let through (printed by the CLI).
    """

    def __init__(self, doc: dict[str, Any], warnings: list[str]):
        self.doc = doc
        self.warnings = warnings


def store_maps(store: Any, clip_ids: Sequence[str], names: Sequence[str]) -> dict[str, dict[str, dict[str, Any]]]:
    """{map name: {clip id: provenance}} of stored clips."""
    return {name: {clip_id: clip_provenance(store.clip(clip_id), name) for clip_id in clip_ids} for name in names}


def _group(used: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """{clip: provenance} as a list of distinct provenances, each with its clips."""
    groups: list[dict[str, Any]] = []
    for clip_id, prov in used.items():
        for group in groups:
            if not differences(group, prov) and group.get("extractor") == prov.get("extractor"):
                group["clips"].append(clip_id)
                break
        else:
            groups.append({**prov, "clips": [clip_id]})
    return groups


def check_maps(
    checkpoint: str | Path,
    record: Mapping[str, Any] | None,
    names: Sequence[str],
    used: Mapping[str, Mapping[str, Mapping[str, Any]]],
    allow_other: bool,
    where: Callable[[str], str],
    fix: Callable[[str, Mapping[str, Any]], str],
) -> MapsCheck:
    """Check that the maps given to a model are of the kind it was trained on.

    Args:
        checkpoint: the checkpoint file (named in messages).
        record: its "maps" record, or None for a checkpoint written before the record existed.
        names: the maps the networks take.
        used: {map name: {clip id (or a label): provenance}} of the maps about to be used.
        allow_other: the user's `--allow-other-maps`: problems become warnings, recorded.
        where: how messages name a clip of `used`: `where(clip_id)`.
        fix: how to make matching maps, `fix(name, trained provenance)` (ends the refusal).

    Raises:
        InputError: a problem, without `allow_other`. An old checkpoint is refused too: its
            maps cannot be checked, and a number that cannot be checked needs the user's word
            (the flag), recorded in metrics.json, not a warning that scrolls by.
    """
    problems: list[tuple[str, str]] = []  # (source, problem)
    names = list(names)
    if names and record is None:
        problems.append((str(checkpoint), f"records no map extractors (written before checkpoints recorded them), so "
                         f"the {', '.join(repr(n) for n in names)} maps it is given cannot be checked against its "
                         f"training maps; retrain it"))
    for name in names if record is not None else ():
        trained = record.get(name)
        if not _known(trained):
            problems.append((str(checkpoint), f"was trained on {name!r} maps whose store did not record what made "
                             f"them, so the maps it is given cannot be checked"))
            continue
        for clip_id, prov in used.get(name, {}).items():
            if not _known(prov):
                problems.append((where(clip_id), f"has {name!r} maps the store does not say what made; "
                                 f"{checkpoint} was trained on {describe(trained)}; {fix(name, trained)}"))
                break
            if differences(trained, prov):
                problems.append((where(clip_id), f"has {name!r} maps made by {describe(prov)}, but {checkpoint} "
                                 f"was trained on {describe(trained)}; {fix(name, trained)}"))
                break
    if problems and not allow_other:
        source, problem = problems[0]
        raise InputError(source, f"{problem}, or pass {ALLOW_FLAG} to use these maps anyway")
    doc = {
        "allow_other_maps": bool(allow_other),
        "verified": not problems,
        "trained_on": None if record is None else {n: dict(record[n]) for n in names if n in record},
        "used": {name: _group(used.get(name, {})) for name in names},
        "problems": [f"{source}: {problem}" for source, problem in problems],
    }
    warnings = [f"{source}: {problem} ({ALLOW_FLAG})" for source, problem in problems]
    return MapsCheck(doc, warnings)
