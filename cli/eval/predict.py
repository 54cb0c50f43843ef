"""`prism-eval predict`: a checkpoint's depth (and poses) for a video, a store clip or images."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

import typer

from prism.cli.eval.app import PredFileFormat, app, check_store_maps, progress_bar, warn_check
from prism.cli.options import finite
from prism.core.errors import InputError


@app.command()
def predict(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A depth and pose checkpoint."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    video: Optional[Path] = typer.Option(None, "--video", help="A raw video, processed as `prism-data ingest` does."),
    camera: Optional[Path] = typer.Option(
        None, "--camera", help="Camera YAML of the video or images (undistortion); without it: crop and resize only."
    ),
    store: Optional[Path] = typer.Option(None, "--store", help="A prism store (with --clip)."),
    clip: Optional[str] = typer.Option(None, "--clip", help="The clip of --store to predict."),
    images: Optional[Path] = typer.Option(None, "--images", help="A folder of images, in numeric order of the names."),
    fps: Optional[float] = typer.Option(None, "--fps", callback=finite, help="Frame rate of --images (default 25) or override."),
    size: Optional[int] = typer.Option(
        None, "--size", help="Stored side for --video/--images (default: the checkpoint's data.size, else 288)."
    ),
    edges: Optional[str] = typer.Option(
        None, "--edges", help="Edge extractor for --video/--images: classical or dexined:W (default: the one that "
                              "made the checkpoint's training maps)."),
    lum: Optional[str] = typer.Option(
        None, "--lum", help="Luminance extractor for --video/--images: classical or lumnet:W (default: the "
                            "checkpoint's)."),
    allow_other_maps: bool = typer.Option(
        False, "--allow-other-maps", help="Use maps of another kind than the checkpoint's training maps (refused "
                                          "otherwise); recorded in predict.json."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA when available), cpu or cuda[:N]."),
    batch_size: int = typer.Option(16, "--batch-size", help="Frames per network call."),
    no_video: bool = typer.Option(False, "--no-video", help="Do not write video.mp4."),
    depth_format: PredFileFormat = typer.Option(
        PredFileFormat.png16, "--depth-format", help="depth/NNNN.png, 16-bit (png16), or depth/NNNN.npy, float32 "
                                                     "network units (npy, for other tools)."),
    keep_store: bool = typer.Option(False, "--keep-store", help="Keep the staged store as OUT/store.zarr."),
    as_json: bool = typer.Option(False, "--json", help="Print predict.json."),
) -> None:
    """Depth and poses of new data without ground truth (depth PNGs, TUM files, an MP4).

    16-bit depth PNGs hold value = round(depth / max_depth * 65535) with the checkpoint's
    max_depth (100: the C3VD encoding), depth in the network's units (--depth-format npy:
    float32 .npy files of the same depth, unquantised); trajectory.tum starts at identity.
    See predict.json in the output folder for every convention. `prism-eval depth --gt GT
    --pred OUT` scores the output as it is (the scale is read from predict.json).

    Maps are made (--video, --images) or read (--store) as the checkpoint's training maps were;
    maps of another kind are refused unless --allow-other-maps.
    """
    from prism.pipeline.store import Store
    from prism.train import predict as prediction
    from prism.train.predictor import CheckpointPredictor

    given = [name for name, value in (("--video", video), ("--store", store), ("--images", images)) if value]
    if len(given) != 1:
        raise InputError("source", "give exactly one of --video FILE, --store STORE --clip ID, --images DIR"
                         + (f" (got {', '.join(given)})" if given else ""))
    if store is not None and clip is None:
        raise InputError("--clip", "--store needs --clip ID (see `prism-data inspect STORE` for the clip ids)")
    if clip is not None and store is None:
        raise InputError("--clip", "--clip goes with --store")
    if camera is not None and store is not None:
        raise InputError("--camera", "a stored clip is already undistorted; --camera goes with --video or --images")
    for option, value in (("--edges", edges), ("--lum", lum)):
        if value is not None and store is not None:
            raise InputError(option, f"a stored clip's own maps are used; {option} goes with --video or --images "
                                     "(recompute a store's maps with `prism-data maps`)")
    if batch_size < 1:
        raise InputError("--batch-size", f"expected a whole number >= 1, got {batch_size}")
    # The source is checked before the (large) checkpoint is loaded.
    camera_model, source_clip = None, None
    if store is None:
        from prism.core.cameras import load_camera_yaml

        camera_model = load_camera_yaml(camera) if camera is not None else None
        if video is not None:
            source_clip = prediction.video_source(video, camera_model)
            source = {"video": str(video), "camera": None if camera is None else str(camera)}
        else:
            source_clip = prediction.image_source(images, fps or 25.0)
            if camera_model is not None:
                source_clip = dataclasses.replace(source_clip, camera=camera_model)
            source = {"images": str(images), "camera": None if camera is None else str(camera)}
    else:
        from prism.pipeline.store import resolve_clip_id

        clip = resolve_clip_id(store, clip)  # a path to another store's clip is refused
        source = {"store": str(store), "clip": clip}
        prediction.open_clip(Store(store), clip)
    predictor = CheckpointPredictor.from_checkpoint(checkpoint, device)
    options = prediction.PredictOptions(batch_size=batch_size, video=not no_video, max_depth=predictor.max_depth,
                                        depth_format=depth_format.value)
    if source_clip is None:
        from prism.train.evaluate import ClipSpec, check_clip_inputs

        check_clip_inputs(Store(store), [ClipSpec(clip, ())], predictor)  # a missing map first, then its kind
        maps = check_store_maps(checkpoint, predictor, Store(store), [clip], allow_other_maps)
    else:  # the extractors are built and checked before anything is ingested
        extractors, maps = prediction.choose_extractors(predictor, {"edge": edges, "lum": lum}, allow_other_maps,
                                                        str(video or images), device=str(predictor.device))
        warn_check(maps)
    cleanup = None
    try:
        if source_clip is None:
            opened, clip_id = Store(store), clip
        else:
            if camera_model is None:
                typer.echo("note: no --camera: frames are cropped and resized but not undistorted", err=True)
            side = size or predictor.size or 288
            work, cleanup = prediction.temporary_store(out, keep_store)
            bar = progress_bar(None, "ingesting")
            try:
                opened, clip_id = prediction.stage_source(source_clip, work, extractors, size=side, camera=camera_model,
                                                          on_frames=bar.update)
            finally:
                bar.close()
        bar = progress_bar(opened.clip(clip_id).n_frames, "predicting")
        try:
            summary = prediction.predict_store_clip(opened, clip_id, predictor, out, options, source=source,
                                                    fps=fps, maps=maps.doc, on_frames=bar.update)
        finally:
            bar.close()
    finally:
        if cleanup is not None:
            cleanup()
    if as_json:
        typer.echo((out / "predict.json").read_text().rstrip())
        return
    typer.echo(f"{summary.n_frames} frames of {summary.clip_id} at {summary.fps:g} fps -> {out}")
    for name, path in summary.files.items():
        typer.echo(f"  {name:<15} {path}")
