"""Another method's outputs as a result `prism-eval compare` reads: `prism-eval depth/traj --out DIR`.

`prism-eval depth --gt GT --pred PRED --out DIR` and `prism-eval traj --gt GT.tum --est EST.tum
--out DIR` write DIR/metrics.json in the schema of a `prism-eval run` folder
(prism.train.evaluate.RUN_SCHEMA) and DIR/metrics.md beside it, with the writer `run` uses
(`prism.train.eval_report.write_results`: metrics.md, then metrics.json, each whole or not at
all), so that `prism-eval compare` shows the method as one row beside prism runs:

    schema, protocol        the pose protocol (null while no trajectory was scored)
    options                 {"depth": DepthOptions.to_dict(), "pose": {protocol, align, delta, ...}};
                            null where not measured
    predictor, method       {"kind": "external method", "method": NAME} and {"name": NAME, "external": true}
    inputs                  {"depth": {clip: files and formats}, "trajectories": {clip: files, poses paired}}
    per_clip                {clip: {n_frames, depth, pose, table, notes, depth_frames}}
    overall                 {n_clips, n_frames, depth (mean over every frame of every clip),
                             pose (mean over clips), table}

One folder holds one method, and grows by clip and kind. Each command scores one clip (--clip,
by default the ground-truth folder's name for depth, the ground-truth file's stem less a `_gt`
for traj, as `prism-eval run` names trajectories/<clip>_gt.tum): depth and then traj of one clip
fill the same clip entry, other clips are added, and the overall row is computed again from all
of them. The same clip and kind given again replaces the earlier result (a note says so). Every
clip's depth must be scored with the same depth options and every trajectory under the same
protocol, alignment and delta: a mean over clips scored differently is no number of one protocol,
so a different one is refused. A metrics.json of a `prism-eval run`, of another method (another
--name) or that is no result is refused too: nothing is overwritten. One command at a time per
folder (each reads the folder's metrics.json, adds to it and writes it again).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from prism.core.errors import InputError
from prism.train import depth_metrics
from prism.train.evaluate import PAPER_COLUMNS, RUN_SCHEMA, EvalOptions, pose_over_clips, table_row

__all__ = ["EXTERNAL_KIND", "KINDS", "is_external", "method_name", "default_clip", "pose_options", "PendingResult",
           "prepare"]

#: metrics.json "predictor.kind" of another method's outputs.
EXTERNAL_KIND = "external method"
#: What one command adds: its options section, its per-clip entry and its inputs section.
KINDS = {"depth": ("depth", "depth", "depth"), "pose": ("pose", "pose", "trajectories")}
_WORDS = {"depth": "depth maps", "pose": "trajectory"}


def is_external(doc: Mapping[str, Any]) -> bool:
    """Whether a metrics document holds another method's outputs (not a prism checkpoint's run)."""
    predictor = doc.get("predictor")
    return isinstance(predictor, Mapping) and predictor.get("kind") == EXTERNAL_KIND


def method_name(doc: Mapping[str, Any]) -> str | None:
    """The method's name of an external result (None for a prism run)."""
    method = doc.get("method")
    return str(method["name"]) if is_external(doc) and isinstance(method, Mapping) and method.get("name") else None


def default_clip(kind: str, gt: Path) -> str:
    """The clip a command scores when --clip is not given: the ground-truth folder's name (depth),
    or the ground-truth file's stem less a trailing `_gt` (pose: `run`'s trajectories/<clip>_gt.tum)."""
    if kind == "depth":
        return Path(gt).resolve().name
    stem = Path(gt).stem
    return stem[:-3] if stem.endswith("_gt") and len(stem) > 3 else stem


def pose_options(protocol: str, align: str | None, delta: int | None) -> dict:
    """The "pose" options of an external result: those of `prism-eval run` (EvalOptions.to_dict:
    the protocol, its alignment and delta with their defaults), less what only `run` does (chaining
    relative poses), plus how the method's trajectory was read."""
    pose = EvalOptions(protocol=protocol, align=align, delta=delta).to_dict()["pose"]
    pose.pop("chained_from")
    pose.pop("relative_pairs")
    pose["trajectories"] = "as the method wrote them (camera-to-world), paired with the ground truth's poses"
    return pose


def _check_name(name: str | None) -> str | None:
    if name is None:
        return None
    if not name.strip() or "\n" in name or "\r" in name:
        raise InputError("--name", f"expected the method's name on one line, got {name!r}")
    return name.strip()


def _existing(out: Path, name: str | None) -> dict | None:
    """The document already in OUT/metrics.json (None when there is none), checked to be this
    method's.

    Raises:
        InputError: OUT is a file; its metrics.json is no result, a prism run's, or another method's.
    """
    if out.exists() and not out.is_dir():
        raise InputError(out, "is a file; --out expects a folder (it receives metrics.json and metrics.md)")
    if not (out / "metrics.json").exists():
        return None
    from prism.train.compare import load_run

    _, doc = load_run(out)
    file = out / "metrics.json"
    if not is_external(doc):
        raise InputError(file, "is the result of a `prism-eval run`; another method's scores go to a folder of "
                               "their own (give another --out), so that compare shows them as their own row")
    if name is not None and method_name(doc) != name:
        raise InputError(file, f"holds the scores of method {method_name(doc)!r}, not {name!r}; one folder holds one "
                               "method (give another --out, or --name as recorded)")
    return doc


def _same(a: Any, b: Any) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _describe(kind: str, options: Mapping[str, Any]) -> str:
    if kind == "depth":
        return f"scaling {options['scaling']}, range [{options['min_depth']:g}, {options['max_depth']:g}]"
    extra = "".join(f", {k} {options[k]}" for k in ("align", "delta") if k in options)
    return f"protocol {options['protocol']}{extra}"


@dataclass
class PendingResult:
    """A result checked before its clip is scored (`prepare`); `write` adds the scores.

    Attributes:
        out: the folder.
        name: the method's name.
        kind: "depth" or "pose".
        clip: the clip scored.
        options: the options it is scored with (DepthOptions.to_dict() or `pose_options`).
        doc: what OUT/metrics.json held (None: nothing).
    """

    out: Path
    name: str
    kind: str
    clip: str
    options: dict
    doc: dict | None

    def write(self, part: Mapping[str, Any], files: Mapping[str, Any]) -> tuple[dict, list[str]]:
        """Add the clip's scores and write OUT/metrics.md and metrics.json; returns the document and
        notes (a replaced result).

        Args:
            part: for depth {"depth": the clip's aggregate_depth entry, "depth_frames": [per-frame
                dicts]}; for pose {"pose": trajectory_metrics' result}.
            files: what was scored (recorded under inputs).
        """
        from prism.train.eval_report import write_results

        doc = self.doc or {"options": {"depth": None, "pose": None}, "inputs": {"depth": {}, "trajectories": {}},
                           "per_clip": {}}
        section, entry, inputs = KINDS[self.kind]
        clips = {c: dict(v) for c, v in doc["per_clip"].items()}
        notes = []
        clip = clips.setdefault(self.clip, {"depth": None, "pose": None, "notes": [], "depth_frames": []})
        if clip.get(entry) is not None:
            notes.append(f"{self.out}: clip {self.clip}'s {_WORDS[self.kind]} scored before are replaced by these")
        clip.update(part)
        options = {**doc["options"], section: self.options}
        given = {**doc["inputs"], inputs: {**(doc["inputs"].get(inputs) or {}), self.clip: dict(files)}}
        new = _document(self.name, options, clips, given)
        self.out.mkdir(parents=True, exist_ok=True)
        return write_results(self.out, new), notes


def prepare(out: Path, name: str | None, default_name: str, kind: str, clip: str, options: dict) -> PendingResult:
    """Check that OUT can take this clip's scores, before they are computed.

    Args:
        out: the --out folder.
        name: --name (None: the name already recorded in OUT, else `default_name`).
        kind: "depth" or "pose".
        clip: the clip to be scored.
        options: the scoring options (DepthOptions.to_dict() or `pose_options`).

    Raises:
        InputError: see `_existing`; a bad --clip or --name; other clips of OUT scored with other
            options of this kind.
    """
    out = Path(out)
    if not clip.strip() or "\n" in clip:
        raise InputError("--clip", f"expected a clip name on one line, got {clip!r}")
    name = _check_name(name)
    doc = _existing(out, name)
    section, entry, _ = KINDS[kind]
    if doc is not None:
        recorded = doc["options"].get(section)
        others = [c for c, v in doc["per_clip"].items() if c != clip and v.get(entry) is not None]
        if others and recorded is not None and not _same(recorded, options):
            raise InputError(out / "metrics.json", f"scores the {_WORDS[kind]} of clip {others[0]} with "
                             f"{_describe(kind, recorded)}, this command with {_describe(kind, options)}; the "
                             "overall row would mean clips scored differently (give the same options, or another "
                             "--out)")
    return PendingResult(out, name or (method_name(doc) if doc else None) or default_name, kind, clip, options, doc)


def _frame(d: Mapping[str, Any]) -> depth_metrics.DepthFrameResult:
    """A per-frame depth result back from its metrics.json entry (null as NaN)."""
    number = lambda v: math.nan if v is None else float(v)  # noqa: E731
    return depth_metrics.DepthFrameResult({k: number(d.get(k)) for k in depth_metrics.DEPTH_METRICS}, number(d.get("scale")),
                                    int(d["n_valid"]), str(d.get("clip", "")), d.get("frame"))


def _document(name: str, options: dict, clips: dict, inputs: dict) -> dict:
    """The whole metrics document of a method from its clips (overall rows computed again)."""
    frames = [_frame(f) for c in clips.values() if c.get("depth") is not None for f in c.get("depth_frames", [])]
    depth = None
    if frames:
        depth = depth_metrics.aggregate_depth(frames, depth_metrics.DepthOptions(**options["depth"]))["overall"]
    pose = pose_over_clips([c["pose"] for c in clips.values() if c.get("pose") is not None])
    for clip in clips.values():
        clip["n_frames"] = (len(clip.get("depth_frames", [])) if clip.get("depth") is not None
                            else int(clip["pose"]["n_poses"]))
        clip["table"] = table_row(clip.get("depth"), clip.get("pose"))
    return {
        "schema": RUN_SCHEMA,
        "protocol": None if options["pose"] is None else options["pose"]["protocol"],
        "options": options,
        "columns": [{"name": n, "section": s, "key": k, "lower_is_better": low} for n, s, k, low in PAPER_COLUMNS],
        "units": {"depth": "the ground truth's (after scaling; C3VD: mm)", "ATE": "the trajectories'",
                  "RTE": "the trajectories'", "ROT": "degrees"},
        "predictor": {"kind": EXTERNAL_KIND, "method": name},
        "method": {"name": name, "external": True},
        "inputs": inputs,
        "overall": {"n_clips": len(clips), "n_frames": sum(c["n_frames"] for c in clips.values()), "depth": depth,
                    "pose": pose, "table": table_row(depth, pose)},
        "per_clip": clips,
    }
