"""Sweep check: a subset of the paper's Table 3 over several seeds, on synthetic data (CPU by default).

The real commands, into one work folder (issue 18, section 4):

    WORKDIR/data/            the learning check's synthetic data (bench/learning.py's _prepare):
                             Hyper-Kvasir-like training clips (fast motion, interval 1) and
                             C3VD-like test sequences with depth and pose ground truth
    WORKDIR/sweep/           `prism-train sweep` of the set x seeds (sweep.yaml, one folder per run)
    WORKDIR/eval/<run>/      `prism-eval run` of each run's final checkpoint (stage3.pt after
                             stage 3, else stage2.pt) on the test sequences
    WORKDIR/table.{md,png,csv}   `prism-eval compare WORKDIR/eval`: mean ± std over seeds
    WORKDIR/reading.md       which differences between rows exceed the spread over seeds

A rerun with the same --workdir reuses the data, skips finished runs (the sweep's own rule) and
evaluations newer than their checkpoint; other --steps or --size need another --workdir (the
sweep folder refuses a second sweep's options).

The reading compares every pair of rows, metric by metric. Rule: a difference counts as larger
than the spread over seeds when |mean difference| exceeds the larger of the two rows' sample
standard deviations (ddof 1, as the table prints them). Welch's two-sample t-test's p-value is
printed beside it; with n = 3 seeds per row and many pairs, a p below 0.05 here and there is
expected by chance alone (no correction is applied; the count of pairs is printed).

    python bench/sweep.py                       # 5 entries x 3 seeds, 50 steps per stage: ~15-20 min on 2 cores
    python bench/sweep.py --presets baseline,prism --seeds 0,1 --steps 5 --workdir /tmp/smoke   # a smoke run
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: Stage 2 without maps, the paper's configuration with and without stage 3, stage 3 on another
#: configuration, and the joint edge loss: each a column of the Table 3 argument.
DEFAULT_SET = "baseline,dlpe,prism,dlpl+s3,dlpe+joint"


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workdir", type=Path, default=Path("bench/out/sweep"),
                        help="work folder; a rerun with the same one reuses its data, runs and evaluations")
    parser.add_argument("--presets", default=DEFAULT_SET, help="prism-train sweep's set entries (comma list)")
    parser.add_argument("--seeds", default="0,1,2", help="seeds (comma list; at least 2 for a spread)")
    parser.add_argument("--steps", type=int, default=50, help="optimiser steps per stage (--max-steps)")
    parser.add_argument("--size", type=int, default=64, help="stored and trained frame side (a multiple of 32)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--device", default="cpu", help="prism-train's and prism-eval's --device (cpu, cuda, cuda:N)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads per process (OMP_NUM_THREADS of the runs; 1 is faster on 2 shared cores)")
    parser.add_argument("--data", choices=("small", "large"), default="small",
                        help="the learning check's data set: small (its --quick: 3 training clips of 30 frames, 3 "
                             "test sequences of 40; about 2 min to make) or large (6 of 60, 3 of 60; about 6 min)")
    args = parser.parse_args()
    for name in ("steps", "batch_size", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}: {getattr(args, name)}; expected a whole number >= 1")
    if args.size < 32 or args.size % 32:
        parser.error(f"--size: {args.size}; expected a multiple of 32")
    return args


def prepare_data(data: Path, size: int, which: str) -> tuple[Path, Path]:
    """The training and test manifests in `data`, built there by the learning check's data
    preparation unless a previous run left both (same --size and --data: recorded in
    data/recipe.txt)."""
    from learning import _prepare  # bench/learning.py: this script's folder is on sys.path

    train, test = data / "manifests" / "fast_k1.json", data / "manifests" / "test.json"
    recipe = f"size {size}, {which}\n"
    recipe_file = data / "recipe.txt"
    if train.is_file() and test.is_file() and recipe_file.is_file():
        if recipe_file.read_text() != recipe:
            sys.exit(f"error: {data}: holds data of {recipe_file.read_text().strip()!r}, not {recipe.strip()!r}; "
                     "choose another --workdir")
        print(f"reusing the data in {data} ({recipe.strip()})")
        return train, test
    if data.exists() and any(data.iterdir()):
        sys.exit(f"error: {data}: an unfinished data preparation (no {recipe_file.name}); delete {data} and rerun")
    _prepare(data, size, which == "small", 0.5, {"learning"})
    recipe_file.write_text(recipe)
    return train, test


def run_sweep(args: argparse.Namespace, train: Path) -> tuple[str, int]:
    """`prism-train sweep` in a process of its own (each run is one too); returns the command and its exit code."""
    sweep = args.workdir / "sweep"
    options = ["--manifest", str(train), "--presets", args.presets, "--seeds", args.seeds, "--out", str(sweep),
               "--size", str(args.size), "--batch-size", str(args.batch_size), "--max-steps", str(args.steps),
               "--epochs", "1000", "--device", args.device, "--workers", "0", "--keep-epochs", "0", "--no-tensorboard",
               "--log-every", "10"]
    line = shlex.join(["prism-train", "sweep", *options])
    print(f"$ {line}", flush=True)
    code = subprocess.run([sys.executable, "-m", "prism.cli.train", "sweep", *options]).returncode
    return line, code


def evaluate(args: argparse.Namespace, test: Path) -> list[str]:
    """`prism-eval run` of every finished run's final checkpoint into WORKDIR/eval/<run>/;
    returns the runs that could not be evaluated, with why."""
    import yaml

    from prism.cli.demo import DemoError, _run
    from prism.core.errors import InputError
    from prism.train.sweep import final_checkpoint

    sweep = args.workdir / "sweep"
    runs = yaml.safe_load((sweep / "sweep.yaml").read_text())["runs"]
    missing = []
    for name in runs:
        try:
            checkpoint = final_checkpoint(sweep / name)
        except InputError as exc:
            missing.append(f"{name}: {exc}")
            continue
        out = args.workdir / "eval" / name
        metrics = out / "metrics.json"
        if metrics.is_file() and metrics.stat().st_mtime >= checkpoint.stat().st_mtime:
            print(f"{name}: evaluated before ({metrics})")
            continue
        try:
            _run("prism-eval", ["run", "--checkpoint", str(checkpoint), "--manifest", str(test), "--out", str(out),
                                "--device", args.device, "--strips", "1"])
        except DemoError as exc:
            missing.append(f"{name}: {exc}")
    return missing


def compare(args: argparse.Namespace) -> str:
    """`prism-eval compare WORKDIR/eval` into WORKDIR/table.{md,png,csv}; returns the command."""
    from prism.cli.demo import _run

    stem = args.workdir / "table"
    compare_args = ["compare", str(args.workdir / "eval"), *(x for s in (".md", ".png", ".csv")
                                                             for x in ("--out", f"{stem}{s}"))]
    _run("prism-eval", compare_args)
    return shlex.join(["prism-eval", *compare_args])


def reading(eval_dir: Path) -> list[str]:
    """Markdown lines: per metric, the pairs of rows whose mean difference exceeds the larger of
    their two standard deviations, and those that do not (see the module docstring)."""
    from scipy import stats

    from prism.train import tables
    from prism.train.compare import TABLE_COLUMNS, compare_runs

    comparison = compare_runs([eval_dir])
    rows = [r for r in comparison.rows if r.n >= 2]
    pairs = list(itertools.combinations(range(len(rows)), 2))
    lines = [f"Rows with at least 2 seeds: {len(rows)} ({', '.join(f'{r.label} n={r.n}' for r in rows)}); "
             f"{len(pairs)} pairs per metric, {len(pairs) * len(TABLE_COLUMNS)} comparisons in all.",
             "Rule: |mean difference| > max(std of the two rows) (sample std, ddof 1). p: Welch's t-test, "
             "uncorrected.", ""]
    lines += ["| metric | larger than the spread (difference, larger std, p) | within the spread |",
              "|---|---|---|"]
    total = 0
    for c, metric in enumerate(TABLE_COLUMNS):
        larger, within = [], 0
        for a, b in pairs:
            ra, rb = rows[a], rows[b]
            if ra.mean[c] is None or rb.mean[c] is None or ra.std[c] is None or rb.std[c] is None:
                continue
            diff, spread = ra.mean[c] - rb.mean[c], max(ra.std[c], rb.std[c])
            if abs(diff) > spread:
                values = [[comparison.runs[i].value(metric) for i in r.runs] for r in (ra, rb)]
                p = stats.ttest_ind(*values, equal_var=False).pvalue
                better = ra if (diff < 0) == tables.LOWER_IS_BETTER[metric] else rb
                worse = rb if better is ra else ra
                larger.append(f"{better.label} better than {worse.label} ({abs(diff):.4g}, {spread:.4g}, "
                              f"p {p:.2g})" if not math.isnan(p) else f"{better.label} vs {worse.label}")
            else:
                within += 1
        total += len(larger)
        lines.append(f"| {metric} | {'; '.join(larger) or '-'} | {within} of {len(pairs)} |")
    lines += ["", f"In all {total} of {len(pairs) * len(TABLE_COLUMNS)} differences exceed the spread over seeds."]
    return lines


def main() -> int:
    args = _arguments()
    # Before torch is imported here or in any run: the runs inherit it.
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    sys.path.insert(0, str(HERE))
    args.workdir.mkdir(parents=True, exist_ok=True)
    args.workdir = args.workdir.resolve()
    times: dict[str, float] = {}
    start = time.perf_counter()
    train, test = prepare_data(args.workdir / "data", args.size, args.data)
    times["data"] = time.perf_counter() - start
    sweep_line, code = run_sweep(args, train)
    if code not in (0, 1):  # refused (2) or interrupted (130): nothing of this sweep's to evaluate
        return code
    times["sweep"] = time.perf_counter() - start - sum(times.values())
    import torch

    torch.set_num_threads(args.threads)
    missing = evaluate(args, test)
    times["eval"] = time.perf_counter() - start - sum(times.values())
    compare_line = compare(args)
    lines = reading(args.workdir / "eval")
    (args.workdir / "reading.md").write_text("\n".join(lines) + "\n")
    times["compare"] = time.perf_counter() - start - sum(times.values())
    elapsed = time.perf_counter() - start

    print("\n" + (args.workdir / "table.md").read_text())
    print("\n".join(lines))
    print(f"\nsweep check: {args.presets} x seeds {args.seeds}, {args.steps} steps per stage at {args.size}x{args.size}, "
          f"batch {args.batch_size}, {args.threads} thread(s): {elapsed:.0f} s ("
          + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()) + ")")
    print(f"sweep: {sweep_line}\ncompare: {compare_line}")
    print(f"command: python bench/sweep.py --workdir {args.workdir} --presets {args.presets} --seeds {args.seeds} "
          f"--steps {args.steps} --size {args.size} --batch-size {args.batch_size} --device {args.device} "
          f"--threads {args.threads} "
          f"--data {args.data}")
    for line in missing:
        print(f"not evaluated: {line}", file=sys.stderr)
    return 1 if code or missing else 0


if __name__ == "__main__":
    sys.exit(main())
