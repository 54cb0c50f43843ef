"""`prism-data maps`: precompute edge and luminance maps into the store."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from tqdm import tqdm

from prism.cli.app import app
from prism.core.errors import InputError, plural
from prism.core.paths import default_store
from prism.pipeline.shards import parse_shard, select_shard


@app.command()
def maps(
    store: Path = typer.Option(None, "--store", help="The store (default: <data dir>/prism.zarr)."),
    edges: str = typer.Option("classical", help="classical, dexined:WEIGHTS.pth (a DexiNed or prism EdgeNet checkpoint), or none."),
    lum: str = typer.Option("classical", help="classical, lumnet:FOLDER (decompose_encoder.pth + decompose.pth), or none."),
    edge_output: str = typer.Option("mean", help="DexiNed map: mean of the 7 normalised side outputs, or fused."),
    device: str = typer.Option("cpu", help="cpu or cuda (learned extractors)."),
    batch_size: int = typer.Option(8, min=1, help="Frames per forward pass."),
    workers: int = typer.Option(1, min=1, help="Processes, one clip at a time each."),
    shard: Optional[str] = typer.Option(None, help="K/N: only this job's share of the clips."),
    overwrite: bool = typer.Option(False, help="Replace maps made by another extractor."),
) -> None:
    """Compute edge and luminance maps for every complete clip; resumable per clip and map."""
    from prism.pipeline.maps.run import MapsRequest, build_extractors, check_request, run_maps
    from prism.pipeline.store import Store

    store_path = store or default_store()
    if edge_output not in ("mean", "fused"):
        raise InputError("--edge-output", f"{edge_output!r}; expected mean or fused")
    request = MapsRequest(
        edges=None if edges == "none" else edges,
        lum=None if lum == "none" else lum,
        device=device,
        edge_output=edge_output,
        batch_size=batch_size,
        overwrite=overwrite,
    )
    check_request(request)
    reader = Store(store_path)
    clip_ids = select_shard(reader.clip_ids(), parse_shard(shard))
    total = sum(reader.clip(c).n_frames for c in clip_ids)
    extractors = build_extractors(request)  # loads and checks weights before the progress bar
    with tqdm(total=total, unit="frame", desc="maps") as bar:
        results = run_maps(store_path, request, clip_ids, workers=workers, on_frames=bar.update, extractors=extractors)
    written = sum(1 for r in results if r.written)
    skipped = sum(1 for r in results if r.skipped and not r.written)
    failed = [r for r in results if r.error]
    typer.echo(f"maps: {plural(len(results), 'clip')}, {written} written, {skipped} already done, "
               f"{len(failed)} failed")
    if failed:
        # Each reason once: in the error line for one clip, else a line per clip above it. A
        # rerun is advised only where it can help (the disk, a worker that died).
        if len(failed) == 1:
            head = f"clip {failed[0].clip_id}: {failed[0].error}"
        else:
            for r in failed:
                typer.echo(f"  failed {r.clip_id}: {r.error}", err=True)
            head = f"{len(failed)} of {plural(len(results), 'clip')} failed (each named above)"
        advice = "; rerun the same command to retry (finished maps are kept)" if any(r.retry for r in failed) else ""
        typer.echo(f"error: {head}{advice}", err=True)
        raise typer.Exit(1)
