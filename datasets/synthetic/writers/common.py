"""What every layout writer shares: clip requests, the default frame source, checks and results.

A writer never decides what a frame looks like: it asks a *frame source* for the frames of
each clip (by default the synthetic renderer, `render_clip`) and only puts them on disk in its
dataset's layout. Tests pass their own source, and re-create the truth of any written clip by
calling `render_clip` (or `render_clip_frame` for one frame) on the same `ClipRequest`: the
layout holds no ground-truth sidecars.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping

import numpy as np

from prism.core.errors import InputError, PrismError, ShapeError
from prism.core.image_io import rgb_to_bgr, write_image  # noqa: F401  (re-exported for the writers)

logger = logging.getLogger(__name__)

#: Centreline length of the rendered colon unless a clip's path needs more, mm.
DEFAULT_COLON_MM = 1500.0

#: The renderers a clip can be made with (`ClipRequest.renderer`); the first is the default.
RENDERERS = ("fast", "reference")

#: Called once per written frame with the number of frames just written (tqdm's `update` fits).
Progress = Callable[[int], Any]


@dataclass(frozen=True)
class LayoutSpec:
    """The fixed facts and the defaults of one layout.

    Args:
        name: the layout's name on the command line.
        default_size: (width, height) written when no size is asked for, pixels.
        default_speed: mean camera speed when none is asked for, mm per frame.
        default_frames: frames per clip when none is asked for.
        fps: the frame rate of the real dataset (written into the containers of video layouts).
        field: the scope's field of view the renderer draws ("circle" | "octagon").
        video: True when clips are video files (sizes must then be even).
        summary: one line saying what the layout is.
    """

    name: str
    default_size: tuple[int, int]
    default_speed: float
    default_frames: int
    fps: float
    field: str
    video: bool
    summary: str


@dataclass(frozen=True)
class ClipRequest:
    """Everything needed to render one clip, so the same frames can be rendered again.

    Args:
        layout: the dataset layout the clip is written in.
        index: position of the clip among the clips written (0-based).
        name: the clip's name in the layout (uuid, sequence folder, ...).
        seed: the clip's own seed (scene, path and sensor noise), from `clip_seed`.
        n_frames: number of frames.
        speed_mm_per_frame: mean forward speed of the camera, mm per frame.
        camera: the camera model the clip is rendered through (pixels of the written frame).
        field: the scope's field of view, "circle" | "octagon" | "none".
        path_style: how the camera moves (`path_style.PathStyle`; None: at one constant speed).
        renderer: which renderer makes the frames, one of RENDERERS: "fast" (fast.py, the
            default: ~10x fewer CPU-seconds a frame) or "reference" (render.py). The two agree
            to the tests' tolerances (tests/datasets/test_synthetic_fast.py), not bit for bit.
    """

    layout: str
    index: int
    name: str
    seed: int
    n_frames: int
    speed_mm_per_frame: float
    camera: Any
    field: str
    path_style: Any = None
    renderer: str = RENDERERS[0]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the written frames, pixels."""
        return int(self.camera.width), int(self.camera.height)


#: Given a request, yields its RenderedFrame-like objects one at a time (rgb, depth, pose, ...).
FrameSource = Callable[[ClipRequest], Iterable[Any]]


@dataclass(frozen=True)
class WrittenClip:
    """One clip as written: its name, its main path relative to the output root, and a note."""

    name: str
    path: str
    frames: int
    note: str = ""


@dataclass(frozen=True)
class WriteSummary:
    """What `write_dataset` wrote: the layout, the output root, the clips and the other files.

    `files` lists paths (relative to `root`) that are not per-clip (label CSV, calibrations).
    """

    layout: str
    root: Path
    size: tuple[int, int]
    speed_mm_per_frame: float
    seed: int
    clips: tuple[WrittenClip, ...]
    files: tuple[str, ...] = field(default=())

    @property
    def frames(self) -> int:
        """Total number of frames written."""
        return sum(c.frames for c in self.clips)


# Keys the clip seeds apart from the renderer's own per-frame seeds (also drawn from `seed`).
_CLIP_SEED_TAG = 0xC11B


def clip_seed(seed: int, index: int) -> int:
    """The seed of clip `index` of a dataset written with `seed` (independent of the clip count)."""
    state = np.random.SeedSequence([int(seed), _CLIP_SEED_TAG, int(index)]).generate_state(1, dtype=np.uint32)
    return int(state[0])


def naming_rng(seed: int, layout: str, index: int) -> np.random.Generator:
    """A generator for the names and per-clip details (uuid, overlays, split) of one clip.

    Separate from the rendering seed, and keyed by the clip index, so that asking for more
    clips or more frames never renames the clips already there.
    """
    tag = int.from_bytes(layout.encode("ascii")[:8].ljust(8, b"\0"), "little")
    return np.random.default_rng([int(seed), tag, int(index)])


def scene_and_path(request: ClipRequest):
    """The scene and camera path a request's frames are rendered from."""
    # Imported here so that the writers import (and can be tested) without the renderer.
    from prism.datasets.synthetic import make_path, make_scene, required_length_mm

    # The default colon is long enough for most clips; longer paths get a longer colon.
    length = max(DEFAULT_COLON_MM, required_length_mm(request.n_frames, request.speed_mm_per_frame))
    style = request.path_style
    scene = make_scene(request.seed, length_mm=length, bend_deg=style.bend_deg if style is not None else 0.0)
    return scene, make_path(scene, request.n_frames, request.speed_mm_per_frame, request.seed, style=style)


def check_renderer(renderer: str) -> str:
    """Raise InputError naming --renderer unless `renderer` is one of RENDERERS."""
    if renderer not in RENDERERS:
        raise InputError("--renderer", f"expected one of {', '.join(RENDERERS)}, got {renderer!r}")
    return renderer


def _renderer(request: ClipRequest):
    """(render_frame, render_sequence) of the request's renderer."""
    if check_renderer(request.renderer) == "fast":
        from prism.datasets.synthetic.fast import render_frame_fast, render_sequence_fast

        return render_frame_fast, render_sequence_fast
    from prism.datasets.synthetic import render_frame, render_sequence

    return render_frame, render_sequence


def prepare_renderer(request: ClipRequest) -> None:
    """Compile, or load from numba's cache, the fast renderer's kernels in this process when the
    request uses it (once per process): called before worker processes start, so that on a
    machine where they were never compiled the workers find them in the cache instead of each
    compiling them (34 CPU-seconds each on a 2-core Zen 5 VM; loading them takes ~0.3 s), and
    before the first clip rendered in this process, so that a first compile uses two cores
    (fast.warm_up)."""
    global _PREPARED
    if request.renderer == "fast" and not _PREPARED:
        from prism.datasets.synthetic.fast import warm_up

        warm_up()
        _PREPARED = True


_PREPARED = False


def render_clip(request: ClipRequest) -> Iterator[Any]:
    """The frames of a clip from the synthetic renderer, one at a time (the default source)."""
    prepare_renderer(request)
    _, render_sequence = _renderer(request)
    scene, path = scene_and_path(request)
    return iter(render_sequence(scene, request.camera, path, seed=request.seed, field=request.field))


def render_clip_frame(request: ClipRequest, index: int, known: tuple | None = None) -> Any:
    """Frame `index` of `render_clip(request)`, rendered alone (to check one written frame, or
    to render a clip's frames in several processes). `known`: the request's `scene_and_path`
    when the caller keeps it (it is built from the request otherwise, ~60 ms)."""
    from prism.datasets.synthetic import frame_seed

    render_frame, _ = _renderer(request)
    if not 0 <= index < request.n_frames:
        raise InputError("index", f"expected a frame index in [0, {request.n_frames}), got {index}")
    scene, path = known or scene_and_path(request)
    # The same call render_sequence makes for frame `index` (its documented contract).
    next_pose = path.poses[index + 1] if index + 1 < request.n_frames else None
    return render_frame(scene, request.camera, path.poses[index], seed=frame_seed(request.seed, index),
                        field=request.field, next_pose=next_pose)


def check_counts(clips: int, frames: int, seed: int) -> None:
    """Raise InputError unless clips and frames are positive integers and seed is >= 0."""
    for option, value, least in (("--clips", clips, 1), ("--frames", frames, 1), ("--seed", seed, 0)):
        check_whole(option, value, least)


def check_whole(option: str, value: Any, least: int) -> None:
    """Raise InputError naming `option` unless `value` is a whole number (not a bool) >= `least`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise InputError(option, f"must be a whole number of at least {least}, got {value!r}")


def check_size(size: tuple[int, int], *, even: bool) -> tuple[int, int]:
    """Check a (width, height) frame size; video layouts need even sides (4:2:0 chroma)."""
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise InputError("--size", f"expected (width, height), got {size!r}") from None
    if w < 16 or h < 16:
        raise InputError("--size", f"expected at least 16x16 pixels, got {w}x{h}")
    if even and (w % 2 or h % 2):
        raise InputError("--size", f"this layout writes 4:2:0 video, which needs an even width and height; got {w}x{h}")
    return w, h


def check_speed(speed: float) -> float:
    """Raise InputError unless the speed is a finite number > 0 (mm per frame)."""
    try:
        value = float(speed)
    except (TypeError, ValueError):
        raise InputError("--speed", f"expected mm per frame, got {speed!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise InputError("--speed", f"expected mm per frame > 0, got {speed!r}")
    return value


def prepare_out(out: str | os.PathLike) -> Path:
    """Create the output folder if needed and make sure files can be written in it."""
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise InputError(root, "exists and is not a folder; expected a folder to write the dataset in")
    try:
        root.mkdir(parents=True, exist_ok=True)
        # mkdir succeeds on an existing read-only folder: only writing a file proves we can.
        with tempfile.NamedTemporaryFile(dir=root, prefix=".prism-write-test-"):
            pass
    except OSError as exc:
        raise InputError(root, f"cannot write here ({exc.strerror or exc})") from None
    return root


def check_frame(request: ClipRequest, i: int, frame: Any, fields: Iterable[str]) -> None:
    """Raise ShapeError when a source's frame does not have the request's size."""
    w, h = request.size
    expected = {"rgb": (h, w, 3), "depth": (h, w), "valid": (h, w), "occlusion": (h, w),
                "fold_edges": (h, w), "pose": (4, 4)}
    for name in fields:
        shape = tuple(np.shape(getattr(frame, name)))
        if shape != expected[name]:
            raise ShapeError(f"{request.name} frame {i} {name}", str(expected[name]), shape)


def frames_of(request: ClipRequest, source: FrameSource, fields: Iterable[str]) -> Iterator[tuple[int, Any]]:
    """(index, frame) of a request's frames, checked; raises if the source gives too few or too many."""
    fields = tuple(fields)
    n = 0
    for frame in source(request):
        if n >= request.n_frames:
            raise PrismError(f"{request.name}: the frame source gave more than the {request.n_frames} frames asked for")
        check_frame(request, n, frame, fields)
        yield n, frame
        n += 1
    if n != request.n_frames:
        raise PrismError(f"{request.name}: the frame source gave {n} frames, {request.n_frames} were asked for")


#: Writes the files of one checked frame: called with (frame index, frame) by `write_frames`.
FrameWriter = Callable[[int, Any], None]


def write_frames(request: ClipRequest, source: FrameSource, fields: Iterable[str], write_frame: FrameWriter,
                 progress: Progress | None) -> None:
    """The per-clip loop of every layout: stream the clip's frames into `write_frame`, one at a time.

    Each frame is checked (`frames_of`: the sizes of `fields`, and the frame count) before
    `write_frame(index, frame)` puts it on disk in the layout's own files; `progress(1)` is
    called after each. Only one frame is held at a time, so memory is flat in the clip length.
    """
    for i, frame in frames_of(request, source, fields):
        write_frame(i, frame)
        if progress is not None:
            progress(1)


def relative(path: Path, root: Path) -> str:
    """`path` relative to `root`, with forward slashes (for summaries)."""
    return path.relative_to(root).as_posix()


def note(mapping: Mapping[str, Any]) -> str:
    """A short `key=value, ...` note for the summary."""
    return ", ".join(f"{k}={v}" for k, v in mapping.items() if v not in (None, ""))
