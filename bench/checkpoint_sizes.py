"""Checkpoint sizes: what each file of a prism-train run folder holds, and its size on disk.

    python bench/checkpoint_sizes.py                          # a fresh short prism run, then its sizes
    python bench/checkpoint_sizes.py --epochs 3 --keep-epochs 0   # options after ours go to prism-train
    python bench/checkpoint_sizes.py --run runs/prism         # the sizes of an existing run folder

The fresh run: one synthetic Hyper-Kvasir clip of 6 frames (prism-data synth, ingested at
--size, maps), 4 triplets, so at batch 4 every epoch is one step; the prism preset trains stage 2
then stage 3 for --epochs epochs each (3: one more epoch file than `--keep-epochs`' default
keeps), at the default network size: the file sizes do not depend on the image size, only on
the networks (two ResNet-18 encoders with their decoders) and on what each file carries.

Each row: the file, its size in MB (10^6 bytes), whether it carries the resume state (optimiser
moments, generator states), and which files share its bytes through a hard link (the trainer
writes one payload once under all the names of one moment). The total counts shared bytes once,
as `du` does.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from prism.cli.demo import _run

MB = 1e6


def make_run(work: Path, size: int, epochs: int, extra: list[str]) -> Path:
    """Synthesise, ingest and sample one small clip, then train the prism preset into work/run."""
    raw, store, manifest, run = work / "raw", work / "prism.zarr", work / "m.json", work / "run"
    if work.exists():
        shutil.rmtree(work)
    _run("prism-data", ["synth", "hyperkvasir", str(raw), "--clips", "1", "--frames", "6", "--size", "160x128",
                        "--seed", "1"])
    _run("prism-data", ["ingest", "hyperkvasir", "--root", str(raw), "--out", str(store), "--bbps", "0-3",
                        "--size", str(size), "--workers", "1"])
    _run("prism-data", ["maps", "--store", str(store)])
    _run("prism-data", ["sample", "--store", str(store), "--dataset", "hyperkvasir", "--interval", "1",
                        "--split", "all", "--out", str(manifest)])
    _run("prism-train", ["--manifest", str(manifest), "--preset", "prism", "--size", str(size), "--batch-size", "4",
                         "--epochs", str(epochs), "--device", "cpu", "--workers", "0", "--seed", "0",
                         "--no-tensorboard", "--out", str(run), *extra])
    return run


def describe(run: Path) -> list[tuple[str, int, str, str]]:
    """(file relative to `run`, bytes, what it carries, the other names of the same bytes) per file."""
    import torch

    files = sorted(p for p in run.rglob("*") if p.is_file() and "tensorboard" not in p.parts)
    by_inode: dict[tuple[int, int], list[str]] = {}
    for path in files:
        stat = path.stat()
        by_inode.setdefault((stat.st_dev, stat.st_ino), []).append(str(path.relative_to(run)))
    rows = []
    for path in files:
        name, stat = str(path.relative_to(run)), path.stat()
        carries = ""
        if path.suffix == ".pt":
            payload = torch.load(path, map_location="cpu", weights_only=True)
            carries = "weights + resume state" if "optimizer" in payload else "weights"
        shared = [other for other in by_inode[(stat.st_dev, stat.st_ino)] if other != name]
        rows.append((name, stat.st_size, carries, ", ".join(shared)))
    return rows


def on_disk(run: Path) -> int:
    """Bytes of the run folder's files, each hard-linked file counted once (tensorboard excluded)."""
    seen, total = set(), 0
    for path in run.rglob("*"):
        if path.is_file() and "tensorboard" not in path.parts:
            stat = path.stat()
            if (stat.st_dev, stat.st_ino) not in seen:
                seen.add((stat.st_dev, stat.st_ino))
                total += stat.st_size
    return total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, help="measure this run folder instead of training a fresh one")
    parser.add_argument("--work", type=Path, default=Path("bench/out/checkpoint_sizes"))
    parser.add_argument("--size", type=int, default=96, help="stored and network input side (px)")
    parser.add_argument("--epochs", type=int, default=3, help="epochs per stage (one step each)")
    args, extra = parser.parse_known_args()
    run = args.run if args.run is not None else make_run(args.work, args.size, args.epochs, extra)
    if not run.is_dir():
        parser.error(f"--run {run}: no such run folder")
    print(f"\n| file | MB | carries | same bytes as |\n|---|---|---|---|")
    for name, size, carries, shared in describe(run):
        print(f"| {name} | {size / MB:.1f} | {carries} | {shared} |")
    print(f"\non disk (hard links counted once): {on_disk(run) / MB:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
