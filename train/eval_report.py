"""The run folder of `prism-eval run`: metrics, tables, trajectories and pictures.

    DIR/metrics.json                  per clip and overall, with the protocol and options
    DIR/metrics.md                    the paper-shaped table (a row per clip, then overall)
    DIR/trajectories/<clip>_est.tum   chained estimate (camera-to-world, mm, not aligned)
    DIR/trajectories/<clip>_gt.tum    ground truth; timestamps = stored frame index / fps
    DIR/depth/<clip>/NNNN.png         predicted depth of every frame after the protocol's scaling
                                      (median: in mm), coloured pixel for pixel with a colour bar
                                      (prism.pipeline.plotting's convention: depth, bright = near);
                                      one scale per clip, from its first batch (the scaled
                                      prediction's 2nd-98th percentile)
    DIR/depth/<clip>/strip_NNNN.png   RGB | prediction (scaled) | ground truth on one scale (that
                                      frame's 2nd-98th percentile of both), colour bar in mm; a
                                      prediction spanning under a third of it also on its own scale
    DIR/trajectory_<clip>.png         both paths, the estimate Sim(3)-aligned, in 3-D, axes in mm

`RunWriter` is fed by `prism.train.evaluate.evaluate` (its `on_batch` and `on_clip` hooks), so
the pictures are written while the clips stream through and nothing is held per frame.
"""

from __future__ import annotations

import json
import logging
import math
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from prism.pipeline import plotting
from prism.pipeline.atomic import write_atomic
from prism.core.errors import InputError
from prism.core.image_io import rgb_to_bgr, write_image
from prism.train import tables, trajectory_io
from prism.train import trajectory_metrics as metrics
from prism.train.evaluate import ClipEvaluation, ClipSpec, EvalResult, FrameBatch

__all__ = ["DEFAULT_STRIPS", "RESULT_FILES", "json_safe", "safe_name", "strip_frames", "RunWriter", "run_markdown",
           "write_json", "write_results", "write_text_atomic"]

log = logging.getLogger(__name__)

#: Frames per clip that get an RGB | prediction | ground truth strip.
DEFAULT_STRIPS = 8
#: The files that say a run is finished, in the order they are written (metrics.json last).
RESULT_FILES = ("metrics.md", "metrics.json")
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def json_safe(x: Any) -> Any:
    """NaN and infinities as null (JSON has none); NumPy scalars and arrays as Python values."""
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def write_text_atomic(path: Path, text: str) -> None:
    """Write `path` whole or not at all (a temporary file in the same folder, then `os.replace`):
    a run killed while writing leaves the earlier file or none, never a truncated one."""
    write_atomic(Path(path), text.encode("utf-8"))


def write_json(path: Path, doc: Mapping[str, Any]) -> None:
    """`doc` as JSON (NaN as null), written atomically (`write_text_atomic`)."""
    write_text_atomic(path, json.dumps(json_safe(doc), indent=2, ensure_ascii=False) + "\n")


def safe_name(clip_id: str) -> str:
    """A clip id as a file name (clip ids are already safe; this guards against odd ones)."""
    return _UNSAFE.sub("_", clip_id).strip("._") or "clip"


def strip_frames(frames: Sequence[int], count: int) -> set[int]:
    """`count` stored-frame indices spread evenly over `frames` (all of them when fewer)."""
    frames = list(frames)
    if count <= 0 or not frames:
        return set()
    if len(frames) <= count:
        return set(frames)
    positions = np.linspace(0, len(frames) - 1, count).round().astype(int)
    return {frames[p] for p in positions}


class RunWriter:
    """Writes a run folder while `evaluate` runs (see the module doc).

    Args:
        out: the run folder (created).
        specs: the clips that will be evaluated (to spread the strips over each clip).
        strips: strips per clip.
    """

    def __init__(self, out: Path, specs: Sequence[ClipSpec], strips: int = DEFAULT_STRIPS):
        self.out = Path(out)
        try:
            (self.out / "trajectories").mkdir(parents=True, exist_ok=True)
            (self.out / "depth").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(self.out, f"cannot create the output folder ({exc.strerror or exc})") from None
        for name in RESULT_FILES:  # an earlier run's results must not sit beside this run's pictures
            (self.out / name).unlink(missing_ok=True)
        self._strips = {s.clip_id: strip_frames(s.frames, strips) for s in specs}
        self._limits: dict[str, tuple[float, float] | None] = {}  # one colour scale per clip
        self.files: list[Path] = []

    def depth_dir(self, clip_id: str) -> Path:
        folder = self.out / "depth" / safe_name(clip_id)
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def on_batch(self, batch: FrameBatch, depth: np.ndarray, gt: np.ndarray | None, results: list) -> None:
        """Coloured depth of every frame; strips for the sampled ones. Predictions are shown after
        the protocol's scaling (`results[i].scale`), in mm, where the frame has one."""
        folder = self.depth_dir(batch.clip_id)
        sampled = self._strips.get(batch.clip_id, set())
        scales = [r.scale if math.isfinite(r.scale) else math.nan for r in results] or [math.nan] * len(batch)
        scaled = np.stack([d * s if math.isfinite(s) else d for d, s in zip(depth, scales)])
        if batch.clip_id not in self._limits:  # the prediction's own range, so its structure shows
            self._limits[batch.clip_id] = plotting.depth_limits(scaled, valid=batch.valid)
        for i, frame in enumerate(batch.frames):
            frame = int(frame)
            known_scale = math.isfinite(scales[i])
            unit = "mm" if known_scale else "model units"
            limits = self._limits[batch.clip_id] if known_scale or gt is None else None
            picture = plotting.depth_picture(scaled[i], limits, batch.valid, unit=unit)
            write_image(folder / f"{frame:04d}.png", rgb_to_bgr(picture))
            if frame not in sampled:
                continue
            caption = f"prediction × {scales[i]:.3g}" if known_scale else "prediction (not scaled)"
            strip = plotting.depth_strip(batch.rgb[i], scaled[i], None if gt is None else gt[i],
                                         valid=batch.valid, captions=("RGB", caption, "ground truth"), unit=unit)
            write_image(folder / f"strip_{frame:04d}.png", rgb_to_bgr(strip))

    def on_clip(self, clip: ClipEvaluation) -> None:
        """The clip's TUM files and its trajectory picture."""
        name = safe_name(clip.clip_id)
        if len(clip.frames) == 0:
            return
        stamps = clip.timestamps
        trajectory_io.write_tum(self.out / "trajectories" / f"{name}_est.tum", clip.est_poses, stamps)
        est = clip.est_poses[:, :3, 3]
        gt = None
        title = f"{clip.clip_id}: estimate"
        if clip.gt_poses is not None:
            trajectory_io.write_tum(self.out / "trajectories" / f"{name}_gt.tum", clip.gt_poses, stamps)
            gt = clip.gt_poses[:, :3, 3]
            if len(clip.frames) >= 3:
                try:
                    aligned, sim = metrics.align_trajectory(clip.gt_poses, clip.est_poses, "sim3")
                    est = aligned[:, :3, 3]
                    title = f"{clip.clip_id}: estimate Sim(3)-aligned (scale {sim.scale:.3g})"
                except (metrics.AlignmentError, InputError) as exc:
                    title = f"{clip.clip_id}: estimate not aligned ({exc})"
        image = plotting.trajectory_image([("estimate", est)], gt, title=title, unit="mm", fps=clip.fps)
        write_image(self.out / f"trajectory_{name}.png", rgb_to_bgr(image))

    def finish(self, result: EvalResult) -> dict:
        """metrics.md, then metrics.json (the mark of a finished run), each atomically; returns the
        metrics document."""
        return write_results(self.out, result.to_json())


def write_results(out: Path, doc: Mapping[str, Any]) -> dict:
    """A result folder's RESULT_FILES from its metrics document: metrics.md, then metrics.json
    (the mark of a finished result), each atomically; returns the document as written (NaN as
    null). Used for `prism-eval run` and for another method's outputs (prism.train.external)."""
    doc = json_safe(doc)
    write_text_atomic(Path(out) / "metrics.md", run_markdown(doc))
    write_json(Path(out) / "metrics.json", doc)
    return doc


def _pose_text(options: Mapping[str, Any]) -> str:
    pose = options["pose"]
    protocol = pose["protocol"]
    if protocol == "prism":
        return (f"pose protocol prism (evo APE/RPE after {pose['align']} alignment, delta {pose['delta']} frame, "
                "RMSE)")
    if protocol == "simcol":
        return f"pose protocol simcol (first pose + global scale, delta {pose['delta']} frame, median)"
    return "pose protocol sfmlearner (5-frame snippet ATE, mean; no RTE/ROT)"


def run_markdown(doc: Mapping[str, Any]) -> str:
    """metrics.md of a run (or of another method's outputs) from its metrics.json document."""
    options = doc["options"]
    depth = options.get("depth")
    predictor = doc.get("predictor", {})
    method = doc.get("method") if isinstance(doc.get("method"), Mapping) else None
    lines = [f"# {method['name']}: another method's outputs, scored by prism-eval" if method else "# prism-eval run",
             ""]
    source = predictor.get("checkpoint") or predictor.get("kind", "")
    if method:
        lines.append("- files scored: see `inputs` in metrics.json")
    elif source:
        lines.append(f"- model: `{source}`" + (f" (preset {predictor['preset']}, stage {predictor['stage']})"
                                                if predictor.get("preset") else ""))
    inputs = doc.get("inputs", {})
    if inputs.get("manifest"):
        lines.append(f"- test data: `{inputs['manifest']}`")
    maps = inputs.get("maps")
    if isinstance(maps, Mapping) and maps.get("problems"):
        lines.append(f"- **maps not of the kind the model was trained on** (--allow-other-maps): "
                     f"{'; '.join(maps['problems'])}")
    if depth is None:
        lines.append("- depth: not measured")
    else:
        scaling = depth["scaling"]
        scaling_text = "median scaling per frame" if scaling == "median" else (
            "no scaling" if scaling == "none" else f"fixed scale {scaling}")
        lines.append(f"- depth: {scaling_text}, capped to [{depth['min_depth']:g}, {depth['max_depth']:g}] mm, "
                     "within the valid mask where ground truth > 0; mean over frames")
    if options.get("pose") is None:
        lines.append("- pose: not measured")
    else:
        chained = ("trajectories as the method wrote them" if method
                   else "trajectories chained from the ground-truth first pose")
        lines.append(f"- {_pose_text(options)}; {chained}; overall = mean over clips")
    lines.append("- lengths in mm, ROT in degrees; lower is better except δ (higher is better)")
    lines.append("")
    header = ["clip", "frames", *tables.COLUMN_NAMES]
    rows = []
    for clip_id, clip in doc["per_clip"].items():
        values = tables.table_values(clip["table"])
        rows.append([clip_id, str(clip["n_frames"]), *(tables.format_value(v) for v in values)])
    overall = doc["overall"]
    rows.append(["**overall**", str(overall["n_frames"]),
                 *(tables.format_value(v) for v in tables.table_values(overall["table"]))])
    lines.append(tables.markdown_table(header, rows))
    notes = [(clip_id, note) for clip_id, clip in doc["per_clip"].items() for note in clip.get("notes", [])]
    if notes:
        lines += ["", "Notes:", ""]
        lines += [f"- {clip_id}: {note}" for clip_id, note in notes]
    return "\n".join(lines) + "\n"
