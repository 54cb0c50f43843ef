"""The dataset adapters by name, as a table, and the two questions asked by name.

`enumerate_dataset` (ingest: the clips of a raw dataset) and `canonical_split` (the samplers
and manifest checks: the split a dataset's own definition gives a clip). Adding a dataset is
one module with `enumerate_clips(root, camera=..., **options)` and one row of `ADAPTERS`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

from prism.core.errors import InputError

if TYPE_CHECKING:
    from prism.datasets.source import ClipSource


@dataclass(frozen=True)
class Adapter:
    """One dataset's row: where its adapter lives and what it takes.

    Attributes:
        module: the adapter module under prism.datasets, imported only when the dataset is
            asked for (the adapters load PyAV and OpenCV behind them).
        options: `prism-data ingest` options the adapter takes besides root and camera, as
            `enumerate_clips` keywords; any other dataset refuses them.
        has_split: the module defines `canonical_split(name)`, the split its own definition
            gives a clip named `name` (C3VD's paper split of its sequences).
    """

    module: str
    options: tuple[str, ...] = ()
    has_split: bool = False


#: In the order `prism-data ingest`'s help lists them.
ADAPTERS: dict[str, Adapter] = {
    "hyperkvasir": Adapter("hyperkvasir", options=("bbps", "videos")),
    "c3vd": Adapter("c3vd", has_split=True),
    "segcol": Adapter("segcol"),
    "endomapper": Adapter("endomapper"),
    "videos": Adapter("videos"),
}

#: The names `prism-data ingest` accepts.
DATASETS = tuple(ADAPTERS)


def _module(adapter: Adapter) -> ModuleType:
    return importlib.import_module(f"prism.datasets.{adapter.module}")


def enumerate_dataset(name: str, root: str | Path, *, camera: Any = None, bbps: str | None = None,
                      videos: str | None = None) -> tuple[list[ClipSource], list[str]]:
    """The clips of dataset `name` under `root`, and notes for the user.

    Args:
        name: one of DATASETS.
        root: the raw dataset's folder (for `videos`, a folder of videos or one video file).
        camera: a camera overriding the dataset's own calibration (every clip), or None.
        bbps, videos: Hyper-Kvasir's `--bbps` filter and `--videos` list (errors elsewhere).

    Raises:
        InputError: unknown dataset, an option the dataset does not take, or a bad layout.
    """
    adapter = ADAPTERS.get(name)
    if adapter is None:
        raise InputError("dataset", f"unknown dataset {name!r}; expected one of {', '.join(DATASETS)}")
    given = {option: value for option, value in (("bbps", bbps), ("videos", videos)) if value is not None}
    for option in given:
        if option not in adapter.options:
            takers = [n for n, a in ADAPTERS.items() if option in a.options]
            raise InputError(f"--{option}", f"applies to {', '.join(takers)} only, not {name}")
    return _module(adapter).enumerate_clips(root, camera=camera, **given)


def canonical_split(dataset: str, name: str) -> str | None:
    """The split dataset `dataset`'s own definition gives the clip named `name` (a clip id or a
    source path): "train", "val" or "test", or None when the dataset has no definition or
    `name` is not in it."""
    adapter = ADAPTERS.get(dataset.lower())
    if adapter is None or not adapter.has_split:
        return None
    return _module(adapter).canonical_split(name)
