"""The dataset adapters by name, and the one call ingest needs: enumerate a dataset's clips."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from prism.core.errors import InputError

if TYPE_CHECKING:  # the adapters (and PyAV behind them) load only when a dataset is enumerated
    from prism.datasets.source import ClipSource

#: The names `prism-data ingest` accepts, in the order its help lists them.
DATASETS = ("hyperkvasir", "c3vd", "segcol", "endomapper", "videos")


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
    if name not in DATASETS:
        raise InputError("dataset", f"unknown dataset {name!r}; expected one of {', '.join(DATASETS)}")
    if name != "hyperkvasir":
        for option, value in (("--bbps", bbps), ("--videos", videos)):
            if value is not None:
                raise InputError(option, f"applies to hyperkvasir only, not {name}")
    if name == "hyperkvasir":
        from prism.datasets import hyperkvasir

        return hyperkvasir.enumerate_clips(root, bbps=bbps, videos=videos, camera=camera)
    if name == "c3vd":
        from prism.datasets import c3vd

        return c3vd.enumerate_clips(root, camera=camera)
    if name == "segcol":
        from prism.datasets import segcol

        return segcol.enumerate_clips(root, camera=camera)
    if name == "endomapper":
        from prism.datasets import endomapper

        return endomapper.enumerate_clips(root, camera=camera)
    from prism.datasets import videos as video_folder

    return video_folder.enumerate_clips(root, camera=camera)
