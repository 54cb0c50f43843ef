"""The GPU figures in one run (issue 21): the train step, the loader against it, the learned maps
and DDP on one GPU, printed as one table and written as JSON.

    bash bench/gpu.sh                    # a machine with a GPU: these defaults, < 8 min on one H100
    python bench/gpu.py [--device auto|cuda|cpu] [--json FILE] [--budget-s 420] [--workers N]
                        [--only step,loader,maps,ddp,compile] [--presets baseline,dlpe,prism]
    python bench/gpu.py --tiny           # CPU, batch 2 at 64 px, 1-2 steps each (the test runs it)

The JSON goes to --json, by default $OUT/gpu.json where $OUT is set (the device tool brings back
the files under it), else bench/gpu-results.json. Sections (defaults: batch 12 at 288x288):

* step: `train_step._measure_step`, the trainer's step as `prism.train.loop` runs it (the task's
  forward under autocast, backward, the gradients' norm, the one finiteness sync, Adam) on a
  synthetic batch already on the device; presets baseline, dlpe and prism (the stage-3 step:
  DepthNet frozen, edge-guided loss on); variants eager fp32, bf16 autocast, bf16 +
  channels_last (what `prism-train` runs on CUDA by default) and that plus torch.compile
  (`run.compile: true`). samples/s over --steps timed steps after --warmup untimed ones
  (compilation happens in those); peak memory is `torch.cuda.max_memory_allocated` over the
  timed steps (on the CPU, the process's peak RSS so far).
* loader: the trainer's own DataLoader (`loaders.stage_loader`: ManifestDataset, collate, pinned
  memory, spawned workers, one core left to the main process by default) over a store and
  triplet manifest written here (`train_step.make_frames`: Hyper-Kvasir-like frames with Canny
  edges and blurred luminance, stored at the network's size) delivering preset dlpe's inputs
  (rgb + edge + lum, the most any preset reads), alone; then `Trainer.run` itself on that
  manifest for --loader-warmup + --loader-steps steps, its samples/s read from its own train
  records after the warm-up, GPU utilisation sampled meanwhile (torch.cuda.utilization where
  pynvml is importable, else `nvidia-smi -lms`). The step waits for data when the trainer falls
  more than 10% short of the step alone (same preset, the variant the trainer runs on the device)
  or the loader alone is slower than the step.
* maps: `edgenet_maps` and `lumnet_maps`, what `prism-data maps` calls per batch (frames copied
  to the device as uint8, the forward, the maps back on the host), fp32 and bf16, random weights
  (speed does not depend on them).
* ddp: dlpe's step under `torchrun --nproc_per_node 1`, wrapped in DistributedDataParallel as the
  loop wraps it when WORLD_SIZE > 1, against the same steps in a plain process. At WORLD_SIZE 1
  prism-train does not wrap the model at all, so torchrun with one process runs the plain step.

Each section runs in a child process of its own within a share of --budget-s (torch.compile,
the slowest to start, runs last with what is left). A section that fails or runs out of time is
recorded as rows holding its error line, and the others go on; the JSON is rewritten after each
section, so a run cut short still leaves what it measured.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

HERE = Path(__file__).resolve().parent
GOAL_SAMPLES_PER_S = 1000.0  # issue 21: the train step in bf16 on one H100
WAIT_TOLERANCE = 0.9  # the trainer within 10% of the step alone: it does not wait for data
LOADER_PRESET = "dlpe"
DDP_PRESET = "dlpe"
#: variant name -> (train_step mode, channels_last)
VARIANTS = {
    "eager fp32": ("eager-fp32", False),
    "bf16 autocast": ("eager-bf16", False),
    "bf16 + channels_last": ("eager-bf16", True),
    "bf16 + channels_last + torch.compile": ("compiled-bf16", True),
}
COMPILED = "bf16 + channels_last + torch.compile"
#: Run order and each section's share of --budget-s; compile takes whatever is left.
SECTIONS = {"step": 0.25, "loader": 0.25, "maps": 0.12, "ddp": 0.2, "compile": 1.0}
FULL = dict(batch=12, size=288, steps=30, warmup=5, loader_warmup=10, loader_steps=50,
            maps_batch=8, maps_batches=20, maps_warmup=3)
TINY = dict(batch=2, size=64, steps=1, warmup=1, loader_warmup=1, loader_steps=2,
            maps_batch=2, maps_batches=1, maps_warmup=1)


def error_line(exc: BaseException) -> str:
    """`Type: the message's first line`: what a table cell can hold."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def trainer_variant(device: str) -> str:
    """The variant `prism-train` runs with its defaults (precision auto, channels_last on CUDA)."""
    return "bf16 + channels_last" if device.startswith("cuda") else "eager fp32"


# --- GPU utilisation ------------------------------------------------------------------------------


class UtilisationSampler:
    """GPU utilisation in % (NVML's: the share of the last sample period with a kernel running),
    sampled in a background thread with time stamps; `source` names where it came from, or why
    there is none ("unavailable: ...")."""

    def __init__(self, device: str, period_s: float = 0.1):
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._process: subprocess.Popen | None = None
        self.period_s = period_s
        import torch

        if not device.startswith("cuda") or not torch.cuda.is_available():
            self.source = "unavailable: no CUDA device"
            return
        self.index = torch.device(device).index or 0
        try:
            torch.cuda.utilization(self.index)  # needs pynvml
            self.source = "torch.cuda.utilization (pynvml)"
        except Exception as exc:  # ModuleNotFoundError without pynvml; NVML errors
            if shutil.which("nvidia-smi"):
                self.source = "nvidia-smi"
            else:
                self.source = f"unavailable: no pynvml ({error_line(exc)}) and no nvidia-smi"

    def start(self) -> None:
        if self.source.startswith("torch"):
            self._thread = threading.Thread(target=self._poll, daemon=True)
        elif self.source == "nvidia-smi":
            # nvidia-smi's own loop: one process, not one per sample.
            self._process = subprocess.Popen(
                ["nvidia-smi", "--query-gpu=utilization.gpu", "--format=csv,noheader,nounits",
                 "-i", str(self.index), "-lms", str(int(self.period_s * 1000))],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            self._thread = threading.Thread(target=self._read, daemon=True)
        if self._thread is not None:
            self._thread.start()

    def _poll(self) -> None:
        import torch

        while not self._stop.wait(self.period_s):
            self.samples.append((time.perf_counter(), float(torch.cuda.utilization(self.index))))

    def _read(self) -> None:
        for line in self._process.stdout:
            try:
                self.samples.append((time.perf_counter(), float(line.strip())))
            except ValueError:  # "[N/A]" on a GPU that does not report it
                pass

    def stop(self) -> None:
        self._stop.set()
        if self._process is not None:
            self._process.terminate()
            self._process.wait()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def between(self, start: float, end: float) -> list[float]:
        return [u for t, u in self.samples if start <= t <= end]


# --- the children: one per section ------------------------------------------------------------------


def child_step(spec: dict[str, Any], emit: Callable[[dict], None]) -> None:
    """Every preset x variant of spec, one row each, in this one process (peaks reset between)."""
    import gc

    import torch
    from train_step import _measure_step

    for preset in spec["presets"]:
        for variant in spec["variants"]:
            mode, channels_last = VARIANTS[variant]
            key = {"preset": preset, "variant": variant}
            print(f"  step {preset} {variant} ...", flush=True)
            try:
                r = _measure_step(preset, mode, spec["batch"], spec["size"], spec["steps"], spec["warmup"],
                                  spec["device"], None, channels_last=channels_last,
                                  compile_backend=spec["compile_backend"], ddp=spec.get("ddp", False))
                emit({**key, **{k: r[k] for k in ("samples_per_s", "step_s", "warmup_s", "peak_bytes")}})
            except Exception as exc:  # the row records it; the next variant runs
                emit({**key, "error": error_line(exc)})
            finally:
                gc.collect()
                if torch.cuda.is_available():
                    torch.cuda.empty_cache()  # the next variant's peak is its own
                if mode.startswith("compiled"):
                    torch._dynamo.reset()  # each preset compiled afresh, not against the last one's guards


def child_loader(spec: dict[str, Any], emit: Callable[[dict], None]) -> None:
    """The trainer's loader alone, then Trainer.run over the same manifest with utilisation sampled."""
    from dataclasses import replace

    from train_step import _loader_seconds, make_frames

    from prism.train.loaders import stage_dataset, stage_loader
    from prism.train.loop import Trainer, build_task
    from prism.train.presets import preset_config

    work = Path(spec["work"])
    batch, warmup, steps = spec["batch"], spec["loader_warmup"], spec["loader_steps"]
    n_frames = (warmup + steps) * batch + 2  # one epoch holds every step: one worker start-up
    start = time.perf_counter()
    manifest, _, _ = make_frames(work, 1, n_frames, spec["size"], seed=0, jpeg=False)
    print(f"  loader: {n_frames} frames at {spec['size']}x{spec['size']} stored "
          f"({time.perf_counter() - start:.1f} s)", flush=True)
    base = preset_config(spec["preset"])
    config = replace(
        base,
        data=replace(base.data, manifest=str(manifest.path), size=spec["size"], workers=spec["workers"]),
        optim=replace(base.optim, batch_size=batch, epochs=1, max_steps=warmup + steps),
        run=replace(base.run, out=str(work / "run"), device=spec["device"], log_every=math.gcd(warmup, steps),
                    tensorboard=False, keep_epochs=0),
    ).validate()
    common = {"preset": spec["preset"], "workers": spec["workers"]}
    try:
        trainer = Trainer(config, manifest)
        dataset = stage_dataset(manifest, build_task(config, "2"), config)
        seconds, count = _loader_seconds(
            lambda: stage_loader(dataset, list(range(len(dataset))), config, trainer.device))
        emit({"case": "loader alone", **common, "samples_per_s": count / seconds, "samples": count,
              "maps": list(dataset.maps)})
    except Exception as exc:
        emit({"case": "loader alone", **common, "error": error_line(exc)})
    try:
        records: list[tuple[float, dict]] = []

        def on_log(record: dict) -> None:
            if record.get("kind") == "train":
                records.append((time.perf_counter(), record))

        sampler = UtilisationSampler(spec["device"])
        sampler.start()
        try:
            Trainer(config, manifest, on_log=on_log).run()
        finally:
            sampler.stop()
        # The first window holds the workers' start-up and the first steps: excluded.
        timed = [(t, r, r["step"] - previous["step"]) for (_, previous), (t, r) in zip(records, records[1:])
                 if previous["step"] >= warmup]
        if not timed:
            raise RuntimeError(f"the trainer logged no step after the {warmup} warm-up steps")
        samples = sum(n * batch for _, _, n in timed)
        seconds = sum(n * batch / r["samples_per_s"] for _, r, n in timed)
        window_start = next(t for t, r in records if r["step"] >= warmup)
        utilisation = sampler.between(window_start, timed[-1][0])
        emit({"case": "trainer", **common, "samples_per_s": samples / seconds,
              "steps": sum(n for _, _, n in timed), "warmup_steps": warmup,
              "gpu_utilisation": (sum(utilisation) / len(utilisation)) if utilisation else None,
              "utilisation_samples": len(utilisation),
              "utilisation_source": sampler.source if utilisation or sampler.source.startswith("unavailable")
              else f"{sampler.source}: no sample in the timed steps"})
    except Exception as exc:
        emit({"case": "trainer", **common, "error": error_line(exc)})


def child_maps(spec: dict[str, Any], emit: Callable[[dict], None]) -> None:
    """Frames/s of the learned extractors' per-batch function, random weights, fp32 and bf16."""
    import numpy as np
    import torch

    from prism.pipeline.maps.learned import edgenet_maps, lumnet_maps
    from prism.models.dexined import EdgeNet
    from prism.models.lumnet import LumNet

    device = torch.device(spec["device"])
    size, batch = spec["size"], spec["maps_batch"]
    frames = np.random.default_rng(0).integers(0, 256, (batch, size, size, 3), dtype=np.uint8)
    runs = {"DexiNed": (EdgeNet, lambda model, precision: edgenet_maps(model, frames, "mean", device, precision)),
            "LumNet": (LumNet, lambda model, precision: lumnet_maps(model, frames, device, precision))}
    for name, (build, call) in runs.items():
        for precision in ("fp32", "bf16"):
            key = {"model": name, "precision": precision, "batch": batch}
            try:
                torch.manual_seed(0)
                model = build().eval().to(device)
                for _ in range(spec["maps_warmup"]):
                    call(model, precision)
                start = time.perf_counter()
                for _ in range(spec["maps_batches"]):
                    call(model, precision)  # returns host arrays: the batch is done on the device
                emit({**key, "frames_per_s": batch * spec["maps_batches"] / (time.perf_counter() - start)})
            except Exception as exc:
                emit({**key, "error": error_line(exc)})


CHILDREN = {"step": child_step, "loader": child_loader, "maps": child_maps}


def child_main(name: str, spec_path: Path, rows_path: Path) -> int:
    spec = json.loads(spec_path.read_text())
    if spec.get("threads"):
        import torch

        torch.set_num_threads(spec["threads"])
    with rows_path.open("a") as rows:
        def emit(row: dict) -> None:
            if int(os.environ.get("RANK", "0")) == 0:
                rows.write(json.dumps(row) + "\n")
                rows.flush()  # what a killed child measured is still read

        CHILDREN[name](spec, emit)
    if "WORLD_SIZE" in os.environ:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()
    return 0


# --- the parent -------------------------------------------------------------------------------------


class Budget:
    def __init__(self, seconds: float):
        self.total = seconds
        self.deadline = time.perf_counter() + seconds

    def left(self) -> float:
        return self.deadline - time.perf_counter()


def run_child(name: str, spec: dict[str, Any], work: Path, timeout: float, launcher: list[str] | None = None,
              tag: str = "") -> tuple[list[dict], str | None]:
    """Run section `name` in a fresh process (`launcher` before the script, e.g. torchrun) for at
    most `timeout` s; returns the rows it wrote and, when it did not finish, why."""
    tag = tag or name
    spec_path, rows_path, log_path = work / f"{tag}.spec.json", work / f"{tag}.rows.jsonl", work / f"{tag}.log"
    spec_path.write_text(json.dumps(spec))
    if timeout < 5:
        return [], "not run: --budget-s spent"
    command = [*(launcher or [sys.executable]), str(HERE / "gpu.py"), "--child", name,
               "--spec", str(spec_path), "--rows", str(rows_path)]
    error = None
    with log_path.open("w") as log:
        # A session of its own: a timeout ends its DataLoader workers and torchrun's worker too.
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if spec.get("threads"):
            env["OMP_NUM_THREADS"] = str(spec["threads"])  # torchrun's worker too, before torch starts
        process = subprocess.Popen(command, stderr=log, start_new_session=True, env=env)
        try:
            code = process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
            code, error = None, f"timed out after {timeout:.0f} s (its share of --budget-s)"
    rows = [json.loads(line) for line in rows_path.read_text().splitlines()] if rows_path.exists() else []
    if code:
        lines = [line for line in log_path.read_text(errors="replace").splitlines() if line.strip()]
        error = lines[-1].strip() if lines else f"exit code {code}"
        print(f"  {tag} failed (exit code {code}); its log ends:\n" + "\n".join(lines[-15:]), file=sys.stderr)
    return rows, error


def complete(rows: list[dict], planned: list[dict], error: str | None) -> list[dict]:
    """The planned rows in order, each as measured or, if the child never wrote it, with `error`."""
    out = []
    for key in planned:
        found = next((r for r in rows if all(r.get(k) == v for k, v in key.items())), None)
        out.append(found if found is not None else {**key, "error": error or "no result (the child wrote none)"})
    return out


def bench(args, work: Path, save: Callable[[dict], None], seconds: dict[str, float]) -> dict[str, Any]:
    """Every section in SECTIONS' order, each in a child; `seconds` gets each section's wall time."""
    budget = Budget(args.budget_s)
    common = {k: getattr(args, k) for k in (*FULL, "device", "threads")}
    results: dict[str, Any] = {"step": {"rows": []}, "loader": {"rows": []}, "maps": {"rows": []},
                               "ddp": {"rows": []}}
    variants = [v for v in VARIANTS if v != COMPILED]

    def share(section: str) -> float:
        return budget.left() if section == "compile" else min(budget.left(), SECTIONS[section] * budget.total)

    for section in SECTIONS:
        skipped = None if section in args.only else "not run (--only)"
        if section == "compile" and args.tiny and not args.compile_backend and not skipped:
            skipped = "not run: --tiny (compiling on a CPU takes minutes; --compile-backend eager traces only)"
        print(f"== {section}", flush=True)
        started = time.perf_counter()
        if section in ("step", "compile"):
            step_variants = [COMPILED] if section == "compile" else variants
            planned = [{"preset": p, "variant": v} for p in args.presets for v in step_variants]
            spec = {**common, "presets": args.presets, "variants": step_variants,
                    "compile_backend": args.compile_backend}
            rows, error = ([], skipped) if skipped else run_child("step", spec, work, share(section), tag=section)
            results["step"]["rows"] += complete(rows, planned, error)
        elif section == "loader":
            planned = [{"case": c, "preset": LOADER_PRESET, "workers": args.workers} for c in ("loader alone", "trainer")]
            spec = {**common, "preset": LOADER_PRESET, "workers": args.workers, "work": str(work / "loader")}
            rows, error = ([], skipped) if skipped else run_child("loader", spec, work, share(section))
            results["loader"]["rows"] = complete(rows, planned, error)
        elif section == "maps":
            planned = [{"model": m, "precision": p, "batch": args.maps_batch}
                       for m in ("DexiNed", "LumNet") for p in ("fp32", "bf16")]
            rows, error = ([], skipped) if skipped else run_child("maps", common, work, share(section))
            results["maps"]["rows"] = complete(rows, planned, error)
        elif section == "ddp":
            variant = trainer_variant(args.device)
            spec = {**common, "presets": [DDP_PRESET], "variants": [variant], "compile_backend": None}
            ddp_rows, ends = [], time.perf_counter() + share(section)
            for case, launcher in (("plain", None), ("torchrun --nproc_per_node 1, DDP",
                                                     [sys.executable, "-m", "torch.distributed.run", "--standalone",
                                                      "--nproc_per_node", "1"])):
                left = ends - time.perf_counter()
                limit = left / 2 if case == "plain" else left
                rows, error = ([], skipped) if skipped else run_child(
                    "step", {**spec, "ddp": launcher is not None}, work, limit, launcher, tag=f"ddp-{case.split()[0]}")
                row = complete(rows, [{"preset": DDP_PRESET, "variant": variant}], error)[0]
                ddp_rows.append({"case": case, **row})
            results["ddp"]["rows"] = ddp_rows
        seconds[section] = round(time.perf_counter() - started, 1)
        save(results)
    return results


def verdicts(results: dict[str, Any], device: str) -> dict[str, Any]:
    """The loader-vs-step reading, the DDP ratio and the goal, from the rows (None where a row failed)."""
    steps = {(r["preset"], r["variant"]): r for r in results["step"]["rows"] if "error" not in r}
    loader = {r["case"]: r for r in results["loader"]["rows"] if "error" not in r}
    step_alone = steps.get((LOADER_PRESET, trainer_variant(device)))
    out: dict[str, Any] = {}
    if step_alone and "trainer" in loader and "loader alone" in loader:
        trainer, alone = loader["trainer"]["samples_per_s"], loader["loader alone"]["samples_per_s"]
        waits = trainer < WAIT_TOLERANCE * step_alone["samples_per_s"] or alone < step_alone["samples_per_s"]
        out["loader"] = {"step_alone_samples_per_s": step_alone["samples_per_s"], "variant": trainer_variant(device),
                         "trainer_over_step": trainer / step_alone["samples_per_s"],
                         "loader_over_step": alone / step_alone["samples_per_s"], "step_waits_for_data": waits}
    ddp = {r["case"]: r for r in results["ddp"]["rows"] if "error" not in r}
    if len(ddp) == 2:
        plain, wrapped = ddp["plain"]["samples_per_s"], ddp["torchrun --nproc_per_node 1, DDP"]["samples_per_s"]
        out["ddp"] = {"ratio": wrapped / plain}
    bf16 = [r for r in steps.values() if "bf16" in r["variant"]]
    goal = {"samples_per_s": GOAL_SAMPLES_PER_S, "applies": device.startswith("cuda"), "presets": {}}
    for preset in dict.fromkeys(r["preset"] for r in bf16):
        best = max((r for r in bf16 if r["preset"] == preset), key=lambda r: r["samples_per_s"])
        goal["presets"][preset] = {"variant": best["variant"], "samples_per_s": best["samples_per_s"],
                                   "met": best["samples_per_s"] >= GOAL_SAMPLES_PER_S}
    out["goal"] = goal
    return out


def table(results: dict[str, Any], found: dict[str, Any], args, machine: str) -> str:
    on_gpu = args.device.startswith("cuda")
    memory = "peak GPU memory" if on_gpu else "peak RSS (CPU)"
    lines = [f"GPU figures (issue 21), {machine}", f"batch {args.batch} at {args.size}x{args.size}; step: "
             f"{args.steps} timed steps after {args.warmup} warm-up on a synthetic batch on the device",
             "", f"| section | case | figure | {memory} | notes |", "|---|---|---|---|---|"]

    def cell(row: dict, key: str, unit: str) -> str:
        if "error" in row:
            return row["error"] if row["error"].startswith("not run") else f"failed: {row['error']}"
        return f"{row[key]:.1f} {unit}"

    for r in results["step"]["rows"]:
        peak = f"{r['peak_bytes'] / 2**30:.2f} GiB" if "peak_bytes" in r else ""
        notes = f"warm-up {r['warmup_s']:.1f} s" if "warmup_s" in r else ""
        lines.append(f"| step | {r['preset']}, {r['variant']} | {cell(r, 'samples_per_s', 'samples/s')} | {peak} | {notes} |")
    reading = found.get("loader")
    for r in results["loader"]["rows"]:
        if r["case"] == "loader alone":
            case = f"Trainer's DataLoader alone, {r['workers']} workers ({LOADER_PRESET}: rgb+edge+lum)"
            notes = f"{r['samples']} samples after the first batch" if "samples" in r else ""
        else:
            case = f"Trainer.run, {LOADER_PRESET}, {r['workers']} workers"
            notes = ""
            if "error" not in r:
                util = (f"GPU utilisation {r['gpu_utilisation']:.0f}% ({r['utilisation_samples']} samples, "
                        f"{r['utilisation_source']})" if r["gpu_utilisation"] is not None
                        else f"GPU utilisation {r['utilisation_source']}")
                notes = f"{r['steps']} steps after {r['warmup_steps']} warm-up; {util}"
                if reading:
                    notes += (f"; {reading['trainer_over_step']:.2f}x the step alone ({reading['variant']}), loader "
                              f"alone {reading['loader_over_step']:.2f}x: the step "
                              + ("WAITS for data" if reading["step_waits_for_data"] else "does not wait for data"))
                else:
                    notes += (f"; no reading against the step: the {LOADER_PRESET} {trainer_variant(args.device)} "
                              "step or the loader alone was not measured")
        lines.append(f"| loader | {case} | {cell(r, 'samples_per_s', 'samples/s')} | | {notes} |")
    for r in results["maps"]["rows"]:
        lines.append(f"| maps | {r['model']} {r['precision']}, batch {r['batch']} | {cell(r, 'frames_per_s', 'frames/s')} "
                     f"| | random weights; frames to the device and maps back included |")
    ratio = found.get("ddp")
    for r in results["ddp"]["rows"]:
        notes = f"DDP / plain: {ratio['ratio']:.2f}x" if ratio and r["case"] != "plain" else ""
        lines.append(f"| ddp | {r['case']}: {DDP_PRESET}, {r['variant']} | {cell(r, 'samples_per_s', 'samples/s')} "
                     f"| | {notes} |")
    goal = found["goal"]
    for preset, g in goal["presets"].items():
        verdict = ("met" if g["met"] else "MISSED") if goal["applies"] else "not applicable (no GPU)"
        lines.append(f"| goal | {preset}: best bf16 step ({g['variant']}) | {g['samples_per_s']:.1f} samples/s | | "
                     f">= {GOAL_SAMPLES_PER_S:.0f} samples/s on one H100: {verdict} |")
    if not goal["presets"]:
        lines.append(f"| goal | best bf16 step | failed: no bf16 step measured | | >= {GOAL_SAMPLES_PER_S:.0f} samples/s |")
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="CPU, batch 2 at 64 px, 1-2 steps each (the test's run)")
    parser.add_argument("--device", default=None, help="auto (default), cuda, cuda:N or cpu; --tiny: cpu")
    parser.add_argument("--json", type=Path, default=None,
                        help="where the JSON goes (default $OUT/gpu.json where $OUT is set, else bench/gpu-results.json)")
    parser.add_argument("--budget-s", type=float, default=420.0,
                        help="wall seconds for every section together (default 420: 7 min, inside gpu.sh's 8)")
    parser.add_argument("--only", default=",".join(SECTIONS), help=f"sections to run (default all: {','.join(SECTIONS)})")
    parser.add_argument("--presets", default=None,
                        help="step presets (prism: the stage-3 step); default baseline,dlpe,prism (--tiny: dlpe,prism: "
                             "dlpe is the loader's reference, prism the stage-3 step)")
    parser.add_argument("--workers", type=int, default=None,
                        help="loader workers (default: the CPUs this process may use, less one; --tiny: 0)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads in each child (default torch's own; --tiny: 1, which on a busy "
                             "CPU is faster than threads that wait on each other)")
    parser.add_argument("--compile-backend", default=None,
                        help="torch.compile backend (default inductor; eager: Dynamo tracing only)")
    for key, value in FULL.items():
        parser.add_argument("--" + key.replace("_", "-"), type=int, default=None,
                            help=f"default {value} (--tiny: {TINY[key]})")
    parser.add_argument("--child", choices=sorted(CHILDREN), help=argparse.SUPPRESS)
    parser.add_argument("--spec", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--rows", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return args
    for key, value in (TINY if args.tiny else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
        if getattr(args, key) < 1:
            parser.error(f"--{key.replace('_', '-')} must be at least 1, got {getattr(args, key)}")
    import torch

    args.device = args.device or ("cpu" if args.tiny else "auto")
    if args.device == "auto":
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error(f"--device {args.device}: no CUDA device is available on this machine")
    if args.threads is None and args.tiny:
        args.threads = 1
    if args.workers is None:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        args.workers = 0 if args.tiny else max(1, cpus - 1)
    args.only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in args.only if s not in SECTIONS]
    if unknown:
        parser.error(f"--only: unknown section(s) {', '.join(unknown)}; expected some of {', '.join(SECTIONS)}")
    args.presets = [p.strip() for p in (args.presets or ("dlpe,prism" if args.tiny else "baseline,dlpe,prism")).split(",")
                    if p.strip()]
    bad = [p for p in args.presets if p not in ("baseline", "dlpe", "prism")]
    if bad:
        parser.error(f"--presets: {', '.join(bad)}; expected some of baseline, dlpe, prism")
    if args.json is None:
        args.json = Path(os.environ["OUT"]) / "gpu.json" if os.environ.get("OUT") else HERE / "gpu-results.json"
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.child:
        return child_main(args.child, args.spec, args.rows)
    from train_step import machine

    described = machine()
    print(f"machine: {described}", flush=True)
    settings = {k: v for k, v in vars(args).items() if k not in ("child", "spec", "rows", "json")}

    def save(results: dict[str, Any], text: str | None = None) -> None:
        payload = {"issue": 21, "machine": described, "settings": settings, "sections": results,
                   "readings": verdicts(results, args.device), "section_seconds": seconds}
        if text is not None:
            payload["table"] = text
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=2, default=str))

    work = Path(tempfile.mkdtemp(prefix="prism-bench-gpu-"))
    seconds: dict[str, float] = {}
    try:
        results = bench(args, work, save, seconds)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    text = table(results, verdicts(results, args.device), args, described)
    save(results, text)
    print()
    print(text)
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
