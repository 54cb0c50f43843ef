"""`prism-data stats`: per-clip motion statistics, stored in the clips, printed and plotted."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Sequence

import typer
from tqdm import tqdm

from prism.cli.app import app
from prism.cli.options import finite
from prism.core.errors import plural
from prism.core.paths import default_store

if TYPE_CHECKING:  # the samplers and the store (Zarr) load when the command runs, not for --help
    from prism.samplers.motion import ClipMotion


def _cell(stats: dict | None) -> str:
    if not stats:
        return "-"
    if stats.get("median") is None:
        return "lost*"  # most tracked pixels left the view: the motion is very large
    return f"{stats['median']:.2f}" + ("" if stats.get("reliable", True) else "*")


def format_motion_table(rows: Sequence[ClipMotion], intervals: Sequence[int]) -> str:
    """Clips and per-dataset medians of median motion (px) per interval, as aligned text."""
    from prism.samplers.motion import dataset_motion, measured_intervals

    header = ["clip", "dataset", "frames"] + [f"k={k}" for k in intervals]
    table = [header]
    for row in rows:
        measured = measured_intervals(row.motion)
        table.append([row.clip_id, row.dataset, str(row.n_frames)] + [_cell(measured.get(k)) for k in intervals])
    summary = dataset_motion([(r.dataset, r.motion) for r in rows])
    if summary:
        table.append([""] * len(header))
        for dataset, per_k in summary.items():
            n = max((s["clips"] for s in per_k.values()), default=0)
            table.append([f"[{dataset}]", plural(n, "clip"), ""] + [_cell(per_k.get(k)) for k in intervals])
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip() for r in table]
    lines.append("median motion in pixels of the stored image; * = flow unreliable (a lower bound), lost = most pixels left the view; [dataset] = median over its clips")
    return "\n".join(lines)


@app.command()
def stats(
    store: Path = typer.Option(None, "--store", help="The store (default: <data dir>/prism.zarr)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Only clips of this dataset (comma list allowed)."),
    json_output: bool = typer.Option(False, "--json", help="Print the statistics as JSON instead of a table."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Also draw motion vs interval per dataset to this PNG."),
    target_motion: Optional[float] = typer.Option(None, "--target-motion", callback=finite, help="Mark this motion (px) on the plot."),
    pairs: int = typer.Option(16, "--pairs", min=1, help="Frame pairs measured per clip and interval."),
    force: bool = typer.Option(False, "--force", help="Recompute statistics that are already stored."),
) -> None:
    """Measure inter-frame motion (dense optical flow) at intervals 1-30 for every clip.

    Stored in each clip's attrs ("motion"), used by `sample --interval auto` and `--min-motion`.
    """
    from prism.pipeline.store import Store
    from prism.samplers.motion import MotionOptions, dataset_motion, update_store_motion
    from prism.pipeline.plotting import plot_motion, png_path

    store_path = store or default_store()
    if plot is not None:
        png_path(plot)  # a wrong name is refused before the clips are measured
    datasets = tuple(n.strip() for n in dataset.split(",") if n.strip()) if dataset else ()
    options = MotionOptions(pairs=pairs)
    n_clips = sum(1 for c in Store(store_path).clips() if not datasets or c.dataset in datasets)
    with tqdm(total=n_clips, unit="clip", desc="stats", disable=json_output) as bar:
        rows = update_store_motion(store_path, options, datasets, force, on_clip=lambda _: bar.update())
    summary = dataset_motion([(r.dataset, r.motion) for r in rows])
    if json_output:
        doc = {
            "store": str(store_path),
            "clips": {r.clip_id: {"dataset": r.dataset, "n_frames": r.n_frames, "motion": r.motion} for r in rows},
            "datasets": {d: {str(k): s for k, s in per_k.items()} for d, per_k in summary.items()},
        }
        typer.echo(json.dumps(doc, sort_keys=True, indent=2))
    else:
        typer.echo(format_motion_table(rows, options.intervals))
        computed = sum(r.computed for r in rows)
        typer.echo(f"stats: {plural(len(rows), 'clip')}, {computed} measured, {len(rows) - computed} already current")
    if plot is not None:
        plot_motion(summary, plot, target=target_motion)
        if not json_output:
            typer.echo(f"wrote {plot}")
