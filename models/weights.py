"""Loading weight files into our models by key mapping, with every key accounted for.

Pretrained weights come from local files only (Monodepth2's ``mono_640x192`` folder,
torchvision-format ResNet files, official DexiNed checkpoints, SHADeS decomposition weights).
Each loader maps the file's keys onto a module's keys and returns a :class:`LoadReport` that
says what happened to every key: loaded as is, adapted (a widened first convolution),
skipped on purpose (a classifier head, metadata such as Monodepth2's ``height``), left at its
default (BatchNorm's ``num_batches_tracked``, absent from old files), missing or unexpected.
Nothing is dropped silently: with ``strict=True`` (the default) a missing or unexpected key is
an :class:`~prism.core.errors.InputError`; with ``strict=False`` it is logged and returned.
A tensor of the wrong shape is always an ``InputError`` naming the key and both shapes.

Files are read with ``torch.load(..., weights_only=True)``: no code from a weight file runs.
"""

from __future__ import annotations

import logging
import pickle
import re
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from prism.core.errors import InputError

logger = logging.getLogger(__name__)

#: The format key of a prism training checkpoint: prism.train.checkpoint writes it, and
#: prism.pipeline.maps.learned recognises a checkpoint by it when reading EdgeNet's weights.
CHECKPOINT_FORMAT = "prism-checkpoint/1"

#: An adapter turns a file tensor into the model's shape, or raises ValueError saying why not.
#: It returns the new tensor and one sentence describing what it did (for the report).
Adapter = Callable[[torch.Tensor, torch.Size], tuple[torch.Tensor, str]]

#: Decides whether a file key is skipped on purpose: returns the reason, or None to keep it.
SkipRule = Callable[[str], "str | None"]


@dataclass(frozen=True)
class LoadReport:
    """What happened to every key when a weight file was loaded into a module.

    Attributes:
        source: the file (or description) the weights came from.
        target: the module they went into (its class name, or a description).
        loaded: model keys filled from the file unchanged.
        adapted: ``(key, what was done)`` for model keys filled from a reshaped file tensor.
        skipped: ``(file key, reason)`` for file keys deliberately not used.
        defaulted: model keys absent from the file that are safe to keep at their initial
            value (BatchNorm ``num_batches_tracked``: old files predate it).
        missing: model keys the file does not provide (left at their initial values).
        unexpected: file keys that match nothing in the model.
        renamed: notes on key renames applied before matching (e.g. a ``module.`` prefix).
    """

    source: str
    target: str
    loaded: tuple[str, ...] = ()
    adapted: tuple[tuple[str, str], ...] = ()
    skipped: tuple[tuple[str, str], ...] = ()
    defaulted: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    unexpected: tuple[str, ...] = ()
    renamed: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """True when every model key was filled and every file key was used or skipped."""
        return not self.missing and not self.unexpected

    def summary(self) -> str:
        """One line for logs: counts of each kind, and the keys that need attention."""
        parts = [
            f"{self.source} -> {self.target}: {len(self.loaded)} loaded",
            f"{len(self.adapted)} adapted",
            f"{len(self.skipped)} skipped",
        ]
        if self.defaulted:
            parts.append(f"{len(self.defaulted)} defaulted")
        if self.missing:
            parts.append(f"missing {list(self.missing)}")
        if self.unexpected:
            parts.append(f"unexpected {list(self.unexpected)}")
        line = ", ".join(parts)
        for key, what in self.adapted:
            line += f"; {key}: {what}"
        return line


def _unpickling_detail(exc: BaseException) -> str:
    """What torch's weights-only unpickler refused, in a few words (its own message suggests
    allowlisting the object, which is the wrong advice for a file that should hold tensors)."""
    text = str(exc)
    named = re.search(r"GLOBAL ([\w.]+)", text)
    if named:
        return f"it asks for the Python object {named.group(1)}"
    opcode = re.search(r"Unsupported operand (\d+)", text)
    if opcode:
        return f"it is not a torch.save file: pickle opcode {opcode.group(1)} is not used by weights files"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1][:200] if lines else type(exc).__name__


def read_weights_file(path: str | Path, map_location: str | torch.device = "cpu") -> object:
    """Load a torch file without running code from it (``weights_only=True``): the one loader of
    every weights file and checkpoint in the project.

    Raises:
        InputError: absent, a folder, a pickle of anything but tensors and plain containers
            (one line naming what it asked for), or not a torch file at all.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder; expected a weights file (.pth)")
    if not path.is_file():
        raise InputError(path, "weights file not found")
    try:
        with warnings.catch_warnings():
            # torch warns about a plain pickle's protocol before refusing it; the refusal below says it all.
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise InputError(
            path,
            f"refused: not a plain weights file ({_unpickling_detail(exc)}); a weights file may hold "
            "only tensors and plain containers, and nothing in it is run",
        ) from None
    except Exception as exc:  # a file that is not a pickle at all fails in many ways (KeyError, EOFError, ...)
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        raise InputError(path, f"cannot be read as a PyTorch weights file ({type(exc).__name__}: {first})") from None


def read_state_dict(path: str | Path) -> dict[str, object]:
    """Read a weight file saved with ``torch.save(state_dict)``, safely, onto the CPU.

    Returns the dict as stored: tensors, and possibly plain values (Monodepth2's
    ``encoder.pth`` also holds ``height``, ``width`` and ``use_stereo``).

    Raises:
        InputError: the file is absent, is not a weights-only pickle, or does not hold a dict.
    """
    state = read_weights_file(path)
    if not isinstance(state, Mapping):
        raise InputError(path, f"expected a state dict (a mapping of names to tensors), got {type(state).__name__}")
    return dict(state)


def strip_prefix(state: Mapping[str, object], prefix: str) -> tuple[dict[str, object], tuple[str, ...]]:
    """Remove ``prefix`` from every key that has it (e.g. DataParallel's ``module.``).

    Returns the renamed dict and a note for :attr:`LoadReport.renamed` (empty if no key had it).
    """
    count = sum(1 for k in state if k.startswith(prefix))
    if count == 0:
        return dict(state), ()
    renamed = {(k[len(prefix):] if k.startswith(prefix) else k): v for k, v in state.items()}
    return renamed, (f"removed prefix '{prefix}' from {count} keys",)


def add_prefix(state: Mapping[str, object], prefix: str) -> dict[str, object]:
    """Prefix every key (torchvision ``conv1.weight`` -> our encoder's ``encoder.conv1.weight``)."""
    return {prefix + k: v for k, v in state.items()}


def load_into(
    module: nn.Module,
    state: Mapping[str, object],
    *,
    source: str | Path,
    skip: SkipRule | None = None,
    adapters: Mapping[str, Adapter] | None = None,
    strict: bool = True,
    renamed: tuple[str, ...] = (),
) -> LoadReport:
    """Load ``state`` (already keyed like ``module.state_dict()``) into ``module``.

    Args:
        module: the model or sub-model to fill.
        state: file keys (after any renaming) to values.
        source: the file, for messages and the report.
        skip: returns a reason for file keys that are deliberately unused.
        adapters: per model key, how to reshape a file tensor whose shape differs.
        strict: raise on missing or unexpected keys (True) or only report them (False).
        renamed: notes on renames already applied, copied into the report.

    Returns:
        The report; it is also logged (info, or warning when keys are missing/unexpected).

    Raises:
        InputError: a tensor has the wrong shape and no adapter applies (the message names
            the key and both shapes); or ``strict`` and keys are missing or unexpected.
    """
    adapters = dict(adapters or {})
    target = module.state_dict()
    new: dict[str, torch.Tensor] = {}
    loaded: list[str] = []
    adapted: list[tuple[str, str]] = []
    skipped: list[tuple[str, str]] = []
    unexpected: list[str] = []

    for key, value in state.items():
        reason = skip(key) if skip is not None else None
        if reason is not None:
            skipped.append((key, reason))
            continue
        if key not in target or not isinstance(value, torch.Tensor):
            unexpected.append(key)
            continue
        want = target[key].shape
        if value.shape == want:
            new[key] = value
            loaded.append(key)
            continue
        if key in adapters:
            try:
                tensor, what = adapters[key](value, want)
            except ValueError as exc:
                raise InputError(
                    source, f"key '{key}': file holds shape {tuple(value.shape)}, model expects "
                            f"{tuple(want)}, and it cannot be adapted ({exc})"
                ) from exc
            if tensor.shape != want:  # an adapter bug must not slip through as a load
                raise InputError(source, f"key '{key}': adapted to {tuple(tensor.shape)}, model expects {tuple(want)}")
            new[key] = tensor
            adapted.append((key, what))
            continue
        raise InputError(
            source, f"key '{key}': file holds shape {tuple(value.shape)}, model expects {tuple(want)}"
        )

    absent = [k for k in target if k not in new]
    defaulted = [k for k in absent if k.endswith("num_batches_tracked")]
    missing = [k for k in absent if not k.endswith("num_batches_tracked")]

    report = LoadReport(
        source=str(source),
        target=type(module).__name__,
        loaded=tuple(loaded),
        adapted=tuple(adapted),
        skipped=tuple(skipped),
        defaulted=tuple(defaulted),
        missing=tuple(missing),
        unexpected=tuple(unexpected),
        renamed=renamed,
    )
    if strict and not report.ok:
        raise InputError(
            source,
            f"does not match {report.target}: missing keys {list(report.missing)}, "
            f"unexpected keys {list(report.unexpected)}",
        )

    full = dict(target)
    full.update(new)
    module.load_state_dict(full, strict=True)
    (logger.info if report.ok else logger.warning)("%s", report.summary())
    return report
