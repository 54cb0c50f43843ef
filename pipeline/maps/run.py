"""`prism-data maps`: compute edge and luminance maps once per frame into the store.

Per clip and per map: the array is written beside the frames and becomes visible only when
complete (its status in the clip's `arrays` attribute), so an interrupted run leaves no map that
looks finished; a rerun skips maps already made by the same extractor and weights, and reports
maps made by another one (they need `--overwrite`).
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from prism.core.errors import InputError, PrismError
from prism.pipeline.maps.extractors import (
    Extractor,
    classical_edge_extractor,
    classical_lum_extractor,
    file_sha256,
    parse_spec,
)
from prism.core.interrupt import current as current_interrupt, deferred_interrupt
from prism.pipeline.store import Store
from prism.core.worker_pool import report_progress, run_in_pool

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapsRequest:
    """What to compute: extractor specs as given on the command line (`classical`, `dexined:W`)."""

    edges: str | None = "classical"
    lum: str | None = "classical"
    device: str = "cpu"
    edge_output: str = "mean"
    batch_size: int = 8
    overwrite: bool = False


@dataclass
class ClipMapsResult:
    """One clip's maps: those written, those already there, or why it failed. `retry` is True
    for a failure a rerun may get past (the disk, a worker that died), False for one of the
    clip's input (a damaged chunk), which a rerun repeats."""

    clip_id: str
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    error: str | None = None
    retry: bool = False


def build_extractors(request: MapsRequest) -> list[Extractor]:
    """Instantiate the extractors a request names (learned ones load their weights here)."""
    check_request(request)
    extractors = []
    if request.edges:
        name, weights = parse_spec(request.edges, "--edges")
        if name == "classical":
            extractors.append(classical_edge_extractor())
        else:
            from prism.pipeline.maps.learned import dexined_extractor

            extractors.append(dexined_extractor(weights, request.device, request.edge_output, file_sha256(weights)))
    if request.lum:
        name, weights = parse_spec(request.lum, "--lum")
        if name == "classical":
            extractors.append(classical_lum_extractor())
        else:
            from prism.pipeline.maps.learned import lumnet_extractor

            extractors.append(lumnet_extractor(weights, request.device))
    return extractors


def check_request(request: MapsRequest) -> None:
    """Validate the extractor specs without loading any weights (fail before work starts)."""
    known = {"--edges": ("classical", "dexined"), "--lum": ("classical", "lumnet")}
    for option, spec in (("--edges", request.edges), ("--lum", request.lum)):
        if spec is None:
            continue
        name, weights = parse_spec(spec, option)
        if name not in known[option]:
            expected = " or ".join(f"{k}" if k == "classical" else f"{k}:WEIGHTS" for k in known[option])
            raise InputError(option, f"unknown extractor {name!r}; expected {expected}")
        if name != "classical" and weights is None:
            raise InputError(option, f"{name} needs weights: {option} {name}:PATH (weights load from local files only)")
        if name == "dexined" and weights.is_dir():
            raise InputError(weights, "is a folder; --edges dexined: needs a DexiNed .pth file or a prism checkpoint")
        if name != "classical":
            from prism.pipeline.maps.learned import resolve_device

            resolve_device(request.device)


#: Frames read from the store per call: one shard (the store's default shard length).
READ_BLOCK_FRAMES = 32


def valid_scale(valid: np.ndarray) -> np.ndarray:
    """(H, W) float32: 255 inside the valid mask, 0 outside (see `quantised_maps`)."""
    return np.where(valid > 0, np.float32(255.0), np.float32(0.0))


def quantised_maps(extractor: Extractor, frames: np.ndarray, valid: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """The stored form of `extractor(frames, valid)`: uint8 at 1/255 steps, masked.

    uint8 at 1/255 steps is 4x smaller than float32 and finer than any map is accurate. The rule
    is: clip to [0, 1], zero outside the valid mask, x 255 in float32, round half to even. Here
    the mask and the scale are one product (x * 1 * 255 and x * 255 are the same float32
    product), four passes over the maps instead of six: on a 3 ms classical extractor the
    temporaries were a visible share of the stage's overhead.

    Args:
        frames: (B, H, W, 3) uint8 RGB.
        valid: (H, W) uint8, the clip's valid mask (handed to the extractor).
        scale: `valid_scale(valid)`.

    Returns:
        (B, H, W) uint8.
    """
    maps = np.clip(extractor.fn(frames, valid), 0.0, 1.0, dtype=np.float32)  # a new array: ours to change
    maps *= scale[None]
    return np.rint(maps, out=maps).astype(np.uint8)


def _same_maker(existing: dict, info: dict) -> bool:
    keys = ("extractor", "weights_sha256", "output")
    # Maps stored before their parameters were recorded compare by extractor, weights and output.
    same_parameters = "parameters" not in existing or existing["parameters"] == info.get("parameters")
    return all(existing.get(k) == info.get(k) for k in keys) and same_parameters


class _Inline:
    """An executor that runs each task at once in the calling thread (same interface as the
    single I/O thread, so maps_for_clip has one loop)."""

    def __enter__(self) -> "_Inline":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def submit(self, fn: Callable, *args) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:  # delivered by .result(), as a thread's error would be
            future.set_exception(exc)
        return future


def _maker(info: dict) -> str:
    """The extractor's name, with its weights' hash and output for learned ones."""
    text = repr(info.get("extractor"))
    if info.get("weights_sha256"):
        text += f" (weights sha256 {str(info['weights_sha256'])[:12]}"
        text += f", output {info['output']})" if info.get("output") else ")"
    return text


def maps_for_clip(
    store: Store,
    clip_id: str,
    extractors: Sequence[Extractor],
    batch_size: int,
    overwrite: bool,
    on_frames: Callable[[int], None] | None = None,
) -> ClipMapsResult:
    """Compute every requested map of one clip; returns what was written and skipped."""
    result = ClipMapsResult(clip_id)
    clip = store.clip(clip_id)
    todo = []
    for extractor in extractors:
        existing = clip.attrs.get("arrays", {}).get(extractor.map_name, {})
        if clip.has(extractor.map_name) and existing.get("status") == "complete" and not overwrite:
            if _same_maker(existing, extractor.info):
                result.skipped.append(extractor.map_name)
                continue
            raise PrismError(
                f"{store.path}: clip {clip_id} already has {extractor.map_name!r} made by "
                f"{_maker(existing)}; pass --overwrite to replace it with {_maker(extractor.info)}"
            )
        todo.append(extractor)
    if not todo:
        if on_frames is not None:  # done already: its frames count towards the bar's total
            on_frames(clip.n_frames)
        return result
    height, width = clip.array("rgb").shape[1:3]
    valid = clip.read("valid") if clip.has("valid") else np.ones((height, width), np.uint8)
    scale = valid_scale(valid)
    writers = {e.map_name: store.begin_array(clip_id, e.map_name, (height, width), np.uint8) for e in todo}
    # Frames are read a shard's worth at a time (one store call per block, not per batch). When
    # an extractor runs on a GPU, one I/O thread reads block k+1 and writes the maps of block k
    # while this thread waits for the device; its tasks run in order, so maps are appended in
    # order. On the CPU the same thread only competes with the extractor for the cores and the
    # GIL (measured: 0.3-0.9 ms per frame slower for classical luminance), so I/O runs inline.
    block = batch_size * max(1, -(-READ_BLOCK_FRAMES // batch_size))
    overlap = any(str(e.info.get("device", "cpu")).startswith("cuda") for e in todo)
    executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="prism-maps-io") if overlap else _Inline()
    starts = list(range(0, clip.n_frames, block))

    def read(start: int) -> np.ndarray:
        return clip.read("rgb", slice(start, min(start + block, clip.n_frames)))

    def append(name: str, maps: np.ndarray) -> None:
        for m in maps:
            writers[name].append(m)

    with executor as io:
        previous: list[Future] = []
        next_block = io.submit(read, starts[0]) if starts else None
        stop = current_interrupt()  # in a worker, the parent's Ctrl-C (elsewhere never fires)
        for k in range(len(starts)):
            stop.check()
            frames = next_block.result()
            if k + 1 < len(starts):
                next_block = io.submit(read, starts[k + 1])
            current = []
            for b in range(0, len(frames), batch_size):
                batch = frames[b : b + batch_size]
                for extractor in todo:
                    current.append(io.submit(append, extractor.map_name, quantised_maps(extractor, batch, valid, scale)))
                if on_frames is not None:
                    on_frames(len(batch))
            # At most two blocks of maps wait in memory when writing is the slower side; a failed
            # write surfaces here, one block later, not at the end of the clip.
            for future in previous:
                future.result()
            previous = current
        for future in previous:
            future.result()
    for extractor in todo:
        info = {**extractor.info, "encoding": "uint8, value / 255 in [0, 1]", "masked_by": "valid"}
        store.finish_array(clip_id, extractor.map_name, writers[extractor.map_name], info)
        result.written.append(extractor.map_name)
    return result


def _write_failure(store: Store, exc: OSError) -> str:
    where = f": {exc.filename}" if exc.filename else ""
    return f"{store.path}: cannot write the maps ({exc.strerror or exc}{where})"


#: A worker's store and extractors, built once by `_worker_init` (learned ones load weights).
_worker_state: tuple[Store, list[Extractor], MapsRequest] | None = None


def _worker_init(store_path: str, request: MapsRequest) -> None:
    """Per worker process (`prism.core.worker_pool`): the store opened and the extractors
    built once for all the clips it takes, with one torch thread (the pool limits OpenCV's, and
    torch's only where it is loaded before this)."""
    global _worker_state
    import torch

    torch.set_num_threads(1)
    _worker_state = (Store(store_path, mode="a"), build_extractors(request), request)


def _worker_clip(clip_id: str) -> ClipMapsResult:
    store, extractors, request = _worker_state
    return _clip_maps(store, clip_id, extractors, request, report_progress)


def _clip_maps(store: Store, clip_id: str, extractors: Sequence[Extractor], request: MapsRequest,
               on_frames: Callable[[int], None] | None) -> ClipMapsResult:
    """One clip's maps; a problem of this clip's input or of the disk is its result's error."""
    try:
        return maps_for_clip(store, clip_id, extractors, request.batch_size, request.overwrite, on_frames)
    except PrismError as exc:
        return ClipMapsResult(clip_id, error=str(exc))
    except OSError as exc:  # a full disk, a read-only store: this clip's maps stay invisible
        return ClipMapsResult(clip_id, error=_write_failure(store, exc), retry=True)


def run_maps(
    store_path: Path,
    request: MapsRequest,
    clip_ids: Sequence[str],
    workers: int = 1,
    on_frames: Callable[[int], None] | None = None,
    extractors: Sequence[Extractor] | None = None,
) -> list[ClipMapsResult]:
    """Compute maps for `clip_ids` (complete clips of the store), in `workers` processes.

    One clip's failure is recorded in its result and does not stop the others. `extractors`,
    when given, are the already built ones of `request` (the CLI builds them before its
    progress bar, so a refused weights file is reported before any work starts).
    """
    store = Store(store_path, mode="a")
    if extractors is None:
        extractors = build_extractors(request)  # fail fast on a bad spec or weights file
    if workers <= 1 or len(clip_ids) <= 1:
        return [_clip_maps(store, clip_id, extractors, request, on_frames) for clip_id in clip_ids]
    results: list[ClipMapsResult] = []

    def done(args: tuple, result: ClipMapsResult | None, failure: str | None) -> None:
        results.append(result if failure is None else ClipMapsResult(args[0], error=failure, retry=True))

    # One job per clip (not a fixed share of the clips per worker): progress arrives frame by
    # frame, and a worker that drew short clips takes more.
    with deferred_interrupt():
        run_in_pool(_worker_clip, [(clip_id,) for clip_id in clip_ids], min(workers, len(clip_ids)),
                    on_done=done, on_progress=on_frames, initializer=_worker_init,
                    initargs=(str(store_path), request))
    return sorted(results, key=lambda r: r.clip_id)
