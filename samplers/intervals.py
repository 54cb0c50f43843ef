"""Frame intervals: one for all clips, one per dataset, or chosen per clip from its motion.

`--interval` accepts:

- ``10``: every clip uses interval 10 (triplets t-10, t, t+10);
- ``hyperkvasir=1,c3vd=10``: an interval per dataset; a bare number among them
  (``5,c3vd=10``) is the interval of every other dataset;
- ``auto`` (with ``--target-motion PX``): per clip, the measured interval whose median
  inter-frame motion (`prism-data stats`) is closest to PX pixels; ties go to the smaller
  interval, and intervals whose flow was not reliable (motion too large for the flow
  estimator) are never chosen. ``auto`` may also be one dataset's value
  (``hyperkvasir=1,c3vd=auto``).

This is the paper's finding made operational: the interval that lets self-supervision learn
is the one that gives a few pixels of motion, and that depends on the dataset.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping, Sequence

from prism.core.errors import InputError
from prism.samplers.clips import ClipInfo
from prism.samplers.motion import measured_intervals

AUTO = "auto"
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(frozen=True)
class IntervalSpec:
    """A parsed `--interval`.

    Attributes:
        default: the interval (an int >= 1, or "auto") of datasets not named, or None.
        per_dataset: dataset name -> interval (int or "auto").
        text: the option as given, normalised (recorded in the manifest).
    """

    default: int | str | None
    per_dataset: Mapping[str, int | str] = field(default_factory=dict)

    @property
    def text(self) -> str:
        items = [str(self.default)] if self.default is not None else []
        items += [f"{name}={value}" for name, value in sorted(self.per_dataset.items())]
        return ",".join(items)

    @property
    def uses_auto(self) -> bool:
        return self.default == AUTO or AUTO in self.per_dataset.values()

    def for_dataset(self, dataset: str) -> int | str | None:
        return self.per_dataset.get(dataset, self.default)


def _parse_value(text: str, source: str) -> int | str:
    text = text.strip().lower()
    if text == AUTO:
        return AUTO
    try:
        value = int(text)
    except ValueError:
        raise InputError(source, f"{text!r} is not an interval; expected a positive integer or 'auto'") from None
    if value < 1:
        raise InputError(source, f"interval {value} must be >= 1")
    return value


def parse_interval(text: str, source: str = "--interval") -> IntervalSpec:
    """Parse "10", "hyperkvasir=1,c3vd=10", "5,c3vd=10" or "auto" (see module doc)."""
    if text is None or not str(text).strip():
        raise InputError(source, "is empty; expected e.g. 10, hyperkvasir=1,c3vd=10 or auto")
    default: int | str | None = None
    per_dataset: dict[str, int | str] = {}
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            raise InputError(source, f"{text!r} has an empty item")
        if "=" in item:
            name, value = (s.strip() for s in item.split("=", 1))
            if not _NAME.match(name):
                raise InputError(source, f"{name!r} is not a dataset name")
            if name in per_dataset:
                raise InputError(source, f"dataset {name!r} is given twice")
            per_dataset[name] = _parse_value(value, source)
        else:
            if default is not None:
                raise InputError(source, f"{text!r} gives two intervals for all datasets")
            default = _parse_value(item, source)
    return IntervalSpec(default, per_dataset)


def closest_interval(motion: Mapping, target_px: float) -> int | None:
    """The reliable measured interval whose median motion is closest to `target_px` (ties: smaller).

    `motion` is a clip's "motion" attr; None when no interval was measured reliably.
    """
    best: tuple[float, int] | None = None
    for interval, stats in measured_intervals(motion).items():
        if not stats.get("reliable", True) or stats.get("median") is None:
            continue
        key = (abs(float(stats["median"]) - target_px), interval)
        if best is None or key < best:
            best = key
    return None if best is None else best[1]


def resolve_intervals(
    spec: IntervalSpec, clips: Sequence[ClipInfo], target_motion: float | None = None
) -> dict[str, int]:
    """Clip id -> interval for every clip; InputError naming the clips when one cannot be chosen."""
    if spec.uses_auto and target_motion is None:
        raise InputError("--interval auto", "needs --target-motion PX (the motion in pixels to aim for)")
    if target_motion is not None and target_motion <= 0:
        raise InputError("--target-motion", f"{target_motion} must be > 0 pixels")
    result: dict[str, int] = {}
    no_interval: list[str] = []
    no_stats: list[str] = []
    for clip in clips:
        value = spec.for_dataset(clip.dataset)
        if value is None:
            no_interval.append(clip.dataset)
        elif value == AUTO:
            chosen = closest_interval(clip.motion or {}, float(target_motion))
            if chosen is None:
                no_stats.append(clip.clip_id)
            else:
                result[clip.clip_id] = chosen
        else:
            result[clip.clip_id] = int(value)
    if no_interval:
        names = ", ".join(sorted(set(no_interval)))
        raise InputError("--interval", f"{spec.text!r} gives no interval for dataset(s) {names}; add NAME=K or a default K")
    if no_stats:
        shown = ", ".join(no_stats[:5]) + (f" and {len(no_stats) - 5} more" if len(no_stats) > 5 else "")
        raise InputError("--interval auto", f"clip(s) {shown} have no reliable motion statistics; run `prism-data stats` first")
    return result
