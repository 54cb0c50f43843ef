"""Deferred Ctrl-C: the first SIGINT becomes a request the job acts on at its next check, a
second one interrupts at once, and nothing changes outside the block or off the main thread."""

from __future__ import annotations

import signal
import threading

import pytest

from prism.core.interrupt import current, deferred_interrupt


@pytest.fixture(autouse=True)
def default_sigint():
    # As in a terminal: Python's own handler (a background job would inherit SIG_IGN).
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_the_first_ctrl_c_waits_for_the_check_and_the_second_interrupts_at_once():
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupt() as stop:
            assert current() is stop
            signal.raise_signal(signal.SIGINT)  # no exception here: only a request
            reached = True
            assert stop.requested and reached
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(signal.SIGINT)  # the user insists
            stop.check()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    current().check()  # outside a block: never fires


def test_without_ctrl_c_the_check_passes():
    with deferred_interrupt() as stop:
        for _ in range(3):
            stop.check()
    assert not stop.requested


def test_off_the_main_thread_or_under_another_handler_nothing_changes():
    seen = {}

    def job():
        with deferred_interrupt() as stop:
            seen["handler"] = signal.getsignal(signal.SIGINT)
            seen["current"] = current() is stop
            stop.check()

    thread = threading.Thread(target=job)
    thread.start()
    thread.join()
    assert seen == {"handler": signal.default_int_handler, "current": False}
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # e.g. a background job
    with deferred_interrupt() as stop:
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        signal.raise_signal(signal.SIGINT)
        stop.check()


def test_stop_when_fires_the_check_even_where_sigint_is_ignored():
    # An ingest worker ignores SIGINT (Ctrl-C is its parent's) and stops when told to.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    told = threading.Event()
    with deferred_interrupt(told.is_set) as stop:
        assert current() is stop and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        signal.raise_signal(signal.SIGINT)  # ignored: no request
        stop.check()
        told.set()
        with pytest.raises(KeyboardInterrupt):
            stop.check()
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    current().check()  # the block is over: never fires


def test_stop_when_off_the_main_thread_changes_nothing():
    seen = {}

    def job():
        with deferred_interrupt(lambda: True) as stop:
            seen["current"] = current() is stop

    thread = threading.Thread(target=job)
    thread.start()
    thread.join()
    assert seen == {"current": False}
