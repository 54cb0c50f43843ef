"""`prism-eval`: evaluate a trained model, any method's outputs, and compare runs.

    prism-eval run     --checkpoint CKPT --manifest TEST.json [--out DIR] [--device auto|cpu|cuda]
                       [--protocol prism|simcol|sfmlearner] [--max-depth 100] [--scaling median]
                       [--batch-size 16] [--strips 8] [--allow-other-maps] [--json]
    prism-eval predict --checkpoint CKPT (--video FILE [--camera CAMERA.yaml] | --store STORE --clip ID
                       | --images DIR [--fps 25]) --out DIR [--edges SPEC] [--lum SPEC] [--allow-other-maps]
                       [--depth-format png16|npy]
    prism-eval compare DIR1 DIR2 ... | SWEEP_EVAL [--baseline DIR] [--format text|markdown|latex|csv]
                       [--out FILE.md|.tex|.csv|.png|STEM ...] [--allow-mixed] [--json]
    prism-eval traj  --gt GT.txt --est EST.txt [--format tum|kitti] [--align sim3|se3|scale|none]
                     [--delta 1] [--protocol prism|simcol|sfmlearner] [--max-diff 0.01] [--json]
                     [--out DIR [--name METHOD] [--clip ID]]
    prism-eval depth --gt DIR --pred DIR|PREDICT_OUT [--format c3vd|npy|png16] [--pred-format npy|png16]
                     [--png-scale MM_PER_UNIT] [--max-depth 100] [--min-depth 0.001]
                     [--scaling median|none|FACTOR] [--json] [--out DIR [--name METHOD] [--clip ID]]

`traj` and `depth` score any method's outputs; with --out they also record them as a result
`compare` reads (prism.train.external: DIR/metrics.json, one method per folder, one clip per call).

Commands stay thin: read the files (prism.train.trajectory_io, prism.train.depth_io), call
the library (prism.train.depth_metrics, .trajectory_metrics, .evaluate, .predict, .compare), print a table or JSON. Bad
input is one `error:` line and exit code 2.
"""

from __future__ import annotations

import dataclasses
import json
import math
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from prism.cli.app import make_app
from prism.cli.options import finite
from prism.core.errors import InputError, plural
from prism.train import depth_io, depth_metrics, trajectory_io, trajectory_metrics

app = make_app(
    "prism-eval",
    "Evaluate depth maps (Eigen metrics, C3VD protocol) and trajectories "
    "(ATE/RTE/ROT, evo-compatible).",
)


class TrajFormat(str, Enum):
    tum = "tum"
    kitti = "kitti"


class AlignMode(str, Enum):
    sim3 = "sim3"
    se3 = "se3"
    scale = "scale"
    none = "none"


class ProtocolName(str, Enum):
    prism = "prism"
    simcol = "simcol"
    sfmlearner = "sfmlearner"


class DepthFileFormat(str, Enum):
    c3vd = "c3vd"
    npy = "npy"
    png16 = "png16"


class PredFileFormat(str, Enum):
    npy = "npy"
    png16 = "png16"


def _json_safe(x):
    """NaN (a frame without valid pixels) as null: JSON has no NaN."""
    from prism.train.eval_report import json_safe

    return json_safe(x)


def _value(x):
    return None if x is None else x.value


def _out_option():
    return typer.Option(None, "--out", help="Also record the scores in DIR/metrics.json (and metrics.md) for "
                                            "`prism-eval compare`; depth and traj of one method go to one DIR.")


def _name_option():
    return typer.Option(None, "--name", help="With --out: the method's name, its row in compare (default: the "
                                             "name DIR records, else the prediction folder's / file's name).")


def _clip_option():
    return typer.Option(None, "--clip", help="With --out: the clip scored (default: the ground-truth folder's "
                                             "name, or the ground-truth file's stem less `_gt`).")


def _prepare_out(out: Path | None, name: str | None, clip: str | None, default_name: str, kind: str, gt: Path,
                 options: dict):
    """Check --out before scoring (prism.train.external.prepare); None without --out."""
    from prism.train import external

    if out is None:
        for option, value in (("--name", name), ("--clip", clip)):
            if value is not None:
                raise InputError(option, f"{option} names what --out records; give --out DIR with it")
        return None
    return external.prepare(out, name, default_name, kind, clip or external.default_clip(kind, gt), options)


def _write_out(pending, part: dict, files: dict, as_json: bool) -> None:
    """Write the pending result; its notes on stderr, where it went on stdout (not with --json)."""
    doc, notes = pending.write(part, files)
    for note in notes:
        typer.echo(f"note: {note}", err=True)
    if not as_json:
        typer.echo(f"{pending.name}, clip {pending.clip} -> {pending.out / 'metrics.json'} "
                   f"({plural(doc['overall']['n_clips'], 'clip')} recorded)")


# --- traj ---------------------------------------------------------------------------------------


def load_trajectory_pair(
    gt: Path, est: Path, fmt: str | None, max_diff: float
) -> tuple[trajectory_io.Trajectory, trajectory_io.Trajectory, dict]:
    """Read both files and pair their poses (by timestamp for TUM, by line for KITTI)."""
    fmt_gt = fmt or trajectory_io.detect_format(gt)
    fmt_est = fmt or trajectory_io.detect_format(est)
    if fmt_gt != fmt_est:
        raise InputError(
            est,
            f"is a {fmt_est.upper()} file but {gt} is {fmt_gt.upper()}; use one format for both",
        )
    ref = trajectory_io.read_trajectory(gt, fmt_gt)
    traj = trajectory_io.read_trajectory(est, fmt_est)
    info = {"gt": str(gt), "est": str(est), "format": fmt_gt, "n_gt": len(ref), "n_est": len(traj)}
    if fmt_gt == "kitti":
        if len(ref) != len(traj):
            raise InputError(
                est,
                f"has {len(traj)} poses but {gt} has {len(ref)}; KITTI files pair by line, "
                "so both must have one line per frame",
            )
    else:
        for trajectory in (ref, traj):
            repeated = trajectory_io.repeated_timestamps(trajectory)
            if len(repeated):
                info.setdefault("repeated_timestamps", {})[trajectory.source] = [
                    int(trajectory.lines[i]) for i in repeated]
        ref, traj = trajectory_io.associate(ref, traj, max_diff)
        info["max_diff_s"] = max_diff
    info["n_matched"] = len(ref)
    return ref, traj, info


def _traj_table(result: dict) -> str:
    if result["protocol"] == "prism":
        head = f"protocol prism: evo APE/RPE, alignment {result['alignment']}"
        head += f", delta {plural(result['delta_frames'], 'frame')}"
    elif result["protocol"] == "simcol":
        head = "protocol simcol: first pose + global scale"
        head += f", delta {plural(result['delta_frames'], 'frame')}, headline median"
    else:
        head = f"protocol sfmlearner: {result['snippet_frames']}-frame snippets"
        head += f" ({result['n_snippets']}), headline mean"
    scale = result.get("scale", result.get("scale_median"))
    lines = [head, f"{result['n_poses']} poses, scale {scale:.6g}"]
    stats = ("rmse", "mean", "median", "std", "min", "max")
    lines.append(f"{'metric':<10}" + "".join(f"{s:>12}" for s in stats))
    for key, label in (("ate", "ATE"), ("rte", "RTE"), ("rot", "ROT (deg)")):
        if key in result:
            lines.append(f"{label:<10}" + "".join(f"{result[key][s]:>12.6f}" for s in stats))
    return "\n".join(lines)


@app.command()
def traj(
    gt: Path = typer.Option(
        ..., "--gt", help="Reference trajectory (TUM or KITTI text file, camera-to-world)."
    ),
    est: Path = typer.Option(..., "--est", help="Estimated trajectory, same format as --gt."),
    fmt: Optional[TrajFormat] = typer.Option(
        None,
        "--format",
        help="File format; detected from the number of fields per line if omitted.",
    ),
    align: Optional[AlignMode] = typer.Option(
        None,
        "--align",
        help="Umeyama alignment for protocol prism (default sim3, as evo --align --correct_scale).",
    ),
    delta: Optional[int] = typer.Option(
        None, "--delta", help="RPE distance in frames (default 1)."
    ),
    protocol: ProtocolName = typer.Option(
        ProtocolName.prism,
        "--protocol",
        help="prism (evo ATE/RTE/ROT), simcol (SimCol3D), sfmlearner (5-frame ATE).",
    ),
    max_diff: float = typer.Option(
        0.01, "--max-diff", min=0.0, callback=finite, help="TUM: largest time difference (s) of associated poses."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    out: Optional[Path] = _out_option(),
    name: Optional[str] = _name_option(),
    clip: Optional[str] = _clip_option(),
) -> None:
    """ATE, RTE and ROT of an estimated trajectory against the reference.

    TUM files pair poses by timestamp (nearest within --max-diff, as evo); a timestamp that
    several lines of one file share pairs by its last line (a warning names the others).
    KITTI files pair by line, so they must be equally long. Lengths are in the files' unit, angles in degrees
    (mm, to compare with prism runs). --out DIR records the scores for `prism-eval compare`.
    """
    from prism.train.external import pose_options

    pending = _prepare_out(out, name, clip, est.stem, "pose", gt,
                           pose_options(protocol.value, _value(align), delta) if out is not None else {})
    ref, traj_est, info = load_trajectory_pair(gt, est, _value(fmt), max_diff)
    result = trajectory_metrics.trajectory_metrics(
        ref.poses, traj_est.poses, protocol=protocol.value, align=_value(align), delta=delta
    )
    result = {**result, "files": info}
    for path, lines in info.get("repeated_timestamps", {}).items():
        shown = ", ".join(map(str, lines[:5])) + (f" and {len(lines) - 5} more" if len(lines) > 5 else "")
        typer.echo(f"warning: {path}: {plural(len(lines), 'pose')} {'has' if len(lines) == 1 else 'have'} the "
                   f"timestamp of a later line ({'line' if len(lines) == 1 else 'lines'} {shown}); "
                   "the last pose of each timestamp is used, as evo does, and these are left out", err=True)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
    else:
        typer.echo(_traj_table(result))
        typer.echo(
            f"{info['n_matched']} of {info['n_gt']} reference poses matched ({info['format']})"
        )
    shorter = min(info["n_gt"], info["n_est"])
    if info["n_matched"] < shorter:
        typer.echo(
            f"warning: only {info['n_matched']} of {shorter} poses associated "
            f"(--max-diff {max_diff} s)",
            err=True,
        )
    if pending is not None:
        _write_out(pending, {"pose": {k: v for k, v in result.items() if k != "files"}}, info, as_json)


# --- depth --------------------------------------------------------------------------------------


def parse_scaling(text: str) -> str | float:
    """'median', 'none' or a positive factor, from the --scaling option."""
    lowered = text.strip().lower()
    if lowered in ("median", "none"):
        return lowered
    try:
        factor = float(lowered)
    except ValueError:
        raise InputError(
            "--scaling", f"expected 'median', 'none' or a number, got {text!r}"
        ) from None
    if not (math.isfinite(factor) and factor > 0):
        raise InputError("--scaling", f"expected a positive factor, got {text!r}")
    return factor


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
    out: Optional[Path] = _out_option(),
    name: Optional[str] = _name_option(),
    clip: Optional[str] = _clip_option(),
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
    pending = _prepare_out(out, name, clip, default_name, "depth", gt, options.to_dict())
    result = evaluate_depth_folders(gt, folder.folder, options, fmt.value, _value(pred_format), png_scale,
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
        typer.echo(json.dumps(_json_safe(result), indent=2))
    else:
        typer.echo(_depth_table(result))
    if pending is not None:
        part = {"depth": result["per_clip"][pending.clip], "depth_frames": result["per_frame"]}
        _write_out(pending, part, result["files"], as_json)


# --- run ----------------------------------------------------------------------------------------


def _warn(check) -> None:
    """The problems --allow-other-maps let through, one warning line each."""
    for line in check.warnings:
        typer.echo(f"warning: {line}", err=True)


def _check_store_maps(checkpoint: Path, predictor, store, clip_ids: list[str], allow_other: bool):
    """The stored maps of `clip_ids` against the checkpoint's training maps (prism.train.map_record)."""
    from prism.train import map_record

    names = [n for n in predictor.required_maps() if n in map_record.MAP_OPTIONS]
    check = map_record.check_maps(
        checkpoint, predictor.maps_record, names, map_record.store_maps(store, clip_ids, names), allow_other,
        where=lambda clip_id: f"{store.path}/clips/{clip_id}",
        fix=lambda name, trained: (f"recompute them with `prism-data maps --store {store.path} "
                                   f"{map_record.maps_options(name, trained)} --overwrite`"),
    )
    _warn(check)
    return check


def _progress(total: int | None, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", leave=False, dynamic_ncols=True, disable=None)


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
        align=_value(align),
        delta=delta,
        batch_size=batch_size,
    )
    test = load_manifest(manifest)
    specs = clips_from_manifest(test)
    predictor = CheckpointPredictor.from_checkpoint(checkpoint, device)
    store = Store(test.store_path)
    check_clip_inputs(store, specs, predictor)  # before anything is written
    maps = _check_store_maps(checkpoint, predictor, store, [s.clip_id for s in specs], allow_other_maps)
    writer = RunWriter(out, specs, strips)
    inputs = {"manifest": str(manifest), "store": str(test.store_path), "kind": test.kind,
              "clips": [s.clip_id for s in specs], "maps": maps.doc}
    bar = _progress(sum(len(s.frames) for s in specs), "evaluating")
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


# --- predict ------------------------------------------------------------------------------------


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
        maps = _check_store_maps(checkpoint, predictor, Store(store), [clip], allow_other_maps)
    else:  # the extractors are built and checked before anything is ingested
        extractors, maps = prediction.choose_extractors(predictor, {"edge": edges, "lum": lum}, allow_other_maps,
                                                        str(video or images), device=str(predictor.device))
        _warn(maps)
    cleanup = None
    try:
        if source_clip is None:
            opened, clip_id = Store(store), clip
        else:
            if camera_model is None:
                typer.echo("note: no --camera: frames are cropped and resized but not undistorted", err=True)
            side = size or predictor.size or 288
            work, cleanup = prediction.temporary_store(out, keep_store)
            bar = _progress(None, "ingesting")
            try:
                opened, clip_id = prediction.stage_source(source_clip, work, extractors, size=side, camera=camera_model,
                                                          on_frames=bar.update)
            finally:
                bar.close()
        bar = _progress(opened.clip(clip_id).n_frames, "predicting")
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


# --- compare ------------------------------------------------------------------------------------


class CompareFormat(str, Enum):
    text = "text"
    markdown = "markdown"
    latex = "latex"
    csv = "csv"


@app.command()
def compare(
    runs: list[Path] = typer.Argument(
        ..., help="prism-eval run output folders (or their metrics.json), other methods' folders written by "
                  "`depth/traj --out`, or folders holding several, such as an evaluated sweep "
                  "(EVAL/<run>/metrics.json)."),
    baseline: Optional[Path] = typer.Option(None, "--baseline", help="Mark changes against this run's row."),
    fmt: CompareFormat = typer.Option(
        CompareFormat.text, "--format", help="What is printed: text (aligned, best *, second '), markdown, "
                                             "latex (booktabs) or csv (one line per run and metric)."),
    out: Optional[list[Path]] = typer.Option(
        None, "--out", help="Also write the table to FILE, in the format its suffix names: .txt .md .tex .csv "
                            ".json, or .png (bar chart of AbsRel and ATE, error bars over seeds); any other "
                            "path is a stem: STEM.md, STEM.csv, STEM.tex and STEM.png. Repeatable."),
    allow_mixed: bool = typer.Option(
        False, "--allow-mixed", help="Show runs whose depth or poses were scored differently (depth scaling or "
                                     "range; pose protocol, alignment or delta) side by side, with a warning, "
                                     "instead of refusing them."),
    as_json: bool = typer.Option(False, "--json", help="Print the table as JSON (instead of --format)."),
) -> None:
    """One table across runs, shaped like the paper's Table 3.

    Runs that differ only in the training seed (read from the config.yaml beside each evaluated
    checkpoint) form one row: mean ± std over them, n runs. Check marks say which maps DepthNet
    and PoseNet take and whether the checkpoint is after stage 3; then depth, then pose metrics.
    The best value of each column is marked, and the second. Another method's outputs
    (`depth/traj --out`) are a row of their own, named by the method, "-" in the check marks.
    Runs scored with other depth options or another pose protocol are refused (--allow-mixed).
    """
    from prism.train import compare as comparing

    table = comparing.compare_runs(runs, baseline, allow_mixed)
    if out:
        comparing.write_outputs(table, out)
    for note in table.notes:
        typer.echo(f"warning: {note}", err=True)
    typer.echo(comparing.render(table, "json" if as_json else fmt.value).rstrip())


def main() -> None:
    """Entry point of the `prism-eval` console script."""
    app(prog_name="prism-eval")
