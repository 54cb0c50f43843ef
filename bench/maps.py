"""Frames per second of the maps stage against its floor: how much the pipeline adds to the work.

    python bench/maps.py [--frames 8] [--classical-frames 128] [--size 288] [--batch-size 4]
                         [--device cpu|cuda] [--repeats 2] [--threads N] [--random-frames]
                         [--skip-dexined]

A store is made in a temporary folder from rendered synthetic frames (or random frames with
--random-frames): one clip for DexiNed and a longer one (the same frames repeated) for the
classical extractors. For each extractor the pipeline time is `maps_for_clip` on its clip (read
frames from the store, run the extractor batch by batch, mask, quantise, write the array); the
floor is the same work with the frames already in memory and nothing written:

* DexiNed (random seeded weights): the bare `EdgeNet.edge_map` forward pass on the same
  batches, already as tensors on the device (on CUDA, synchronised), in the same precision.
* classical: the bare `classical_edges` / `classical_luminance` calls on the same frames.

overhead = 1 - floor / pipeline (target <= 15%), from wall-clock and from process CPU time.
Each timing is the best of --repeats interleaved runs (the machine may be shared). On CUDA
DexiNed is timed in bf16 (autocast) and fp32."""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from prism.pipeline.maps.classical import classical_edges, classical_luminance
from prism.pipeline.maps.extractors import classical_edge_extractor, classical_lum_extractor, file_sha256
from prism.pipeline.maps.learned import dexined_extractor, inference_context, resolve_device
from prism.pipeline.maps.run import maps_for_clip
from prism.pipeline.store import Store
from prism.models.dexined import EdgeNet

TARGET_OVERHEAD = 0.15
CLASSICAL_CLIP = "classical"
DEXINED_CLIP = "dexined"


@dataclass(frozen=True)
class Timing:
    """Best wall-clock and best process CPU seconds over the repeats."""

    wall_s: float
    cpu_s: float


@dataclass(frozen=True)
class Row:
    name: str
    frames: int
    pipeline: Timing
    floor: Timing

    @property
    def overhead(self) -> float:
        return max(0.0, 1.0 - self.floor.wall_s / self.pipeline.wall_s)

    @property
    def cpu_overhead(self) -> float:
        return max(0.0, 1.0 - self.floor.cpu_s / self.pipeline.cpu_s)


def _rendered_frames(n: int, size: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from prism.datasets.synthetic.path import make_path, required_length_mm
    from prism.datasets.synthetic.render import render_sequence
    from prism.datasets.synthetic.scene import make_scene
    from prism.core.cameras import PinholeRadTan

    speed = 3.0
    scene = make_scene(seed, length_mm=required_length_mm(n, speed) + 20.0)
    camera = PinholeRadTan(size, size, 0.6 * size, 0.6 * size, (size - 1) / 2, (size - 1) / 2)
    frames = list(render_sequence(scene, camera, make_path(scene, n, speed, seed), seed=seed))
    return np.stack([f.rgb for f in frames]), frames[0].field, np.stack([f.depth for f in frames])


def _random_frames(n: int, size: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    valid = (((yy - size / 2) ** 2 + (xx - size / 2) ** 2) < (0.48 * size) ** 2).astype(np.uint8)
    rgb = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8) * valid[None, ..., None]
    return rgb, valid, np.zeros((n, size, size), np.float32)


def make_clip(path: Path, clip_id: str, rgb: np.ndarray, valid: np.ndarray, depth: np.ndarray) -> None:
    """One clip written with the Store API, as ingest writes it."""
    store = Store(path, mode="a")
    size = rgb.shape[1]
    writer = store.begin_clip(clip_id, {"K": np.eye(3), "source_hash": clip_id, "dataset": "synthetic"})
    frames = writer.frame_array("rgb", rgb.shape[1:], np.uint8)
    depths = writer.frame_array("depth", (size, size), np.float32)
    for frame, d in zip(rgb, depth):
        frames.append(frame)
        depths.append(d)
    writer.static_array("valid", valid)
    writer.finish()


def _timed(fn: Callable[[], None]) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def paired_best(repeats: int, pipeline: Callable[[], None], floor: Callable[[], None]) -> tuple[Timing, Timing]:
    """Best-of-`repeats` timings of both, interleaved so that load from other processes hits both.

    CPU time (all threads of this process) is reported beside wall time: on a shared machine
    it is the steadier measure of the work the pipeline adds.
    """
    pairs = [(_timed(pipeline), _timed(floor)) for _ in range(repeats)]
    best = lambda runs: Timing(min(w for w, _ in runs), min(c for _, c in runs))  # noqa: E731
    return best([p for p, _ in pairs]), best([f for _, f in pairs])


def _pipeline(store_path: Path, clip_id: str, extractor, batch_size: int) -> Callable[[], None]:
    store = Store(store_path, mode="a")
    return lambda: maps_for_clip(store, clip_id, [extractor], batch_size, overwrite=True)


def bench_classical(store_path: Path, rgb: np.ndarray, valid: np.ndarray, args) -> list[Row]:
    rows = []
    for name, extractor, fn in (
        ("classical edges", classical_edge_extractor(), classical_edges),
        ("classical lum", classical_lum_extractor(), classical_luminance),
    ):
        pipeline, floor = paired_best(args.repeats, _pipeline(store_path, CLASSICAL_CLIP, extractor, args.batch_size),
                                      lambda: [fn(frame, valid) for frame in rgb])
        rows.append(Row(name, len(rgb), pipeline, floor))
    return rows


def bench_dexined(store_path: Path, rgb: np.ndarray, weights: Path, args) -> list[Row]:
    device = resolve_device(args.device)
    precisions = ("bf16", "fp32") if device.type == "cuda" else ("fp32",)
    rows = []
    for precision in precisions:
        extractor = dexined_extractor(weights, args.device, "mean", file_sha256(weights), precision=precision)
        model = EdgeNet()
        model.dexined.load_state_dict(torch.load(weights, weights_only=True))
        model.eval().to(device)
        batches = [EdgeNet.from_frames(rgb[i : i + args.batch_size]).to(device)
                   for i in range(0, len(rgb), args.batch_size)]

        def floor() -> None:
            with inference_context(device, precision):
                for batch in batches:
                    model.edge_map(batch, output="mean")
            if device.type == "cuda":
                torch.cuda.synchronize(device)

        floor()  # warm-up: first-call allocations and kernel selection
        pipeline = _pipeline(store_path, DEXINED_CLIP, extractor, args.batch_size)
        pipeline()
        rows.append(Row(f"dexined {device.type} {precision}", len(rgb), *paired_best(args.repeats, pipeline, floor)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8, help="frames in the clip (default 8)")
    parser.add_argument("--size", type=int, default=288, help="frame side, pixels (default 288)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--device", default="cpu", help="cpu or cuda (DexiNed)")
    parser.add_argument("--repeats", type=int, default=2, help="best of this many runs (default 2)")
    parser.add_argument("--classical-frames", type=int, default=128,
                        help="frames for the classical extractors (default 128: they are fast; the clip repeats)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--random-frames", action="store_true", help="random frames instead of rendered ones")
    parser.add_argument("--skip-dexined", action="store_true")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    work = Path(tempfile.mkdtemp(prefix="prism-bench-maps-"))
    try:
        start = time.perf_counter()
        make = _random_frames if args.random_frames else _rendered_frames
        rgb, valid, depth = make(args.frames, args.size, args.seed)
        store_path = work / "bench.zarr"
        make_clip(store_path, DEXINED_CLIP, rgb, valid, depth)
        # The classical extractors are fast: a longer clip (the rendered frames repeated) keeps
        # the per-clip costs (creating the array, its attributes) from dominating their timing.
        cycle = np.arange(args.classical_frames) % len(rgb)
        make_clip(store_path, CLASSICAL_CLIP, rgb[cycle], valid, depth[cycle])
        source = "random" if args.random_frames else "rendered"
        print(f"{args.frames} {source} frames at {args.size}x{args.size} (classical: {args.classical_frames}), "
              f"batch {args.batch_size}, torch threads {torch.get_num_threads()} "
              f"(store made in {time.perf_counter() - start:.1f} s)")
        rows = bench_classical(store_path, rgb[cycle], valid, args)
        if not args.skip_dexined:
            weights = work / "dexined_random.pth"
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(args.seed)
                torch.save(EdgeNet().dexined.state_dict(), weights)
            rows += bench_dexined(store_path, rgb, weights, args)
        print(f"{'extractor':<20} {'pipeline fps':>13} {'floor fps':>10} {'ratio':>7} {'overhead':>9} "
              f"{'cpu overhead':>13}  target <= {TARGET_OVERHEAD:.0%}")
        for row in rows:
            flag = "" if min(row.overhead, row.cpu_overhead) <= TARGET_OVERHEAD else "  over target"
            fps, floor_fps = row.frames / row.pipeline.wall_s, row.frames / row.floor.wall_s
            print(f"{row.name:<20} {fps:>13.2f} {floor_fps:>10.2f} {row.pipeline.wall_s / row.floor.wall_s:>7.3f} "
                  f"{row.overhead:>8.1%} {row.cpu_overhead:>12.1%}{flag}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
