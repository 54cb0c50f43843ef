"""Where prism keeps its data by default.

The data directory holds `raw/<dataset>/`, the store `prism.zarr` and written manifests. It is
`./data` unless the environment variable PRISM_DATA (or a command's `--data-dir`) says otherwise.
"""

from __future__ import annotations

import os
from pathlib import Path

DATA_ENV = "PRISM_DATA"
STORE_NAME = "prism.zarr"


def data_dir() -> Path:
    """The data directory: $PRISM_DATA if set, else ./data (relative to the working directory)."""
    return Path(os.environ.get(DATA_ENV, "data"))


def default_store() -> Path:
    """The default store: <data dir>/prism.zarr."""
    return data_dir() / STORE_NAME


def default_raw(dataset: str) -> Path:
    """The default raw folder of a dataset: <data dir>/raw/<dataset>."""
    return data_dir() / "raw" / dataset


def default_manifest_dir() -> Path:
    """Where `prism-data sample` writes manifests by default: <data dir>/manifests."""
    return data_dir() / "manifests"
