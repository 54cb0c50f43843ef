"""`prism-eval`'s typer app and what its commands share: the choice enums, the --out/--name/--clip
options and recording a scored method for `prism-eval compare`."""

from __future__ import annotations

import math
from enum import Enum
from pathlib import Path

import typer

from prism.cli.app import make_app
from prism.core.errors import InputError, plural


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


def json_safe(x):
    """NaN (a frame without valid pixels) as null: JSON has no NaN."""
    from prism.train import eval_report  # here: it loads the plotting code

    return eval_report.json_safe(x)


def enum_value(x):
    return None if x is None else x.value


def out_option():
    return typer.Option(None, "--out", help="Also record the scores in DIR/metrics.json (and metrics.md) for "
                                            "`prism-eval compare`; depth and traj of one method go to one DIR.")


def name_option():
    return typer.Option(None, "--name", help="With --out: the method's name, its row in compare (default: the "
                                             "name DIR records, else the prediction folder's / file's name).")


def clip_option():
    return typer.Option(None, "--clip", help="With --out: the clip scored (default: the ground-truth folder's "
                                             "name, or the ground-truth file's stem less `_gt`).")


def prepare_out(out: Path | None, name: str | None, clip: str | None, default_name: str, kind: str, gt: Path,
                 options: dict):
    """Check --out before scoring (prism.train.external.prepare); None without --out."""
    from prism.train import external

    if out is None:
        for option, value in (("--name", name), ("--clip", clip)):
            if value is not None:
                raise InputError(option, f"{option} names what --out records; give --out DIR with it")
        return None
    return external.prepare(out, name, default_name, kind, clip or external.default_clip(kind, gt), options)


def write_out(pending, part: dict, files: dict, as_json: bool) -> None:
    """Write the pending result; its notes on stderr, where it went on stdout (not with --json)."""
    doc, notes = pending.write(part, files)
    for note in notes:
        typer.echo(f"note: {note}", err=True)
    if not as_json:
        typer.echo(f"{pending.name}, clip {pending.clip} -> {pending.out / 'metrics.json'} "
                   f"({plural(doc['overall']['n_clips'], 'clip')} recorded)")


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


def warn_check(check) -> None:
    """The problems --allow-other-maps let through, one warning line each."""
    for line in check.warnings:
        typer.echo(f"warning: {line}", err=True)


def check_store_maps(checkpoint: Path, predictor, store, clip_ids: list[str], allow_other: bool):
    """The stored maps of `clip_ids` against the checkpoint's training maps (prism.train.map_record)."""
    from prism.train import map_record

    names = [n for n in predictor.required_maps() if n in map_record.MAP_OPTIONS]
    check = map_record.check_maps(
        checkpoint, predictor.maps_record, names, map_record.store_maps(store, clip_ids, names), allow_other,
        where=lambda clip_id: f"{store.path}/clips/{clip_id}",
        fix=lambda name, trained: (f"recompute them with `prism-data maps --store {store.path} "
                                   f"{map_record.maps_options(name, trained)} --overwrite`"),
    )
    warn_check(check)
    return check


def progress_bar(total: int | None, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", leave=False, dynamic_ncols=True, disable=None)
