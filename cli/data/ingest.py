"""`prism-data ingest`: turn a raw dataset into clips of the store."""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from tqdm import tqdm

from prism.datasets import registry
from prism.datasets.registry import DATASETS
from prism.cli.app import app, resolve_workers
from prism.cli.options import finite
from prism.core.errors import InputError, plural
from prism.core.paths import default_raw, default_store
from prism.pipeline.shards import parse_shard

Dataset = Enum("Dataset", {name: name for name in DATASETS}, type=str)  # typer lists the choices

EXIT_INTERRUPTED = 130


def _camera(spec: Optional[str]):
    if spec is None or spec == "none":
        return None
    from prism.core.cameras import load_camera_yaml

    return load_camera_yaml(spec)


def _target(spec: Optional[str], dataset: str, size: int):
    """`--target` -> IngestOptions.target: a name, or a camera YAML's pinhole as `to_dict()`
    (refused here, naming the file, when it is not a distortion-free square pinhole)."""
    from prism.pipeline.ingest import TARGETS, default_target

    if spec is None:
        return default_target(dataset)
    if spec in TARGETS:
        return spec
    from prism.core.cameras import given_target_pinhole, load_camera_yaml

    if not Path(spec).is_file():
        raise InputError("--target", f"expected {', '.join(TARGETS)} or a camera YAML file, got {spec!r} "
                                     "(no such file)")
    camera = load_camera_yaml(spec)
    given_target_pinhole(camera, size, f"--target {spec}")
    return camera.to_dict()


def _check_store_target(store: Path) -> None:
    """Refuse to turn an unrelated file or folder into a store."""
    if store.exists() and not store.is_dir():
        raise InputError(store, "exists and is not a folder; expected a store folder (e.g. data/prism.zarr)")
    if store.is_dir() and not (store / "zarr.json").is_file() and any(store.iterdir()):
        raise InputError(store, "is a non-empty folder that is not a prism store; choose a new --out")


@app.command()
def ingest(
    dataset: Dataset = typer.Argument(..., help="Which raw layout to read."),
    root: Optional[Path] = typer.Option(None, "--root", help="The raw dataset (default: <data dir>/raw/<dataset>)."),
    out: Optional[Path] = typer.Option(None, "--out", help="The store (default: <data dir>/prism.zarr)."),
    size: int = typer.Option(288, help="Side of the stored square frames, pixels."),
    workers: int = typer.Option(0, help="Processes, one clip each (0: one per CPU core)."),
    shard: Optional[str] = typer.Option(None, help="K/N: only every N-th clip from the K-th (sorted by id), "
                                                   "for job arrays writing one store."),
    camera: Optional[str] = typer.Option(None, help="Camera YAML overriding the dataset's calibration "
                                                    "(required for `videos`; `none`: no undistortion)."),
    max_frames: Optional[int] = typer.Option(None, help="Store at most this many frames per clip."),
    target_fps: Optional[float] = typer.Option(None, callback=finite, help="Subsample to about this frame rate (e.g. 25 for 50 fps)."),
    crop: str = typer.Option("center", help="center: the centre square of the shorter side (the paper); "
                                            "auto: a square around the scope's field."),
    bbps: Optional[str] = typer.Option(None, help="Hyper-Kvasir: keep a BBPS category (2-3, 0-1, 0-3) or "
                                                  "exact scores (2, 3, 2,3)."),
    videos: Optional[str] = typer.Option(None, help="Hyper-Kvasir: only these video ids (a file, one per "
                                                    "line), or `paper` for the paper's 31."),
    overwrite: bool = typer.Option(False, help="Re-ingest clips that are already complete."),
    threads: Optional[int] = typer.Option(None, min=0, help="Decoder threads per clip (default: cores / workers; "
                                                          "0: FFmpeg's choice)."),
    target: Optional[str] = typer.Option(None, help="The stored image's pinhole: paper (the PRISM authors' "
                                                    "normalised K), source (the source camera's own focal length "
                                                    "on the stored crop, centred) or a camera YAML (a distortion-free "
                                                    "square pinhole, of the stored size or normalised). Default: "
                                                    "paper for hyperkvasir, c3vd, endomapper, segcol (their "
                                                    "calibrations fill it); source for videos (any camera: the "
                                                    "paper's wide view would leave a narrower one's frame mostly "
                                                    "black)."),
    region: Optional[str] = typer.Option(None, help="videos: the part of each frame that is the image, before "
                                                    "the crop: left or right (a half of a side-by-side RGB|depth "
                                                    "video) or x,y,w,h in source pixels; --camera then describes "
                                                    "that region."),
) -> None:
    """Decode, crop, undistort and resize every clip of a dataset into the store.

    Resumable: rerun the same command after an interruption to finish what is missing.

    Complete clips with an unchanged source and options are skipped; exit code 1 when a clip
    failed or is stale (ingested from another source or with other options).

    While it writes, a run holds a lock on its clips (STORE/locks/): a second run writing any
    of the same clips is refused; --shard jobs, which write other clips, run side by side.
    """
    from prism.pipeline.ingest import IngestOptions, check_camera_file, parse_region, run_ingest

    name = dataset.value
    if name == "videos" and camera is None:
        raise InputError("--camera", "`videos` needs the endoscope's calibration: --camera CAMERA.yaml "
                                     "(or --camera none to crop and resize without undistortion)")
    if region is not None and name != "videos":
        raise InputError("--region", f"is for `videos` (side-by-side or framed video files); {name}'s frames "
                                     "are the image as its calibration describes them")
    camera_model = _camera(camera)
    options = IngestOptions(size=size, crop=crop, max_frames=max_frames, target_fps=target_fps,
                            camera=camera_model.to_dict() if camera_model is not None else None,
                            target=_target(target, name, size), region=parse_region(region))
    if camera_model is not None:
        # One camera for every clip: a calibration that leaves the stored frames black is
        # refused once, naming its file, before any clip is read or the store is made.
        check_camera_file(camera_model, options, camera)
    shard_k_n = parse_shard(shard)
    n_workers = resolve_workers(workers)
    raw = root if root is not None else default_raw(name)
    store = out if out is not None else default_store()
    _check_store_target(store)
    sources, notes = registry.enumerate_dataset(name, raw, camera=camera_model, bbps=bbps, videos=videos)
    for line in notes:
        typer.echo(f"note: {line}", err=True)
    if not sources:
        raise InputError(raw, "no clip to ingest (check --bbps / --videos)")
    typer.echo(f"ingest {name}: {plural(len(sources), 'clip')} from {raw} into {store}"
               + (f", shard {shard_k_n[0]}/{shard_k_n[1]}" if shard else ""))
    start = time.perf_counter()
    # The bar is made once the total is known: made earlier, it would print a line of its own
    # without one ("0frame [00:00, ?frame/s]") before the first with it.
    bar: tqdm | None = None
    done = {"clips": 0, "todo": None, "failed": 0}

    def progress() -> str:
        failed = f", {done['failed']} failed" if done["failed"] else ""
        return f"{done['clips']}/{plural(done['todo'], 'clip')}{failed}"

    def on_start(clips: int, frames: int | None) -> None:
        nonlocal bar
        # The total is the sources' own frame counts (headers, file counts): an ETA, not a promise.
        done["todo"] = clips
        if clips == 0:  # every clip complete or stale: nothing to count
            return
        bar = tqdm(unit="frame", desc="ingest", dynamic_ncols=True, total=frames)
        bar.set_postfix_str(progress())

    def on_frames(n: int) -> None:
        if bar is not None:
            bar.update(n)

    def on_result(result) -> None:
        # A failed clip is counted on the bar here; its reason is printed once, after the run
        # (`report_bad_clips`), not here, in a table and in the error line as well.
        if result.status in ("skipped", "stale"):  # decided before the run, not part of its work
            return
        done["clips"] += 1
        done["failed"] += result.status == "failed"
        if bar is not None:
            bar.set_postfix_str(progress())

    try:
        summary = run_ingest(sources, store, options, workers=n_workers, shard=shard_k_n, overwrite=overwrite,
                             threads=threads, on_result=on_result, on_frames=on_frames, on_start=on_start)
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        typer.echo("interrupted: complete clips are kept; rerun the same command to finish the rest", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    finally:
        if bar is not None:
            bar.close()  # before any error line, which would otherwise land on the bar's line
    seconds = time.perf_counter() - start
    parts = [f"{summary.count('ingested')} ingested ({plural(summary.frames, 'frame')})",
             f"{summary.count('skipped')} skipped (complete)"]
    if summary.count("stale"):
        parts.append(f"{summary.count('stale')} stale")
    if summary.count("failed"):
        parts.append(f"{summary.count('failed')} failed")
    typer.echo(f"ingest {name}: {plural(len(summary.results), 'clip')}: " + ", ".join(parts) + f" in {seconds:.1f} s")
    if not summary.ok:
        report_bad_clips(summary)
        raise typer.Exit(1)


def report_bad_clips(summary) -> None:
    """Each failed or stale clip's reason, once: the one `error:` line when one clip is bad, else
    a line per clip and an `error:` line counting them. A rerun is advised only where it can
    help (a failure with `retry`: I/O, a worker that died), not after an input error, which it
    would repeat."""
    from prism.pipeline.ingest import bad_results, iter_results_table

    bad = bad_results(summary)
    if len(bad) == 1:
        head = f"clip {bad[0].clip_id} {bad[0].status}: {bad[0].message}"
    else:
        for line in iter_results_table(summary):
            typer.echo(line, err=True)
        counts = " and ".join(f"{summary.count(s)} {s}" for s in ("failed", "stale") if summary.count(s))
        head = f"{counts} of {plural(len(summary.results), 'clip')} (each named above)"
    advice = []
    if any(r.retry for r in bad):
        advice.append("rerun the same command to retry the failed clips (complete clips are kept)")
    if len(bad) > 1 and summary.count("stale"):  # one stale clip's message says it already
        advice.append("pass --overwrite to re-ingest the stale ones")
    typer.echo("error: " + "; ".join([head, *advice]), err=True)
