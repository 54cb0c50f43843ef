"""The stage threads of ingest. Decode-ahead: the caller sees what direct iteration shows (items
in order, then the source's error at its place), and stopping early closes the source on its
own thread without waiting on a full queue. The background writer: frames are appended in
order, its error reaches the caller, and cancelling drops what is queued."""

from __future__ import annotations

import threading
import time

import pytest

from prism.core.errors import InputError
from prism.pipeline.overlap import Background, BackgroundWriter, Prefetch


def test_items_arrive_in_order_and_the_sources_error_after_them():
    def source():
        yield from range(10)
        raise InputError("clip.avi", "truncated")

    seen = []
    with pytest.raises(InputError, match="truncated"):
        for item in Prefetch(source(), depth=3):
            seen.append(item)
    assert seen == list(range(10))


def test_stopping_early_closes_the_source_on_its_thread():
    closed_on = []

    def source():
        try:
            for i in range(1000):
                yield i
        finally:
            closed_on.append(threading.current_thread().name)

    prefetch = Prefetch(source(), depth=2)
    first = [item for item, _ in zip(prefetch, range(3))]
    time.sleep(0.05)  # the thread is now blocked on the full queue
    start = time.perf_counter()
    prefetch.close()
    assert time.perf_counter() - start < 2.0
    assert first == [0, 1, 2] and closed_on == ["prism-ingest-decode"]
    assert not prefetch._thread.is_alive()


def test_an_empty_source_ends_at_once():
    assert list(Prefetch(iter(()))) == []


class _SlowList:
    """A frame array stand-in that records what it was given (the writer's only contract)."""

    def __init__(self, delay: float = 0.0, fail_at: int | None = None):
        self.frames, self._delay, self._fail_at = [], delay, fail_at

    def append(self, frame) -> None:
        time.sleep(self._delay)
        if self._fail_at is not None and len(self.frames) == self._fail_at:
            raise OSError("No space left on device")
        self.frames.append(frame)


def test_the_background_writer_appends_in_order_and_close_waits_for_all():
    a, b = _SlowList(0.001), _SlowList()
    writer = BackgroundWriter(maxsize=4)
    for i in range(20):
        writer.put(a, i)
        writer.put(b, -i)
    writer.close()
    assert a.frames == list(range(20)) and b.frames == [-i for i in range(20)]


def test_the_background_writers_error_reaches_the_caller_and_nothing_after_it_is_written():
    target = _SlowList(fail_at=3)
    writer = BackgroundWriter(maxsize=2)
    with pytest.raises(OSError, match="No space left"):
        for i in range(50):
            writer.put(target, i)
            time.sleep(0.001)
        writer.close()
    assert target.frames == [0, 1, 2]


def test_cancelling_the_background_writer_drops_what_is_queued():
    target = _SlowList(0.02)
    writer = BackgroundWriter(maxsize=8)
    for i in range(8):
        writer.put(target, i)
    writer.cancel()
    assert len(target.frames) < 8 and not writer._thread.is_alive()


def test_background_returns_the_value_or_raises_the_error():
    assert Background(lambda x: x * 2, 21).result() == 42

    def broken():
        raise InputError("clip.avi", "unreadable")

    with pytest.raises(InputError, match="unreadable"):
        Background(broken).result()


def test_the_background_writer_ends_even_when_a_wake_up_is_lost():
    # Ctrl-C in the main thread while it re-takes a queue's lock inside Condition.wait can leave
    # an item in the queue without waking the thread blocked on it (seen as a hang on Ctrl-C
    # once in a dozen runs of `prism-data ingest`). The end marker is queued here the same way:
    # behind the waiting thread's back, with no notify.
    writer = BackgroundWriter(maxsize=4)
    time.sleep(0.05)  # the thread now waits on the empty queue
    writer._queue.queue.append(None)
    writer._thread.join(timeout=5)
    assert not writer._thread.is_alive()


def test_cancelling_a_full_background_writer_ends_even_when_a_wake_up_is_lost():
    # The same lost wake-up on the other side: the caller waits to queue the end marker on a
    # full queue that the writer has meanwhile emptied without telling it.
    target = _SlowList(0.01)
    writer = BackgroundWriter(maxsize=2)
    for i in range(3):
        writer.put(target, i)
    writer._queue.not_full.notify = lambda n=1: None  # every "there is room" is now lost
    cancelling = threading.Thread(target=writer.cancel, daemon=True)
    cancelling.start()
    cancelling.join(timeout=5)
    assert not cancelling.is_alive() and not writer._thread.is_alive()
