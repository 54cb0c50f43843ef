"""`prism-data synth`: write a synthetic colon dataset in a real dataset's on-disk layout."""

from __future__ import annotations

from pathlib import Path

import typer
from tqdm import tqdm

from prism.cli.app import app, resolve_workers
from prism.cli.options import finite
from prism.core.errors import plural

#: `prism.datasets.synthetic.writers.LAYOUTS` (a test keeps them equal), named here so that
#: `--help` does not load the renderer and the dataset adapters behind it.
LAYOUTS = ("hyperkvasir", "c3vd", "segcol", "endomapper")
_LAYOUT_HELP = "Which dataset's layout to write: " + ", ".join(LAYOUTS) + "."
#: `prism.datasets.synthetic.writers.RENDERERS` (a test keeps them equal), for the same reason.
RENDERERS = ("fast", "reference")


@app.command()
def synth(
    layout: str = typer.Argument(..., metavar="LAYOUT", help=_LAYOUT_HELP, show_default=False),
    out: Path = typer.Argument(..., metavar="OUT", help="Folder to write the dataset in (created if needed).",
                               show_default=False),
    clips: int = typer.Option(3, "--clips", metavar="N", help="Number of clips (sequences, videos)."),
    frames: int = typer.Option(None, "--frames", metavar="F", show_default=False,
                               help="Frames per clip (default: c3vd each sequence's real length clamped to "
                                    "250-800, e.g. cecum_t1_a 276; endomapper 300; hyperkvasir 60; segcol 40, "
                                    "the length of its clips)."),
    size: str = typer.Option(None, "--size", metavar="WxH", show_default=False,
                             help="Frame size in pixels (default: hyperkvasir 720x576, c3vd 675x540 = half the "
                                  "real 1350x1080, segcol 640x480, endomapper 720x540)."),
    speed: float = typer.Option(None, "--speed", metavar="MM_PER_FRAME", show_default=False, callback=finite,
                                help="Mean camera speed, mm per frame (default: hyperkvasir 4, c3vd 0.2 like the "
                                     "real cecum_t1_a, segcol 2, endomapper 0.2). c3vd and endomapper cameras "
                                     "vary it (0.1-0.7), pause, back up once and turn 5-60 degrees."),
    seed: int = typer.Option(0, "--seed", metavar="S", help="Same seed and options, same files."),
    workers: int = typer.Option(0, "--workers", metavar="N",
                                help="Processes rendering frames; the files are the same for any N. 0: one "
                                     "process for a job under 25 million frame pixels (frames x W x H; 240 "
                                     "frames at 360x288 are 24.9 million; 2.5 million with --renderer "
                                     "reference), where "
                                     "starting workers (~1.5 s each) costs more than they save, else one per "
                                     "CPU core."),
    renderer: str = typer.Option(RENDERERS[0], "--renderer", metavar="|".join(RENDERERS),
                                 help="fast: compiled rasterise-and-refine renderer (~12x fewer CPU-seconds a "
                                      "frame; its first use on a machine compiles for ~25 CPU-s); reference: the "
                                      "numpy ray marcher it is tested against. They agree to the tests' "
                                      "tolerances, not byte for byte."),
) -> None:
    """Render a synthetic colon and write it exactly as a real dataset's release lays it out.

    hyperkvasir: labeled-videos/.../BBPS-2-3/<uuid>.avi and video-labels.csv (25 fps). c3vd: <seq>/NNNN_color.png, NNNN_depth.tiff, NNNN_occlusion.png and pose.txt. segcol: {train,valid}/Seq_XXX_NNNNN/ with imgs, segm_maps and json_files. endomapper: Sequences/Seq_NNN/Seq_NNN.mov, its _info.json and Calibrations/ (50 fps).

    Ingest then reads OUT as it would read the real release. Nothing else is written into the layout: the ground truth is only what the real release ships (C3VD's depth, occlusion and poses; SegCol's fold labels).
    """
    from prism.datasets.synthetic.writers import layout_spec, parse_size, plan_clips, prepare_output, write_dataset

    spec = layout_spec(layout)
    frame_size = parse_size(size) if size is not None else None
    n_workers = resolve_workers(workers)
    # Plan first so that every bad option is reported before anything is rendered.
    planned = plan_clips(layout, clips, frames, frame_size, speed, seed, renderer)
    prepare_output(layout, out, planned)
    total = sum(clip.request.n_frames for clip in planned)
    if workers == 0:
        from prism.datasets.synthetic.writers.pooled import auto_workers

        pixels = sum(clip.request.n_frames * clip.request.size[0] * clip.request.size[1] for clip in planned)
        n_workers = auto_workers(pixels, renderer, n_workers)
    with tqdm(total=total, desc=f"synth {spec.name}", unit="frame", leave=False) as bar:
        summary = write_dataset(layout, out, clips, frames, frame_size, speed, seed, progress=bar.update,
                                workers=n_workers, renderer=renderer)
    _print_summary(summary)


def _print_summary(summary) -> None:
    w, h = summary.size
    clips = plural(len(summary.clips), f"{summary.layout} clip")
    typer.echo(f"wrote {clips}, {plural(summary.frames, 'frame')} at {w}x{h}, "
               f"{summary.speed_mm_per_frame:g} mm/frame, seed {summary.seed}, to {summary.root}")
    width = max(len(c.path) for c in summary.clips)
    for clip in summary.clips:
        typer.echo(f"  {clip.path:<{width}}  {clip.frames:>5} frames  {clip.note}".rstrip())
    for path in summary.files:
        typer.echo(f"  {path}")

