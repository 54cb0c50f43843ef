"""Writers that put synthetic clips on disk in each real dataset's own layout.

One module per layout (`hyperkvasir`, `c3vd`, `segcol`, `endomapper`), each with a `SPEC`
(defaults and fixed facts), `camera(size)`, `plan(...)` (names and render requests of the
clips), `targets(planned)` (the paths it will create) and `write(...)`. `write_dataset` checks the options, plans the clips and streams
them, one frame at a time, from a frame source (the renderer unless a test passes another)
into the layout. Nothing but the layout's own files is written: to know the truth behind a
written clip, plan it again with `plan_clips` and render its request with `render_clip`
(or one frame of it with `render_clip_frame`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import shutil
import tempfile
from pathlib import Path
from types import ModuleType

from tqdm import tqdm

from prism.datasets.synthetic.writers import c3vd, endomapper, hyperkvasir, segcol
from prism.datasets.synthetic.writers.common import (
    ClipRequest,
    RENDERERS,
    FrameSource,
    LayoutSpec,
    Progress,
    WriteSummary,
    WrittenClip,
    check_counts,
    check_renderer,
    check_size,
    check_speed,
    check_whole,
    clip_seed,
    prepare_out,
    render_clip,
    render_clip_frame,
)
from prism.datasets.synthetic.writers.pooled import PooledRenderer
from prism.core.errors import InputError, PrismError

logger = logging.getLogger(__name__)

_MODULES: dict[str, ModuleType] = {m.SPEC.name: m for m in (hyperkvasir, c3vd, segcol, endomapper)}

#: Layout names, in the order the command line lists them.
LAYOUTS: tuple[str, ...] = tuple(_MODULES)


def layout_spec(layout: str) -> LayoutSpec:
    """The defaults and fixed facts of a layout; InputError naming the choices if it is unknown."""
    return _module(layout).SPEC


def _module(layout: str) -> ModuleType:
    try:
        return _MODULES[layout]
    except (KeyError, TypeError):
        raise InputError("layout", f"unknown layout {layout!r}; expected one of {', '.join(LAYOUTS)}") from None


def parse_size(text: str) -> tuple[int, int]:
    """'WxH' (e.g. '320x256') -> (320, 256); InputError naming --size otherwise."""
    parts = str(text).lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise InputError("--size", f"expected WIDTHxHEIGHT in pixels, e.g. 320x256; got {text!r}")
    return int(parts[0]), int(parts[1])


def plan_clips(layout: str, clips: int, frames: int | None = None, size: tuple[int, int] | None = None,
               speed: float | None = None, seed: int = 0, renderer: str = RENDERERS[0]) -> list:
    """The clips `write_dataset` writes for these options, each with its `request` to render.

    None for frames, size or speed means the layout's default (see `layout_spec`); for C3VD,
    frames=None gives each sequence its real length (`c3vd.frames_of`). `renderer`: one of
    RENDERERS (ClipRequest.renderer).
    """
    module = _module(layout)
    spec = module.SPEC
    if frames is None and not getattr(module, "FRAMES_PER_SEQUENCE", False):
        frames = spec.default_frames
    check_counts(clips, spec.default_frames if frames is None else frames, seed)
    size = check_size(spec.default_size if size is None else size, even=spec.video)
    speed = check_speed(spec.default_speed if speed is None else speed)
    planned = module.plan(int(clips), None if frames is None else int(frames), size, speed, int(seed))
    if check_renderer(renderer) == ClipRequest.renderer:
        return planned
    return [dataclasses.replace(c, request=dataclasses.replace(c.request, renderer=renderer)) for c in planned]


def write_dataset(layout: str, out: str | os.PathLike, clips: int, frames: int | None = None,
                  size: tuple[int, int] | None = None, speed: float | None = None, seed: int = 0,
                  progress: Progress | bool | None = None, *, source: FrameSource | None = None,
                  workers: int = 1, renderer: str = RENDERERS[0]) -> WriteSummary:
    """Render `clips` synthetic clips and write them under `out` in `layout`'s on-disk layout.

    Args:
        layout: one of LAYOUTS.
        out: output folder (created if needed; nothing in it is overwritten: a clip or file
            that already exists is an InputError, raised before anything is written). The
            dataset is written into a hidden folder inside `out` and moved into place when
            complete: a run stopped early (Ctrl-C, an error) leaves `out` as it was, so the same
            command can simply be run again.
        clips: number of clips (>= 1).
        frames: frames per clip (>= 1); None = the layout's default (C3VD: each sequence's real length).
        size: (width, height) of the written frames, pixels; None = the layout's default.
        speed: mean camera speed, mm per frame; None = the layout's default.
        seed: the same seed (and options) gives the same files, byte for byte.
        progress: called with 1 after every written frame (e.g. a tqdm bar's `update`); True
            shows a tqdm bar on stderr for callers without one of their own.
        source: where frames come from (default: the synthetic renderer, `render_clip`).
        workers: processes rendering the frames of the default source (>= 1; 2 or more render
            in a pool, `PooledRenderer`, and write the same files).
        renderer: which renderer the default source uses, one of RENDERERS ("fast", the
            default, or "reference"; ClipRequest.renderer).

    Returns:
        What was written where. Raises InputError for bad options or an unwritable `out`.
    """
    module = _module(layout)
    check_whole("--workers", workers, 1)
    planned = plan_clips(layout, clips, frames, size, speed, seed, renderer)
    root = prepare_output(layout, out, planned)
    first = planned[0].request
    logger.info("writing %d %s clips of %d frames at %dx%d to %s", len(planned), layout, first.n_frames,
                *first.size, root)
    bar = None
    if progress is True:
        bar = tqdm(total=sum(c.request.n_frames for c in planned), desc=f"synth {layout}", unit="frame",
                   leave=False)
        progress = bar.update
    elif progress is False:
        progress = None
    try:
        with contextlib.ExitStack() as stack:
            if source is None:
                source = stack.enter_context(PooledRenderer(workers)) if workers > 1 else render_clip
            staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=root))
            stack.callback(shutil.rmtree, staging, ignore_errors=True)
            written, files = module.write(staging, planned, source, progress, int(seed))
            _move_into_place(staging, root, module.targets(planned))
    finally:
        if bar is not None:
            bar.close()
    return WriteSummary(layout=layout, root=Path(root), size=first.size, speed_mm_per_frame=first.speed_mm_per_frame,
                        seed=int(seed), clips=tuple(written), files=tuple(files))


#: Name prefix of the hidden folder a dataset is written in before it is moved into `out`.
STAGING_PREFIX = ".prism-synth-partial-"


def _move_into_place(staging: Path, root: Path, targets: list[str]) -> None:
    """Move each written target from `staging` to the same path under `root` (a rename on one
    file system); every file written must belong to a target."""
    for target in targets:
        dest = root / target
        if dest.exists():  # created by someone else since prepare_output looked
            raise InputError(dest, "appeared while synth was writing; nothing was moved into place")
    for target in targets:
        dest = root / target
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / target, dest)
    stray = sorted(p.relative_to(staging).as_posix() for p in staging.rglob("*") if p.is_file())
    if stray:  # a writer wrote outside its `targets`: a bug, not bad input
        raise PrismError(f"synth wrote files its layout does not list: {stray}")


def prepare_output(layout: str, out: str | os.PathLike, planned: list) -> Path:
    """Create `out` and check that it is writable and holds none of the planned clips' paths.

    A synthetic clip named like a real one (cecum_t1_a, Seq_001) must never replace real
    data, and a clip folder left by an earlier, longer run would mix old frames with new.
    """
    root = prepare_out(out)
    for target in _module(layout).targets(planned):
        if (root / target).exists():
            raise InputError(root / target, "already exists; synth writes only into new paths "
                                            "(choose an empty OUT folder or delete the old files)")
    return root


__all__ = [
    "LAYOUTS",
    "RENDERERS",
    "ClipRequest",
    "FrameSource",
    "LayoutSpec",
    "WriteSummary",
    "WrittenClip",
    "clip_seed",
    "layout_spec",
    "parse_size",
    "plan_clips",
    "prepare_output",
    "render_clip",
    "render_clip_frame",
    "write_dataset",
]
