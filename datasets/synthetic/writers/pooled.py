"""A frame source that renders each clip's frames in worker processes, handed out in order.

The frames of a clip are independent (each has its own pose and noise seed,
`render_clip_frame`), so N processes render up to N times as fast; but each spawned worker
first imports the package and loads the compiled kernels (~1.5 s wall), which a small job
never wins back: `auto_workers` picks one process for those. The files written are the same, byte for byte: every frame is the same
call `render_clip` makes, and the writer still receives them one at a time, in order.

Workers are spawned (the parent may hold OpenCV and PyAV state that does not survive a fork),
ignore Ctrl-C and die with the parent (`prism.core.worker_pool.prepare_worker`). At most
`2 x workers` frames are rendered ahead of the writer, so memory stays flat in the clip length.
When the writer stops early (an error, Ctrl-C), the frames not started are dropped and the
workers are killed: a frame half rendered is worth nothing.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
from collections import deque
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Iterator

from prism.datasets.synthetic.writers.common import ClipRequest, prepare_renderer, render_clip_frame, scene_and_path
from prism.core.errors import PrismError
from prism.core.worker_pool import pool_processes, prepare_worker

#: Frames rendered ahead of the writer, per worker: enough to keep every worker busy while the
#: writer encodes one.
AHEAD_PER_WORKER = 2

#: Frame pixels (frames x width x height, all clips) from which `--workers 0` starts a pool, per
#: renderer. Measured with `prism-data synth c3vd --clips 1 --size 360x288` on the 2-core VM
#: (loaded, load average ~4), wall seconds with 1 process / 2 workers: 24 frames 6.4 / 15.6,
#: 96 frames 13.5 / 16.4, 240 frames 27.6 / 28.6, 480 frames 60.0 / 54.7: the pool breaks even near
#: 240 frames at 360x288 (25 million pixels). The reference renderer spends ~10x more CPU a
#: pixel (bench/RESULTS.md "synth renderers"), so it breaks even on a tenth of the pixels.
POOL_MIN_PIXELS = {"fast": 25_000_000, "reference": 2_500_000}


def auto_workers(pixels: int, renderer: str, cores: int) -> int:
    """Processes for `--workers 0`: 1 when the job renders fewer than POOL_MIN_PIXELS[renderer]
    frame pixels (frames x width x height over all clips) or there is one core; else `cores`."""
    if cores < 2 or pixels < POOL_MIN_PIXELS[renderer]:
        return 1
    return int(cores)


# In a worker: the last clip's request and its scene and path (clips arrive one after another).
_known: tuple[ClipRequest, tuple] | None = None


def _render(request: ClipRequest, index: int) -> Any:
    global _known
    if _known is None or _known[0] != request:
        _known = (request, scene_and_path(request))
    return render_clip_frame(request, index, _known[1])


def _result(future: cf.Future, request: ClipRequest) -> Any:
    """A frame, or what its worker raised (the renderer's own errors, as they are); a worker
    that died (killed, out of memory) is one PrismError naming the clip."""
    try:
        return future.result()
    except BrokenProcessPool as exc:
        raise PrismError(f"{request.name}: a rendering worker died ({exc}); "
                         "rerun with fewer --workers, or --workers 1") from None


class PooledRenderer:
    """`FrameSource` rendering in `workers` processes; use as a context manager (the pool is
    started at the first clip and shut down on exit).

    Args:
        workers: number of processes (>= 2; one process is `render_clip` itself).
    """

    def __init__(self, workers: int) -> None:
        if workers < 2:
            raise ValueError(f"a pooled renderer needs at least 2 workers, got {workers}")
        self.workers = int(workers)
        self._pool: cf.ProcessPoolExecutor | None = None

    def __enter__(self) -> "PooledRenderer":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(kill=exc_type is not None)

    def __call__(self, request: ClipRequest) -> Iterator[Any]:
        if self._pool is None:
            prepare_renderer(request)  # compiled kernels in the cache before the workers start
            self._pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                                initializer=prepare_worker)
        return self._frames(self._pool, request)

    def _frames(self, pool: cf.ProcessPoolExecutor, request: ClipRequest) -> Iterator[Any]:
        ahead: deque[cf.Future] = deque()
        submitted = 0
        try:
            while submitted < request.n_frames or ahead:
                while submitted < request.n_frames and len(ahead) < AHEAD_PER_WORKER * self.workers:
                    ahead.append(pool.submit(_render, request, submitted))
                    submitted += 1
                yield _result(ahead.popleft(), request)
        finally:
            for future in ahead:
                future.cancel()

    def close(self, kill: bool = False) -> None:
        """Shut the pool down: waiting for its workers, or killing them at once (`kill`)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if not kill:
            pool.shutdown(wait=True)
            return
        processes = pool_processes(pool)
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            if process.is_alive():
                process.kill()
