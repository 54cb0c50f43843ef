"""`prism-eval depth`: score a folder of depth maps against the ground truth (Eigen metrics)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import typer

from prism.cli.eval.app import (
    DepthFileFormat,
    PredFileFormat,
    app,
    clip_option,
    enum_value,
    json_safe,
    name_option,
    out_option,
    parse_scaling,
    prepare_out,
    write_out,
)
from prism.cli.options import finite
from prism.core.errors import InputError, plural
from prism.train import depth_io, depth_metrics


def evaluate_depth_folders(
    gt_dir: Path,
    pred_dir: Path,
    options: depth_metrics.DepthOptions,
    gt_format: str = "c3vd",
    pred_format: str | None = None,
    png_scale: float | None = None,
    clip: str | None = None,
    geometry: dict | None = None,
) -> dict:
    """Pair the folders' files by frame number, evaluate every frame, aggregate (per clip: `clip`,
    by default the ground-truth folder's name). Predictions of another size are resized onto
    the ground truth where `geometry` allows it (prism.train.depth_io.match_resolution), after
    cutting the ground truth to the crop predict's frames show (depth_io.ground_truth_crop);
    result["files"]["resized"] ({"from", "to", "interpolation", "n_frames"}) and
    ["gt_crop"] ([x, y, w, h] in ground-truth pixels) record it (None where not done)."""
    pred_format = pred_format or depth_io.detect_prediction_format(pred_dir)
    pairs = depth_io.pair_depth_files(gt_dir, pred_dir, gt_format, pred_format)
    clip = clip or Path(gt_dir).resolve().name
    frames = []
    resized = gt_crop = None
    for pair in pairs:
        gt = depth_io.load_depth(pair.gt, gt_format, png_scale)
        pred = depth_io.load_depth(pair.pred, pred_format, png_scale)
        box = depth_io.ground_truth_crop(gt.shape, geometry) if pred.shape != gt.shape else None
        if box is not None:  # the prediction shows this part of the ground truth only
            x, y, w, h = box
            gt, gt_crop = gt[y:y + h, x:x + w], list(box)
        if pred.shape != gt.shape:
            shape = list(pred.shape)
            pred = depth_io.match_resolution(pred, gt.shape, pair.pred, geometry, pair.gt)
            resized = resized or {"from": shape, "to": list(gt.shape), "interpolation": "bilinear",
                                  "n_frames": 0}
            resized["n_frames"] += 1
        try:
            frames.append(
                depth_metrics.depth_frame_metrics(gt, pred, options, clip=clip, frame=pair.frame)
            )
        except InputError as exc:  # name the file rather than the frame number
            raise InputError(pair.pred, exc.problem) from None
    result = depth_metrics.aggregate_depth(frames, options)
    result["files"] = {
        "gt": str(gt_dir),
        "pred": str(pred_dir),
        "gt_format": gt_format,
        "pred_format": pred_format,
        "png_scale": png_scale,
        "n_pairs": len(pairs),
        "resized": resized,
        "gt_crop": gt_crop,
    }
    result["per_frame"] = [f.to_dict() for f in frames]
    return result


def _depth_table(result: dict) -> str:
    opts = result["options"]
    lines = [
        f"depth: scaling {opts['scaling']}, range [{opts['min_depth']:g}, {opts['max_depth']:g}]"
    ]
    names = depth_metrics.DEPTH_METRICS
    lines.append(f"{'clip':<16}{'frames':>7}" + "".join(f"{n:>10}" for n in names))
    rows = list(result["per_clip"].items())
    if len(rows) > 1:
        rows.append(("overall", result["overall"]))
    for name, row in rows:
        lines.append(
            f"{name[:16]:<16}{row['n_frames']:>7}" + "".join(f"{row[n]:>10.4f}" for n in names)
        )
    overall = result["overall"]
    if overall["n_frames_without_valid_pixels"]:
        lines.append(
            f"{plural(overall['n_frames_without_valid_pixels'], 'frame')} without valid ground truth "
            "left out"
        )
    if opts["scaling"] == "median":
        lines.append(
            f"median-scaling ratio: median {overall['scale_median']:.4g}, "
            f"std {overall['scale_std']:.4g}"
        )
    return "\n".join(lines)


def _sidecar_png_scale(folder, given: float | None, options: depth_metrics.DepthOptions) -> tuple[float | None, str]:
    """The PNG scale to read `folder` with (predict.json's, or the given one) and the note that
    says where it came from ("" without predict.json); printed once the scores stand.

    Raises:
        InputError: --png-scale contradicts predict.json.
    """
    recorded = folder.png_scale
    if folder.sidecar is None:
        return given, ""
    if folder.depth_format == "npy":
        scale_text = "float32 .npy depth"
    else:
        if given is not None and not math.isclose(given, recorded, rel_tol=1e-6):
            raise InputError("--png-scale", f"{given:g} contradicts {folder.sidecar}, which records "
                                            f"{recorded:g} units per PNG value; leave --png-scale out")
        scale_text = f"{recorded:.6g} units per PNG value"
    after = ("median scaling makes the unit irrelevant" if options.scaling == "median"
             else f"--scaling {options.scaling} takes them as mm")
    note = f"{folder.sidecar}: {scale_text}, in the network's depth units ({after})"
    return (recorded if recorded is not None else given), note


@app.command()
def depth(
    gt: Path = typer.Option(
        ..., "--gt", help="Folder of ground-truth depth maps (C3VD: NNNN_depth.tiff)."
    ),
    pred: Path = typer.Option(
        ..., "--pred", help="Folder of predicted depth maps, NNNN.npy or 16-bit NNNN.png, or a `prism-eval "
                            "predict` output folder (its scale read from predict.json)."
    ),
    fmt: DepthFileFormat = typer.Option(
        DepthFileFormat.c3vd, "--format", help="Ground-truth format."
    ),
    pred_format: Optional[PredFileFormat] = typer.Option(
        None, "--pred-format", help="Prediction format; detected from the files if omitted."
    ),
    png_scale: Optional[float] = typer.Option(
        None,
        "--png-scale",
        callback=finite,
        help="Depth units (mm) per 16-bit PNG value: required for png16 files, except a `prism-eval "
             "predict` folder's (read from its predict.json).",
    ),
    max_depth: float = typer.Option(
        100.0, "--max-depth", callback=finite, help="Valid depth range upper end, mm (C3VD: 100)."
    ),
    min_depth: float = typer.Option(
        depth_metrics.DEFAULT_MIN_DEPTH, "--min-depth", callback=finite, help="Valid depth range lower end, mm."
    ),
    scaling: str = typer.Option(
        "median", "--scaling", help="median (per frame), none, or a fixed factor."
    ),
    as_json: bool = typer.Option(
        False, "--json", help="Print the result (with per-frame values) as JSON."
    ),
    out: Optional[Path] = out_option(),
    name: Optional[str] = name_option(),
    clip: Optional[str] = clip_option(),
) -> None:
    """Depth metrics (abs_rel, sq_rel, rmse, rmse_log, mae, medae, a1-a3) of predicted maps.

    Files pair by frame number: the digits that end the name, after removing the extension
    and a trailing `_depth` (0012_depth.tiff, 0012.npy, frame_0012.png are frame 12). Every
    ground-truth frame needs a prediction, and vice versa.
    --out DIR records the scores for `prism-eval compare`.

    A `prism-eval predict` output folder (or its depth/ subfolder) is read as written: the
    PNGs' scale (the checkpoint's max_depth / 65535 network units per value) comes from
    predict.json, said in one note line; a --png-scale that contradicts it is refused. Its
    depth is in the network's units, not mm: median scaling (the default) multiplies each
    frame by median(gt) / median(pred), so any global scale cancels and the range cap, applied
    after scaling, is in the ground truth's mm; --scaling none or FACTOR take the network's
    units as mm (times FACTOR).

    Resolution: a prediction of another size than the ground truth is resized to it,
    bilinearly, as Monodepth2's evaluation (the C3VD protocol) does; a note line and the JSON
    (files.resized) say so. A resize is right only when both show the same view. predict
    stores a centre square crop of the source (C3VD frames are 1350x1080): when predict.json
    records that crop, the frames were not undistorted (no --camera) and the ground truth is
    the source frame at any size, the ground truth is cut to that crop first (a note line,
    files.gt_crop) and only the part the prediction shows is scored. Otherwise a prediction of
    another aspect ratio, or of undistorted frames (C3VD ground truth is on the distorted
    image), is refused: evaluate those with `prism-eval run` on a store ingested with the
    ground truth, which holds depth on the stored frames.
    """
    options = depth_metrics.DepthOptions(
        max_depth=max_depth, min_depth=min_depth, scaling=parse_scaling(scaling)
    )
    folder = depth_io.open_prediction_folder(pred)
    png_scale, sidecar_note = _sidecar_png_scale(folder, png_scale, options)
    default_name = (folder.sidecar.parent if folder.sidecar else Path(pred)).resolve().name
    pending = prepare_out(out, name, clip, default_name, "depth", gt, options.to_dict())
    result = evaluate_depth_folders(gt, folder.folder, options, fmt.value, enum_value(pred_format), png_scale,
                                    clip=None if pending is None else pending.clip, geometry=folder.geometry)
    if folder.sidecar is not None:
        result["files"]["predict_json"] = str(folder.sidecar)
    if sidecar_note:
        typer.echo(f"note: {sidecar_note}", err=True)
    resized = result["files"]["resized"]
    if result["files"]["gt_crop"]:
        typer.echo(f"note: ground truth cut to {result['files']['gt_crop']} (x, y, w, h), the source's crop "
                   f"{folder.geometry['crop']} that the predictions show (predict.json)", err=True)
    if resized:
        typer.echo(f"note: {plural(resized['n_frames'], 'prediction')} of {tuple(resized['from'])} resized to the "
                   f"ground truth's {tuple(resized['to'])} (bilinear, as the C3VD / Monodepth2 evaluation does)",
                   err=True)
    if as_json:
        typer.echo(json.dumps(json_safe(result), indent=2))
    else:
        typer.echo(_depth_table(result))
    if pending is not None:
        part = {"depth": result["per_clip"][pending.clip], "depth_frames": result["per_frame"]}
        write_out(pending, part, result["files"], as_json)
