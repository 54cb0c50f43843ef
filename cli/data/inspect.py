"""`prism-data inspect STORE|MANIFEST`: what a store or a manifest holds, as a table or JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from prism.cli.app import app
from prism.core.errors import InputError, plural


def _inspect_manifest(path: Path, as_json: bool) -> None:
    from prism.manifests.inspect import format_manifest_table, inspect_manifest

    info = inspect_manifest(path)
    typer.echo(json.dumps(info, indent=2, default=str) if as_json else format_manifest_table(info))
    status = info["store_status"]
    if status["status"] != "ok":
        # Shown first, so the user sees which clips; then the loader's own refusal, so that a
        # script (or `inspect && prism-train`) does not take a manifest that cannot load for one.
        raise InputError(path, status["message"])


@app.command()
def inspect(
    target: Path = typer.Argument(..., help="A store folder (prism.zarr) or a manifest (.json)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    preview: Optional[str] = typer.Option(None, help="A store clip id: also draw its frames, maps and depth."),
    out: Path = typer.Option(Path("preview.png"), help="Where --preview writes its picture."),
    frames: int = typer.Option(6, min=1, help="Frames in the --preview strip."),
) -> None:
    """Print what a store (clips, frames, size, fps, BBPS, arrays, status) or a manifest holds."""
    if preview is not None:
        if not (target.is_dir() and (target / "zarr.json").is_file()):
            raise InputError(target, "--preview needs a store folder (with zarr.json)")
        from prism.pipeline.maps.preview import write_preview
        from prism.pipeline.store import resolve_clip_id

        clip_id = resolve_clip_id(target, preview, "--preview")
        write_preview(target, clip_id, out, n_frames=frames)
        typer.echo(f"wrote {out}: rows rgb, then the clip's maps and depth; {plural(frames, 'frame')} of {clip_id}")
        return
    if target.is_dir() and (target / "zarr.json").is_file():
        from prism.pipeline.inspect import describe_store, format_table

        info = describe_store(target)
        if as_json:
            typer.echo(json.dumps(info, indent=2))
        else:
            typer.echo(f"{info['store']}: {info['schema']}, {info['complete']} of {plural(len(info['clips']), 'clip')} "
                       f"complete, {plural(info['frames'], 'frame')}")
            if info["clips"]:
                typer.echo(format_table(info["clips"]))
        for problem in info["damaged"]:
            typer.echo(f"error: {problem}; rerun the ingest that wrote it to rewrite the clip", err=True)
        if info["damaged"]:
            raise typer.Exit(1)
        return
    if target.is_file() and target.suffix.lower() == ".json":
        _inspect_manifest(target, as_json)
        return
    raise InputError(target, "neither a store folder (with zarr.json) nor a manifest (.json file)")
