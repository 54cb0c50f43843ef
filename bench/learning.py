"""Learning check: does training on synthetic colonoscopy actually learn depth and pose?

Two experiments, each with the real commands (in this process), into one work folder:

1. Learning: a Hyper-Kvasir-like training set (fast motion) is ingested, mapped and sampled at
   interval 1; the prism preset trains stage 2 and stage 3; the C3VD-like test set (the test
   split's sequence cecum_t4_b at its real length, 425 frames turning 30-45 degrees, with
   pauses and a withdrawal: datasets/synthetic/path_style.py) is evaluated with the C3VD
   protocol for the untrained networks (init.pt), stage 2 alone (stage2.pt) and stage 2 + 3
   (stage3.pt), side by side. Targets: depth abs_rel after stage 2 at least 30% lower than
   the untrained networks'; stage 3 leaves depth as it is (DepthNet frozen) and, the paper's
   headline in kind, lowers ATE against stage 2 alone. Writes eval/compare.md and
   eval/trajectory_stages_<clip>.png (the three estimates against the ground truth).
2. The paper's interval finding, in kind: on slow-motion clips (C3VD-like, 0.25 mm/frame),
   the baseline trained at interval 10 beats the same training at interval 1.

    OMP_NUM_THREADS=1 python bench/learning.py       # both parts
    OMP_NUM_THREADS=1 python bench/learning.py --parts learning --steps 200   # 14 min on a shared 2-core VM
    OMP_NUM_THREADS=1 python bench/learning.py --parts learning --steps 200 --seeds 0,1   # 10 min, idle 2-core Zen 5 VM
    OMP_NUM_THREADS=1 python bench/learning.py --parts intervals   # the interval experiment alone (13 min)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from prism.cli.demo import _run
from prism.train.stage_trajectories import most_curved_clip, write_stage_picture

#: What the learning part scores: (label, checkpoint of the prism run).
STAGES = (("untrained", "init.pt"), ("stage 2", "stage2.pt"), ("stage 2 + 3", "stage3.pt"))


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
    # Two sequences at their real lengths (276 and 425 frames): cecum_t1_a (a training name, only
    # ingested) and cecum_t4_b of the test split, the curved one; a quarter of C3VD's 675x540 is
    # still well above the stored size.
    _run("prism-data", ["synth", "c3vd", str(raw / "c3vd"), "--clips", "2", *(["--frames", "40"] if quick else []),
                        "--size", "169x135", "--seed", "12"])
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
    _run("prism-data", ["sample", "--store", store, "--dataset", "c3vd", "--kind", "sequence", "--split", "test",
                        "--out", str(manifests / "test.json")])


def _train_and_eval(work: Path, name: str, manifest: str, preset: str, size: int, steps: int,
                    checkpoints: tuple[tuple[str, str], ...], seed: int = 0) -> dict:
    """Train `preset` on `manifest` (training seed `seed`), then score each (label, checkpoint)
    on the test set: {label: metrics}."""
    run = work / "runs" / name
    _run("prism-train", ["--manifest", manifest, "--preset", preset, "--size", str(size), "--batch-size", "8",
                         "--device", "cpu", "--workers", "0", "--seed", str(seed), "--log-every", "10",
                         "--max-steps", str(steps), "--epochs", "1000", "--save-init", "--out", str(run)])
    results = {}
    for label, ckpt in checkpoints:
        out = _eval_dir(work, name, label)
        _run("prism-eval", ["run", "--checkpoint", str(run / ckpt), "--manifest", str(work / "manifests" / "test.json"),
                            "--out", str(out), "--device", "cpu"])
        results[label] = _overall(out / "metrics.json")
    return results


def _eval_dir(work: Path, name: str, label: str) -> Path:
    return work / "eval" / f"{name}_{label.replace(' + ', '+').replace(' ', '')}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("bench/out/learning"))
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=250, help="optimiser steps per stage")
    parser.add_argument("--slow-speed", type=float, default=0.25, help="mm/frame of the slow-motion clips")
    parser.add_argument("--parts", default="learning,intervals", help="learning, intervals or both (comma list)")
    parser.add_argument("--quick", action="store_true", help="smaller data (a smoke run; targets not meaningful)")
    parser.add_argument("--seeds", default="0",
                        help="training seeds of the learning part, comma list (default 0): each trains and scores "
                             "its own prism run; stage 3's ATE target is then judged on the mean over them")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if not parts <= {"learning", "intervals"}:
        parser.error(f"--parts: {args.parts!r}; expected learning, intervals or both")
    try:
        args.seeds = [int(seed) for seed in args.seeds.split(",")]
    except ValueError:
        parser.error(f"--seeds: {args.seeds!r}; expected integers separated by commas, e.g. 0,1")
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds: {args.seeds} names a seed twice")
    start = time.perf_counter()
    _prepare(args.work, args.size, args.quick, args.slow_speed, parts)
    rows = []
    ok = True
    if "learning" in parts:
        ok &= _learning_rows(args, rows)
    if "intervals" in parts:
        intervals = {k: _train_and_eval(args.work, f"slow_k{k}", str(args.work / "manifests" / f"slow_k{k}.json"),
                                        "baseline", args.size, args.steps, (("trained", "stage2.pt"),))["trained"]
                     for k in (1, 10)}
        k1, k10 = intervals[1].get("abs_rel"), intervals[10].get("abs_rel")
        met = k10 < k1
        ok &= met
        rows.append(("slow clips: abs_rel, interval 10 vs 1", f"{k1:.4f} vs {k10:.4f}", f"{k10 / k1:.2f}x", "< 1x", met))
    _report(args, rows, start)
    return 0 if ok else 1


def _run_name(seed: int) -> str:
    """The learning part's prism run of a training seed (seed 0 keeps the name it always had)."""
    return "prism" if seed == 0 else f"prism_seed{seed}"


def _learning_rows(args, rows: list) -> bool:
    ok = True
    ates = []
    for seed in args.seeds:
        name = _run_name(seed)
        prism = _train_and_eval(args.work, name, str(args.work / "manifests" / "fast_k1.json"), "prism",
                                args.size, args.steps, STAGES, seed=seed)
        print(f"\n{f'seed {seed}: test set (C3VD-like, test split)':34s} "
              + " ".join(f"{label:>12s}" for label, _ in STAGES))
        for key in ("abs_rel", "rmse", "ate", "rte", "rot"):
            print(f"{key:34s} " + " ".join(f"{prism[label].get(key, float('nan')):12.4f}" for label, _ in STAGES))
        seed_rows = []
        ok &= _seed_rows(args, name, prism, seed_rows, judge_ate=len(args.seeds) == 1)
        label = "" if len(args.seeds) == 1 else f"seed {seed}: "
        rows.extend((label + row[0], *row[1:]) for row in seed_rows)
        ates.append((prism["stage 2"].get("ate"), prism["stage 2 + 3"].get("ate")))
    _stage_outputs(args.work, _run_name(args.seeds[0]))  # (--seeds names at least one)
    if len(ates) > 1:
        t2, t3 = (float(np.mean([pair[i] for pair in ates])) for i in (0, 1))
        met = t3 < t2
        ok &= met
        rows.append((f"ATE rmse (mm), stage 3 vs stage 2, mean of {len(ates)} seeds", f"{t2:.3f} -> {t3:.3f}",
                     f"{t3 / t2:.2f}x", "< 1x", met))
    return ok


def _seed_rows(args, name: str, prism: dict, rows: list, judge_ate: bool) -> bool:
    """The targets of one seed's run: depth learnt and frozen, and (when it is the only seed)
    stage 3's ATE against stage 2's; with several seeds that is judged on their mean."""
    init, s2, s3 = (prism[label] for label, _ in STAGES)
    ok = True
    a0, a2, a3 = init.get("abs_rel"), s2.get("abs_rel"), s3.get("abs_rel")
    gain = 1 - a2 / a0 if a0 else float("nan")
    met = gain >= 0.30
    ok &= met
    rows.append(("depth abs_rel, stage 2 vs untrained", f"{a0:.4f} -> {a2:.4f}", f"{gain:.0%} lower", ">= 30% lower",
                 met))
    # DepthNet is frozen in stage 3: its depth must be the same to the last digit of the metric.
    met = abs(a3 - a2) <= 1e-6 * max(a2, 1e-12)
    ok &= met
    rows.append(("depth abs_rel, stage 3 vs stage 2", f"{a2:.4f} -> {a3:.4f}", f"{a3 / a2:.4f}x", "= (frozen)", met))
    t0, t2, t3 = init.get("ate"), s2.get("ate"), s3.get("ate")
    rows.append(("ATE rmse (mm), stage 2 vs untrained", f"{t0:.3f} -> {t2:.3f}", f"{t2 / t0:.2f}x", "(info)", True))
    met = t3 < t2 or not judge_ate
    ok &= met
    rows.append(("ATE rmse (mm), stage 3 vs stage 2", f"{t2:.3f} -> {t3:.3f}", f"{t3 / t2:.2f}x",
                 "< 1x" if judge_ate else "(info)", met))
    for key, unit in (("rte", "mm"), ("rot", "deg")):
        v2, v3 = s2.get(key), s3.get(key)
        rows.append((f"{key.upper()} rmse ({unit}), stage 3 vs stage 2", f"{v2:.4f} -> {v3:.4f}", f"{v3 / v2:.2f}x",
                     "(info)", True))
    line = straight_line_ate(_eval_dir(args.work, name, STAGES[1][0]))
    rows.append(("ATE floor (mm) of an estimate that never turns", f"{line:.3f}", f"{t3 / line:.2f}x (s3)", "(info)",
                 True))
    return ok


def straight_line_ate(run: Path) -> float:
    """Mean over the run's clips of the least ATE (rmse, mm) any pose estimate that never turns can
    get: the rms distance of the ground-truth centres from their best-fit line (a straight estimate
    is at best that line after its Sim(3) alignment). What a network must beat for its ATE to say
    that it saw the turns."""
    from prism.train import trajectory_io
    from prism.train.stage_trajectories import clips_with_ground_truth

    values = []
    for clip in clips_with_ground_truth(run):
        centres = trajectory_io.read_tum(run / "trajectories" / f"{clip}_gt.tum").poses[:, :3, 3]
        centred = centres - centres.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        off_line = centred - np.outer(centred @ axis, axis)
        values.append(float(np.sqrt((off_line**2).sum(axis=1).mean())))
    return float(np.mean(values))


def _stage_outputs(work: Path, name: str) -> None:
    """compare.md of the run `name`'s three evaluations, and their trajectories of the most
    curved test sequence in one picture."""
    runs = [(label, _eval_dir(work, name, label)) for label, _ in STAGES]
    _run("prism-eval", ["compare", *[str(d) for _, d in runs], "--baseline", str(runs[1][1]),
                        "--out", str(work / "eval" / "compare.md")])
    clip = most_curved_clip(runs[0][1])
    print(f"picture: {write_stage_picture(runs, clip, work / 'eval' / f'trajectory_stages_{clip}.png')}")


def _report(args, rows: list, start: float) -> None:
    """The table of measures and targets, the time taken and the command that reruns it."""
    print(f"learning check: {args.steps} steps per stage at {args.size}x{args.size}, "
          f"{time.perf_counter() - start:.0f} s")
    print(f"{'measure':52s} {'values':22s} {'ratio':12s} {'target':14s} result")
    for measure, values, ratio, target, met in rows:
        print(f"{measure:52s} {values:22s} {ratio:12s} {target:14s} {'met' if met else 'MISSED'}")
    seeds = ",".join(str(seed) for seed in args.seeds)
    print(f"command: python bench/learning.py --steps {args.steps} --size {args.size} --slow-speed {args.slow_speed:g}"
          f" --parts {args.parts} --seeds {seeds}{' --quick' if args.quick else ''}")


if __name__ == "__main__":
    sys.exit(main())
