"""The worker pool of ingest and maps: every job's result or failure reaches on_done once, progress
comes back while jobs run, and a worker that dies fails its jobs, not the caller."""

from __future__ import annotations

import os

from prism.core.worker_pool import report_progress, run_in_pool


def _square_reporting(x: int) -> int:
    report_progress(x)
    return x * x


def _fail_or_die(x: int) -> int:
    if x == 1:
        raise ValueError("bad input 1")
    if x == 2:
        os._exit(3)  # the worker process dies (as when killed, or out of memory)
    return x


def test_every_job_reaches_on_done_once_with_its_result_and_progress_comes_back():
    done, progress = {}, []
    run_in_pool(_square_reporting, [(x,) for x in range(6)], 2,
                on_done=lambda args, result, failure: done.setdefault(args[0], failure or result),
                on_progress=progress.append)
    assert done == {x: x * x for x in range(6)}
    assert sorted(progress) == list(range(6))


def test_a_job_error_and_a_dead_worker_fail_their_jobs_not_the_caller():
    outcomes = {}

    def on_done(args, result, failure):
        outcomes[args[0]] = result if failure is None else failure.split("(")[1].split(":")[0]

    run_in_pool(_fail_or_die, [(0,), (1,), (2,)], 1, on_done=on_done)
    assert outcomes[1] == "ValueError" and outcomes[2] == "BrokenProcessPool"
    assert set(outcomes) == {0, 1, 2}  # job 0 ran before the worker died, or broke with the pool
    assert outcomes[0] in (0, "BrokenProcessPool")


def test_a_job_that_cannot_be_sent_to_a_worker_fails_alone():
    outcomes = []
    run_in_pool(_square_reporting, [(lambda: 0,), (3,)], 1,
                on_done=lambda args, result, failure: outcomes.append(failure or result))
    assert len(outcomes) == 2 and 9 in outcomes
    error = next(o for o in outcomes if o != 9)
    assert isinstance(error, str) and "pickle" in error.lower(), error


def _report_then_return(x: int) -> int:
    report_progress(1)
    return x


def test_every_count_a_job_reports_arrives_by_the_time_the_run_returns():
    # The last jobs' counts used to be lost now and then (sent through a feeder thread, they
    # could arrive after the job's result and the pool's final look at the queue).
    for _ in range(3):
        progress, failures = [], []
        run_in_pool(_report_then_return, [(x,) for x in range(40)], 2,
                    on_done=lambda args, result, failure: failures.append(failure), on_progress=progress.append)
        assert len(progress) == 40 and failures == [None] * 40
