"""`prism-eval traj`: score an estimated trajectory against the ground truth (ATE/RTE/ROT)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from prism.cli.eval.app import (
    AlignMode,
    ProtocolName,
    TrajFormat,
    app,
    clip_option,
    enum_value,
    name_option,
    out_option,
    prepare_out,
    write_out,
)
from prism.cli.options import finite
from prism.core.errors import InputError, plural
from prism.train import trajectory_io, trajectory_metrics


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
    out: Optional[Path] = out_option(),
    name: Optional[str] = name_option(),
    clip: Optional[str] = clip_option(),
) -> None:
    """ATE, RTE and ROT of an estimated trajectory against the reference.

    TUM files pair poses by timestamp (nearest within --max-diff, as evo); a timestamp that
    several lines of one file share pairs by its last line (a warning names the others).
    KITTI files pair by line, so they must be equally long. Lengths are in the files' unit, angles in degrees
    (mm, to compare with prism runs). --out DIR records the scores for `prism-eval compare`.
    """
    from prism.train.external import pose_options

    pending = prepare_out(out, name, clip, est.stem, "pose", gt,
                           pose_options(protocol.value, enum_value(align), delta) if out is not None else {})
    ref, traj_est, info = load_trajectory_pair(gt, est, enum_value(fmt), max_diff)
    result = trajectory_metrics.trajectory_metrics(
        ref.poses, traj_est.poses, protocol=protocol.value, align=enum_value(align), delta=delta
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
        write_out(pending, {"pose": {k: v for k, v in result.items() if k != "files"}}, info, as_json)
