"""Ctrl-C taken at a safe point of a long job, not wherever the main thread happens to be.

Python raises KeyboardInterrupt in the main thread between any two bytecodes and inside any
interruptible lock acquire. Raised inside `threading.Condition.wait` (a `queue.Queue` put or
get, a `Thread.join`), it can leave the queue's lock held for good or lose a wake-up: a job
whose stages hand frames to each other through queues then hangs on Ctrl-C (seen with ingest:
2-4 runs in 40). `deferred_interrupt()` turns the first Ctrl-C into a request that the
job acts on where it checks (`check()`: between frames, between clips); a second Ctrl-C
interrupts at once, as usual. A block can also be told to stop by something else than SIGINT
(`stop_when`): the worker processes of `prism.core.worker_pool`, which leave Ctrl-C to
their parent, stop when it sets a shared event.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator


class DeferredInterrupt:
    """The state of one `deferred_interrupt()` block."""

    def __init__(self, stop_when: Callable[[], bool] | None = None) -> None:
        self.requested = False
        self._stop_when = stop_when

    def check(self) -> None:
        """Raise KeyboardInterrupt if Ctrl-C was pressed since the block began, or the block's
        `stop_when` says so."""
        if self.requested or (self._stop_when is not None and self._stop_when()):
            raise KeyboardInterrupt

    def _handle(self, signum, frame) -> None:
        if self.requested:  # the second Ctrl-C: the user insists
            raise KeyboardInterrupt
        self.requested = True


#: What `check()` sees outside any block (or where the block could not take SIGINT).
_NEVER = DeferredInterrupt()
_current = _NEVER


def current() -> DeferredInterrupt:
    """The innermost active block's state (one that never fires outside a block)."""
    return _current


@contextmanager
def deferred_interrupt(stop_when: Callable[[], bool] | None = None) -> Iterator[DeferredInterrupt]:
    """Defer Ctrl-C to the job's `check()` calls for the duration of the block.

    Takes over SIGINT only where Python's default handler is installed and this is the main
    thread (signal handlers can be set only there). `stop_when` (cheap: it is asked at every
    check) makes `check()` fire too; in the main thread it does so even where SIGINT is not
    taken over (a worker process that ignores it). Elsewhere the block changes nothing and
    `check()` never fires. The previous handler is restored on leaving.
    """
    global _current
    state = DeferredInterrupt(stop_when)
    main = threading.current_thread() is threading.main_thread()
    takes_sigint = main and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if not takes_sigint and not (main and stop_when is not None):
        yield state
        return
    previous = signal.signal(signal.SIGINT, state._handle) if takes_sigint else None
    outer, _current = _current, state
    try:
        yield state
    finally:
        _current = outer
        if takes_sigint:
            signal.signal(signal.SIGINT, previous)
