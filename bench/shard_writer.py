"""The direct Zarr writers against Zarr's own API: a clip of N frames at 288x288 written both ways.

    python bench/shard_writer.py                      # 256 frames an array, 5 rounds
    python bench/shard_writer.py --frames 512 --rounds 7

Each round writes the same clip into a fresh store twice, taking turns so that a slower minute
of the machine hits both: once as the store ships (`pipeline/shard_files.py` writes whole
shards, `small_arrays.py` the small arrays, `zarr_metadata.py` the lengths and attributes),
once with those three turned off, so that the same `Store` code writes through Zarr's API
(`array[a:b] = stack` a shard at a time with `array.resize` as the array grows,
`create_array` then `array[...] = data`, `update_attributes`). Three frame arrays, as ingest
and maps store them: colour (uint8 288x288x3, chunks of plain bytes), depth (float32, lz4 with
byte shuffle) and a map (uint8, lz4), in shards of 32 frames; then the valid mask, frame_index
and poses, and the clip's finish. Times are CPU time of this process (all its threads: Zarr
encodes on a thread pool) and wall time, medians over the rounds, per frame for the frame
arrays and per clip for the rest (through Zarr, the arrays' lengths are written as they grow,
so they count with the frames rather than with the finish); the ratio is Zarr / direct, both measured in the same run.
First the two stores' files are compared byte for byte: the bench refuses to report a gain
for files that differ. Last, the two metadata writes on their own, each way, 100 times.
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import zarr

import prism.pipeline.small_arrays as small_arrays
import prism.pipeline.store as store_module
from prism.pipeline.store import Store

SIZE = 288
#: name, frame shape, dtype, compressed (as `pipeline/ingest.py` and `pipeline/maps/run.py` create them)
ARRAYS = (("rgb", (SIZE, SIZE, 3), np.uint8, False),
          ("depth", (SIZE, SIZE), np.float32, True),
          ("edge", (SIZE, SIZE), np.uint8, True))


def make_frames(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Smooth, camera-like frames (blurred noise, so lz4 finds about what it finds in real ones)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, shape, dtype, _ in ARRAYS:
        coarse = rng.random((n, SIZE // 8, SIZE // 8, *shape[2:]), dtype=np.float32)
        frames = np.stack([cv2.resize(c, (SIZE, SIZE), interpolation=cv2.INTER_CUBIC) for c in coarse])
        frames = frames.reshape(n, *shape)
        if dtype == np.float32:
            out[name] = (5 + 90 * frames).astype(np.float32)  # depth in mm
        else:
            out[name] = np.clip(255 * frames + rng.normal(0, 3, frames.shape), 0, 255).astype(np.uint8)
    return out


@contextlib.contextmanager
def _direct_paths(on: bool):
    """The store's direct writes of small arrays and metadata on (as shipped) or off (through Zarr)."""
    saved = store_module.grow_array, store_module.set_group_attributes, small_arrays.write_whole_array
    if not on:
        store_module.grow_array = store_module.set_group_attributes = small_arrays.write_whole_array = \
            lambda *args, **kwargs: False
    try:
        yield
    finally:
        store_module.grow_array, store_module.set_group_attributes, small_arrays.write_whole_array = saved


def write_clip(path: Path, frames: dict[str, np.ndarray], direct: bool) -> dict[str, tuple[float, float]]:
    """(CPU s, wall s) of each step of writing a clip of `frames` at `path`, as ingest writes one:
    each frame array's shards, the clip's three small arrays, and finishing it (each frame
    array's length, then the clip's attributes and status)."""
    shutil.rmtree(path, ignore_errors=True)
    n = len(frames["rgb"])
    small = {"valid": (np.random.default_rng(1).random((SIZE, SIZE)) > 0.1).astype(np.uint8),
             "frame_index": np.arange(n, dtype=np.int64), "pose": np.tile(np.eye(4), (n, 1, 1))}
    spent = {}
    with _direct_paths(direct):
        writer = Store(path, "a").begin_clip("c", {"dataset": "bench", "K": np.eye(3)})
        arrays = {name: writer.frame_array(name, shape, dtype, compress=compress)
                  for name, shape, dtype, compress in ARRAYS}
        for array in arrays.values():
            if array._files is None:
                raise SystemExit("the store's layout is not the one the direct writer handles: nothing to compare")
            if not direct:
                array._files = None  # FrameArrayWriter's path for layouts it cannot write directly
        for name, array in arrays.items():
            cpu, wall = time.process_time(), time.perf_counter()
            for frame in frames[name]:  # a shard is written as it fills (a last partial one at finish)
                array.append(frame)
            spent[name] = (time.process_time() - cpu, time.perf_counter() - wall)
        cpu, wall = time.process_time(), time.perf_counter()
        for name, values in small.items():
            writer.static_array(name, values)
        spent["small arrays"] = (time.process_time() - cpu, time.perf_counter() - wall)
        cpu, wall = time.process_time(), time.perf_counter()
        writer.finish({"fps": 25.0, "frozen": []})
        spent["finish"] = (time.process_time() - cpu, time.perf_counter() - wall)
    return spent


def metadata_calls(work: Path, repeats: int) -> dict[str, tuple[float, float]]:
    """CPU ms of one metadata write, {call: (direct, through Zarr)}, mean over `repeats`: a frame
    array's length (`grow_array` vs `array.resize`), and a clip's final attributes with its
    status (`set_group_attributes`, one write, vs `update_attributes` then the status, two).
    Raises SystemExit when the two ways leave different zarr.json files."""
    from prism.pipeline.zarr_metadata import grow_array, set_group_attributes

    attrs = {"dataset": "bench", "K": np.eye(3).tolist(), "status": "writing", "fps": 25.0}
    final = {"n_frames": 256, "frozen": [3, 4], "arrays": {"rgb": {"status": "complete"}}}
    nodes = {}
    for way in ("direct", "zarr"):
        group = zarr.open_group(str(work / f"{way}-meta.zarr"), mode="w").create_group("c", attributes=attrs)
        nodes[way] = group, group.create_array("rgb", shape=(0, SIZE, SIZE, 3), dtype=np.uint8,
                                               chunks=(1, SIZE, SIZE, 3), shards=(32, SIZE, SIZE, 3), fill_value=0)
    calls = {
        "length of a frame array": (lambda i: grow_array(nodes["direct"][1], 32 * (i + 1)),
                                    lambda i: nodes["zarr"][1].resize((32 * (i + 1), SIZE, SIZE, 3))),
        "clip attributes, status": (lambda i: set_group_attributes(nodes["direct"][0],
                                                                   {**attrs, **final, "status": "complete"}),
                                    lambda i: (nodes["zarr"][0].update_attributes(final),
                                               nodes["zarr"][0].attrs.__setitem__("status", "complete"))),
    }
    spent = {}
    for label, ways in calls.items():
        per_way = []
        for call in ways:
            cpu = time.process_time()
            for i in range(repeats):
                call(i)
            per_way.append((time.process_time() - cpu) * 1e3 / repeats)
        spent[label] = tuple(per_way)
    for path in ("c/zarr.json", "c/rgb/zarr.json"):
        if (work / "direct-meta.zarr" / path).read_bytes() != (work / "zarr-meta.zarr" / path).read_bytes():
            raise SystemExit(f"the direct metadata write of {path} differs from Zarr's")
    return spent


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=256, help="frames per array")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    frames = make_frames(args.frames)
    work = Path(tempfile.mkdtemp(prefix="shard-bench-"))
    try:
        write_clip(work / "direct.zarr", frames, direct=True)
        write_clip(work / "zarr.zarr", frames, direct=False)
        ours, theirs = _files(work / "direct.zarr" / "clips"), _files(work / "zarr.zarr" / "clips")
        if ours != theirs:
            raise SystemExit("the direct writer's files differ from Zarr's: " +
                             ", ".join(k for k in sorted(set(ours) | set(theirs)) if ours.get(k) != theirs.get(k)))
        times = {True: [], False: []}
        for _ in range(args.rounds):
            for direct in (True, False):
                times[direct].append(write_clip(work / f"{direct}.zarr", frames, direct))
        metadata = metadata_calls(work, repeats=100)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{platform.machine()}, {args.frames} frames an array at {SIZE}x{SIZE}, {args.rounds} rounds, "
          "files identical; median over rounds, CPU (all threads) / wall")
    print(f"  {'ms per frame':<24}{'direct':>18}{'through Zarr':>19}{'Zarr / direct':>17}")
    labels = {"rgb": "rgb (uint8 x3, raw)", "depth": "depth (float32, lz4)", "edge": "edge (uint8, lz4)"}
    rows = [(labels[name], [name], args.frames) for name in labels]
    rows.append(("all three", list(labels), 3 * args.frames))
    rows.append(("ms per clip", [], 0))
    rows += [("3 small arrays", ["small arrays"], 1), ("finish (lengths, attrs)", ["finish"], 1),
             ("whole clip", [*labels, "small arrays", "finish"], 1)]
    for label, steps, per in rows:
        if not steps:
            print(f"  {label}")
            continue
        row = {direct: [statistics.median(sum(r[k][i] for k in steps) for r in times[direct]) * 1e3 / per
                        for i in (0, 1)] for direct in (True, False)}
        (cpu, wall), (zcpu, zwall) = row[True], row[False]
        print(f"  {label:<24}{cpu:>8.3f} /{wall:>8.3f}{zcpu:>9.3f} /{zwall:>8.3f}"
              f"{zcpu / cpu:>9.2f}x /{zwall / wall:>5.2f}x")
    print("  ms per metadata write (CPU)")
    for label, (cpu, zcpu) in metadata.items():
        print(f"  {label:<24}{cpu:>18.3f}{zcpu:>19.3f}{zcpu / cpu:>9.2f}x")

if __name__ == "__main__":
    main()
