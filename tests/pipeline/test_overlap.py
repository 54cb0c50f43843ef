"""The decode-ahead thread of ingest: the caller sees what direct iteration shows (items in
order, then the source's error at its place), and stopping early closes the source on its own
thread without waiting on a full queue."""

from __future__ import annotations

import threading
import time

import pytest

from prism.pipeline.errors import InputError
from prism.pipeline.overlap import Prefetch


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
