"""Learning check: does training on synthetic colonoscopy actually learn depth and pose?

Two experiments, each with the real commands (in this process), into one work folder:

1. Learning: a Hyper-Kvasir-like training set (fast motion) is ingested, mapped and sampled at
   interval 1; the prism preset trains stage 2 and stage 3; the C3VD-like test set is
   evaluated with the C3VD protocol for the networks before training (init.pt) and after.
   Targets: depth abs_rel at least 30% lower than the initial networks', and a lower ATE.
2. The paper's interval finding, in kind: on slow-motion clips (C3VD-like, 0.25 mm/frame),
   the baseline trained at interval 10 beats the same training at interval 1.

    OMP_NUM_THREADS=1 python bench/learning.py       # both parts, about 30 minutes on 2 CPU cores
    OMP_NUM_THREADS=1 python bench/learning.py --parts intervals   # the interval experiment alone (13 min)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from prism.cli.demo import _run


def _overall(metrics_file: Path) -> dict:
    data = json.loads(metrics_file.read_text())
    overall = data.get("overall", data)
    flat = {}
    for section in ("depth", "pose"):
        for key, value in (overall.get(section) or {}).items():
            if isinstance(value, dict) and "rmse" in value:
                flat[key] = value["rmse"]
            elif isinstance(value, (int, float)):
                flat[key] = value
    return flat


def _prepare(work: Path, size: int, quick: bool, slow_speed: float, parts: set[str]) -> None:
    raw = work / "raw"
    store = str(work / "prism.zarr")
    hk_clips, hk_frames = (3, 30) if quick else (6, 60)
    slow_clips, slow_frames = (2, 40) if quick else (4, 80)
    datasets = [("c3vd", "c3vd", [])]
    if "learning" in parts:
        _run("prism-data", ["synth", "hyperkvasir", str(raw / "hyperkvasir"), "--clips", str(hk_clips),
                            "--frames", str(hk_frames), "--size", "288x240", "--seed", "11"])
        datasets.append(("hyperkvasir", "hyperkvasir", ["--bbps", "0-3"]))
    _run("prism-data", ["synth", "c3vd", str(raw / "c3vd"), "--clips", "3", "--frames", "40" if quick else "60",
                        "--size", "338x270", "--seed", "12"])
    if "intervals" in parts:
        _run("prism-data", ["synth", "endomapper", str(raw / "slow"), "--clips", str(slow_clips), "--frames",
                            str(slow_frames), "--size", "288x216", "--speed", str(slow_speed), "--seed", "13"])
        datasets.append(("endomapper", "slow", []))
    for dataset, folder, extra in datasets:
        _run("prism-data", ["ingest", dataset, "--root", str(raw / folder), "--out", store, "--size", str(size),
                            "--workers", "1", *extra])
    _run("prism-data", ["maps", "--store", store])
    manifests = work / "manifests"
    if "learning" in parts:
        _run("prism-data", ["sample", "--store", store, "--dataset", "hyperkvasir", "--interval", "1",
                            "--split", "all", "--out", str(manifests / "fast_k1.json")])
    for k in (1, 10) if "intervals" in parts else ():
        _run("prism-data", ["sample", "--store", store, "--dataset", "endomapper", "--interval", str(k),
                            "--split", "all", "--modalities", "rgb", "--out", str(manifests / f"slow_k{k}.json")])
    _run("prism-data", ["sample", "--store", store, "--dataset", "c3vd", "--kind", "sequence", "--split", "all",
                        "--out", str(manifests / "test.json")])


def _train_and_eval(work: Path, name: str, manifest: str, preset: str, size: int, steps: int, checkpoint: str) -> dict:
    run = work / "runs" / name
    _run("prism-train", ["--manifest", manifest, "--preset", preset, "--size", str(size), "--batch-size", "8",
                         "--device", "cpu", "--workers", "0", "--seed", "0", "--log-every", "10",
                         "--max-steps", str(steps), "--epochs", "1000", "--save-init", "--out", str(run)])
    results = {}
    for label, ckpt in (("initial", "init.pt"), ("trained", checkpoint)):
        out = work / "eval" / f"{name}_{label}"
        _run("prism-eval", ["run", "--checkpoint", str(run / ckpt), "--manifest", str(work / "manifests" / "test.json"),
                            "--out", str(out), "--device", "cpu"])
        results[label] = _overall(out / "metrics.json")
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("bench/out/learning"))
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=250, help="optimiser steps per stage")
    parser.add_argument("--slow-speed", type=float, default=0.25, help="mm/frame of the slow-motion clips")
    parser.add_argument("--parts", default="learning,intervals", help="learning, intervals or both (comma list)")
    parser.add_argument("--quick", action="store_true", help="smaller data (a smoke run; targets not meaningful)")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if not parts <= {"learning", "intervals"}:
        parser.error(f"--parts: {args.parts!r}; expected learning, intervals or both")
    start = time.perf_counter()
    _prepare(args.work, args.size, args.quick, args.slow_speed, parts)
    rows = []
    ok = True
    if "learning" in parts:
        ok &= _learning_rows(args, rows)
    if "intervals" in parts:
        intervals = {k: _train_and_eval(args.work, f"slow_k{k}", str(args.work / "manifests" / f"slow_k{k}.json"),
                                        "baseline", args.size, args.steps, "stage2.pt")["trained"] for k in (1, 10)}
        k1, k10 = intervals[1].get("abs_rel"), intervals[10].get("abs_rel")
        met = k10 < k1
        ok &= met
        rows.append(("slow clips: abs_rel, interval 10 vs 1", f"{k1:.4f} vs {k10:.4f}", f"{k10 / k1:.2f}x", "< 1x", met))
    _report(args, rows, start)
    return 0 if ok else 1


def _learning_rows(args, rows: list) -> bool:
    prism = _train_and_eval(args.work, "prism", str(args.work / "manifests" / "fast_k1.json"), "prism",
                            args.size, args.steps, "stage3.pt")
    ok = True
    a0, a1 = prism["initial"].get("abs_rel"), prism["trained"].get("abs_rel")
    gain = 1 - a1 / a0 if a0 else float("nan")
    met = gain >= 0.30
    ok &= met
    rows.append(("depth abs_rel, prism vs initial", f"{a0:.4f} -> {a1:.4f}", f"{gain:.0%} lower", ">= 30% lower", met))
    t0, t1 = prism["initial"].get("ate"), prism["trained"].get("ate")
    met = t1 is not None and t0 is not None and t1 < t0
    ok &= met
    rows.append(("ATE rmse (mm), prism vs initial", f"{t0:.3f} -> {t1:.3f}", f"{t1 / t0:.2f}x", "< 1x", met))
    return ok


def _report(args, rows: list, start: float) -> None:
    print(f"learning check: {args.steps} steps per stage at {args.size}x{args.size}, "
          f"{time.perf_counter() - start:.0f} s")
    print(f"{'measure':42s} {'values':22s} {'ratio':12s} {'target':14s} result")
    for name, values, ratio, target, met in rows:
        print(f"{name:42s} {values:22s} {ratio:12s} {target:14s} {'met' if met else 'MISSED'}")
    print(f"command: python bench/learning.py --steps {args.steps} --size {args.size} --slow-speed {args.slow_speed:g}"
          f" --parts {args.parts}{' --quick' if args.quick else ''}")


if __name__ == "__main__":
    sys.exit(main())
