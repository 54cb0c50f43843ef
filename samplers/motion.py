"""Inter-frame motion statistics: how many pixels the scene moves between frames t and t+k.

The paper's second finding is that self-supervision learns only when the frames of a
triplet are a few pixels apart, so the right interval depends on the dataset's motion
(Hyper-Kvasir at its native rate: interval 1; C3VD: interval 10). These statistics make
that visible and let `--interval auto` pick per clip.

Method, per clip (intervals k in 1, 2, 5, 10, 20, 30 by default):

- up to `pairs` windows of k_max + 1 consecutive frames, their starts t spread evenly
  over the clip;
- each frame to a structure image at `max_side` pixels on the longer side: grey,
  INTER_AREA, then high-passed and contrast-normalised inside the valid mask, because the
  scope's light and vignetting move with the camera and raw brightness would pull the flow
  towards zero (`to_working`);
- dense optical flow between consecutive frames, cv2.calcOpticalFlowFarneback;
- every pixel of the valid mask (eroded by half the flow window) is tracked through the
  window by composing the consecutive flows; its displacement after k frames is the motion
  over interval k. Composing short steps follows displacements far larger than one flow
  can (one Farneback call loses track beyond about a tenth of the image side), and frozen
  frames (repeats) simply contribute no step;
- the pair (t, t+k)'s motion: the median displacement over the tracked pixels, in pixels
  of the stored image (divided by the resize scale); a pixel that leaves the field of view
  counts as infinitely far, so the median stays honest while fewer than half have left;
- pairs whose end frame t or t+k is frozen (clip attr "frozen") are skipped;
- per interval: median, mean and percentiles (10, 25, 75, 90) over the pairs, so the spread
  shows how the motion varies along the clip; "lost" is the share of pairs whose pixels
  mostly left the view.

Reliability: each flow step is checked by warping the next structure image back with it;
when that keeps more than `unreliable_residual` (0.8) of the unwarped error and the step
claims more than one working pixel, the step is untrusted (per-frame motion beyond the
flow's range). An interval is reliable when at least half of its steps are trusted and
fewer than half of its pairs lost their pixels; unreliable ones are marked in tables and
plots and never chosen by `--interval auto`.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Any, Callable, Mapping, Sequence

import cv2
import numpy as np

from prism.core.errors import InputError
from prism.pipeline.store import Clip

log = logging.getLogger(__name__)

MOTION_INTERVALS = (1, 2, 5, 10, 20, 30)
MOTION_VERSION = 1
PERCENTILES = (10, 25, 75, 90)
# Farneback: 5 pyramid levels and a 21 px window, robust for the few-pixel steps between
# consecutive frames.
_FARNEBACK = dict(pyr_scale=0.5, levels=5, winsize=21, iterations=5, poly_n=7, poly_sigma=1.5, flags=0)
# Structure image: high-pass sigma (working px), gain and floor of the contrast normalisation.
_HIGHPASS_SIGMA = 12.0
_STRUCTURE_GAIN = 40.0
_STRUCTURE_FLOOR = 2.0
# Consecutive images whose mean difference is below this (structure levels) are the same
# image (a frozen frame): their zero flow needs no warping check.
_SAME_IMAGE = 0.5
# cv2.remap maps are limited to 32767 per side: tracked points are laid out in rows of this.
_REMAP_ROW = 4096


@dataclass(frozen=True)
class MotionOptions:
    """How motion is measured.

    Attributes:
        intervals: frame intervals k to measure.
        pairs: windows (frame pairs per interval), spread evenly over the clip.
        max_side: flow is computed with the longer image side resized to this (pixels);
            images already smaller are used as they are.
        unreliable_residual: a flow step is untrusted when warping by it keeps more than
            this fraction of the structure images' difference (and it exceeds one pixel).
    """

    intervals: tuple[int, ...] = MOTION_INTERVALS
    pairs: int = 16
    max_side: int = 144
    unreliable_residual: float = 0.8

    def __post_init__(self):
        if not self.intervals or any(int(k) < 1 for k in self.intervals):
            raise InputError("motion intervals", f"{self.intervals}: expected intervals >= 1")
        if self.pairs < 1:
            raise InputError("motion pairs", f"{self.pairs}: expected >= 1")
        if self.max_side < 16:
            raise InputError("motion max_side", f"{self.max_side}: expected >= 16 pixels")
        object.__setattr__(self, "intervals", tuple(sorted({int(k) for k in self.intervals})))

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["intervals"] = list(self.intervals)
        return data


def working_scale(height: int, width: int, max_side: int) -> float:
    """The resize factor that brings the longer side to `max_side` (never enlarges)."""
    return min(1.0, max_side / max(height, width))


def working_size(height: int, width: int, scale: float) -> tuple[int, int]:
    """(h, w) of an image of `height` x `width` resized by `scale`."""
    return max(1, round(height * scale)), max(1, round(width * scale))


def field_of_view(valid: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """The valid mask resized (nearest) to `shape` (h, w), as bool; all True when None."""
    h, w = shape
    if valid is None:
        return np.ones((h, w), bool)
    return cv2.resize((np.asarray(valid) > 0).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0


def to_working(rgb: np.ndarray, scale: float, field: np.ndarray | None = None) -> np.ndarray:
    """An [H, W, 3] uint8 RGB frame as the uint8 structure image the flow is computed on.

    Grey, resized by `scale` (INTER_AREA), then high-passed and contrast-normalised inside
    the field of view `field` ([h, w] bool at working size; None: everywhere):
    (g - local mean) / (local std + 2), with local statistics from Gaussian windows
    (sigma 12 and 24 working px) that ignore pixels outside the field. Outside the field it is flat
    grey. Why: the scope's light moves with the camera and vignetting is fixed to it, so
    raw brightness holds patterns that do not move with the scene and pull the flow towards
    zero; the black border would do the same with its strong static edge.
    """
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)
    h, w = working_size(*grey.shape, scale)
    if (h, w) != grey.shape:
        grey = cv2.resize(grey, (w, h), interpolation=cv2.INTER_AREA)
    inside = np.ones((h, w), np.float32) if field is None else field.astype(np.float32)

    def local_mean(image: np.ndarray, sigma: float) -> np.ndarray:
        # Normalised convolution: the average over in-field pixels only.
        return cv2.GaussianBlur(image * inside, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(inside, (0, 0), sigma), 1e-3)

    detail = (grey - local_mean(grey, _HIGHPASS_SIGMA)) * inside
    spread = np.sqrt(local_mean(detail * detail, 2 * _HIGHPASS_SIGMA))
    structure = 128.0 + _STRUCTURE_GAIN * detail / (spread + _STRUCTURE_FLOOR)
    structure = structure * inside + 128.0 * (1.0 - inside)
    return np.clip(structure, 0, 255).astype(np.uint8)


def working_mask(field: np.ndarray) -> np.ndarray:
    """Where motion is measured: the field of view (bool [h, w]) eroded by half the flow window.

    Farneback fits each pixel's neighbourhood (the 21 px window); a window reaching past the
    field's edge or the frame's sees flat grey that does not move, so those pixels are left
    out. A field that erodes away entirely (tiny images) is used uneroded.
    """
    mask = field.astype(np.uint8)
    radius = _FARNEBACK["winsize"] // 2
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    # Erode as if the image were surrounded by invalid pixels: the frame edge is a border too.
    padded = cv2.copyMakeBorder(mask, radius, radius, radius, radius, cv2.BORDER_CONSTANT, value=0)
    eroded = cv2.erode(padded, kernel)[radius:-radius, radius:-radius]
    if not eroded.any():
        eroded = mask
    return eroded.astype(bool)


def step_flow(a: np.ndarray, b: np.ndarray, mask: np.ndarray, options: MotionOptions) -> tuple[np.ndarray, bool]:
    """Flow from structure image a to b ([h, w, 2] float32, working pixels) and whether it is trusted.

    Trusted (judged inside `mask`): the median step is at most one pixel, the images are the
    same, or warping b back by the flow leaves at most `options.unreliable_residual` of
    their difference.
    """
    flow = cv2.calcOpticalFlowFarneback(a, b, None, **_FARNEBACK)
    step = float(np.median(np.hypot(flow[..., 0], flow[..., 1])[mask]))
    af, bf = a.astype(np.float32), b.astype(np.float32)
    before = np.abs(af - bf)[mask]
    if step <= 1.0 or before.mean() < _SAME_IMAGE:
        return flow, True
    h, w = a.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    warped = cv2.remap(bf, xs + flow[..., 0], ys + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    after = np.abs(af - warped)[mask]
    inside = np.isfinite(after)
    if not inside.any():
        return flow, False
    ratio = float(after[inside].mean()) / max(float(before[inside].mean()), 1e-6)
    return flow, ratio <= options.unreliable_residual


def _sample(image: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 [h, w] image at points (xs, ys) (flat arrays); NaN outside."""
    n = len(xs)
    rows = -(-n // _REMAP_ROW)
    pad = rows * _REMAP_ROW - n
    mx = np.concatenate([xs, np.full(pad, -1e4, np.float32)]).reshape(rows, _REMAP_ROW)
    my = np.concatenate([ys, np.full(pad, -1e4, np.float32)]).reshape(rows, _REMAP_ROW)
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return out.reshape(-1)[:n]


def track(flows: Sequence[np.ndarray], field: np.ndarray, mask: np.ndarray, lengths: Sequence[int]) -> dict[int, float]:
    """Median displacement (working pixels) of the `mask` pixels after each of `lengths` steps.

    Args:
        flows: consecutive flows [h, w, 2] of one window (flows[j]: frame t+j -> t+j+1).
        field: [h, w] bool, the field of view: a pixel leaving it is lost.
        mask: [h, w] bool, the pixels to track (their start positions).
        lengths: step counts k to report (each <= len(flows)).
    Returns:
        k -> median displacement over the tracked pixels, lost pixels counting as infinite
        (so the result is inf when more than half were lost).
    """
    ys0, xs0 = np.nonzero(mask)
    x0, y0 = xs0.astype(np.float32), ys0.astype(np.float32)
    x, y = x0.copy(), y0.copy()
    alive = np.ones(len(x), bool)
    h, w = field.shape
    wanted = set(lengths)
    out: dict[int, float] = {}
    for j, flow in enumerate(flows, start=1):
        dx = _sample(np.ascontiguousarray(flow[..., 0]), x, y)
        dy = _sample(np.ascontiguousarray(flow[..., 1]), x, y)
        x, y = x + dx, y + dy
        ok = np.isfinite(x) & np.isfinite(y)
        xi = np.clip(np.round(np.nan_to_num(x, nan=-1)), 0, w - 1).astype(np.int64)
        yi = np.clip(np.round(np.nan_to_num(y, nan=-1)), 0, h - 1).astype(np.int64)
        ok &= (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5) & field[yi, xi]
        alive &= ok
        x[~alive], y[~alive] = -1e4, -1e4  # lost for good
        if j in wanted:
            d = np.hypot(x - x0, y - y0)
            d[~alive] = np.inf
            out[j] = float(np.median(d)) if len(d) else float("inf")
        if j >= max(wanted):
            break
    return out


def window_starts(n_frames: int, span: int, pairs: int) -> np.ndarray:
    """Starts t of up to `pairs` windows of `span` steps (frames t .. t+span), spread evenly."""
    last = n_frames - 1 - span
    if last < 0 or span < 1:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.round(np.linspace(0, last, num=min(pairs, last + 1))).astype(np.int64))


def _finite_or_none(value: float) -> float | None:
    return None if not np.isfinite(value) else round(float(value), 3)


def motion_from_frames(
    read_frames: Callable[[list[int]], np.ndarray],
    n_frames: int,
    valid: np.ndarray | None,
    frozen: frozenset[int],
    options: MotionOptions = MotionOptions(),
) -> dict[str, Any]:
    """Motion statistics of a clip given a frame reader (see the module doc for the method).

    Args:
        read_frames: callable(list of consecutive positions) -> [len, H, W, 3] uint8 RGB.
        n_frames: the clip's length.
        valid: [H, W] valid mask (nonzero = scene), or None for all pixels.
        frozen: positions that repeat the previous frame.
        options: MotionOptions.
    Returns:
        The clip's "motion" attribute: {"version", "method", "unit", "options", "scale"
        (working size / stored size), "intervals": {"<k>": {"median", "mean", "p10", "p25",
        "p75", "p90", "pairs", "lost", "trusted_steps", "reliable"}}} in pixels of the stored
        image (None where more than half the tracked pixels left the view); intervals
        longer than the clip are absent.
    """
    result: dict[str, Any] = {
        "version": MOTION_VERSION,
        "method": "farneback-tracks",
        "unit": "pixels of the stored image",
        "options": options.to_dict(),
        "scale": 1.0,
        "intervals": {},
    }
    intervals = [k for k in options.intervals if k <= n_frames - 1]
    if not intervals:
        return result
    span = max(intervals)
    starts = window_starts(n_frames, span, options.pairs)
    scale = field = mask = None
    images: dict[int, np.ndarray] = {}
    flows: dict[int, tuple[np.ndarray, bool]] = {}
    per_k: dict[int, list[float]] = {k: [] for k in intervals}
    trusted: dict[int, list[bool]] = {k: [] for k in intervals}
    for t in starts.tolist():
        # Windows overlap on short clips: keep only what the remaining windows can reuse.
        for cache in (images, flows):
            for old in [p for p in cache if p < t]:
                del cache[old]
        missing = [p for p in range(t, t + span + 1) if p not in images]
        if missing:
            frames = read_frames(missing)
            if scale is None:
                scale = working_scale(frames.shape[1], frames.shape[2], options.max_side)
                field = field_of_view(valid, working_size(frames.shape[1], frames.shape[2], scale))
                mask = working_mask(field)
            for p, frame in zip(missing, frames):
                images[p] = to_working(frame, scale, field)
        for p in range(t, t + span):
            if p not in flows:
                flows[p] = step_flow(images[p], images[p + 1], mask, options)
        lengths = [k for k in intervals if t not in frozen and t + k not in frozen]
        if not lengths:
            continue
        medians = track([flows[p][0] for p in range(t, t + span)], field, mask, lengths)
        for k in lengths:
            per_k[k].append(medians[k] / scale)
            trusted[k].extend(flows[p][1] for p in range(t, t + k))
    result["scale"] = round(float(scale), 6) if scale is not None else 1.0
    for k in intervals:
        values = np.asarray(per_k[k], dtype=np.float64)
        if not len(values):
            continue
        finite = values[np.isfinite(values)]
        lost = float(np.mean(~np.isfinite(values)))
        with np.errstate(invalid="ignore"):  # percentiles between inf values are nan: reported as None
            quantiles = {f"p{q}": _finite_or_none(np.percentile(values, q)) for q in PERCENTILES}
        trusted_share = float(np.mean(trusted[k])) if trusted[k] else 1.0
        result["intervals"][str(k)] = {
            "median": _finite_or_none(np.median(values)),
            "mean": _finite_or_none(finite.mean()) if len(finite) else None,
            **quantiles,
            "pairs": int(len(values)),
            "lost": round(lost, 3),
            "trusted_steps": round(trusted_share, 3),
            "reliable": bool(np.isfinite(np.median(values)) and trusted_share >= 0.5 and lost < 0.5),
        }
    return result


def clip_motion(clip: Clip, options: MotionOptions = MotionOptions()) -> dict[str, Any]:
    """Motion statistics of a store clip (its rgb, valid mask and frozen frames)."""
    valid = clip.read("valid") if clip.has("valid") else None
    frozen = frozenset(int(i) for i in clip.attrs.get("frozen") or ())

    def read(positions: list[int]) -> np.ndarray:
        if positions == list(range(positions[0], positions[-1] + 1)):
            # Consecutive frames (the usual case): one slice read, not one read per frame.
            return clip.read("rgb", slice(positions[0], positions[-1] + 1))
        return clip.read("rgb", positions)

    return motion_from_frames(read, clip.n_frames, valid, frozen, options)


def measured_intervals(motion: Mapping | None) -> dict[int, dict[str, Any]]:
    """Interval -> statistics of a "motion" attr, sorted by interval ({} when None)."""
    if not motion:
        return {}
    return {int(k): dict(v) for k, v in sorted(motion.get("intervals", {}).items(), key=lambda kv: int(kv[0]))}


def motion_at(motion: Mapping | None, interval: int) -> float | None:
    """Median motion (stored pixels) at `interval`: measured, else linearly interpolated between
    the nearest measured intervals, else (beyond the largest) the largest measured value, a
    lower bound since motion grows with the interval. None when nothing was measured."""
    table = {k: float(v["median"]) for k, v in measured_intervals(motion).items() if v.get("median") is not None}
    if not table:
        return None
    if interval in table:
        return table[interval]
    ks = sorted(table)
    if interval <= ks[0]:
        return table[ks[0]] * interval / ks[0]
    if interval >= ks[-1]:
        return table[ks[-1]]
    hi = next(k for k in ks if k > interval)
    lo = max(k for k in ks if k < interval)
    u = (interval - lo) / (hi - lo)
    return table[lo] + u * (table[hi] - table[lo])


def is_current(motion: Mapping | None, options: MotionOptions) -> bool:
    """True when a stored "motion" attr was computed by this method with these options."""
    return bool(motion) and motion.get("version") == MOTION_VERSION and motion.get("options") == options.to_dict()


def dataset_motion(clips: Sequence[tuple[str, Mapping | None]]) -> dict[str, dict[int, dict[str, Any]]]:
    """Per dataset and interval: the median over clips of the clip medians.

    Args:
        clips: (dataset, motion attr) per clip.
    Returns:
        dataset -> interval -> {"median", "p25", "p75" (over clips), "clips", "reliable"
        (true when at least half the clips' values are reliable)}.
    """
    gathered: dict[str, dict[int, list[tuple[float, bool]]]] = {}
    for dataset, motion in clips:
        for k, stats in measured_intervals(motion).items():
            # A clip whose pixels left the view (median None) moved at least very far.
            median = float("inf") if stats.get("median") is None else float(stats["median"])
            gathered.setdefault(dataset, {}).setdefault(k, []).append((median, bool(stats.get("reliable", True))))
    summary: dict[str, dict[int, dict[str, Any]]] = {}
    for dataset, per_k in sorted(gathered.items()):
        summary[dataset] = {}
        for k, values in sorted(per_k.items()):
            medians = np.asarray([v for v, _ in values])
            with np.errstate(invalid="ignore"):
                p25, p75 = np.percentile(medians, 25), np.percentile(medians, 75)
            summary[dataset][k] = {
                "median": _finite_or_none(np.median(medians)),
                "p25": _finite_or_none(p25),
                "p75": _finite_or_none(p75),
                "clips": len(values),
                "reliable": bool(np.mean([r for _, r in values]) >= 0.5),
            }
    return summary


@dataclass(frozen=True)
class ClipMotion:
    """One clip's motion statistics as `prism-data stats` reports them."""

    clip_id: str
    dataset: str
    n_frames: int
    motion: dict[str, Any]
    computed: bool  # False when the stored statistics were current and reused


def update_store_motion(
    store_path,
    options: MotionOptions = MotionOptions(),
    datasets: Sequence[str] = (),
    force: bool = False,
    on_clip=None,
) -> list[ClipMotion]:
    """Compute (or reuse) every clip's motion statistics and store them in its "motion" attr.

    Args:
        store_path: an existing store (StoreError when there is none: this never creates one).
        options: how to measure; stored statistics made with other options are recomputed.
        datasets: only clips of these datasets (empty: all).
        force: recompute even current statistics.
        on_clip: optional callable(clip_id) after each clip (progress bars).
    Returns:
        ClipMotion per clip, sorted by clip id.
    """
    from prism.pipeline.store import Store

    Store(store_path)  # "r" first: a missing store is an error, not a new empty one
    store = Store(store_path, mode="a")
    results = []
    for clip_id in store.clip_ids():
        clip = store.clip(clip_id)
        if datasets and clip.dataset not in datasets:
            continue
        motion = clip.attrs.get("motion")
        computed = force or not is_current(motion, options)
        if computed:
            motion = clip_motion(clip, options)
            store.set_clip_attrs(clip_id, {"motion": motion})
            log.info("clip %s: motion %s", clip_id, {k: v["median"] for k, v in motion["intervals"].items()})
        results.append(ClipMotion(clip_id, clip.dataset, clip.n_frames, dict(motion), computed))
        if on_clip is not None:
            on_clip(clip_id)
    return results
