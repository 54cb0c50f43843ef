"""Run every benchmark and write bench/RESULTS.md.

Each benchmark measures its own baseline in the same run and prints a table of ratios with
its targets (a figure that misses its target says so); this script runs them one after the
other in fresh processes, so one benchmark's memory or threads never colour the next, and
collects what they print under a description of the machine.

    python bench/run_all.py                 # every benchmark, default sizes
    python bench/run_all.py synth maps      # a subset
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = {
    "synth": ("synth.py", "synthetic renderer and layout writers"),
    "ingest": ("ingest.py", "ingest CPU vs a one-thread decode floor, --workers scaling, the reference preparation"),
    "maps": ("maps.py", "maps stage vs bare extractor calls"),
    "shard_writer": ("shard_writer.py", "the store's direct Zarr writers vs Zarr's API, files compared byte for byte"),
    "train_step": ("train_step.py", "training step and loader vs a Monodepth2-style loader"),
    "learning": ("learning.py", "learning check: depth and ATE improve; interval finding"),
    "sweep": ("sweep.py", "sweep check: a Table 3 subset x 3 seeds, differences against the spread over seeds"),
}


def machine_description() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
        torch_version = torch.__version__
    except ImportError:
        gpu, torch_version = "torch not installed", "-"
    return (f"{os.cpu_count()} CPU cores ({cpu}), {gpu}; Python {platform.python_version()}, "
            f"torch {torch_version}, {platform.system()} {platform.release()}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", help=f"benchmarks to run: {', '.join(BENCHMARKS)} (default: all)")
    parser.add_argument("--out", type=Path, default=HERE / "RESULTS.md")
    args = parser.parse_args()
    unknown = [n for n in args.names if n not in BENCHMARKS]
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}; expected {', '.join(BENCHMARKS)}")
    names = args.names or list(BENCHMARKS)
    sections = [f"# Benchmark results\n\nMachine: {machine_description()}\n",
                "Each figure is a ratio against a baseline measured in the same run; targets are "
                "the issues'. Produced by `python bench/run_all.py " + " ".join(args.names) + "`.\n"]
    failed = []
    for name in names:
        script, what = BENCHMARKS[name]
        path = HERE / script
        if not path.is_file():
            sections.append(f"## {name}: {what}\n\nnot run: {script} is missing\n")
            failed.append(name)
            continue
        print(f"== {name}: {what}", flush=True)
        start = time.perf_counter()
        result = subprocess.run([sys.executable, str(path)], capture_output=True, text=True)
        elapsed = time.perf_counter() - start
        print(result.stdout, flush=True)
        body = result.stdout.strip() or "(no output)"
        status = "" if result.returncode == 0 else f"\n\n**exited with {result.returncode}**:\n\n```\n{result.stderr[-2000:]}\n```"
        if result.returncode != 0:
            failed.append(name)
        sections.append(f"## {name}: {what}\n\n`python bench/{script}` ({elapsed:.0f} s)\n\n```\n{body}\n```{status}\n")
    args.out.write_text("\n".join(sections))
    print(f"wrote {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
