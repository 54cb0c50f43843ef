"""`prism-data export`: write a store as one HDF5 file or as PNG frame folders."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from tqdm import tqdm

from prism.cli.app import app
from prism.core.errors import InputError, plural
from prism.core.paths import default_store


def _check_out(out: Path, fmt: str) -> None:
    """Refuse an --out the export would fail on only after the work (the rename at the end)."""
    if fmt == "hdf5" and out.is_dir():
        raise InputError(out, "is a folder; --format hdf5 writes one file (e.g. --out export/store.h5)")
    if fmt == "png" and out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder; --format png writes a folder of frame folders")
    parent = next((p for p in out.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise InputError(out, f"cannot be created: {parent} is a file, not a folder")


@app.command()
def export(
    out: Path = typer.Option(..., "--out", help="The HDF5 file (hdf5) or folder (png) to write."),
    store: Optional[Path] = typer.Option(None, "--store", help="The store (default: <data dir>/prism.zarr)."),
    fmt: str = typer.Option("hdf5", "--format", help="hdf5: one file with the store's layout; "
                                                     "png: Monodepth2-style frame folders."),
    clip: Optional[List[str]] = typer.Option(None, "--clip", help="Only this clip (repeatable)."),
) -> None:
    """Export the complete clips of a store for tools that read HDF5 or image folders."""
    from prism.pipeline.export import FORMATS, export_hdf5, export_png
    from prism.pipeline.store import Store

    if fmt not in FORMATS:
        raise InputError("--format", f"{fmt!r}; expected one of {', '.join(FORMATS)}")
    _check_out(out, fmt)
    store_path = store or default_store()
    reader = Store(store_path)
    ids = list(clip) if clip else reader.clip_ids()
    total = sum(reader.clip(c).n_frames for c in ids if c in set(reader.clip_ids()))
    with tqdm(total=total, unit="frame", desc=f"export {fmt}") as bar:
        if fmt == "hdf5":
            written = export_hdf5(store_path, out, ids, progress=bar.update)
        else:
            written = export_png(store_path, out, ids, progress=bar.update)
    typer.echo(f"export: {plural(len(ids), 'clip')}, {plural(total, 'frame')} -> {written}")
