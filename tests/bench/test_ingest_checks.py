"""bench/ingest.py's verdicts on issue 21's targets: each ratio against its own bound and
direction, a bound itself counting as met, and a set that was not run (`--no-hd`) left out
rather than reported as met or missed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "ingest.py"


def _ingest_bench():
    spec = importlib.util.spec_from_file_location("bench_ingest", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_each_target_is_checked_in_its_own_direction_and_a_missing_set_is_left_out():
    bench = _ingest_bench()
    checks = bench.check({"ingest_cpu_vs_decode_only_cpu_t1": 2.0,  # at the bound: met
                          "speedup_workers_2_vs_1_t1": 1.69,  # below a >= bound: missed
                          "memory_long_vs_short": 1.21,  # above a <= bound: missed
                          "speedup_vs_reference": 6.4,
                          "ingest_time_vs_decode_only": 9.9})  # info only: no verdict
    assert checks == {
        "ingest_cpu_vs_decode_only_cpu_t1": {"value": 2.0, "target": "<= 2.0", "met": True},
        "speedup_workers_2_vs_1_t1": {"value": 1.69, "target": ">= 1.7", "met": False},
        "memory_long_vs_short": {"value": 1.21, "target": "<= 1.2", "met": False},
        "speedup_vs_reference": {"value": 6.4, "target": ">= 3.0", "met": True},
    }
    assert bench.check({"ingest_cpu_vs_decode_only_cpu_t1_hd": 1.6})["ingest_cpu_vs_decode_only_cpu_t1_hd"] == {
        "value": 1.6, "target": "<= 1.5", "met": False}
