"""`prism-data sample`: turn the store into a manifest of interval-specific triplets."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from prism.cli.app import app, fail
from prism.cli.options import finite
from prism.core.errors import plural
from prism.core.paths import default_store


def _names(text: Optional[str]) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip()) if text else ()


@app.command()
def sample(
    interval: Optional[str] = typer.Option(
        None,
        "--interval",
        "-k",
        help="Triplet interval K (frames t-K, t, t+K): a number, per dataset (hyperkvasir=1,c3vd=10), "
        "or auto (with --target-motion).",
    ),
    store: Path = typer.Option(None, "--store", help="The store (default: <data dir>/prism.zarr)."),
    split: str = typer.Option("train", "--split", help="train, val, test or all."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Only clips of this dataset (comma list allowed)."),
    scheme: str = typer.Option(
        "video",
        "--scheme",
        help="video: whole videos per split by a seeded hash; dataset: the dataset's own split (C3VD, SegCol); "
        "prism: the paper's sequential frame-level Hyper-Kvasir split (leaks across splits).",
    ),
    out: Optional[Path] = typer.Option(None, "--out", help="Manifest file (default: <data dir>/manifests/"
                                       "<datasets>_k<interval>_<split>.json, <datasets> being the --dataset "
                                       "names or `all`: all_k10_train.json; the --scheme when not video, and "
                                       "frames or sequence for those kinds, before the split)."),
    kind: str = typer.Option("triplets", "--kind", help="triplets, frames (single frames) or sequence (every frame in order)."),
    modalities: str = typer.Option("rgb,edge,lum", "--modalities", help="Store arrays the run needs, comma separated."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="Use only the first M frames of each clip."),
    skip_frozen: bool = typer.Option(False, "--skip-frozen", help="Leave out samples with a frozen (repeated) frame."),
    min_motion: Optional[float] = typer.Option(
        None, "--min-motion", min=0.0, callback=finite, help="Leave out clips whose median motion at their interval is below PX pixels (needs stats)."
    ),
    target_motion: Optional[float] = typer.Option(
        None, "--target-motion", callback=finite, help="With --interval auto: per clip, the interval whose median motion is closest to PX pixels."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the video scheme's hash."),
    allow_test_clips_in_train: bool = typer.Option(
        False,
        "--allow-test-clips-in-train",
        help="Let the scheme put clips of a dataset's official test split (C3VD's test sequences) in train or val; "
        "recorded in the manifest. Without it they always stay in test, and prism-train refuses manifests holding them.",
    ),
) -> None:
    """Write a manifest: exactly the triplets (or frames) asked for, with a summary of what was left out."""
    from prism.samplers.build import SampleOptions, build_manifest, default_manifest_path

    options = SampleOptions(
        interval=interval,
        split=split,
        datasets=_names(dataset),
        scheme=scheme,
        kind=kind,
        modalities=_names(modalities),
        max_frames=max_frames,
        skip_frozen=skip_frozen,
        min_motion=min_motion,
        target_motion=target_motion,
        seed=seed,
        allow_test_clips_in_train=allow_test_clips_in_train,
    )
    result = build_manifest(store or default_store(), options)
    for line in result.summary.lines():
        typer.echo(line)
    if not result.manifest.samples:
        fail(f"no samples for --split {split} with these options; nothing written")
    path = out or default_manifest_path(options)
    saved = result.manifest.save(path)
    noun = {"triplets": "triplet", "frames": "frame", "sequence": "sequence frame"}[kind]
    typer.echo(f"wrote {plural(len(saved.samples), noun)} of {plural(len(saved.clips), 'clip')} to {path}")
