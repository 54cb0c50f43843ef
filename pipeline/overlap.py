"""Running a streaming job's stages side by side on threads, with bounded queues.

FFmpeg, PyAV's colour conversion, OpenCV, Blosc, hashlib and file writes release the GIL, so
a decoder running ahead of the per-frame work and a writer behind it use other cores while
the caller's thread resamples. Every queue is bounded (memory stays flat in the length of a
clip), every thread is a daemon (an abandoned job never delays the process's exit), and errors
reach the caller in order.
"""

from __future__ import annotations

import queue
import threading
from typing import Iterator

import numpy as np

#: Frames waiting for the background writer (bounded: memory stays flat in the clip length).
WRITE_QUEUE_FRAMES = 64
#: Source frames decoded ahead of the per-frame work (bounded: a few full-size frames).
PREFETCH_FRAMES = 4
#: How often a waiting stage thread looks at its queue again (a lost wake-up costs this much).
POLL_SECONDS = 0.1


class Background:
    """Run `fn(*args)` on a daemon thread (an abandoned clip never delays the process's exit);
    `result()` waits for it and returns its value or raises its exception."""

    def __init__(self, fn, *args):
        self._value = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(fn, args), daemon=True)
        self._thread.start()

    def _run(self, fn, args) -> None:
        try:
            self._value = fn(*args)
        except BaseException as exc:  # handed to result()
            self._error = exc

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


class BackgroundWriter:
    """Appends frames to a clip's arrays on one thread, so that compressing and writing a shard
    overlaps with decoding and processing the next frames (blosc, zarr's I/O, FFmpeg and OpenCV
    all release the GIL). The queue is bounded, so memory stays flat; the first error of the
    thread is raised in the caller at its next `put` or at `close`."""

    def __init__(self, maxsize: int = WRITE_QUEUE_FRAMES):
        self._queue: queue.Queue = queue.Queue(maxsize)
        self._error: BaseException | None = None
        self._cancelled = False
        self._thread = threading.Thread(target=self._run, name="prism-ingest-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                # Polled, not a blocking get: a KeyboardInterrupt in the main thread at the wrong
                # moment (inside Condition.wait) can lose the wake-up of a blocked get, and the
                # writer would never see the end of the frames. Ingest defers the first Ctrl-C to
                # safe points (prism.core.interrupt); this covers a second one, or a caller
                # that does not defer.
                item = self._queue.get(timeout=POLL_SECONDS)
            except queue.Empty:
                continue
            if item is None:
                return
            if self._error is None and not self._cancelled:
                writer, frame = item
                try:
                    writer.append(frame)
                except BaseException as exc:  # handed to the caller
                    self._error = exc

    def put(self, writer, frame: np.ndarray) -> None:
        if self._error is not None:
            raise self._error
        self._queue.put((writer, frame))

    def close(self) -> None:
        """Wait until every queued frame is written; raise the thread's error if it had one."""
        self._end()
        if self._error is not None:
            raise self._error

    def cancel(self) -> None:
        """Drop what is queued and stop the thread (the clip is being abandoned)."""
        self._cancelled = True
        self._end()

    def _end(self) -> None:
        """Queue the end marker and wait for the thread; the put is polled like the thread's
        get, so that a wake-up lost to an earlier Ctrl-C cannot leave it waiting on a full queue."""
        while self._thread.is_alive():
            try:
                self._queue.put(None, timeout=POLL_SECONDS)
                break
            except queue.Full:
                continue
        self._thread.join()


class InlineWriter:
    """`BackgroundWriter`'s interface, appending on the caller's thread (a one-thread job)."""

    def put(self, writer, frame: np.ndarray) -> None:
        writer.append(frame)

    def close(self) -> None:
        pass

    def cancel(self) -> None:
        pass


_ITEM, _END, _ERROR = range(3)


class Prefetch:
    """Runs an iterator on a daemon thread, up to `depth` items ahead of the caller, so that
    decoding and colour conversion (FFmpeg and PyAV's conversion release the GIL, as does
    OpenCV's image reading) overlap with the per-frame work on the caller's thread.

    Items, the end and the iterator's exception arrive in order, so the caller sees what it
    would have seen iterating directly. `close()` stops the thread, which closes the iterator
    on the thread that runs it (a generator cannot be closed from another thread).
    """

    def __init__(self, items: Iterator, depth: int = PREFETCH_FRAMES):
        self._queue: queue.Queue = queue.Queue(depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(items,), name="prism-ingest-decode", daemon=True)
        self._thread.start()

    def _run(self, items: Iterator) -> None:
        try:
            for item in items:
                if not self._put((_ITEM, item)):
                    return
            self._put((_END, None))
        except BaseException as exc:  # handed to the caller, in order
            self._put((_ERROR, exc))
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    def _put(self, message) -> bool:
        """Queue `message`; False once the caller has stopped (then nothing more is queued)."""
        while not self._stop.is_set():
            try:
                self._queue.put(message, timeout=POLL_SECONDS)
                return not self._stop.is_set()
            except queue.Full:
                continue
        return False

    def __iter__(self):
        while True:
            kind, value = self._queue.get()
            if kind == _ITEM:
                yield value
            elif kind == _END:
                return
            else:
                raise value

    def close(self) -> None:
        self._stop.set()
        try:  # free a put that waits on a full queue, so the thread sees the stop at once
            while True:
                self._queue.get_nowait()
        except queue.Empty:
            pass
        self._thread.join()
