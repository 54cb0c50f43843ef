"""Training throughput: the step per preset, and the loader against a Monodepth2-style loader.

    python bench/train_step.py                     # CPU: fp32 eager step + loaders (a few minutes)
    python bench/train_step.py --device cuda       # GPU: {eager, compiled} x {fp32, bf16}, channels_last
    python bench/train_step.py --skip-step         # the loader comparison only
    options: [--batch 12] [--size 288] [--steps 2] [--warmup 1] [--presets baseline,dlpe,prism]
             [--modes eager-fp32,...] [--workers 0,2] [--loader-samples 96] [--repeats 3] [--json FILE]

Step: the trainer's step exactly as `prism.train.loop` runs it (the task's forward under autocast,
the finiteness check, backward, Adam), on a synthetic batch already on the device, for batch 12
at 288x288. `prism` is the stage-3 step (DepthNet frozen, edge-guided loss on). Each
configuration runs in a fresh process, so its peak memory is its own: on CUDA
`max_memory_allocated`, on the CPU the process's peak RSS (torch itself included).

Loader: samples/s of `ManifestDataset` + `collate` in a DataLoader with N workers (spawn, as the
trainer), against a loader written here the way Monodepth2's is, on the same frames: one JPEG
file per frame (written from the same store), PIL decode, the four LANCZOS resizes of each frame
(288, 144, 72, 36, each from the previous), and colour jitter drawn afresh for every frame at
every scale (brightness, contrast and saturation with PIL's ImageEnhance, hue by shifting H in
PIL's HSV, the four in a random order, as torchvision's ColorJitter does on PIL images), both
versions converted to float tensors, intrinsics per scale. Ours does its jitter on the device
inside the step; the row "ours + CPU jitter" adds `colour_jitter` on the CPU to show what that
costs where no GPU is. The two loaders run interleaved, best of --repeats, so load from other
processes hits both. Targets: ours >= 4x the baseline per worker; on a GPU, the loader with N
workers faster than the step.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

HERE = Path(__file__).resolve().parent
TARGET_LOADER_RATIO = 4.0
SCALES = 4


# --- the step -------------------------------------------------------------------------------------


def _synthetic_batch(batch: int, size: int, maps: tuple[str, ...], device: torch.device):
    from prism.train.data import Batch

    g = torch.Generator().manual_seed(0)
    low = torch.rand(batch * 3, 3, size // 16, size // 16, generator=g)
    frames = torch.nn.functional.interpolate(low, size=(size, size), mode="bilinear", align_corners=False)
    frames = (frames * 255).to(torch.uint8).view(batch, 3, 3, size, size)
    K = torch.tensor([[0.6 * size, 0, (size - 1) / 2], [0, 0.6 * size, (size - 1) / 2], [0, 0, 1]]).expand(batch, 3, 3)
    out = Batch(frames=frames, offsets=(-1, 0, 1),
                maps={m: torch.randint(0, 256, (batch, 3, size, size), generator=g, dtype=torch.uint8) for m in maps},
                valid=torch.ones(batch, 1, size, size, dtype=torch.uint8), K=K.contiguous(),
                index=torch.arange(batch))
    return out.to(device)


def _step_child(spec: dict[str, Any], queue) -> None:
    """One configuration in its own process: {preset, mode, batch, size, steps, warmup, device, threads}."""
    try:
        queue.put(_measure_step(**spec))
    except Exception as exc:  # reported in the table rather than killing the benchmark
        queue.put({"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"})


def _measure_step(preset: str, mode: str, batch: int, size: int, steps: int, warmup: int, device: str,
                  threads: int | None, channels_last: bool | None = None, compile_backend: str | None = None,
                  ddp: bool = False) -> dict[str, Any]:
    """Samples/s of the trainer's step for one configuration, warm-up steps excluded.

    Args:
        mode: "{eager,compiled}-{fp32,bf16}" (bf16: autocast, as `run.precision: bf16`).
        channels_last: the networks' memory format; None = as the loop does (on CUDA only).
        compile_backend: torch.compile's backend (None: inductor, as the loop); "eager" traces
            with Dynamo only (the CPU test, where inductor's code generation takes minutes).
        ddp: wrap the task in DistributedDataParallel as the loop does under torchrun; the
            process group is made from torchrun's environment.
    Returns:
        samples_per_s, step_s, warmup_s and peak_bytes (CUDA: max_memory_allocated over the timed
        steps; CPU: the process's peak RSS, torch itself included).
    """
    from prism.train.presets import preset_config
    from prism.train.task import DepthPoseTask

    if threads:
        torch.set_num_threads(threads)
    dev = torch.device(device)
    if ddp:
        import torch.distributed as dist

        if dev.type == "cuda":
            dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(dev)
        if not dist.is_initialized():
            dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    compiled, precision = mode.split("-")
    stage = "3" if preset == "prism" else "2"
    config = preset_config(preset)
    torch.manual_seed(0)
    task = DepthPoseTask(config, stage).to(dev)
    if channels_last if channels_last is not None else dev.type == "cuda":  # the loop: on CUDA
        task = task.to(memory_format=torch.channels_last)
    model = task
    if ddp:
        model = torch.nn.parallel.DistributedDataParallel(task, device_ids=[dev.index] if dev.type == "cuda" else None)
    if compiled == "compiled":
        model = torch.compile(model, **({"backend": compile_backend} if compile_backend else {}))
    optimizer = torch.optim.Adam(list(task.trainable_parameters()), lr=1e-4, foreach=True)
    params = [p for group in optimizer.param_groups for p in group["params"]]
    generators = (torch.Generator(device=dev if dev.type == "cuda" else "cpu").manual_seed(17),
                  torch.Generator().manual_seed(29))
    data = _synthetic_batch(batch, size, task.required_maps, dev)
    task.train()
    autocast = precision == "bf16"

    def step() -> None:
        # prism.train.loop's step: forward under autocast, backward, the gradients' norm, one
        # sync on the finiteness of loss and norm, Adam.
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=autocast):
            out = model(data, *generators)
        loss = out["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grads = [p.grad for p in params if p.grad is not None]
        norm = torch.nn.utils.get_total_norm(grads) if grads else torch.zeros((), device=loss.device)
        if not bool(torch.isfinite(loss.detach()) & torch.isfinite(norm)):
            raise RuntimeError("non-finite loss or gradients in the benchmark")
        optimizer.step()

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    start = time.perf_counter()
    for _ in range(warmup):
        step()
    sync()
    warmup_s = time.perf_counter() - start
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    start = time.perf_counter()
    for _ in range(steps):
        step()
    sync()
    elapsed = time.perf_counter() - start
    if dev.type == "cuda":
        peak = torch.cuda.max_memory_allocated(dev)
    else:
        from _memory import peak_rss_bytes

        peak = peak_rss_bytes()  # this process's own: ru_maxrss would include the parent's
    return {"preset": preset, "mode": mode, "device": str(dev), "samples_per_s": batch * steps / elapsed,
            "step_s": elapsed / steps, "warmup_s": warmup_s, "peak_bytes": peak}


def bench_steps(args) -> list[dict[str, Any]]:
    context = mp.get_context("spawn")
    rows = []
    for preset in args.presets:
        for mode in args.modes:
            spec = dict(preset=preset, mode=mode, batch=args.batch, size=args.size, steps=args.steps,
                        warmup=args.warmup, device=args.device, threads=args.threads)
            queue = context.Queue()
            child = context.Process(target=_step_child, args=(spec, queue))
            child.start()
            result = queue.get()
            child.join()
            row = {"preset": preset, "mode": mode, **result}
            rows.append(row)
            print(f"  step {preset:8s} {mode:14s} " + (row["error"] if "error" in row else
                  f"{row['samples_per_s']:7.2f} samples/s  {row['step_s']:7.2f} s/step  "
                  f"peak {row['peak_bytes'] / 2**30:5.2f} GiB"), flush=True)
    return rows


# --- the loaders ----------------------------------------------------------------------------------


def make_frames(root: Path, n_clips: int, n_frames: int, size: int, seed: int, jpeg: bool = True):
    """A store of Hyper-Kvasir-like frames with edge and lum maps, its triplet manifest, and (with
    `jpeg`) the same frames as one JPEG file per frame (the Monodepth2 layout)."""
    from _frames import bench_source

    from prism.manifests.schema import ClipEntry, Manifest, save_manifest, store_record
    from prism.pipeline.store import Store
    from PIL import Image

    store = Store(root / "bench.zarr", mode="a")
    K = np.array([[0.6 * size, 0, (size - 1) / 2], [0, 0.6 * size, (size - 1) / 2], [0, 0, 1]])
    clips, samples, jpeg_samples = {}, [], []
    for c in range(n_clips):
        clip_id = f"clip{c}"
        request = SimpleNamespace(n_frames=n_frames, size=(size, size), seed=seed + c)
        writer = store.begin_clip(clip_id, {"dataset": "synthetic", "K": K, "fps": 25.0, "source_hash": clip_id})
        arrays = {name: writer.frame_array(name, shape, np.uint8)
                  for name, shape in (("rgb", (size, size, 3)), ("edge", (size, size)), ("lum", (size, size)))}
        folder = root / "jpeg" / clip_id
        if jpeg:
            folder.mkdir(parents=True)
        for i, frame in enumerate(bench_source(request)):
            rgb = frame.rgb
            grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            arrays["rgb"].append(rgb)
            arrays["edge"].append(cv2.Canny(grey, 30, 90))
            arrays["lum"].append(cv2.GaussianBlur(grey, (0, 0), 3))
            if jpeg:
                Image.fromarray(rgb).save(folder / f"{i:06d}.jpg", quality=95)
        writer.static_array("valid", np.ones((size, size), np.uint8))
        writer.finish()
        clips[clip_id] = ClipEntry("synthetic", n_frames, tuple(tuple(r) for r in K.tolist()), 25.0)
        samples += [(clip_id, t) for t in range(1, n_frames - 1)]
        jpeg_samples += [(folder, t) for t in range(1, n_frames - 1)] if jpeg else []
    manifest = Manifest(kind="triplets", store_path=store.path.resolve(), **store_record(store, store.clip_ids(), ("rgb", "edge", "lum")),
                        frame_offsets=(-1, 0, 1), modalities=("rgb", "edge", "lum"), split="train", clips=clips,
                        samples=tuple(samples), created_with={"version": "bench", "command": "train_step", "options": {}})
    return save_manifest(manifest, root / "bench.json"), jpeg_samples, K


def _pil_jitter(image, rng: np.random.Generator):
    """Brightness, contrast, saturation in [0.8, 1.2] and hue in [-0.1, 0.1], in a random order
    (torchvision's ColorJitter on a PIL image, written here with PIL)."""
    from PIL import Image, ImageEnhance

    def hue(img, shift: float):
        h, s, v = img.convert("HSV").split()
        shifted = (np.asarray(h, np.uint8).astype(np.int16) + int(round(shift * 255))) % 256  # hue wraps around
        return Image.merge("HSV", (Image.fromarray(shifted.astype(np.uint8), "L"), s, v)).convert("RGB")

    ops = [
        lambda img: ImageEnhance.Brightness(img).enhance(rng.uniform(0.8, 1.2)),
        lambda img: ImageEnhance.Contrast(img).enhance(rng.uniform(0.8, 1.2)),
        lambda img: ImageEnhance.Color(img).enhance(rng.uniform(0.8, 1.2)),
        lambda img: hue(img, rng.uniform(-0.1, 0.1)),
    ]
    for i in rng.permutation(len(ops)):
        image = ops[i](image)
    return image


def _to_tensor(image) -> torch.Tensor:
    return torch.from_numpy(np.asarray(image, np.float32).transpose(2, 0, 1) / 255.0)


class MonodepthStyleDataset(Dataset):
    """The baseline: JPEG files, PIL decode, four chained LANCZOS scales, jitter per frame and scale."""

    def __init__(self, samples: list[tuple[Path, int]], K: np.ndarray, size: int, seed: int = 0):
        self.samples, self.K, self.size, self.seed = samples, K, size, seed

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        from PIL import Image

        folder, t = self.samples[index]
        rng = np.random.default_rng((self.seed, index))
        jitter = rng.random() < 0.5
        out: dict[str, torch.Tensor] = {}
        for offset in (-1, 0, 1):
            with Image.open(folder / f"{t + offset:06d}.jpg") as file:
                image = file.convert("RGB")
            out[f"color_{offset}_raw"] = _to_tensor(image)
            for scale in range(SCALES):
                side = self.size // 2**scale
                image = image.resize((side, side), Image.LANCZOS)  # each scale from the previous one
                out[f"color_{offset}_{scale}"] = _to_tensor(image)
                out[f"color_aug_{offset}_{scale}"] = _to_tensor(_pil_jitter(image, rng) if jitter else image)
        for scale in range(SCALES):
            K = np.eye(4, dtype=np.float32)
            K[:3, :3] = self.K / 2**scale
            K[2, 2] = 1.0
            out[f"K_{scale}"] = torch.from_numpy(K)
            out[f"inv_K_{scale}"] = torch.from_numpy(np.linalg.pinv(K))
        return out


def _loader_seconds(make_loader: Callable[[], DataLoader], after: Callable[[Any], None] | None = None) -> tuple[float, int]:
    """Wall seconds to iterate the loader once (worker start-up excluded: first batch untimed)."""
    loader = iter(make_loader())
    first = next(loader)
    if after:
        after(first)
    count, start = 0, time.perf_counter()
    for batch in loader:
        if after:
            after(batch)
        count += len(batch.index) if hasattr(batch, "index") else len(batch["K_0"])
    return time.perf_counter() - start, count


def bench_loaders(args, work: Path) -> list[dict[str, Any]]:
    from prism.train.augment import colour_jitter
    from prism.train.data import ManifestDataset, collate
    from prism.train.loaders import worker_init

    # Samples beyond the first batch are timed: one batch more than asked for.
    n_frames = args.loader_samples + args.batch + 2
    start = time.perf_counter()
    manifest, jpeg_samples, K = make_frames(work, 1, n_frames, args.size, args.seed)
    print(f"  {n_frames} frames at {args.size}x{args.size} written to the store and as JPEG files "
          f"({time.perf_counter() - start:.1f} s)", flush=True)
    # One thread here, as in each DataLoader worker: workers 0 is then "per worker" for both loaders.
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    ours_rgb = ManifestDataset(manifest, maps=())
    ours_maps = ManifestDataset(manifest, maps=("edge", "lum"))
    baseline = MonodepthStyleDataset(jpeg_samples, K, args.size)
    jitter_generator = torch.Generator().manual_seed(0)

    def cpu_jitter(batch) -> None:
        colour_jitter(batch.frames.float().div_(255.0), jitter_generator)

    def loader(dataset, workers: int, ours: bool) -> Callable[[], DataLoader]:
        return lambda: DataLoader(dataset, batch_size=args.batch, shuffle=False, num_workers=workers,
                                  collate_fn=collate if ours else None, drop_last=True,
                                  worker_init_fn=worker_init if workers else None,
                                  multiprocessing_context="spawn" if workers else None)

    rows = []
    for workers in args.workers:
        candidates = {
            "monodepth2-style (baseline)": (loader(baseline, workers, False), None),
            "ours, rgb (baseline preset)": (loader(ours_rgb, workers, True), None),
            "ours, rgb+edge+lum (prism)": (loader(ours_maps, workers, True), None),
            "ours, rgb+edge+lum + CPU jitter": (loader(ours_maps, workers, True), cpu_jitter),
        }
        best: dict[str, float] = {}
        for _ in range(args.repeats):  # interleaved: a busy moment slows every candidate alike
            for name, (make, after) in candidates.items():
                seconds, count = _loader_seconds(make, after)
                best[name] = max(best.get(name, 0.0), count / seconds)
        for name, rate in best.items():
            rows.append({"loader": name, "workers": workers, "samples_per_s": rate,
                         "per_worker": rate / max(workers, 1), "ratio": rate / best["monodepth2-style (baseline)"]})
            print(f"  loader {name:34s} workers {workers}: {rate:8.1f} samples/s", flush=True)
    return rows


# --- report ---------------------------------------------------------------------------------------


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{os.cpu_count()} CPU cores ({cpu}), {gpu}, torch {torch.__version__}, torch threads {torch.get_num_threads()}"


def report(steps: list[dict], loaders: list[dict], args) -> str:
    lines = []
    if steps:
        lines += [f"Step, batch {args.batch} at {args.size}x{args.size}, {args.steps} timed steps after "
                  f"{args.warmup} warm-up, device {args.device}:", "",
                  f"| preset | mode | samples/s | s/step | peak memory | warm-up s | vs {args.modes[0]} |",
                  "|---|---|---|---|---|---|---|"]
        reference = {r["preset"]: r for r in steps if r["mode"] == args.modes[0] and "error" not in r}
        memory = "GPU allocated" if args.device.startswith("cuda") else "process RSS"
        for r in steps:
            if "error" in r:
                lines.append(f"| {r['preset']} | {r['mode']} | failed: {r['error']} | | | | |")
                continue
            ref = reference.get(r["preset"])
            ratio = f"{r['samples_per_s'] / ref['samples_per_s']:.2f}x" if ref else "-"
            lines.append(f"| {r['preset']} | {r['mode']} | {r['samples_per_s']:.2f} | {r['step_s']:.2f} | "
                         f"{r['peak_bytes'] / 2**30:.2f} GiB ({memory}) | {r['warmup_s']:.1f} | {ratio} |")
        lines.append("")
    if loaders:
        lines += [f"Loader, batch {args.batch}, {args.loader_samples} timed samples, best of {args.repeats} "
                  "interleaved runs:", "",
                  "| loader | workers | samples/s | per worker | vs baseline | target |", "|---|---|---|---|---|---|"]
        for r in loaders:
            if r["loader"].startswith("monodepth2"):
                target = ""
            elif r["loader"].endswith("CPU jitter"):
                target = "- (for reference: training jitters on the device)"
            else:
                target = f">= {TARGET_LOADER_RATIO:.0f}x: " + ("met" if r["ratio"] >= TARGET_LOADER_RATIO else "MISSED")
            lines.append(f"| {r['loader']} | {r['workers']} | {r['samples_per_s']:.1f} | {r['per_worker']:.1f} | "
                         f"{r['ratio']:.2f}x | {target} |")
        lines.append("")
        gpu_steps = [r for r in steps if "error" not in r and args.device.startswith("cuda")]
        if gpu_steps:
            fastest = max(gpu_steps, key=lambda r: r["samples_per_s"])
            ours = [r for r in loaders if r["loader"] == "ours, rgb+edge+lum (prism)"]
            best_loader = max(ours, key=lambda r: r["samples_per_s"])
            verdict = "met" if best_loader["samples_per_s"] > fastest["samples_per_s"] else "MISSED"
            lines.append(f"Loader vs step on the GPU: {best_loader['samples_per_s']:.1f} samples/s with "
                         f"{best_loader['workers']} workers vs the fastest step ({fastest['preset']} {fastest['mode']}) "
                         f"{fastest['samples_per_s']:.1f} samples/s: {verdict}")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    parser.add_argument("--batch", type=int, default=12)
    parser.add_argument("--size", type=int, default=288)
    parser.add_argument("--steps", type=int, default=2, help="timed steps per configuration (default 2)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps first (compilation happens here)")
    parser.add_argument("--presets", default="baseline,dlpe,prism", help="prism = the stage-3 step")
    parser.add_argument("--modes", default=None,
                        help="comma list of {eager,compiled}-{fp32,bf16}; default eager-fp32 on the CPU, "
                             "all four on CUDA")
    parser.add_argument("--workers", default="0,2", help="loader worker counts (default 0,2)")
    parser.add_argument("--loader-samples", type=int, default=96)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch threads in the step processes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-step", action="store_true")
    parser.add_argument("--skip-loader", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    args = parser.parse_args()
    if args.device == "auto":
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error("--device cuda asked for but no CUDA device is available")
    on_gpu = args.device.startswith("cuda")
    args.modes = (args.modes.split(",") if args.modes else
                  ["eager-fp32", "eager-bf16", "compiled-fp32", "compiled-bf16"] if on_gpu else ["eager-fp32"])
    args.presets = args.presets.split(",")
    args.workers = [int(w) for w in args.workers.split(",")]
    print(f"machine: {machine()}", flush=True)
    steps = [] if args.skip_step else bench_steps(args)
    work = Path(tempfile.mkdtemp(prefix="prism-bench-train-"))
    try:
        loaders = [] if args.skip_loader else bench_loaders(args, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print()
    print(report(steps, loaders, args))
    if args.json:
        args.json.write_text(json.dumps({"steps": steps, "loaders": loaders}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
