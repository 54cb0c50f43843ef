"""Initialising a task's networks from local files (never downloaded).

    monodepth2:FOLDER     Monodepth2's mono_640x192 files (encoder.pth, depth.pth, pose_encoder.pth, pose.pth)
    resnet:FILE           torchvision-format ResNet weights, into both encoders
    checkpoint:FILE       a prism checkpoint (e.g. a previous run's stage2.pt); networks it holds are loaded
    dexined:FILE          an official DexiNed checkpoint, into EdgeNet (stage 1 fine-tuning)

Extra input channels of a widened first convolution start from the mean RGB kernel (see
prism.models.resnet.widen_first_conv). Every missing, unexpected, skipped or adapted key is
reported in the returned lines; strict loading turns a missing or unexpected key into an error.

`start_weights` fills a fresh stage of a run: the init spec for the run's first stage, stage 2's
chosen checkpoint (`stage3_start`) for stage 3 after it. `init_record` is what a run records of its start (config.yaml's record section and every
checkpoint): the spec, or "random", and the sha256 of each weight file the spec reads, so that
a result names the exact weights it grew from.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from torch import nn

from prism.core.errors import InputError
from prism.train.checkpoint import load_checkpoint
from prism.models.monodepth2 import FILES as MONODEPTH2_FILES
from prism.models.monodepth2 import load_monodepth2
from prism.models.resnet import load_torchvision_resnet

log = logging.getLogger(__name__)

KINDS = ("monodepth2", "resnet", "checkpoint", "dexined")


def parse_init(spec: str) -> tuple[str, Path]:
    kind, sep, path = spec.partition(":")
    if not sep or kind not in KINDS or not path:
        raise InputError("--init", f"{spec!r}: expected KIND:PATH with KIND one of {', '.join(KINDS)}")
    return kind, Path(path)


def weight_files(spec: str) -> list[Path]:
    """The files `initialise(task, spec)` reads: Monodepth2's four (for the depth/pose task), else the one file."""
    kind, path = parse_init(spec)
    return [path / name for name in MONODEPTH2_FILES] if kind == "monodepth2" else [path]


def init_record(spec: str | None) -> dict:
    """{"spec": spec or "random", "files": {absolute path: sha256}} of the weights a run starts from.

    Raises:
        InputError: a weight file cannot be read.
    """
    from prism.pipeline.maps.extractors import file_sha256

    if spec is None:
        return {"spec": "random", "files": {}}
    files = {}
    for path in weight_files(spec):
        try:
            files[str(path.resolve())] = file_sha256(path)
        except OSError as exc:
            raise InputError(path, f"cannot read the --init weights ({exc.strerror or exc})") from None
    return {"spec": spec, "files": files}


def random_init_warning(config, init: str | None) -> str | None:
    """The warning line a run that starts stage 2 from random weights prints, or None.

    The paper starts DepthNet and PoseNet from Monodepth2's KITTI weights (mono_640x192);
    random weights stay a valid choice (an ablation, or no weights at hand), but never a
    silent one. EdgeNet (stage 1) and a stage-3-only run (which starts from a stage-2
    checkpoint) are not concerned.
    """
    if init is not None or config.run.stage not in ("2", "all"):
        return None
    return ("DepthNet and PoseNet start from random weights; the paper starts them from Monodepth2's "
            "mono_640x192 weights: pass --init monodepth2:FOLDER (the folder with encoder.pth, depth.pth, "
            "pose_encoder.pth and pose.pth)")


def initialise(task: nn.Module, spec: str) -> list[str]:
    """Fill `task`'s networks from `spec`; returns one report line per file loaded."""
    kind, path = parse_init(spec)
    models = task.models()
    if kind == "monodepth2":
        if "depth" not in models:
            raise InputError("--init", "monodepth2 weights fit the depth/pose task, not EdgeNet")
        reports = load_monodepth2(models["depth"], models["pose"], path)
        return [r.summary() for r in reports.values()]
    if kind == "resnet":
        if "depth" not in models:
            raise InputError("--init", "ResNet weights fit the depth/pose task, not EdgeNet")
        return [load_torchvision_resnet(models[name].encoder, path).summary() for name in ("depth", "pose")]
    if kind == "dexined":
        if "edgenet" not in models:
            raise InputError("--init", "DexiNed weights fit the edgenet preset")
        from prism.models.dexined import load_dexined

        return [load_dexined(models["edgenet"], path).summary()]
    payload = load_checkpoint(path)
    lines = []
    found = False
    for name, module in models.items():
        state = payload["models"].get(name)
        if state is None:
            continue
        found = True
        try:
            module.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise InputError(path, f"{name} weights do not fit this preset's network ({str(exc).splitlines()[0]}); "
                             "was it trained with another preset?") from None
        lines.append(f"{path} -> {name}: all {len(state)} keys loaded")
    if not found:
        raise InputError(path, f"holds networks {sorted(payload['models'])}, none of {sorted(models)}")
    return lines


def start_weights(task: nn.Module, stage: str, init: str | None, record: dict[str, Any], out: Path,
                  validated: bool) -> None:
    """Fill a fresh stage's networks: the init spec for the run's first stage, stage 2's chosen
    checkpoint (`stage3_start`) for stage 3 after it; records in the run's `record` what was read
    (with sha256): `record["init"]` and the stage's `start`.

    Args:
        init: the init spec for the run's first stage; None for a stage after the first.
        out: the run folder (stage 2's checkpoints, for stage 3).
        validated: the run has a validation manifest (stage 2's best may be chosen).

    Raises:
        InputError: stage 3 with no stage-2 weights and no --init.
    """
    entry = record["stages"][stage]
    if stage == "3" and init is None:
        start = stage3_start(out, record["stages"].get("2", {}), validated)
        if start is None:
            raise InputError("--init", "stage 3 needs stage-2 weights: run stage 2 first or pass "
                                       "--init checkpoint:FILE")
        path, entry["start"] = start
        for line in initialise(task, f"checkpoint:{path}"):
            log.info(line)
        return
    if init is not None:
        for line in initialise(task, init):
            log.info(line)
    record["init"] = init_record(init)
    if stage == "3":  # stage 3 alone: it starts from the --init weights
        files = record["init"]["files"]
        entry["start"] = {"rule": f"--init {init} (a stage-3 run alone)", **(
            {"checkpoint": next(iter(files)), "sha256": next(iter(files.values()))} if len(files) == 1
            else {"files": dict(files)})}


def stage3_start(out: Path, stage2: dict[str, Any], validated: bool) -> tuple[Path, dict[str, Any]] | None:
    """The stage-2 checkpoint in run folder `out` that stage 3 starts from, and its record: the
    rule that chose it, the file, its sha256 and its step. None when stage 2 left none.

    The rule: stage 2's best (best-stage2.pt) when a validation manifest chose one (`stage2`, the
    record of stage 2, has "best"), else stage 2's last weights (stage2.pt), and the record says why.
    """
    from prism.pipeline.maps.extractors import file_sha256

    best, last = out / "best-stage2.pt", out / "stage2.pt"
    if validated and best.is_file() and "best" in stage2:
        path, step = best, stage2["best"]["step"]
        rule = (f"best-stage2.pt: stage 2's checkpoint with the lowest {stage2['best']['metric']} on the "
                "validation manifest")
    elif last.is_file():
        path, step = last, stage2.get("steps")
        why = ("no validation value of stage 2 was finite" if validated
               else "no --val-manifest, so no best to choose")
        rule = f"stage2.pt: stage 2's last weights ({why})"
    else:
        return None
    return path, {"rule": rule, "checkpoint": str(path.resolve()), "sha256": file_sha256(path), "step": step}
