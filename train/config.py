"""Training configuration: frozen dataclasses, loaded from YAML, overridden from the command line.

A run's whole configuration is one `TrainConfig` (sections data, model, loss, optim, run). It is
saved as `config.yaml` in the run folder and inside every checkpoint, and a model is rebuilt from
it. Unknown keys are rejected with the file and the key named, so a typo never trains silently
with a default.

    data:  {manifest: m.json, val_manifest: null, workers: 2, colour_jitter: true, flip: false}
    model: {num_layers: 18, depth_maps: [lum], pose_maps: [edge], init: null}
    loss:  {smoothness: 0.001, edge: 1.0, edge_loss: stage3, supervised_weight: 0.0}
    optim: {lr: 0.0001, batch_size: 12, epochs: 20, step_epochs: 15, gamma: 0.1}
    run:   {out: runs/prism, device: auto, seed: 0, stage: all, preset: prism}
    record: {description, configuration, stages_run, init: {spec, files}, stages: {...}}  # the trainer's

Every number must be finite: a NaN or infinite learning rate or loss weight only turns the
weights into NaN, so it is refused with the key named. A run's `config.yaml` also holds a
`record` section (what the run started from and which stages ran, see prism.train.loop); it is
not a setting, and reading the file back as a config skips it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

import yaml

from prism.core.errors import InputError
from prism.pipeline.atomic import write_atomic

MAP_NAMES = ("edge", "lum")

#: The section of a run's config.yaml that records what the run did; not a setting.
RECORD_SECTION = "record"


@dataclass(frozen=True)
class DataConfig:
    """Where samples come from and how they are augmented.

    Attributes:
        manifest: the training manifest (triplets for stages 2-3, frames for EdgeNet).
        val_manifest: optional validation manifest; by default the training manifest's store
            is not re-split, and validation runs only when one is given.
        size: network input side in pixels; stored frames of another size are resized on load.
        workers: DataLoader worker processes.
        colour_jitter: brightness, contrast, saturation 0.8-1.2, hue +-0.1 with p = 0.5, one draw
            per sample shared by its frames, on the network inputs only.
        flip: random horizontal flip with cx mirrored (off in the paper); one draw per sample
            from (seed, stage, epoch, sample index), so a resumed run flips the same samples.
        val_max_depth: validation depth cap in mm (ground truth above it is ignored,
            median-scaled predictions are capped to it); 100 mm is the C3VD protocol's.
    """

    manifest: str = ""
    val_manifest: str | None = None
    size: int | None = None
    workers: int = 2
    colour_jitter: bool = True
    flip: bool = False
    val_max_depth: float = 100.0


@dataclass(frozen=True)
class ModelConfig:
    """Networks and their inputs.

    Attributes:
        num_layers: ResNet depth of both encoders (18, 34 or 50).
        depth_maps: maps concatenated after RGB at DepthNet's input ([] = RGB only).
        pose_maps: maps concatenated after RGB per frame at PoseNet's input.
        init: None (random), `monodepth2:FOLDER` (mono_640x192 files), `resnet:FILE`
            (torchvision-format ImageNet weights) or `checkpoint:FILE` (a prism run).
        min_depth, max_depth: the disparity-to-depth range (Monodepth2 units).
    """

    num_layers: int = 18
    depth_maps: tuple[str, ...] = ()
    pose_maps: tuple[str, ...] = ()
    init: str | None = None
    min_depth: float = 0.1
    max_depth: float = 100.0


@dataclass(frozen=True)
class LossWeights:
    """Weights of the self-supervised objective (prism.train.losses): the first four keys of the
    config's `loss` section, written once here.

    Attributes:
        ssim_alpha: SSIM share of the photometric error (0.85).
        smoothness: lambda_smooth. Default 1e-3, the value Monodepth2 and the PRISM reference
            code train with (the paper's text says 0.1; SHADeS uses 0.01).
        edge: lambda_edge of L_stage3 = L_stage2 + lambda_edge L_edge (1 in the paper).
        edge_error_scale: the reference's 0.5 on the edge photometric error.
    """

    ssim_alpha: float = 0.85
    smoothness: float = 1e-3
    edge: float = 1.0
    edge_error_scale: float = 0.5


@dataclass(frozen=True)
class LossConfig(LossWeights):
    """The `loss` section: the weights (`LossWeights`: ssim_alpha, smoothness, edge,
    edge_error_scale) and which losses run.

    Attributes:
        edge_loss: "stage3" (in stage 3 only: PoseNet refined, DepthNet frozen; the paper's
            proposal and the default; stage 2 is unchanged by it), "joint" (both networks
            trained with the edge loss in stage 2) or "none" (stage 2 runs only: stage 3 is the
            edge-guided refinement by definition, so a run that includes it refuses "none").
        supervised_weight: weight of L1 to ground-truth depth (C3VD variant; 0 = off).
        automask: Monodepth2's identity automasking.
    """

    edge_loss: str = "stage3"
    supervised_weight: float = 0.0
    automask: bool = True

    @property
    def weights(self) -> LossWeights:
        """The weights alone, what the loss functions take."""
        return LossWeights(**{f.name: getattr(self, f.name) for f in fields(LossWeights)})


@dataclass(frozen=True)
class OptimConfig:
    """Adam with a step schedule, as the paper (per stage).

    Attributes:
        lr: learning rate.
        betas: Adam's betas.
        weight_decay: L2 weight decay (EdgeNet uses 1e-8).
        batch_size: samples per step (per process under DDP).
        epochs: epochs per stage.
        step_epochs: the learning rate is multiplied by `gamma` after this many epochs
            (stepped at the end of an epoch).
        gamma: the step factor.
        max_steps: stop a stage after this many optimiser steps (None = no limit).
    """

    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    batch_size: int = 12
    epochs: int = 20
    step_epochs: int = 15
    gamma: float = 0.1
    max_steps: int | None = None


@dataclass(frozen=True)
class RunConfig:
    """Where and how the run executes.

    Attributes:
        out: the run folder (config.yaml, metrics.jsonl, checkpoints).
        device: "auto" (cuda when available), "cpu", "cuda" or "cuda:N".
        seed: the seed of every generator (data order, augmentation, init).
        stage: "2", "3", "all" (2 then 3) or "1" (EdgeNet).
        preset: the preset name this config was built from (recorded, not interpreted).
        log_every: steps between log lines (and host-device syncs).
        precision: "auto" (bf16 autocast on CUDA, fp32 on the CPU), "bf16" or "fp32".
        compile: torch.compile the networks.
        max_bad_steps: consecutive non-finite losses that stop the run.
        tensorboard: write TensorBoard events when the package is installed.
        image_every: steps between TensorBoard depth-map images.
        keep_epochs: per-epoch checkpoints (checkpoints/stage<S>_epoch<E>.pt, weights only) kept
            per stage, the newest; older ones are deleted as new ones are written; 0 writes none.
        save_init: write init.pt, the networks before the first step (weights only).
    """

    out: str = "runs/prism"
    device: str = "auto"
    seed: int = 0
    stage: str = "2"
    preset: str = "baseline"
    log_every: int = 10
    precision: str = "auto"
    compile: bool = False
    max_bad_steps: int = 20
    tensorboard: bool = True
    image_every: int = 200
    keep_epochs: int = 2
    save_init: bool = False


@dataclass(frozen=True)
class TrainConfig:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (tuples as lists), for YAML and checkpoints."""
        return _plain(dataclasses.asdict(self))

    def validate(self, source: str = "config") -> "TrainConfig":
        """Check values a dataclass cannot: finite numbers, choices and ranges. Returns self."""
        for section_name, section_type in _SECTION_TYPES.items():
            section = getattr(self, section_name)
            for f in fields(section_type):
                _check_finite(f"{section_name}.{f.name}", getattr(section, f.name), source)
        for name in (*self.model.depth_maps, *self.model.pose_maps):
            if name not in MAP_NAMES:
                raise InputError(source, f"model: unknown map {name!r}; expected one of {', '.join(MAP_NAMES)}")
        checks = [
            (self.loss.edge_loss in ("none", "stage3", "joint"), "loss.edge_loss must be none, stage3 or joint"),
            (self.run.stage in ("1", "2", "3", "all"), "run.stage must be 1, 2, 3 or all"),
            (self.run.precision in ("auto", "bf16", "fp32"), "run.precision must be auto, bf16 or fp32"),
            (self.model.num_layers in (18, 34, 50), "model.num_layers must be 18, 34 or 50"),
            (self.optim.batch_size >= 1, "optim.batch_size must be >= 1"),
            (self.optim.epochs >= 1, "optim.epochs must be >= 1"),
            (self.optim.lr > 0, "optim.lr must be > 0"),
            (self.optim.max_steps is None or self.optim.max_steps >= 1, "optim.max_steps must be >= 1"),
            (self.data.size is None or (self.data.size >= 64 and self.data.size % 32 == 0),
             "data.size must be a multiple of 32 and at least 64 (the encoder downsamples 32x; the "
             "decoder's reflection padding needs a 2x2 bottleneck)"),
            (self.data.workers >= 0, "data.workers must be >= 0"),
            (self.data.val_max_depth > 0, "data.val_max_depth must be > 0 (mm)"),
            (self.run.log_every >= 1, "run.log_every must be >= 1"),
            (self.run.image_every >= 1, "run.image_every must be >= 1"),
            (self.run.keep_epochs >= 0, "run.keep_epochs must be >= 0 (0: no per-epoch checkpoints)"),
            (0 < self.model.min_depth < self.model.max_depth, "model: need 0 < min_depth < max_depth"),
        ]
        for ok, message in checks:
            if not ok:
                raise InputError(source, message)
        return self


    def check_stages(self, source: str = "config") -> "TrainConfig":
        """Refuse what a run that trains this config must not do; returns self.

        A run that includes stage 3 needs the edge-guided loss (stage 3 *is* PoseNet's
        refinement with it). Kept out of `validate` so that checkpoints written before this
        rule still load for evaluation.
        """
        if self.run.stage in ("3", "all") and self.loss.edge_loss == "none":
            raise InputError(source, f"loss.edge_loss none with run.stage {self.run.stage}: stage 3 is PoseNet's "
                                     "refinement with the edge-guided loss and does not run without it; use "
                                     "--edge-loss stage3 (the default) or train stage 2 alone (--stage 2)")
        return self


def _check_finite(key: str, value: Any, source: str) -> None:
    items = value if isinstance(value, (list, tuple)) else (value,)
    for item in items:
        if isinstance(item, float) and not math.isfinite(item):
            raise InputError(source, f"{key}: expected a finite number, got {item}")


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _coerce(section: type, name: str, value: Any, source: str) -> Any:
    """Convert YAML values to the field's type (lists to tuples), rejecting wrong types."""
    default = next(f for f in fields(section) if f.name == name)
    annotation = str(default.type)
    if annotation.startswith("tuple"):
        if isinstance(value, str):
            value = [v for v in value.split(",") if v]
        if not isinstance(value, (list, tuple)):
            raise InputError(source, f"{section.__name__}.{name}: expected a list, got {value!r}")
        return tuple(value)
    if annotation in ("int", "float") or annotation.startswith(("int |", "float |")):
        if value is None and "None" in annotation:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(source, f"{section.__name__}.{name}: expected a number, got {value!r}")
        if annotation.startswith("int"):
            if isinstance(value, float) and not value.is_integer():  # also NaN and infinities
                raise InputError(source, f"{section.__name__}.{name}: expected a whole number, got {value!r}")
            return int(value)
        try:
            number = float(value)
        except OverflowError:  # an integer beyond float's range
            number = math.inf
        if not math.isfinite(number):
            raise InputError(source, f"{section.__name__}.{name}: expected a finite number, got {value!r}")
        return number
    if annotation == "bool" and not isinstance(value, bool):
        raise InputError(source, f"{section.__name__}.{name}: expected true or false, got {value!r}")
    if annotation.startswith("str"):
        if value is None and "None" in annotation:
            return None
        # YAML reads `stage: 2` as a number; a number is a fine spelling of a string value.
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        if not isinstance(value, str):
            raise InputError(source, f"{section.__name__}.{name}: expected a string, got {value!r}")
    return value


_SECTIONS = {f.name: f.type for f in fields(TrainConfig)}
_SECTION_TYPES = {"data": DataConfig, "model": ModelConfig, "loss": LossConfig, "optim": OptimConfig, "run": RunConfig}


def merge(config: TrainConfig, overrides: Mapping[str, Any], source: str = "config") -> TrainConfig:
    """A new config with `overrides` ({section: {key: value}}) applied; unknown keys rejected."""
    if not isinstance(overrides, Mapping):
        raise InputError(source, "expected a mapping of sections (data, model, loss, optim, run)")
    sections = {}
    for section_name, values in overrides.items():
        if section_name == RECORD_SECTION:  # a run's config.yaml read back: what it did, not settings
            continue
        if section_name not in _SECTION_TYPES:
            raise InputError(source, f"unknown section {section_name!r}; expected one of {', '.join(_SECTION_TYPES)}")
        section_type = _SECTION_TYPES[section_name]
        if values is None:
            continue
        if not isinstance(values, Mapping):
            raise InputError(source, f"section {section_name!r} must be a mapping")
        known = {f.name for f in fields(section_type)}
        for key in values:
            if key not in known:
                raise InputError(source, f"unknown key {section_name}.{key}; expected one of {', '.join(sorted(known))}")
        current = getattr(config, section_name)
        changes = {k: _coerce(section_type, k, v, source) for k, v in values.items()}
        sections[section_name] = replace(current, **changes)
    return replace(config, **sections)


def load_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(path, "config file not found") from None
    except yaml.YAMLError as exc:
        raise InputError(path, f"not valid YAML ({exc.__class__.__name__}: {str(exc).splitlines()[0]})") from None
    return {} if data is None else data


def from_dict(data: Mapping[str, Any], source: str = "config") -> TrainConfig:
    """Rebuild a config from `to_dict()` output (a checkpoint's or a config.yaml's)."""
    return merge(TrainConfig(), data, source).validate(source)


def save_yaml(config: TrainConfig, path: Path, record: Mapping[str, Any] | None = None) -> None:
    """Write `config` (and, for a run's config.yaml, its `record` section) to `path` atomically.

    A run rewrites its config.yaml as stages start and end: a reader (or a kill mid-write)
    must see the previous file or the new one, never half of one.
    """
    path = Path(path)
    data = config.to_dict()
    if record is not None:
        data[RECORD_SECTION] = dict(record)
    write_atomic(path, yaml.safe_dump(data, sort_keys=False).encode("utf-8"))
