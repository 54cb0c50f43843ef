"""The evaluation core of `prism-eval run`: predict every frame of test clips and score them.

Any object with the `Predictor` methods can be evaluated; `prism.train.predictor.
CheckpointPredictor` wraps a trained checkpoint, and tests use an oracle that answers from
the store's ground truth. For each clip:

1. frames are read from the store in batches (RGB plus the maps the predictor asks for);
   consecutive batches overlap by one frame so that every consecutive pair is seen once;
2. depth: the predictor's depth of every frame (any unit), scored by `prism.train.depth_metrics`
   within the clip's valid mask where the ground truth is > 0, median-scaled by default and
   capped to the dataset's range (C3VD: 100 mm);
3. pose: the relative pose T_{i -> i+1} of every consecutive pair, chained from the
   ground-truth first pose, P_{i+1} = P_i @ inv(T_{i -> i+1}) (identity without ground
   truth), then scored under the chosen protocol (prism: evo ATE / RTE / ROT after Sim(3)).

Per-frame depth is averaged per clip and over all frames; pose metrics are computed per clip
and averaged over clips (a trajectory is only defined within a clip). Nothing is written
here: `on_batch` hands each batch's predictions to the caller (the run folder's writer).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, Protocol, Sequence

import numpy as np

from prism.core.errors import InputError, PrismError
from prism.train import depth_metrics, trajectory_metrics

__all__ = [
    "RUN_SCHEMA",
    "PAPER_COLUMNS",
    "FrameBatch",
    "Predictor",
    "ClipSpec",
    "EvalOptions",
    "ClipEvaluation",
    "EvalResult",
    "table_row",
    "pose_over_clips",
    "clips_from_manifest",
    "check_clip_inputs",
    "read_frames",
    "chain_poses",
    "BatchPrediction",
    "predict_batches",
    "evaluate_clip",
    "evaluate",
]

log = logging.getLogger(__name__)

#: Schema of the run folder's metrics.json.
RUN_SCHEMA = "prism-eval-run/1"

#: The paper's table, then the extra pose and accuracy columns:
#: (column, section, key, lower is better). Pose keys take the protocol's headline statistic.
PAPER_COLUMNS: tuple[tuple[str, str, str, bool], ...] = (
    ("RMSE", "depth", "rmse", True),
    ("LogRMSE", "depth", "rmse_log", True),
    ("MAE", "depth", "mae", True),
    ("MedAE", "depth", "medae", True),
    ("AbsRel", "depth", "abs_rel", True),
    ("SqRel", "depth", "sq_rel", True),
    ("ATE", "pose", "ate", True),
    ("RTE", "pose", "rte", True),
    ("ROT", "pose", "rot", True),
    ("δ<1.25", "depth", "a1", False),
    ("δ<1.25²", "depth", "a2", False),
    ("δ<1.25³", "depth", "a3", False),
)


@dataclass(frozen=True)
class FrameBatch:
    """Consecutive (or listed) frames of one clip, as stored.

    Attributes:
        clip_id: the clip.
        frames: (B,) int64 stored-frame indices.
        rgb: (B, H, W, 3) uint8 RGB.
        maps: {name: (B, H, W)} as stored (uint8 value / 255, or float in [0, 1]).
        valid: (H, W) uint8, 1 where the image is scene.
        K: (3, 3) intrinsics in pixels of the stored image.
    """

    clip_id: str
    frames: np.ndarray
    rgb: np.ndarray
    maps: Mapping[str, np.ndarray]
    valid: np.ndarray
    K: np.ndarray

    def __len__(self) -> int:
        return len(self.frames)

    def take(self, index: slice) -> "FrameBatch":
        """The frames `index` of this batch (a slice)."""
        return FrameBatch(self.clip_id, self.frames[index], self.rgb[index],
                          {k: v[index] for k, v in self.maps.items()}, self.valid, self.K)


class Predictor(Protocol):
    """What `evaluate` needs from a method.

    Attributes:
        depth_maps: store maps `predict_depth` reads (in `FrameBatch.maps`).
        pose_maps: store maps `predict_relative_pose` reads.
    """

    depth_maps: tuple[str, ...]
    pose_maps: tuple[str, ...]

    def predict_depth(self, batch: FrameBatch) -> np.ndarray:
        """(B, H, W) positive depth of each frame, at the stored resolution, in any unit."""

    def predict_relative_pose(self, a: FrameBatch, b: FrameBatch) -> np.ndarray:
        """(B, 4, 4) T_{a -> b}: maps points of camera a's frame into camera b's (a earlier)."""

    def describe(self) -> dict:
        """JSON-able facts recorded in metrics.json (checkpoint, config, device...)."""


@dataclass(frozen=True)
class ClipSpec:
    """A clip and the stored frames to evaluate, in order (strictly increasing)."""

    clip_id: str
    frames: tuple[int, ...]


@dataclass(frozen=True)
class EvalOptions:
    """How predictions are scored.

    Attributes:
        depth: range and scaling of the depth metrics (C3VD: max 100 mm, median scaling).
        protocol: pose protocol, "prism", "simcol" or "sfmlearner" (see prism.train.trajectory_metrics).
        align: alignment for protocol prism (None: sim3, as evo --align --correct_scale).
        delta: RPE frame distance (None: 1).
        batch_size: frames per predictor call.
    """

    depth: depth_metrics.DepthOptions = field(default_factory=lambda: depth_metrics.DepthOptions(depth_metrics.C3VD_MAX_DEPTH_MM))
    protocol: str = "prism"
    align: str | None = None
    delta: int | None = None
    batch_size: int = 16

    def __post_init__(self):
        if self.protocol not in trajectory_metrics.PROTOCOLS:
            raise InputError("--protocol", f"expected one of {', '.join(trajectory_metrics.PROTOCOLS)}, got {self.protocol!r}")
        if isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise InputError("--batch-size", f"expected a whole number >= 1, got {self.batch_size!r}")

    def to_dict(self) -> dict:
        pose = {"protocol": self.protocol, "chained_from": "ground-truth first pose",
                "relative_pairs": "consecutive evaluated frames"}
        if self.protocol == "prism":
            pose.update(align=self.align or "sim3", delta=1 if self.delta is None else self.delta)
        elif self.protocol == "simcol":
            pose.update(delta=1 if self.delta is None else self.delta)
        return {"depth": self.depth.to_dict(), "pose": pose, "batch_size": self.batch_size}


@dataclass
class ClipEvaluation:
    """The predictions and scores of one clip.

    Attributes:
        clip_id: the clip.
        frames: (N,) stored-frame indices evaluated.
        fps: frame rate of the stored frames (None when the clip does not say).
        depth_frames: per-frame depth results (empty without ground-truth depth).
        relative: (N - 1, 4, 4) predicted T_{i -> i+1}.
        est_poses: (N, 4, 4) chained camera-to-world estimate, starting at the ground-truth
            first pose (identity without ground truth).
        gt_poses: (N, 4, 4) ground-truth camera-to-world poses (mm), or None.
        pose: trajectory metrics (see prism.train.trajectory_metrics.trajectory_metrics), or None.
        notes: why something was not evaluated.
    """

    clip_id: str
    frames: np.ndarray
    fps: float | None
    depth_frames: list[depth_metrics.DepthFrameResult]
    relative: np.ndarray
    est_poses: np.ndarray
    gt_poses: np.ndarray | None
    pose: dict | None
    notes: list[str] = field(default_factory=list)

    @property
    def timestamps(self) -> np.ndarray:
        """(N,) seconds: stored-frame index / fps (fps 1 when unknown)."""
        return self.frames.astype(np.float64) / (self.fps or 1.0)


@dataclass
class EvalResult:
    """Everything `prism-eval run` reports (see `to_json` for metrics.json)."""

    options: EvalOptions
    clips: list[ClipEvaluation]
    predictor: dict
    inputs: dict = field(default_factory=dict)

    def depth_summary(self) -> dict | None:
        frames = [r for c in self.clips for r in c.depth_frames]
        if not any(r.n_valid > 0 for r in frames):
            return None
        return depth_metrics.aggregate_depth(frames, self.options.depth)

    def pose_summary(self) -> dict | None:
        """Per-clip pose statistics averaged over clips (see `pose_over_clips`)."""
        return pose_over_clips([c.pose for c in self.clips if c.pose is not None])

    def to_json(self) -> dict:
        """metrics.json: options, the overall row and every clip's, with full statistics.

        NaN values (a frame without valid ground truth) are left to the writer (as null).
        """
        depth = self.depth_summary()
        pose = self.pose_summary()
        per_clip = {}
        for c in self.clips:
            clip_depth = depth["per_clip"].get(c.clip_id) if depth is not None else None
            per_clip[c.clip_id] = {
                "n_frames": int(len(c.frames)),
                "first_frame": int(c.frames[0]) if len(c.frames) else None,
                "last_frame": int(c.frames[-1]) if len(c.frames) else None,
                "fps": c.fps,
                "depth": clip_depth,
                "pose": c.pose,
                "table": table_row(clip_depth, c.pose),
                "notes": list(c.notes),
                "depth_frames": [r.to_dict() for r in c.depth_frames],
            }
        overall_depth = depth["overall"] if depth is not None else None
        return {
            "schema": RUN_SCHEMA,
            "protocol": self.options.protocol,
            "options": self.options.to_dict(),
            "columns": [{"name": n, "section": s, "key": k, "lower_is_better": low} for n, s, k, low in PAPER_COLUMNS],
            "units": {"depth": "mm (after scaling)", "ATE": "mm", "RTE": "mm", "ROT": "degrees"},
            "predictor": self.predictor,
            "inputs": self.inputs,
            "overall": {
                "n_clips": len(self.clips),
                "n_frames": int(sum(len(c.frames) for c in self.clips)),
                "depth": overall_depth,
                "pose": pose,
                "table": table_row(overall_depth, pose),
            },
            "per_clip": per_clip,
        }


def pose_over_clips(results: Sequence[Mapping]) -> dict | None:
    """Trajectory metrics of several clips (`trajectory_metrics.trajectory_metrics` results, one protocol)
    averaged over clips, every clip weighing the same (a trajectory is defined within a clip);
    None without any."""
    if not results:
        return None
    summary: dict[str, Any] = {"aggregation": "mean over clips", "n_clips": len(results),
                               "protocol": results[0]["protocol"], "headline": results[0]["headline"]}
    for key in ("ate", "rte", "rot"):
        if key in results[0]:
            stats = [s for s in results[0][key] if s != "n"]
            summary[key] = {s: float(np.mean([r[key][s] for r in results])) for s in stats}
    return summary


def table_row(depth: Mapping | None, pose: Mapping | None) -> dict[str, float | None]:
    """The paper's columns of one row (None where not measured).

    Args:
        depth: depth metrics (aggregate_depth's "overall" or a clip's entry), or None.
        pose: trajectory metrics or their mean over clips, naming their "headline" statistic
            (rmse for prism, median for simcol, mean for sfmlearner), or None.
    """
    row: dict[str, float | None] = {}
    for column, section, key, _ in PAPER_COLUMNS:
        if section == "depth":
            row[column] = None if depth is None or depth.get(key) is None else float(depth[key])
        else:
            row[column] = None if pose is None or key not in pose else float(pose[key][pose["headline"]])
    return row


# --- inputs ----------------------------------------------------------------------------------------


def clips_from_manifest(manifest: Any) -> list[ClipSpec]:
    """The clips of a manifest in order of first appearance, with the frames to evaluate.

    A `sequence` manifest lists the frames itself (in order); for `triplets` and `frames`
    manifests every stored frame of each clip it references is used, in order.

    Raises:
        InputError: no sample, or a sequence manifest whose frames of a clip are not
            strictly increasing.
    """
    order: list[str] = []
    listed: dict[str, list[int]] = {}
    for clip_id, t in manifest.samples:
        if clip_id not in listed:
            order.append(clip_id)
            listed[clip_id] = []
        listed[clip_id].append(int(t))
    if not order:
        raise InputError(manifest.path, "manifest has no samples, so no clip to evaluate")
    specs = []
    for clip_id in order:
        if manifest.kind == "sequence":
            frames = listed[clip_id]
            if any(b <= a for a, b in zip(frames, frames[1:])):
                raise InputError(manifest.path,
                                 f"sequence manifest: frames of clip {clip_id!r} are not in increasing order")
        else:
            frames = list(range(manifest.clips[clip_id].n_frames))
        specs.append(ClipSpec(clip_id, tuple(frames)))
    return specs


def check_clip_inputs(store: Any, specs: Sequence[ClipSpec], predictor: Predictor) -> None:
    """Fail before any work when a clip lacks a map the predictor needs, or a frame.

    Raises:
        InputError naming the clip in the store and the missing map.
    """
    needed = {name: "model.depth_maps" for name in predictor.depth_maps}
    for name in predictor.pose_maps:
        needed[name] = "model.pose_maps" if name not in needed else "model.depth_maps and model.pose_maps"
    for spec in specs:
        clip = store.clip(spec.clip_id)
        missing = [name for name in needed if not clip.has(name)]
        if missing:
            which = ", ".join(f"{n!r} ({needed[n]})" for n in missing)
            raise InputError(
                f"{store.path}/clips/{spec.clip_id}",
                f"has no {which} map, which the checkpoint's config takes as input; "
                "run `prism-data maps` on the store first",
            )
        if spec.frames and (spec.frames[0] < 0 or spec.frames[-1] >= clip.n_frames):
            raise InputError(f"{store.path}/clips/{spec.clip_id}",
                             f"frame {spec.frames[-1]} asked for but the clip has {clip.n_frames} frames")


def read_frames(clip: Any, name: str, frames: np.ndarray) -> np.ndarray:
    """Frames `frames` of array `name` (one slice read when they are consecutive)."""
    frames = np.asarray(frames, dtype=np.int64)
    if len(frames) and np.all(np.diff(frames) == 1):
        return clip.read(name, slice(int(frames[0]), int(frames[-1]) + 1))
    return clip.read(name, [int(f) for f in frames])


def _clip_fps(clip: Any) -> float | None:
    fps = clip.attrs.get("fps")
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        return None
    return fps if math.isfinite(fps) and fps > 0 else None


def chain_poses(first: np.ndarray, relative: np.ndarray) -> np.ndarray:
    """Camera-to-world poses from relative ones: P_0 = first, P_{i+1} = P_i @ inv(T_{i -> i+1}).

    Args:
        first: (4, 4) camera-to-world pose of the first frame.
        relative: (N - 1, 4, 4) T_{i -> i+1} (points of camera i into camera i+1).
    Returns:
        (N, 4, 4) float64.
    """
    first = np.asarray(first, dtype=np.float64)
    relative = np.asarray(relative, dtype=np.float64)
    if first.shape != (4, 4):
        raise InputError("first pose", f"expected a 4x4 matrix, got shape {first.shape}")
    if relative.ndim != 3 or relative.shape[1:] != (4, 4):
        raise InputError("relative poses", f"expected (N, 4, 4), got shape {relative.shape}")
    poses = np.empty((len(relative) + 1, 4, 4))
    poses[0] = first
    for i, T in enumerate(relative):
        poses[i + 1] = poses[i] @ np.linalg.inv(T)
    return poses


def _check_prediction(where: str, array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(array)
    if array.shape != shape:
        raise PrismError(f"{where}: the predictor returned shape {array.shape}, expected {shape}")
    return array


# --- running ---------------------------------------------------------------------------------------

#: on_batch(batch, depth (B, H, W), gt depth (B, H, W) or None, depth results (B) or []).
BatchCallback = Callable[[FrameBatch, np.ndarray, "np.ndarray | None", list], None]


@dataclass(frozen=True)
class BatchPrediction:
    """The predictions of one batch of a clip.

    Attributes:
        batch: the batch's frames (each frame is in exactly one batch).
        depth: (B, H, W) float64 predicted depth (the predictor's unit).
        relative: (P, 4, 4) T_{i -> i+1} of the pairs whose first frame is in the batch
            (P = B, or B - 1 for the clip's last batch).
    """

    batch: FrameBatch
    depth: np.ndarray
    relative: np.ndarray


def predict_batches(clip: Any, spec: ClipSpec, predictor: Predictor, batch_size: int) -> Iterator[BatchPrediction]:
    """Run `predictor` over a clip's frames, batch by batch, in order.

    Batches overlap by one frame, so the pair across two batches is predicted once: batch k
    holds frames [k B, (k + 1) B] and predicts depth for the first B of them and the
    relative poses of every consecutive pair in it.
    """
    frames = np.asarray(spec.frames, dtype=np.int64)
    n = len(frames)
    height, width = clip.array("rgb").shape[1:3]
    valid = clip.read("valid") if clip.has("valid") else np.ones((height, width), np.uint8)
    names = tuple(dict.fromkeys((*predictor.depth_maps, *predictor.pose_maps)))
    for start in range(0, n, batch_size):
        ids = frames[start:min(start + batch_size + 1, n)]
        batch = FrameBatch(spec.clip_id, ids, read_frames(clip, "rgb", ids),
                           {name: read_frames(clip, name, ids) for name in names}, valid, clip.K)
        own = batch.take(slice(0, batch_size))
        depth = _check_prediction(f"clip {spec.clip_id}: depth", predictor.predict_depth(own),
                                  (len(own), height, width)).astype(np.float64)
        relative = np.zeros((0, 4, 4))
        if len(batch) > 1:
            a, b = batch.take(slice(0, -1)), batch.take(slice(1, None))
            relative = _check_prediction(f"clip {spec.clip_id}: relative pose",
                                         predictor.predict_relative_pose(a, b), (len(a), 4, 4)).astype(np.float64)
        yield BatchPrediction(own, depth, relative)


def evaluate_clip(
    store: Any,
    spec: ClipSpec,
    predictor: Predictor,
    options: EvalOptions,
    *,
    on_batch: BatchCallback | None = None,
    on_frames: Callable[[int], None] | None = None,
) -> ClipEvaluation:
    """Predict and score one clip (see the module doc).

    Args:
        store: the opened store.
        spec: the clip and its frames.
        predictor: the method.
        options: scoring options.
        on_batch: called after each batch with its predictions (for pictures).
        on_frames: called with the number of frames done (progress bars).
    """
    clip = store.clip(spec.clip_id)
    frames = np.asarray(spec.frames, dtype=np.int64)
    n = len(frames)
    has_depth = clip.has("depth")
    depth_frames: list[depth_metrics.DepthFrameResult] = []
    relative = []
    for step in predict_batches(clip, spec, predictor, options.batch_size):
        own = step.batch
        gt_depth, results = None, []
        if has_depth:
            gt_depth = read_frames(clip, "depth", own.frames).astype(np.float64)
            results = depth_metrics.depth_metrics(gt_depth, step.depth, options.depth, mask=own.valid, clip=spec.clip_id,
                                            frames=[int(f) for f in own.frames])
            depth_frames.extend(results)
        relative.append(step.relative)
        if on_batch is not None:
            on_batch(own, step.depth, gt_depth, results)
        if on_frames is not None:
            on_frames(len(own))
    relative = np.concatenate(relative) if relative else np.zeros((0, 4, 4))
    notes = []
    if not has_depth:
        notes.append("no ground-truth depth: depth not evaluated")
    gt_poses = clip.read("pose")[frames] if clip.has("pose") and n else None
    first = gt_poses[0] if gt_poses is not None else np.eye(4)
    est = chain_poses(first, relative) if n else np.zeros((0, 4, 4))
    pose = None
    if gt_poses is None:
        notes.append("no ground-truth pose: trajectory not evaluated")
    else:
        try:
            pose = trajectory_metrics.trajectory_metrics(gt_poses, est, protocol=options.protocol, align=options.align,
                                              delta=options.delta)
        except trajectory_metrics.AlignmentError as exc:
            notes.append(f"trajectory not evaluated: {exc}")
        except InputError as exc:
            if n < 2 or "expected at least" in exc.problem:
                notes.append(f"trajectory not evaluated: {exc.problem}")
            else:
                raise InputError(f"{store.path}/clips/{spec.clip_id}", exc.problem) from None
    for note in notes:
        log.info("%s: %s", spec.clip_id, note)
    return ClipEvaluation(spec.clip_id, frames, _clip_fps(clip), depth_frames, relative, est, gt_poses, pose, notes)


def evaluate(
    store: Any,
    specs: Sequence[ClipSpec],
    predictor: Predictor,
    options: EvalOptions,
    *,
    on_batch: BatchCallback | None = None,
    on_frames: Callable[[int], None] | None = None,
    on_clip: Callable[[ClipEvaluation], None] | None = None,
    inputs: Mapping[str, Any] | None = None,
) -> EvalResult:
    """Evaluate every clip; see `evaluate_clip`.

    Raises:
        InputError: a clip lacks a map the predictor needs, or no clip has any ground truth
            (depth or pose): nothing could be scored (use `prism-eval predict` for that).
    """
    check_clip_inputs(store, specs, predictor)
    lacking = [s.clip_id for s in specs
               if not (store.clip(s.clip_id).has("depth") or store.clip(s.clip_id).has("pose"))]
    if len(lacking) == len(specs):
        raise InputError(
            store.path,
            f"no ground truth (depth or pose) in {'clip' if len(lacking) == 1 else 'clips'} "
            f"{', '.join(lacking[:5])}; nothing to evaluate "
            "(`prism-eval predict` runs a model on data without ground truth)",
        )
    clips = []
    for spec in specs:
        result = evaluate_clip(store, spec, predictor, options, on_batch=on_batch, on_frames=on_frames)
        clips.append(result)
        if on_clip is not None:
            on_clip(result)
    return EvalResult(options, clips, predictor.describe(), dict(inputs or {}))
