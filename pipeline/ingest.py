"""Ingest: turn clip sources into complete clips of the store, in parallel, resumably.

One job per clip (`ingest_clip`), which streams the clip's frames once: read or decode ->
crop, undistort, resize (`FramePlan`) -> append to the clip's arrays, while accumulating the
valid-mask statistics and spotting frozen frames. The three stages overlap on threads
(decoding ahead, writing behind; bounded queues) unless
`overlap=False`, so a job keeps about as many cores busy as its stages can; in one process, the
next clip is opened (source probed, decoder warmed up, group created) while this one streams,
and a clip is finished (valid mask, small arrays, attributes) while the next one streams.
Memory is a few frames plus the shard buffer, whatever the clip's length.

Guarantees:
- atomic: a clip is visible to later stages only when complete (the store writes `status`
  last); a job that fails removes what it wrote, and one that is killed leaves a group that
  is not complete, which the next run replaces.
- resumable: `check_up_to_date` skips clips that are complete with the same source (hash) and the
  same content options; a changed source or option is reported as stale and rewritten only
  with `overwrite`.
- isolated: a corrupt or truncated source fails its own clip with a message; the others go on.
- parallel: `workers` processes (`prism.core.worker_pool`: spawned, dying with the
  parent, stopped by the parent's Ctrl-C), one clip each, each writing only its own clip
  group; `shard` (K, N) splits the sorted clip list so jobs on many machines can fill one store.
"""

from __future__ import annotations

import array
import logging
import math
import os
import time
from contextlib import closing, contextmanager
from dataclasses import asdict, dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from prism.datasets.source import ClipSource, SourceFrame
from prism.core.errors import InputError, PrismError, plural
from prism.core.frames import Crop, FramePlan, center_square_crop, field_crop, plan_frames
from prism.core.interrupt import current as current_interrupt, deferred_interrupt
from prism.pipeline.overlap import Background, BackgroundWriter, InlineWriter, Prefetch
from prism.pipeline.provenance import content_hash, stat_signature
from prism.pipeline.shards import select_shard
from prism.pipeline.store import COMPLETE, Store, disk_full_message
from prism.pipeline.store_lock import ingest_lock
from prism.pipeline.valid_mask import ValidMaskAccumulator
from prism.core.version import __version__
from prism.core.worker_pool import report_progress, run_in_pool

log = logging.getLogger(__name__)

CROPS = ("center", "auto")
#: Frames whose per-pixel maximum `--crop auto` looks at to find the scope's field.
AUTO_CROP_FRAMES = 16
#: A stored frame repeats the previous one (frozen) when it differs by less than this on
#: average (grey levels) and almost nowhere by more than FROZEN_PIXEL_LEVELS.
FROZEN_MEAN_LEVELS = 0.5
FROZEN_PIXEL_LEVELS = 10
FROZEN_PIXEL_FRACTION = 1e-3
#: Frames between progress reports from a job.
PROGRESS_EVERY = 16
#: After the first MASK_EVERY_FRAME frames, every MASK_STRIDE-th stored frame feeds the
#: valid-mask statistics (they need the clip's range of values, not every frame).
MASK_EVERY_FRAME = 64
MASK_STRIDE = 2
#: A camera must map at least this share of the stored frame inside the source frame's crop
#: and its own valid field, or the clip is refused before any frame is written. Real
#: calibrations map all of it (Hyper-Kvasir's default camera, C3VD's and EndoMapper's: 100% at
#: 288 px); one that maps less than a tenth is not a calibration of these frames (a principal
#: point outside the frame, an absurd focal length or distortion) and would store black
#: frames without one valid pixel. A merely imprecise calibration stays well above it.
MIN_CAMERA_COVERAGE = 0.10
#: The version of what ingest stores: bumped by every change of the code that makes it store
#: other arrays or attributes from the same source and options (a camera convention, a
#: resampling, a valid-mask rule). Recorded in each clip (`ingest_format`), part of the store
#: recipe (a manifest on clips of another format is refused by name) and compared on rerun (such
#: a clip is stale, not skipped). The package version cannot serve: it changes with releases,
#: not with what ingest writes. tests/pipeline/test_ingest_content.py pins the stored bytes per
#: format, so a change of them without a bump fails there.
#: 1: C3VD's renderer stretch matrix, the valid-mask rules recorded (issue 16).
#: 2: SegCol's tool labels (127-129) mask the instrument and are never overlays (issue 19): a
#:    labelled clip's valid mask and `valid_mask` record change (`tool_fraction`).
INGEST_FORMAT = 2


#: `--target` by name: the PRISM authors' normalised K, or the source camera's own focal length.
TARGETS = ("paper", "source")
#: `--target` per dataset when not given. The four datasets of the paper keep the paper's
#: target (their calibrations map all of it: 100% at 288 px). A folder of any videos has a
#: camera of its own, often narrower than the paper's ~104 degrees across, which the paper's
#: target would shrink to a disc in black (a 1280x720 camera at fx 1000: 21% of the frame):
#: there the source's own focal length.
DEFAULT_TARGETS = {"videos": "source"}
#: `--region` by name: a half of a side-by-side video (RGB left, depth right).
REGIONS = ("left", "right")


def default_target(dataset: str) -> str:
    """The `--target` of `dataset` when none is given (`DEFAULT_TARGETS`, else "paper")."""
    return DEFAULT_TARGETS.get(dataset, "paper")


@dataclass(frozen=True)
class IngestOptions:
    """What shapes the stored content of a clip (and so decides whether a clip is up to date).

    Attributes:
        size: side of the stored square frames, pixels.
        crop: "center" (the centre square of the shorter side, as the paper) or "auto" (a
            square around the scope's field, found in the first frames).
        max_frames: store at most this many frames per clip (None: all).
        target_fps: subsample to about this frame rate (None: every frame).
        camera: the `--camera` override as `camera.to_dict()`, or None (the dataset's own).
        target: the stored image's pinhole: "paper" (the PRISM authors' normalised K),
            "source" (the source camera's focal length on the stored crop,
            `source_target_pinhole`) or a distortion-free square pinhole as `to_dict()`
            (`--target FILE.yaml`, scaled to `size`).
        region: the part of the source frame that is the image, before the crop: "left" or
            "right" (half of a side-by-side video) or [x, y, w, h] (source pixels); None:
            the whole frame. The camera then describes the region.
    """

    size: int = 288
    crop: str = "center"
    max_frames: int | None = None
    target_fps: float | None = None
    camera: dict | None = None
    target: str | dict = "paper"
    region: str | list | None = None

    def __post_init__(self):
        if isinstance(self.size, bool) or not isinstance(self.size, int) or not 16 <= self.size <= 4096:
            raise InputError("--size", f"expected a side of 16 to 4096 pixels, got {self.size!r}")
        if self.crop not in CROPS:
            raise InputError("--crop", f"expected one of {CROPS}, got {self.crop!r}")
        if self.max_frames is not None and (not isinstance(self.max_frames, int) or self.max_frames < 1):
            raise InputError("--max-frames", f"expected a whole number >= 1, got {self.max_frames!r}")
        if self.target_fps is not None and not (float(self.target_fps) > 0):
            raise InputError("--target-fps", f"expected a frame rate > 0, got {self.target_fps!r}")
        if not isinstance(self.target, dict) and self.target not in TARGETS:
            raise InputError("--target", f"expected one of {', '.join(TARGETS)} or a camera YAML, got {self.target!r}")
        if self.region is not None and self.region not in REGIONS and not (
                isinstance(self.region, list) and len(self.region) == 4
                and all(isinstance(v, int) and not isinstance(v, bool) for v in self.region)
                and self.region[0] >= 0 and self.region[1] >= 0 and self.region[2] > 0 and self.region[3] > 0):
            raise InputError("--region", f"expected left, right or x,y,w,h (whole pixels, w and h > 0), "
                                         f"got {self.region!r}")

    def content(self) -> dict:
        """The options as recorded in (and compared against) each clip's `options` attribute.
        `region` is left out when None, so clips ingested before it existed stay up to date
        (and keep their bytes)."""
        content = asdict(self)
        if self.region is None:
            del content["region"]
        return content


def parse_region(text: str | None) -> str | list | None:
    """`--region`'s text -> IngestOptions.region: "left", "right", [x, y, w, h] or None.

    Raises:
        InputError: naming --region, for anything else.
    """
    if text is None or text in REGIONS:
        return text
    parts = text.split(",")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4:
        raise InputError("--region", f"expected left, right or x,y,w,h (whole pixels), got {text!r}")
    return values


def region_crop(region: str | list | None, width: int, height: int, where: str | Path) -> Crop:
    """The rectangle of a `width` x `height` source frame that `region` names (the whole frame
    for None).

    Raises:
        InputError: the region is not inside the frame (naming --region, `where` and the size).
    """
    if region is None:
        return Crop(0, 0, width, height)
    if region == "left":
        return Crop(0, 0, width // 2, height)
    if region == "right":
        return Crop(width - width // 2, 0, width // 2, height)
    x, y, w, h = region
    if x + w > width or y + h > height:
        raise InputError("--region", f"{x},{y},{w},{h} reaches outside the {width}x{height} frame of {where} "
                                     f"(x + w <= {width} and y + h <= {height} expected)")
    return Crop(x, y, w, h)


@dataclass(frozen=True)
class ClipResult:
    """What happened to one clip: status "ingested" | "skipped" | "stale" | "failed".

    `retry` is True for a failure a rerun of the same command may get past (an I/O error, a full
    disk, a worker that died); False when the input itself is at fault (an InputError: a
    calibration that does not fit the frames, a truncated video), which a rerun repeats.
    """

    clip_id: str
    status: str
    frames: int = 0
    message: str = ""
    seconds: float = 0.0
    retry: bool = False


@dataclass
class IngestSummary:
    """Every clip's result, and the notes of the enumeration."""

    results: list[ClipResult] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(1 for r in self.results if r.status == status)

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.results if r.status == "ingested")

    @property
    def ok(self) -> bool:
        """True when every clip asked for is complete and up to date."""
        return all(r.status in ("ingested", "skipped") for r in self.results)


# ------------------------------------------------------------------------------ frame selection
class FrameSelector:
    """Which decoded frames to store: subsampling to `target_fps`, then the first `max_frames`.

    Subsampling keeps source frame i when floor(i * target / source) has advanced since the
    last kept frame: every other frame for 50 -> 25 fps, and evenly spread frames otherwise.
    It works on the source index, so frames missing from the source do not shift the rest.
    """

    def __init__(self, source_fps: float | None, target_fps: float | None, max_frames: int | None):
        self.ratio: Fraction | None = None
        if target_fps is not None and source_fps and target_fps < source_fps:
            self.ratio = Fraction(target_fps).limit_denominator(1001) / Fraction(source_fps).limit_denominator(1001)
        self.max_frames = max_frames
        self.kept = 0
        self._last_tick: int | None = None

    @property
    def full(self) -> bool:
        return self.max_frames is not None and self.kept >= self.max_frames

    def keep(self, index: int) -> bool:
        if self.full:
            return False
        if self.ratio is not None:
            tick = (index * self.ratio.numerator) // self.ratio.denominator
            if self._last_tick is not None and tick <= self._last_tick:
                return False
            self._last_tick = tick
        self.kept += 1
        return True


def is_repeat(previous: np.ndarray, current: np.ndarray) -> bool:
    """True when `current` is (up to compression noise) the same image as `previous`."""
    import cv2

    # The L1 norm first: one pass, no temporary; almost every frame stops here.
    if cv2.norm(previous, current, cv2.NORM_L1) >= FROZEN_MEAN_LEVELS * previous.size:
        return False
    diff = cv2.absdiff(previous, current)
    return float(np.count_nonzero(diff > FROZEN_PIXEL_LEVELS)) < FROZEN_PIXEL_FRACTION * diff.size


def check_finite_depth(depth: np.ndarray, where: str | Path, index: int) -> None:
    """Refuse a depth map (H, W, mm) holding NaN or an infinity (0 is the only "unknown").

    Raises:
        InputError: naming `where`, the frame `index` and the first bad pixel.
    """
    finite = np.isfinite(depth)  # ~0.4 ms at C3VD's 1350x1080, against ~20 ms to read the frame
    if finite.all():
        return
    bad = np.argwhere(~finite)
    y, x = (int(v) for v in bad[0])
    raise InputError(where, f"frame {index}: depth is {float(depth[y, x])} at pixel ({x}, {y}) and "
                            f"{plural(len(bad) - 1, 'other pixel')}; expected finite millimetres (0 where unknown)")


# ------------------------------------------------------------------------------ one clip
def target_camera(options: IngestOptions, camera=None, crop: Crop | None = None):
    """The stored image's pinhole for `options.target` (see IngestOptions): "source" needs the
    source `camera` and its square `crop` (without them, as for a nominal K, the paper's)."""
    from prism.core.cameras import camera_from_dict, given_target_pinhole, source_target_pinhole
    from prism.datasets.hyperkvasir import paper_target_pinhole

    if isinstance(options.target, dict):
        return given_target_pinhole(camera_from_dict(options.target, "--target"), options.size, "--target")
    if options.target == "source" and camera is not None and crop is not None:
        return source_target_pinhole(camera, crop.w, options.size)
    return paper_target_pinhole(options.size)


def camera_target(options: IngestOptions, camera, crop: Crop, where: str | Path, camera_name: str):
    """`target_camera`, with a camera too absurd to give a stored pinhole (`--target source` of
    fx 1e308 overflows to an infinite focal length) refused as that camera's fault, naming
    `where` (the camera file or the clip's source) rather than the pinhole class."""
    try:
        return target_camera(options, camera, crop)
    except InputError as exc:
        if options.target != "source":
            raise
        raise InputError(where, f"{camera_name} gives no stored pinhole for --target source ({exc.problem}): "
                                "not a calibration of these frames") from None


def _auto_crop(source: ClipSource, threads: int, region: Crop) -> Crop:
    """The `--crop auto` square, in the coordinates of `region` of the frames."""
    frames = source.frames(threads=threads)
    brightest = None
    with closing(frames):
        for k, frame in enumerate(frames):
            rgb = region.apply(frame.rgb_image())
            brightest = rgb.copy() if brightest is None else np.maximum(brightest, rgb)
            if k + 1 >= AUTO_CROP_FRAMES:
                break
    if brightest is None:
        raise InputError(source.path, "holds no frame")
    return field_crop(brightest)


def check_camera_coverage(plan: FramePlan, where: str | Path, camera_name: str) -> None:
    """Refuse a frame plan whose camera maps less than MIN_CAMERA_COVERAGE of the stored frame
    inside the source (see there); a plan without undistortion always passes.

    Raises:
        InputError: naming `where` (the clip's source, or the camera file) and the share.
    """
    if not plan.undistorts:
        return
    share = float(np.count_nonzero(plan.geometric_valid)) / plan.geometric_valid.size
    if share >= MIN_CAMERA_COVERAGE:
        return
    camera = plan.source_camera
    raise InputError(where, f"{camera_name} maps only {share:.1%} of the stored {plan.size}x{plan.size} frame "
                            f"inside the {camera.width}x{camera.height} source frame (at least "
                            f"{MIN_CAMERA_COVERAGE:.0%} expected; principal point ({camera.cx:g}, {camera.cy:g})): "
                            "not a calibration of these frames")


def check_camera_file(camera, options: IngestOptions, path: str | Path) -> None:
    """Refuse a `--camera` calibration that leaves too little of the stored frame valid, on its
    own image size, before any clip is read (`--crop center`; with `--crop auto` the crop, so
    the check, waits for each clip's frames)."""
    if options.crop != "center":
        return
    w, h = int(camera.width), int(camera.height)
    crop = center_square_crop(w, h)
    plan = plan_frames(w, h, crop, options.size, camera, camera_target(options, camera, crop, path, "the camera"))
    check_camera_coverage(plan, path, "the camera")


def _camera_name(source: ClipSource, options: IngestOptions) -> str:
    if options.camera is not None:
        return "the camera (--camera)"
    origin = source.camera_file()
    return f"the camera of {origin}" if origin is not None else "the dataset's camera"


def _first_frame_plan(source: ClipSource, frame: SourceFrame, options: IngestOptions, threads: int):
    """The clip's plan from its first stored frame. With a region, the plan is made for the
    region's image (its camera, its crop) and its crop then moved into the full frame, which
    is what every frame operation crops from (and what the clip records)."""
    height, width = frame.shape[:2]
    region = region_crop(options.region, width, height, source.path)
    rw, rh = region.w, region.h
    crop = _auto_crop(source, threads, region) if options.crop == "auto" else center_square_crop(rw, rh)
    if options.camera is not None:
        from prism.core.cameras import camera_from_dict
        from prism.core.frames import fit_camera

        camera = fit_camera(camera_from_dict(options.camera, "--camera"), rw, rh, str(source.path))
    else:
        camera = source.camera_for(rw, rh)
    name = _camera_name(source, options)
    target = camera_target(options, camera, crop, source.path, name) if camera is not None else None
    plan = plan_frames(rw, rh, crop, options.size, camera, target)
    check_camera_coverage(plan, source.path, name)
    if options.region is not None:
        plan = replace(plan, crop=Crop(crop.x0 + region.x0, crop.y0 + region.y0, crop.w, crop.h))
    return plan


class _ClipWriter:
    """Everything one clip accumulates while its frames stream through."""

    def __init__(self, store: Store, source: ClipSource, plan: FramePlan, first: SourceFrame, initial: dict,
                 overlap: bool = True):
        size = plan.size
        self.plan = plan
        self.writer = store.begin_clip(source.clip_id, initial, overwrite=True)
        # Colour frames are stored uncompressed: camera noise leaves lz4 nothing to find (real
        # Hyper-Kvasir, C3VD and SegCol frames at 288 px shrink by 0-5%), and compressing them
        # cost a tenth of ingest's CPU.
        self.rgb = self.writer.frame_array("rgb", (size, size, 3), np.uint8, compress=False)
        self.depth = self.writer.frame_array("depth", (size, size), np.float32) if first.depth is not None else None
        self.occlusion = (self.writer.frame_array("occlusion", (size, size), np.uint8)
                          if first.occlusion is not None else None)
        self.edge = (self.writer.frame_array("edge_label", (size, size), np.uint8)
                     if first.edge_label is not None else None)
        self.poses: list[np.ndarray] | None = [] if first.pose is not None else None
        self.frame_index = array.array("q")
        self.frozen: list[int] = []
        self.mask = ValidMaskAccumulator(size, size)
        self._previous: np.ndarray | None = None
        self.shape = first.shape
        self.source = source
        self.background = BackgroundWriter() if overlap else InlineWriter()

    def add(self, frame: SourceFrame) -> None:
        if frame.shape != self.shape:
            raise InputError(self.source.path, f"frame {frame.index} is {frame.shape[1]}x{frame.shape[0]}, "
                                               f"the first frame was {self.shape[1]}x{self.shape[0]}")
        rgb = self.plan.rgb(frame.rgb) if frame.yuv is None else self.plan.rgb_from_yuv(frame.yuv)
        n = len(self.frame_index)
        if self._previous is not None and is_repeat(self._previous, rgb):
            self.frozen.append(n)
        elif n < MASK_EVERY_FRAME or n % MASK_STRIDE == 0:
            self.mask.add(rgb, None if frame.tool is None else self.plan.label(frame.tool))
        self._previous = rgb
        self.background.put(self.rgb, rgb)
        for writer, value, name in ((self.depth, frame.depth, "depth"), (self.occlusion, frame.occlusion, "occlusion"),
                                    (self.edge, frame.edge_label, "edge_label")):
            if writer is None:
                continue
            if value is None:
                raise InputError(self.source.path, f"frame {frame.index} has no {name} (the first frame had one)")
            if name == "depth":
                check_finite_depth(value, self.source.path, frame.index)
            self.background.put(writer, self.plan.depth(value) if name == "depth" else self.plan.label(value))
        if self.poses is not None:
            if frame.pose is None:
                raise InputError(self.source.path, f"frame {frame.index} has no pose (the first frame had one)")
            pose = np.asarray(frame.pose, dtype=np.float64)
            if not np.isfinite(pose).all():
                found = ", ".join(sorted({str(v) for v in pose.ravel().tolist() if not math.isfinite(v)}))
                raise InputError(self.source.path, f"frame {frame.index}: the pose holds {found}; expected a "
                                                   "finite camera-to-world 4x4 matrix")
            self.poses.append(pose)
        self.frame_index.append(int(frame.index))

    def abort(self) -> None:
        """Stop the background writer, dropping what it holds (the clip is being abandoned)."""
        self.background.cancel()

    def finish(self, attrs: dict) -> int:
        self.background.close()
        valid, valid_info = self.mask.finish(self.plan.geometric_valid)
        self.writer.static_array("valid", valid)
        self.writer.static_array("frame_index", np.frombuffer(self.frame_index, dtype=np.int64).copy())
        if self.poses is not None:
            self.writer.static_array("pose", np.stack(self.poses) if self.poses else np.zeros((0, 4, 4)))
        return self.writer.finish({**attrs, "frozen": self.frozen, "valid_mask": valid_info})


def ingest_clip(store_path: Store | str | Path, source: ClipSource, options: IngestOptions, *, threads: int = 0,
                overlap: bool = True, progress: Callable[[int], None] | None = None) -> ClipResult:
    """Ingest one clip into the store; never raises for a problem of this clip's input.

    Args:
        store_path: the store (created if needed), or an open writable Store.
        source: the clip.
        options: the content options.
        threads: decoder threads (0: FFmpeg's choice).
        overlap: run the clip's stages on three threads (decoding ahead of resampling and the
            statistics, compression + writing behind them: FFmpeg, OpenCV, Blosc and file
            writes release the GIL); False runs them one after another on
            this thread. Same content either way.
        progress: called with the number of frames processed since the last call.

    Returns:
        ClipResult "ingested" with the frame count, or "failed" with the reason (the clip's
        partial group is removed).
    """
    return stream_clip(store_path, source, options, threads=threads, overlap=overlap, progress=progress).finish()


class _StreamedClip:
    """A clip whose frames are all stored; `finish()` completes it (mask, static arrays,
    attributes, status) and returns its result. `finish_in_background()` does that on a thread,
    so that the next clip's decoding overlaps with it; `finish()` then waits for it."""

    def __init__(self, complete: Callable[[], ClipResult] | None = None, result: ClipResult | None = None):
        self._complete = complete
        self._result = result
        self._thread: Background | None = None

    def finish_in_background(self) -> "_StreamedClip":
        if self._result is None and self._thread is None:
            self._thread = Background(self._complete)
        return self

    def finish(self) -> ClipResult:
        if self._result is None:
            self._result = self._thread.result() if self._thread is not None else self._complete()
        return self._result


def stream_clip(store_path: Store | str | Path, source: ClipSource, options: IngestOptions, *, threads: int = 0,
                overlap: bool = True, progress: Callable[[int], None] | None = None) -> _StreamedClip:
    """Store every frame of one clip (see `ingest_clip`); the clip is complete once the
    returned object's `finish()` has returned "ingested". Never raises for a problem of this
    clip's input: a failure is the result of `finish()`."""
    return _ClipJob(store_path, source, options, threads, overlap).open().stream(progress)


class _ClipJob:
    """One clip's ingest in two steps: `open()` (check and open the source, decode up to the
    first stored frame, plan the frames, create the clip's group and store that frame) and
    `stream()` (every other frame). `_run_here` opens the next clip on a thread while this one
    streams, so a clip's start-up (tens of ms: probing, the decoder's warm-up, Zarr creating the
    group and arrays) does not leave the cores idle between clips.

    Neither step raises for a problem of the clip's input: the first failure is kept, the
    clip's partial group removed, and `stream()` hands it on as the clip's result.
    KeyboardInterrupt and SystemExit propagate, leaving the group unfinished."""

    def __init__(self, store: Store | str | Path, source: ClipSource, options: IngestOptions, threads: int,
                 overlap: bool):
        self.start = time.perf_counter()
        self.store = store if isinstance(store, Store) else Store(store, "a")
        self.source = source
        self.options = options
        self.threads = threads
        self.overlap = overlap
        self.clip: _ClipWriter | None = None
        self.began = False
        self.decoded = 0
        self.frames = None
        self._frames_iter: Iterator[SourceFrame] | None = None
        self._failure: ClipResult | None = None

    def _failed(self, exc: BaseException) -> ClipResult:
        """Isolate this clip's failure, whatever it is: remove what it wrote."""
        full = disk_full_message(self.store.path, exc, f"clip {self.source.clip_id}")
        message = (str(exc) if isinstance(exc, PrismError) else f"{full}; its partial group was removed" if full
                   else f"{type(exc).__name__}: {exc}")
        if not isinstance(exc, PrismError):
            log.debug("clip %s failed", self.source.clip_id, exc_info=(type(exc), exc, exc.__traceback__))
        self._close_frames()
        if self.clip is not None:
            self.clip.abort()
        if self.began:
            try:
                self.store.delete_clip(self.source.clip_id)
            except OSError:
                log.warning("could not remove the partial clip %s", self.source.clip_id)
        return ClipResult(self.source.clip_id, "failed", 0, message, time.perf_counter() - self.start,
                          retry=isinstance(exc, OSError))

    def _close_frames(self) -> None:
        frames, self.frames = self.frames, None
        close = getattr(frames, "close", None)
        if close is not None:
            close()

    def _stopped(self) -> None:
        """Stop after KeyboardInterrupt or SystemExit: release the decoder and the writer."""
        try:
            self._close_frames()
        finally:
            if self.clip is not None:
                self.clip.abort()

    def _next_kept(self) -> SourceFrame | None:
        """The next decoded frame to store, or None at the end (or once max_frames are stored)."""
        for frame in self._frames_iter:
            self.decoded += 1
            if self.selector.keep(frame.index):
                return frame
            if self.selector.full:
                return None
        return None

    def open(self) -> "_ClipJob":
        source, options = self.source, self.options
        try:
            source.validate()
            self.files = source.files()
            self.signature = stat_signature(self.files)
            # Hashing reads every byte of the source: on a thread, it overlaps with decoding
            # (hashlib releases the GIL) instead of adding a whole read before it.
            self.hashing = Background(content_hash, self.files)
            self.info = source.info()
            self.selector = FrameSelector(self.info.fps, options.target_fps, options.max_frames)
            frames = source.frames(threads=self.threads)
            self.frames = Prefetch(frames) if self.overlap else frames
            self._frames_iter = iter(self.frames)
            first = self._next_kept()
            if first is None:
                raise InputError(source.path, "holds no frame to store")
            plan = _first_frame_plan(source, first, options, self.threads)
            self.clip = _ClipWriter(self.store, source, plan, first, {
                "dataset": source.dataset, "source": str(Path(source.path).resolve()),
                "options": options.content()}, overlap=self.overlap)
            self.began = True
            self.clip.add(first)
        except Exception as exc:
            self._failure = self._failed(exc)
        except BaseException:
            self._stopped()
            raise
        return self

    def abandon(self) -> None:
        """Drop an opened clip that will not be streamed (the run stops before its turn): its
        decoder and writer stop and its group, which holds a frame at most, is removed."""
        if self._failure is None:
            self._failed(RuntimeError("abandoned"))

    def stream(self, progress: Callable[[int], None] | None = None) -> _StreamedClip:
        if self._failure is not None:
            return _StreamedClip(result=self._failure)
        clip = self.clip
        reported = 0
        stop = current_interrupt()
        try:
            while True:
                stop.check()  # Ctrl-C is acted on here, between frames (see prism.core.interrupt)
                frame = self._next_kept()
                if frame is None:
                    break
                clip.add(frame)
                stored = len(clip.frame_index)
                if progress is not None and stored - reported >= PROGRESS_EVERY:
                    progress(stored - reported)
                    reported = stored
            self._close_frames()
            if progress is not None and len(clip.frame_index) > reported:
                progress(len(clip.frame_index) - reported)
        except Exception as exc:
            return _StreamedClip(result=self._failed(exc))
        except BaseException:  # KeyboardInterrupt, SystemExit: stop, leave the group unfinished
            self._stopped()
            raise
        return _StreamedClip(self._complete)

    def _complete(self) -> ClipResult:
        source, options, clip = self.source, self.options, self.clip
        try:
            plan = clip.plan
            source_hash = self.hashing.result()
            stored_fps = self.info.fps
            if self.selector.ratio is not None:
                stored_fps = float(options.target_fps)
            camera = plan.source_camera
            K = plan.K if plan.K is not None else target_camera(options).K
            attrs = {
                **dict(source.metadata),
                "dataset": source.dataset,
                "source": str(Path(source.path).resolve()),
                "source_hash": source_hash,
                "source_stat": self.signature,
                "source_files": len(self.files),
                "source_info": dict(self.info.details),
                "source_fps": self.info.fps,
                "source_frames_decoded": self.decoded,
                "fps": stored_fps,
                "K": K,
                "K_nominal": plan.K is None,
                "camera": camera.to_dict() if camera is not None else None,
                "target_camera": plan.target.to_dict() if plan.target is not None else None,
                "crop": plan.crop.to_list(),
                "source_size": [int(clip.shape[0]), int(clip.shape[1])],
                "size": [plan.size, plan.size],
                "options": options.content(),
                "version": __version__,
                "ingest_format": INGEST_FORMAT,
            }
            n = clip.finish(attrs)
            return ClipResult(source.clip_id, "ingested", n, "", time.perf_counter() - self.start)
        except Exception as exc:
            return self._failed(exc)


# ------------------------------------------------------------------------------ planning
def expected_frames(source: ClipSource, options: IngestOptions) -> int | None:
    """About how many frames ingest will store from `source` (from its header or file count,
    after `target_fps` and `max_frames`), for a progress bar; None when it cannot say."""
    try:
        info = source.info()
    except PrismError:  # the clip will fail with this message in its turn
        return None
    n = info.n_frames
    if n is None:
        return None
    if options.target_fps is not None and info.fps and options.target_fps < info.fps:
        n = math.ceil(n * float(options.target_fps) / info.fps)
    if options.max_frames is not None:
        n = min(n, options.max_frames)
    return n


def camera_change(source: ClipSource, attrs: dict) -> str:
    """What differs between the camera a complete clip was undistorted with (its `camera`
    attribute) and the one its source gives now for the same frame size, as "key: old -> new"
    items; "" when they agree or the source's camera cannot be read (its clip then fails in
    its turn). Unchanged options and files do not make the same camera: a camera model whose
    convention was corrected (C3VD's stretch matrix, `stretch_order`) reads the same
    calibration file into another camera."""
    size = attrs.get("source_size")
    if not isinstance(size, list) or len(size) != 2:
        return ""
    try:
        options = attrs.get("options") or {}
        region = region_crop(options.get("region"), int(size[1]), int(size[0]), source.path)
        camera = source.camera_for(region.w, region.h)
    except (PrismError, TypeError, ValueError):
        return ""
    stored, now = attrs.get("camera") or {}, camera.to_dict() if camera is not None else {}
    changed = sorted(k for k in set(stored) | set(now) if stored.get(k) != now.get(k))
    return ", ".join(f"{k}: {stored.get(k)!r} -> {now.get(k)!r}" for k in changed)


def check_up_to_date(store: Store, source: ClipSource, options: IngestOptions) -> ClipResult | None:
    """A "skipped" or "stale" result for a complete clip, or None when the clip must be (re)written."""
    try:
        if store.status(source.clip_id) != COMPLETE:
            return None
        attrs = store.clip(source.clip_id).attrs
    except Exception:  # an unreadable group is as good as absent: rewrite it
        return None
    stored = attrs.get("options")
    wanted = options.content()
    if stored != wanted:
        changed = sorted(k for k in set(wanted) | set(stored or {}) if (stored or {}).get(k) != wanted.get(k))
        detail = ", ".join(f"{k}: {(stored or {}).get(k)!r} -> {wanted.get(k)!r}" for k in changed)
        return ClipResult(source.clip_id, "stale", 0, f"ingested with other options ({detail}); "
                                                      "pass --overwrite to re-ingest")
    if attrs.get("ingest_format") != INGEST_FORMAT:
        return ClipResult(source.clip_id, "stale", 0, f"ingested by code of another ingest format "
                                                      f"({attrs.get('ingest_format')!r} -> {INGEST_FORMAT}); "
                                                      "pass --overwrite to re-ingest")
    camera = camera_change(source, attrs)
    if camera:
        return ClipResult(source.clip_id, "stale", 0, f"ingested with another camera ({camera}); "
                                                      "pass --overwrite to re-ingest")
    try:
        files = source.files()
        if attrs.get("source_stat") == stat_signature(files):
            return ClipResult(source.clip_id, "skipped", int(attrs.get("n_frames", 0)), "complete and unchanged")
        if attrs.get("source_hash") == content_hash(files):
            return ClipResult(source.clip_id, "skipped", int(attrs.get("n_frames", 0)),
                              "complete; source files touched but unchanged")
    except PrismError as exc:
        return ClipResult(source.clip_id, "stale", 0, f"complete, but its source cannot be checked: {exc}")
    return ClipResult(source.clip_id, "stale", 0, "the source changed since it was ingested; pass --overwrite "
                                                  "to re-ingest")


# ------------------------------------------------------------------------------ workers
#: A worker's open store, by path: opening one reads its metadata, and a worker takes many clips.
_worker_stores: dict[str, Store] = {}


def _worker_job(store_path: str, source: ClipSource, options: IngestOptions, threads: int,
                overlap: bool) -> ClipResult:
    store = _worker_stores.get(store_path)
    if store is None:
        try:
            store = _worker_stores[store_path] = Store(store_path, "a")
        except PrismError:  # reported as this clip's failure, as ingest_clip would
            store = store_path
    return ingest_clip(store, source, options, threads=threads, overlap=overlap, progress=report_progress)


@contextmanager
def _opencv_threads(n: int):
    """OpenCV's thread count set to `n` for the block, then restored. Ingest runs its stages on
    threads of its own; OpenCV's pool splitting each small remap on top of them only spins
    (measured: ~0.3 ms of CPU a frame in sched_yield, and slower)."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def decoder_threads(workers: int) -> int:
    """Decoder threads per job: FFmpeg's choice for one worker, the cores shared out otherwise."""
    if workers <= 1:
        return 0
    return max(1, (os.cpu_count() or 1) // workers)


def run_ingest(sources: Sequence[ClipSource], store_path: str | Path, options: IngestOptions, *,
               workers: int = 1, shard: tuple[int, int] = (0, 1), overwrite: bool = False,
               threads: int | None = None, overlap: bool = True,
               on_result: Callable[[ClipResult], None] | None = None,
               on_frames: Callable[[int], None] | None = None,
               on_start: Callable[[int, int | None], None] | None = None) -> IngestSummary:
    """Ingest the clips of shard `shard` into the store.

    Args:
        sources: every clip of the dataset (the shard is taken from them, sorted by id).
        store_path: the store (created if needed).
        options: the content options.
        workers: processes; 1 runs in this process.
        shard: (K, N): this job ingests every N-th clip of the sorted list, from the K-th.
        overwrite: rewrite complete clips (changed or not).
        threads: decoder threads per job (None: `decoder_threads(workers)`).
        overlap: overlap each job's stages on threads (see `ingest_clip`); False: a job's stages
            run one after another on its own thread (its decoder still has `threads`).
        on_result: called with each clip's result as it arrives.
        on_frames: called with frame counts as they are stored (progress).
        on_start: called once the clips to ingest are known, with their number and about how
            many frames they will store (`expected_frames`; None when a source cannot say).

    Raises:
        InputError: two sources share a clip id, or workers < 1.
        StoreLockedError: another live run is writing some of the same clips (its lock file named).
        KeyboardInterrupt: passed on after stopping the workers; finished clips stay complete.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError("--workers", f"expected a whole number >= 1, got {workers!r}")
    ids = [s.clip_id for s in sources]
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise InputError("clips", f"several sources have the clip {'id' if len(duplicates) == 1 else 'ids'} {duplicates}")
    chosen = select_shard(list(sources), shard, key=lambda s: s.clip_id)
    store = Store(store_path, "a")
    summary = IngestSummary()

    def record(result: ClipResult) -> None:
        summary.results.append(result)
        if on_result is not None:
            on_result(result)

    todo = []
    for source in chosen:
        verdict = None if overwrite else check_up_to_date(store, source, options)
        if verdict is None:
            todo.append(source)
        else:
            record(verdict)
    threads = decoder_threads(workers) if threads is None else threads
    # Another run writing any of these clips is refused here, before anything is written
    # (`prism.pipeline.store_lock`); runs on other clips (--shard jobs) go on side by side.
    with ingest_lock(store.path, [source.clip_id for source in todo]), deferred_interrupt():
        if on_start is not None:
            counts = [expected_frames(source, options) for source in todo]
            on_start(len(todo), None if None in counts else sum(counts))
        if workers == 1 or len(todo) <= 1:
            with _opencv_threads(1):
                _run_here(todo, store, options, threads, overlap, record, on_frames)
        else:
            _run_pool(todo, str(store.path), options, min(workers, len(todo)), threads, overlap, record, on_frames)
    summary.results.sort(key=lambda r: r.clip_id)
    return summary


def _open_job(store: Store, source: ClipSource, options: IngestOptions, threads: int, overlap: bool) -> _ClipJob:
    return _ClipJob(store, source, options, threads, overlap).open()


def _run_here(todo, store: Store, options, threads, overlap, record, on_frames) -> None:
    """The clips one after another in this process. Overlapped, the next clip is opened (its
    source checked and probed, the decoder warmed up, its group created: tens of ms, most of it
    waiting) while this one streams, and a clip is finished (valid mask, small arrays,
    attributes) while the next one streams, so the cores are not left idle between clips. Every
    clip uses `store`, the run's own (opening a store reads its metadata)."""
    finishing: _StreamedClip | None = None
    opening: Background | None = None  # the next clip's job, opening on a thread
    stop = current_interrupt()
    try:
        for k, source in enumerate(todo):
            stop.check()
            if opening is not None:
                job, opening = opening.result(), None
            else:
                job = _open_job(store, source, options, threads, overlap)
            if overlap and k + 1 < len(todo):
                opening = Background(_open_job, store, todo[k + 1], options, threads, overlap)
            streamed = job.stream(on_frames)
            if finishing is not None:
                record(finishing.finish())
                finishing = None
            if overlap:
                finishing = streamed.finish_in_background()
            else:
                record(streamed.finish())
        if finishing is not None:
            record(finishing.finish())
            finishing = None
    finally:
        if opening is not None:
            # Stopping before the next clip's turn: drop what its opening started.
            try:
                opening.result().abandon()
            except BaseException:  # already stopping; the interruption is what propagates
                log.debug("abandoning the next clip while stopping failed", exc_info=True)
        if finishing is not None:
            # Interrupted (Ctrl-C) while the clip before was being finished: let it complete,
            # so that what was fully decoded is not lost.
            try:
                finishing.finish()
            except BaseException:  # already stopping; the interruption is what propagates
                log.debug("finishing a clip while stopping failed", exc_info=True)


def _run_pool(todo, store_path, options, workers, threads, overlap, record, on_frames) -> None:
    def done(args: tuple, result: ClipResult | None, failure: str | None) -> None:
        # A worker that died (killed, out of memory) took its clip with it: a rerun may finish it.
        record(result if failure is None else ClipResult(args[1].clip_id, "failed", 0, failure, retry=True))

    run_in_pool(_worker_job, [(store_path, s, options, threads, overlap) for s in todo], workers,
                on_done=done, on_progress=on_frames)


def iter_results_table(summary: IngestSummary) -> Iterator[str]:
    """Lines describing the clips that did not simply succeed (for the CLI's summary)."""
    for r in bad_results(summary):
        yield f"  {r.status:7s} {r.clip_id}: {r.message}"


def bad_results(summary: IngestSummary) -> list[ClipResult]:
    """The failed and stale clips of a run, by clip id."""
    return [r for r in summary.results if r.status in ("failed", "stale")]
