"""Ingest benchmark: ratios measured side by side in one run, on a synthetic Hyper-Kvasir-like set.

    python bench/ingest.py [--clips 4] [--frames 250] [--repeat 3] [--work DIR] [--h264] [--no-hd] [--lowres]

Measures, on the same 720x576 AVI files (MPEG-4 Part 2, yuv420p, about 15 Mbit/s: the sensor
noise of the synthetic frames) and on an EndoMapper-like HD set (2 clips x 200 frames at
1440x1080, 50 fps MPEG-4 `.mov`, Kannala-Brandt calibration; `--no-hd` leaves it out), wall time
and CPU time (all threads of this process and its finished worker processes: getrusage), and
checks (issue 21; "met"/"missed" printed and in the JSON's `checks`):
- CPU: ingest `--workers 1 --threads 1` (one decoder thread, stages overlapped on threads, as
  the CLI runs it) CPU-seconds per stored frame over decode-only's CPU-seconds per frame on the
  same files with one decoder thread (PyAV, `thread_type` AUTO, `thread_count` 1, no
  conversion): target <= 2.0x on the 720x576 set, <= 1.5x on the HD set. CPU time is what a
  job costs whatever else runs on the machine; wall time is not;
- scaling: `--workers 2` vs `--workers 1`, both `--threads 1` (one decoder thread per job, no
  over-subscription; the pool's start-up included): wall-time ratio, target >= 1.7x. A wall
  figure: load from elsewhere lowers it. Printed beside it (info): the pool's start-up, the
  bound `min(2, cores) / cores one worker keeps busy`, and the same pair with each job's stages
  one after another (`overlap=False`: one core a job);
- the reference preparation (cv2.VideoCapture decode, every frame written as JPEG, re-read,
  centre-cropped and resized to 576 then 288, written as JPEG again, re-read, cv2.undistort per
  frame, written as PNG): target: ingest >= 3x faster end to end;
- peak memory (max RSS of a fresh process) ingesting one clip 10x longer than another:
  target <= 1.2x;
- info: ingest `--workers 1` with its default threads (FFmpeg's choice) against decode-only
  with the same thread settings, wall time, on both sets; with `--h264`, the same on the SD set
  re-encoded as H.264 (libx264, crf 18): Hyper-Kvasir does not document its codec; with
  `--lowres`, one-thread decoding at half resolution (FFmpeg's `lowres`) against full.

Runs are interleaved (a burst of load elsewhere hits every variant alike) and each figure is the
median of `--repeat` runs; the load average before and after is printed. Results are printed and
written as JSON to bench/out/ingest.json. Timings are this machine's; the ratios are what to
compare.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import resource
import statistics

import av
import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._frames import bench_source  # noqa: E402
from prism.datasets.registry import enumerate_dataset  # noqa: E402
from prism.datasets.synthetic.writers import write_dataset  # noqa: E402
from prism.datasets.hyperkvasir import hyperkvasir_default_camera, paper_target_pinhole
from prism.pipeline.ingest import IngestOptions, decoder_threads, run_ingest  # noqa: E402

SIZE = (720, 576)
#: EndoMapper's frame size, for `--hd`.
HD_SIZE = (1440, 1080)


def _videos(root: Path) -> list[Path]:
    return sorted(root.rglob("*.avi"))


def _cpu_seconds() -> float:
    """CPU time of this process's threads and of its finished children (pool workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def decode_only(videos: list[Path], rgb: bool, threads: int, lowres: int = 0) -> tuple[int, float, float]:
    """(frames, wall seconds, CPU seconds) of decoding every video, as ingest's decoder does;
    `lowres` k > 0: FFmpeg's reduced-resolution decoding (width and height / 2**k; MJPEG and
    MPEG-4 Part 2 support it), which ingest does not use (measured with `--lowres`)."""
    start, cpu, n = time.perf_counter(), _cpu_seconds(), 0
    for path in videos:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            stream.codec_context.thread_count = threads
            if lowres:
                stream.codec_context.options = {"lowres": str(lowres)}
            for frame in container.decode(stream):
                if rgb:
                    frame.to_ndarray(format="rgb24", threads=1)
                n += 1
    return n, time.perf_counter() - start, _cpu_seconds() - cpu


def ingest_once(root: Path, store: Path, workers: int, threads: int | None = None,
                overlap: bool = True, dataset: str = "hyperkvasir") -> tuple[int, float, float]:
    shutil.rmtree(store, ignore_errors=True)
    sources, _ = enumerate_dataset(dataset, root)
    start, cpu = time.perf_counter(), _cpu_seconds()
    summary = run_ingest(sources, store, IngestOptions(size=288), workers=workers, threads=threads, overlap=overlap)
    seconds, cpu = time.perf_counter() - start, _cpu_seconds() - cpu
    if not summary.ok:
        raise SystemExit(f"ingest failed: {[r.message for r in summary.results if r.status != 'ingested']}")
    return summary.frames, seconds, cpu


def transcode_h264(source_root: Path, target_root: Path, crf: int = 18) -> list[Path]:
    """A copy of the Hyper-Kvasir-like tree with every video re-encoded as H.264 (libx264, `crf`,
    preset medium) in the same file names: how much the codec moves the decode-only ratio."""
    if not target_root.exists():
        tmp_root = target_root.with_name(target_root.name + ".partial")
        shutil.rmtree(tmp_root, ignore_errors=True)
        shutil.copytree(source_root, tmp_root)
        for path in _videos(tmp_root):
            encoded = path.with_name(path.stem + ".h264.avi")
            with av.open(str(path)) as source, av.open(str(encoded), "w") as target:
                stream = target.add_stream("libx264", rate=source.streams.video[0].average_rate)
                stream.width, stream.height = SIZE
                stream.pix_fmt = "yuv420p"
                stream.options = {"crf": str(crf), "preset": "medium"}
                for frame in source.decode(video=0):
                    frame.pts = None
                    for packet in stream.encode(frame):
                        target.mux(packet)
                for packet in stream.encode():
                    target.mux(packet)
            encoded.replace(path)
        tmp_root.rename(target_root)
    return _videos(target_root)


def _raise_failure(args: tuple, result, failure: str | None) -> None:
    if failure is not None:
        raise SystemExit(f"pool start-up: {failure}")


def pool_startup(workers: int) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of starting `workers` ingest worker processes as `run_ingest`
    does (the pool's spawn and worker set-up, importing ingest) and stopping them, with no clip."""
    from prism.core import worker_pool
    from prism.pipeline import ingest

    start, cpu = time.perf_counter(), _cpu_seconds()
    worker_pool.run_in_pool(ingest.decoder_threads, [(k,) for k in range(1, workers + 1)], workers,
                            on_done=_raise_failure)
    return time.perf_counter() - start, _cpu_seconds() - cpu


def reference_preparation(videos: list[Path], work: Path) -> tuple[int, float]:
    """The usual preparation scripts: JPEG round trips and cv2.undistort on every frame."""
    camera = hyperkvasir_default_camera(288)
    target = paper_target_pinhole(288)
    start, n = time.perf_counter(), 0
    for path in videos:
        folder = work / path.stem
        for sub in ("raw", "resized", "undistorted"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        capture = cv2.VideoCapture(str(path))
        k = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            cv2.imwrite(str(folder / "raw" / f"{k:06d}.jpg"), frame)
            k += 1
        capture.release()
        for i in range(k):
            image = cv2.imread(str(folder / "raw" / f"{i:06d}.jpg"))
            h, w = image.shape[:2]
            side = min(h, w)
            crop = image[(h - side) // 2:(h - side) // 2 + side, (w - side) // 2:(w - side) // 2 + side]
            crop = cv2.resize(cv2.resize(crop, (576, 576)), (288, 288))
            cv2.imwrite(str(folder / "resized" / f"{i:06d}.jpg"), crop)
            again = cv2.imread(str(folder / "resized" / f"{i:06d}.jpg"))
            undistorted = cv2.undistort(again, camera.K, camera.dist_coeffs, None, target.K)
            cv2.imwrite(str(folder / "undistorted" / f"{i:06d}.png"), undistorted)
        n += k
    return n, time.perf_counter() - start


def thread_cpu(root: Path, store: Path, threads: int | None = None, interval: float = 0.005) -> dict[str, float]:
    """CPU ms per frame of each thread of an in-process `--workers 1 --threads threads` ingest
    (None: its default; Linux: sampled from
    /proc/self/task; the sampler's own thread left out), by thread name; {} elsewhere.

    The busiest thread bounds how fast one worker can go whatever the cores; total / busiest is
    how many cores one worker can keep busy, which is what a second worker competes with."""
    import threading

    if not Path("/proc/self/task").is_dir():
        return {}
    tick = os.sysconf("SC_CLK_TCK")
    cpu: dict[str, tuple[str, float]] = {}
    names: dict[str, str] = {}
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            for thread in threading.enumerate():
                names[str(thread.native_id)] = thread.name.split(" (")[0]
            for tid in os.listdir("/proc/self/task"):
                try:
                    stat = Path(f"/proc/self/task/{tid}/stat").read_text()
                    comm = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
                except OSError:  # the thread ended
                    continue
                fields = stat[stat.rindex(")") + 2:].split()
                cpu[tid] = (comm, (int(fields[11]) + int(fields[12])) / tick)
            time.sleep(interval)

    shutil.rmtree(store, ignore_errors=True)
    sources, _ = enumerate_dataset("hyperkvasir", root)
    sampler = threading.Thread(target=sample, name="sampler", daemon=True)
    sampler.start()
    time.sleep(10 * interval)
    before = {tid: seconds for tid, (_, seconds) in cpu.items()}
    summary = run_ingest(sources, store, IngestOptions(size=288), workers=1, threads=threads)
    time.sleep(10 * interval)
    stop.set()
    sampler.join()
    by_name: dict[str, float] = {}
    for tid, (comm, seconds) in cpu.items():
        name = names.get(tid, comm)
        if name != "sampler":
            by_name[name] = by_name.get(name, 0.0) + 1e3 * (seconds - before.get(tid, 0.0)) / summary.frames
    return dict(sorted(((k, v) for k, v in by_name.items() if v >= 0.01), key=lambda kv: -kv[1]))


def stage_breakdown(video: Path, work: Path) -> dict[str, float]:
    """CPU ms per frame of each ingest stage, run one after another on one video (no overlap)."""
    from prism.datasets.hyperkvasir import default_camera
    from prism.core.frames import center_square_crop, plan_frames
    from prism.core.decode import Yuv420
    from prism.pipeline.ingest import is_repeat
    from prism.pipeline.store import Store
    from prism.pipeline.valid_mask import ValidMaskAccumulator

    store_path = work / "stages.zarr"
    shutil.rmtree(store_path, ignore_errors=True)
    writer = Store(store_path, "a").begin_clip("x", {})
    rgb_out = writer.frame_array("rgb", (288, 288, 3), np.uint8, compress=False)  # as ingest stores colour
    plan = plan_frames(*SIZE, center_square_crop(*SIZE), 288, default_camera(*SIZE), paper_target_pinhole(288))
    mask = ValidMaskAccumulator(288, 288)
    # As ingest: a 4:2:0 frame's planes are cropped, undistorted and resized, then converted to RGB.
    cpu = dict.fromkeys(("decode", "planes", "crop_undistort_resize_to_rgb", "frozen_and_mask", "store_write"), 0.0)
    previous, n = None, 0
    threads_before = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as ingest runs OpenCV
    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        # One decoder thread: FFmpeg's threads would decode ahead in the background and their
        # CPU time would land in whichever stage is being timed.
        stream.thread_type = "AUTO"
        stream.codec_context.thread_count = 1
        frames = container.decode(stream)
        while True:
            t0 = time.process_time()
            frame = next(frames, None)
            if frame is None:
                break
            t1 = time.process_time()
            yuv = Yuv420.of(frame)
            t2 = time.process_time()
            out = plan.rgb_from_yuv(yuv) if yuv is not None else plan.rgb(frame.to_ndarray(format="rgb24", threads=1))
            t3 = time.process_time()
            if previous is None or not is_repeat(previous, out):
                mask.add(out)
            previous = out
            t4 = time.process_time()
            rgb_out.append(out)
            t5 = time.process_time()
            for key, dt in zip(cpu, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                cpu[key] += dt
            n += 1
    cv2.setNumThreads(threads_before)
    t = time.process_time()
    writer.finish({})
    cpu["store_write"] += time.process_time() - t
    return {key: 1e3 * value / n for key, value in cpu.items()}


_MEMORY_SCRIPT = """
import sys
sys.path.insert(0, sys.argv[3])
from bench._memory import peak_rss_bytes
from prism.datasets.registry import enumerate_dataset
from prism.pipeline.ingest import IngestOptions, run_ingest
sources, _ = enumerate_dataset("hyperkvasir", sys.argv[1])
summary = run_ingest(sources, sys.argv[2], IngestOptions(size=288), workers=1)
assert summary.ok, summary.results
print(peak_rss_bytes() // 1024, summary.frames)
"""


def peak_memory_kb(root: Path, store: Path) -> tuple[int, int]:
    shutil.rmtree(store, ignore_errors=True)
    done = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(root), str(store),
                           str(Path(__file__).resolve().parents[1])], capture_output=True,
                          text=True, check=True)
    kb, frames = done.stdout.split()
    return int(kb), int(frames)


#: Issue 21's targets: (value key, comparison, bound).
TARGETS = {
    "ingest_cpu_vs_decode_only_cpu_t1": ("<=", 2.0),
    "ingest_cpu_vs_decode_only_cpu_t1_hd": ("<=", 1.5),
    "speedup_workers_2_vs_1_t1": (">=", 1.7),
    "speedup_vs_reference": (">=", 3.0),
    "memory_long_vs_short": ("<=", 1.2),
}

#: What each ratio is, printed beside it.
LABELS = {
    "ingest_cpu_vs_decode_only_cpu_t1": "CPU/frame, one decoder thread, 720x576",
    "ingest_cpu_vs_decode_only_cpu_t1_hd": "CPU/frame, one decoder thread, 1440x1080",
    "speedup_workers_2_vs_1_t1": "wall, --threads 1 both",
    "speedup_vs_reference": "wall",
    "memory_long_vs_short": "peak RSS",
    "speedup_workers_2_vs_1_t1_bound": "info: min(2, cores) / cores one --threads 1 worker keeps busy",
    "speedup_workers_2_vs_1_t1_less_pool_startup": "info: the pool's start-up taken off --workers 2",
    "speedup_workers_2_vs_1_serial": "info: --threads 1, stages one after another",
    "ingest_time_vs_decode_only": "info: wall, FFmpeg's threads both, 720x576",
    "ingest_time_vs_decode_only_hd": "info: wall, FFmpeg's threads both, 1440x1080",
    "ingest_cpu_vs_decode_only_cpu": "info: CPU/frame, FFmpeg's threads both, 720x576",
    "ingest_cpu_vs_decode_only_cpu_hd": "info: CPU/frame, FFmpeg's threads both, 1440x1080",
    "ingest_time_vs_decode_only_h264": "info: wall, the 720x576 set as H.264",
    "decode_cpu_lowres_vs_full": "info: CPU/frame, one thread, half-resolution decode, 720x576",
    "decode_cpu_lowres_vs_full_hd": "info: CPU/frame, one thread, half-resolution decode, 1440x1080",
}


def check(ratios: dict[str, float]) -> dict[str, dict]:
    """{ratio: {value, target, met}} for the targets among `ratios` (a missing set: not run)."""
    checks = {}
    for key, (op, bound) in TARGETS.items():
        if key in ratios:
            value = ratios[key]
            checks[key] = {"value": value, "target": f"{op} {bound}",
                           "met": bool(value <= bound if op == "<=" else value >= bound)}
    return checks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clips", type=int, default=4)
    parser.add_argument("--frames", type=int, default=250)
    parser.add_argument("--memory-frames", type=int, default=150, help="frames of the short clip (the long: 10x)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    parser.add_argument("--h264", action="store_true",
                        help="also time decode-only and ingest on an H.264 copy of the set (info)")
    parser.add_argument("--lowres", action="store_true",
                        help="also time one-thread decoding at half resolution (FFmpeg's lowres 1; info)")
    parser.add_argument("--hd", action=argparse.BooleanOptionalAction, default=True,
                        help="also measure the EndoMapper-like set at 1440x1080 (its CPU target; default: on)")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="prism-bench-ingest-"))
    work.mkdir(parents=True, exist_ok=True)
    raw = work / "hk"
    if not raw.exists():
        print(f"writing {args.clips} clips x {args.frames} frames at {SIZE[0]}x{SIZE[1]} to {raw} ...", flush=True)
        write_dataset("hyperkvasir", raw, args.clips, args.frames, SIZE, seed=0, source=bench_source)
    videos = _videos(raw)
    results: dict = {"cpus": os.cpu_count(), "clips": len(videos), "frame_size": list(SIZE), "stored_size": 288,
                     "load_average_before": list(os.getloadavg())}

    # Interleaved repeats, the median of each: a burst of load elsewhere on the machine hits all
    # measurements alike instead of one of them.
    w1_threads = decoder_threads(1)
    variants = {
        "decode_only": lambda: decode_only(videos, rgb=False, threads=w1_threads),
        "decode_only_t1": lambda: decode_only(videos, rgb=False, threads=1),
        "ingest_w1": lambda: ingest_once(raw, work / "w1.zarr", 1),
        "ingest_w1_t1": lambda: ingest_once(raw, work / "w1.zarr", 1, threads=1),
        "ingest_w2_t1": lambda: ingest_once(raw, work / "w2.zarr", 2, threads=1),
        "ingest_w1_serial": lambda: ingest_once(raw, work / "w1.zarr", 1, threads=1, overlap=False),
        "ingest_w2_serial": lambda: ingest_once(raw, work / "w2.zarr", 2, threads=1, overlap=False),
    }
    if args.lowres:
        variants["decode_only_t1_lowres"] = lambda: decode_only(videos, rgb=False, threads=1, lowres=1)
    if args.h264:
        h264_root = work / "hk_h264"
        print(f"re-encoding the set as H.264 into {h264_root} ...", flush=True)
        h264_videos = transcode_h264(raw, h264_root)
        variants["decode_only_h264"] = lambda: decode_only(h264_videos, rgb=False, threads=w1_threads)
        variants["ingest_w1_h264"] = lambda: ingest_once(h264_root, work / "w1_h264.zarr", 1)
    if args.hd:
        hd_root = work / "endomapper_hd"
        if not hd_root.exists():
            print(f"writing 2 clips x 200 frames at {HD_SIZE[0]}x{HD_SIZE[1]} to {hd_root} ...", flush=True)
            write_dataset("endomapper", hd_root, 2, 200, HD_SIZE, seed=0, source=bench_source)
        hd_videos = sorted(hd_root.rglob("*.mov"))
        variants["decode_only_hd"] = lambda: decode_only(hd_videos, rgb=False, threads=w1_threads)
        variants["decode_only_t1_hd"] = lambda: decode_only(hd_videos, rgb=False, threads=1)
        if args.lowres:
            variants["decode_only_t1_lowres_hd"] = lambda: decode_only(hd_videos, rgb=False, threads=1, lowres=1)
        variants["ingest_w1_hd"] = lambda: ingest_once(hd_root, work / "w1_hd.zarr", 1, dataset="endomapper")
        variants["ingest_w1_t1_hd"] = lambda: ingest_once(hd_root, work / "w1_hd.zarr", 1, threads=1,
                                                          dataset="endomapper")
    timings: dict[str, list[tuple[int, float, float]]] = {k: [] for k in variants}
    for _ in range(args.repeat):
        for key, run in variants.items():
            timings[key].append(run())
    results["runs"] = {k: [{"frames": n, "seconds": t, "cpu_seconds": c} for n, t, c in runs]
                       for k, runs in timings.items()}
    for key, runs in timings.items():
        results[f"{key}_fps"] = statistics.median(n / t for n, t, _ in runs)
        results[f"{key}_cpu_ms_per_frame"] = statistics.median(1e3 * c / n for n, _, c in runs)
        results[f"{key}_cores_busy"] = statistics.median(c / t for _, t, c in runs)
    results["frames"] = timings["ingest_w1"][0][0]
    startups = [pool_startup(2) for _ in range(args.repeat)]
    results["pool_startup_2_workers"] = {"seconds": statistics.median(t for t, _ in startups),
                                         "cpu_seconds": statistics.median(c for _, c in startups)}
    results["cpu_ms_per_frame"] = stage_breakdown(videos[0], work)
    results["w1_t1_thread_cpu_ms_per_frame"] = threads = thread_cpu(raw, work / "w1.zarr", threads=1)
    # How many cores one `--threads 1` worker can keep busy (total / busiest thread): a figure
    # of the job, not of the load elsewhere, unlike its CPU over wall time.
    results["w1_t1_parallelism"] = sum(threads.values()) / max(threads.values()) if threads else float("nan")
    shutil.rmtree(work / "reference", ignore_errors=True)
    n, t = reference_preparation(videos, work / "reference")
    results["reference_fps"] = n / t

    short, long_ = work / "mem_short", work / "mem_long"
    for folder, frames in ((short, args.memory_frames), (long_, 10 * args.memory_frames)):
        if not folder.exists():
            print(f"writing a clip of {frames} frames for the memory check ...", flush=True)
            write_dataset("hyperkvasir", folder, 1, frames, SIZE, seed=1, source=bench_source)
    kb_short, f_short = peak_memory_kb(short, work / "m1.zarr")
    kb_long, f_long = peak_memory_kb(long_, work / "m2.zarr")
    results.update(memory_short_mb=kb_short / 1024, memory_long_mb=kb_long / 1024,
                   memory_frames=[f_short, f_long])
    results["load_average_after"] = list(os.getloadavg())

    cpus = os.cpu_count() or 1
    fps, cpu_ms = (lambda key: results[f"{key}_fps"]), (lambda key: results[f"{key}_cpu_ms_per_frame"])
    w2_seconds_less_startup = results["frames"] / fps("ingest_w2_t1") - results["pool_startup_2_workers"]["seconds"]
    ratios = {
        "ingest_cpu_vs_decode_only_cpu_t1": cpu_ms("ingest_w1_t1") / cpu_ms("decode_only_t1"),
        "speedup_workers_2_vs_1_t1": fps("ingest_w2_t1") / fps("ingest_w1_t1"),
        "speedup_workers_2_vs_1_t1_bound": min(2, cpus) / min(cpus, results["w1_t1_parallelism"]),
        "speedup_workers_2_vs_1_t1_less_pool_startup": results["frames"] / w2_seconds_less_startup
        / fps("ingest_w1_t1"),
        "speedup_workers_2_vs_1_serial": fps("ingest_w2_serial") / fps("ingest_w1_serial"),
        "speedup_vs_reference": fps("ingest_w1") / results["reference_fps"],
        "memory_long_vs_short": kb_long / kb_short,
        "ingest_time_vs_decode_only": fps("decode_only") / fps("ingest_w1"),
        "ingest_cpu_vs_decode_only_cpu": cpu_ms("ingest_w1") / cpu_ms("decode_only"),
    }
    if args.hd:
        ratios["ingest_cpu_vs_decode_only_cpu_t1_hd"] = cpu_ms("ingest_w1_t1_hd") / cpu_ms("decode_only_t1_hd")
        ratios["ingest_time_vs_decode_only_hd"] = fps("decode_only_hd") / fps("ingest_w1_hd")
        ratios["ingest_cpu_vs_decode_only_cpu_hd"] = cpu_ms("ingest_w1_hd") / cpu_ms("decode_only_hd")
    for suffix in ("", "_hd"):
        if f"decode_only_t1_lowres{suffix}" in variants:
            ratios[f"decode_cpu_lowres_vs_full{suffix}"] = (cpu_ms(f"decode_only_t1_lowres{suffix}")
                                                          / cpu_ms(f"decode_only_t1{suffix}"))
    if args.h264:
        ratios["ingest_time_vs_decode_only_h264"] = fps("decode_only_h264") / fps("ingest_w1_h264")
    results["ratios"] = ratios
    results["checks"] = checks = check(ratios)
    before, after = results["load_average_before"][0], results["load_average_after"][0]
    print(f"\n{results['frames']} frames of {SIZE[0]}x{SIZE[1]} -> 288x288, {cpus} CPU(s), "
          f"load average {before:.1f} before and {after:.1f} after the run; medians of {args.repeat} "
          "interleaved runs")
    for key in variants:
        print(f"  {key + '_fps':24s} {fps(key):8.1f} frames/s   CPU {cpu_ms(key):5.2f} ms/frame   "
              f"cores busy {results[key + '_cores_busy']:4.2f}")
    print(f"  {'reference_fps':24s} {results['reference_fps']:8.1f} frames/s")
    startup = results["pool_startup_2_workers"]
    print(f"  pool start-up, 2 workers: {startup['seconds']:.2f} s wall, {startup['cpu_seconds']:.2f} s CPU "
          f"({1e3 * startup['cpu_seconds'] / results['frames']:.2f} ms per frame of this set)")
    print(f"  peak memory: {results['memory_short_mb']:.0f} MB ({f_short} frames), "
          f"{results['memory_long_mb']:.0f} MB ({f_long} frames)")
    print("  CPU ms per frame by thread, --workers 1 --threads 1: " + ", ".join(
        f"{k} {v:.2f}" for k, v in threads.items()) + f" -> one worker can keep {results['w1_t1_parallelism']:.1f} "
        "cores busy")
    print("  CPU ms per frame by stage (one after another, one decoder thread): " + ", ".join(
        f"{k} {v:.2f}" for k, v in results["cpu_ms_per_frame"].items()))
    for key, value in ratios.items():
        verdict = (f"target {checks[key]['target']}: {'met' if checks[key]['met'] else 'missed'}"
                   if key in checks else "")
        print(f"  {key:44s} {value:6.2f}   {verdict:20s} ({LABELS[key]})")
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    (out / "ingest.json").write_text(json.dumps(results, indent=2))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
