"""Per-clip jobs in worker processes: spawned, tied to the parent's life, stopped by the parent.

Ingest and maps run one job per clip in a pool of processes, each writing only its own clip's
arrays. What such a pool must guarantee, and how:

- spawn, not fork (the parent has touched the store, OpenCV, PyAV and torch, none fork-safe),
  and not forkserver: its server keeps orphaned workers alive after the parent is killed;
- a worker dies with its parent (Linux: PR_SET_PDEATHSIG), so `kill -9` of the main process
  never leaves orphans writing clip groups that a rerun is rewriting;
- Ctrl-C is the parent's alone. A terminal sends SIGINT to every process of the group; a worker
  acting on it by itself drops its clip only to take the next one queued for it (the parent
  then waits for those), or, caught between jobs, dies with a traceback. Workers ignore SIGINT;
  the parent, on Ctrl-C, sets a shared event that each job checks where it can stop cleanly
  (`prism.core.interrupt.current().check()`, between frames), cancels the jobs not
  started, waits up to STOP_GRACE_SECONDS and kills the workers still running;
- one thread each for OpenCV and torch in a worker (the cores are the workers');
- progress (frame counts) comes back on a queue, as the jobs run, for the parent's bar; all of
  a job's counts have arrived when its result has.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
import signal
import sys
from typing import Any, Callable, Sequence

from prism.core.interrupt import current as current_interrupt, deferred_interrupt

log = logging.getLogger(__name__)

#: After Ctrl-C, how long the parent waits for its workers to drop their clips before it kills
#: them (they stop at their next check; a kill leaves an unfinished clip, replaced on rerun).
STOP_GRACE_SECONDS = 10.0
#: How often the parent looks at finished jobs, progress and Ctrl-C while the pool runs.
POLL_SECONDS = 0.2

_progress_queue = None
_stop_event = None


def die_with_parent() -> None:
    """Linux: this process gets SIGKILL when its parent dies (elsewhere: nothing)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)
    except (OSError, AttributeError):
        log.debug("could not tie the worker's life to its parent", exc_info=True)


def report_progress(n: int) -> None:
    """In a worker: tell the parent that `n` more frames are done (nothing outside a pool)."""
    if _progress_queue is not None:
        _progress_queue.put(n)


def prepare_worker() -> None:
    """In a freshly spawned worker: ignore SIGINT (Ctrl-C is the parent's), die with the
    parent, and use one thread for OpenCV (and torch, if loaded already): N workers each
    running a pool of a thread per core would multiply the threads by N."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    import cv2

    cv2.setNumThreads(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _init(progress_queue, stop_event, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    global _progress_queue, _stop_event
    _progress_queue, _stop_event = progress_queue, stop_event
    prepare_worker()
    if initializer is not None:
        initializer(*initargs)


#: What a job queued before the run was stopped returns instead of running.
NOT_STARTED = None


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    if _stop_event is not None and _stop_event.is_set():
        return NOT_STARTED
    with deferred_interrupt(_stop_event.is_set if _stop_event is not None else None):
        return fn(*args)


def run_in_pool(fn: Callable[..., Any], jobs: Sequence[tuple], workers: int, *,
                on_done: Callable[[tuple, Any, str | None], None],
                on_progress: Callable[[int], None] | None = None,
                initializer: Callable[..., None] | None = None, initargs: tuple = ()) -> None:
    """Run `fn(*args)` for each `args` of `jobs` in `workers` spawned processes.

    Args:
        fn, initializer: module-level functions (they are pickled by name); `initializer(*initargs)`
            runs once in each worker, after it is tied to this process, ignores SIGINT and
            has one thread for OpenCV (and torch, if imported by then).
        on_done: called in this process, in completion order, with a job's args, its result
            and None, or None and the reason it has none ("worker died (BrokenProcessPool:
            ...)": the worker was killed or ran out of memory; or what the job raised, or why
            it could not be sent, named the same way: the stages' jobs do not raise).
        on_progress: called with the frame counts workers send with `report_progress`.

    Raises:
        KeyboardInterrupt: Ctrl-C (taken at the next poll inside a `deferred_interrupt` block);
            the workers have stopped, or been killed, by then.
    """
    ctx = multiprocessing.get_context("spawn")
    stop = current_interrupt()
    # A SimpleQueue writes each count to the pipe before `put` returns (a Queue hands it to a
    # feeder thread), so a job's counts are all readable once its result is: the last ones of
    # a run are not lost to the final drain.
    progress_queue, stop_event = ctx.SimpleQueue(), ctx.Event()
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init,
                                  initargs=(progress_queue, stop_event, initializer, initargs))

    def drain() -> None:
        while not progress_queue.empty():
            n = progress_queue.get()
            if on_progress is not None:
                on_progress(n)

    pending: dict[cf.Future, tuple] = {}
    try:
        pending = {pool.submit(_call, fn, args): args for args in jobs}
        while pending:
            done, _ = cf.wait(pending, timeout=POLL_SECONDS, return_when=cf.FIRST_COMPLETED)
            drain()
            stop.check()
            for future in done:
                on_done(pending.pop(future), *_outcome(future))
        drain()
    except BaseException:
        _stop(pool, pending, stop_event)
        raise
    pool.shutdown(wait=True)


def _outcome(future: cf.Future) -> tuple[Any, str | None]:
    """(result, None), or (None, why there is none) when the job did not return."""
    try:
        return future.result(), None
    except Exception as exc:
        return None, f"worker died ({type(exc).__name__}: {exc})"


def pool_processes(pool: cf.ProcessPoolExecutor) -> list:
    """The worker processes of a pool, to kill them. Private to concurrent.futures, but the
    pool offers no other way to reach them (and forgets them on shutdown)."""
    return list((getattr(pool, "_processes", None) or {}).values())


def _stop(pool: cf.ProcessPoolExecutor, pending: dict, stop_event) -> None:
    """Stop a pool at once: jobs not started are cancelled, running ones stop at their next
    check. Waits for that up to STOP_GRACE_SECONDS, or until a second Ctrl-C, then kills the
    workers still running."""
    stop_event.set()
    # Taken now: the pool forgets its processes on shutdown. A kill leaves the clip unfinished,
    # which the next run replaces.
    processes = pool_processes(pool)
    # Cancelled here rather than by shutdown(cancel_futures=True), which leaves it to the pool's
    # thread, later: a future it cancels after `running` is taken would never count as done
    # for cf.wait (nothing notifies a cancelled future the pool drops).
    running = [future for future in pending if not future.cancel()]
    pool.shutdown(wait=False)
    done = False
    try:
        done = not cf.wait(running, timeout=STOP_GRACE_SECONDS).not_done
    except KeyboardInterrupt:  # the second Ctrl-C: the user will not wait
        pass
    if not done:
        for process in processes:
            if process.is_alive():
                process.kill()
