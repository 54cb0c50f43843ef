"""`prism-eval run`: evaluate a checkpoint on a test manifest (depth and trajectories)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from prism.cli.eval.app import (
    AlignMode,
    ProtocolName,
    app,
    check_store_maps,
    enum_value,
    parse_scaling,
    progress_bar,
)
from prism.cli.options import finite
from prism.core.errors import plural
from prism.train import depth_metrics


@app.command()
def run(
    checkpoint: Path = typer.Option(
        ..., "--checkpoint", help="A depth and pose checkpoint (RUN/stage3.pt, stage2.pt)."
    ),
    manifest: Path = typer.Option(
        ..., "--manifest", help="Test manifest: sequence, or triplets/frames (every frame of each clip is used)."
    ),
    out: Path = typer.Option(Path("eval"), "--out", help="Output folder."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA when available), cpu or cuda[:N]."),
    protocol: ProtocolName = typer.Option(
        ProtocolName.prism, "--protocol", help="Pose protocol: prism (evo ATE/RTE/ROT), simcol, sfmlearner."
    ),
    align: Optional[AlignMode] = typer.Option(
        None, "--align", help="Umeyama alignment for protocol prism (default sim3, as evo --align --correct_scale)."
    ),
    delta: Optional[int] = typer.Option(None, "--delta", help="RPE distance in frames (default 1)."),
    max_depth: float = typer.Option(
        depth_metrics.C3VD_MAX_DEPTH_MM, "--max-depth", callback=finite, help="Depth range upper end, mm (C3VD: 100)."
    ),
    min_depth: float = typer.Option(depth_metrics.DEFAULT_MIN_DEPTH, "--min-depth", callback=finite,
                                   help="Depth range lower end, mm."),
    scaling: str = typer.Option("median", "--scaling", help="median (per frame), none, or a fixed factor."),
    batch_size: int = typer.Option(16, "--batch-size", help="Frames per network call."),
    strips: int = typer.Option(8, "--strips", help="Frames per clip with an RGB | prediction | ground-truth strip."),
    allow_other_maps: bool = typer.Option(
        False, "--allow-other-maps", help="Score on maps of another kind than the checkpoint's training maps "
                                          "(refused otherwise); recorded in metrics.json."),
    as_json: bool = typer.Option(False, "--json", help="Print metrics.json instead of the table."),
) -> None:
    """Evaluate a checkpoint on a test manifest: depth and pose metrics, trajectories, pictures.

    Depth is predicted for every frame and scored within the clip's valid mask where the
    ground truth is > 0 (median scaling, capped to the --min-depth..--max-depth range);
    relative poses of consecutive frames are chained from the ground-truth first pose and
    scored under the protocol. Writes OUT/metrics.json, metrics.md, trajectories/<clip>_{est,gt}.tum,
    depth/<clip>/NNNN.png (+ strip_NNNN.png) and trajectory_<clip>.png; metrics.md and then
    metrics.json are written last, each whole or not at all.

    The clips' maps must be of the kind the checkpoint was trained on (extractor, parameters,
    weights' sha256, as its record says); anything else is refused unless --allow-other-maps.
    """
    from prism.manifests.schema import load_manifest
    from prism.pipeline.store import Store
    from prism.train.eval_report import RunWriter, run_markdown
    from prism.train.evaluate import EvalOptions, check_clip_inputs, clips_from_manifest, evaluate
    from prism.train.predictor import CheckpointPredictor

    options = EvalOptions(
        depth=depth_metrics.DepthOptions(max_depth=max_depth, min_depth=min_depth, scaling=parse_scaling(scaling)),
        protocol=protocol.value,
        align=enum_value(align),
        delta=delta,
        batch_size=batch_size,
    )
    test = load_manifest(manifest)
    specs = clips_from_manifest(test)
    predictor = CheckpointPredictor.from_checkpoint(checkpoint, device)
    store = Store(test.store_path)
    check_clip_inputs(store, specs, predictor)  # before anything is written
    maps = check_store_maps(checkpoint, predictor, store, [s.clip_id for s in specs], allow_other_maps)
    writer = RunWriter(out, specs, strips)
    inputs = {"manifest": str(manifest), "store": str(test.store_path), "kind": test.kind,
              "clips": [s.clip_id for s in specs], "maps": maps.doc}
    bar = progress_bar(sum(len(s.frames) for s in specs), "evaluating")
    try:
        result = evaluate(store, specs, predictor, options, on_batch=writer.on_batch, on_frames=bar.update,
                          on_clip=writer.on_clip, inputs=inputs)
    finally:
        bar.close()
    doc = writer.finish(result)
    if as_json:
        typer.echo(json.dumps(doc, indent=2, ensure_ascii=False))
        return
    typer.echo(run_markdown(doc).rstrip())
    typer.echo(f"{plural(doc['overall']['n_clips'], 'clip')}, {plural(doc['overall']['n_frames'], 'frame')} -> {out}")
