"""Writing a file whole or not at all, for every stage that rewrites a file a reader may open.

Kept apart from `zarr_metadata` (which needs zarr) so that the command lines' start-up, config
files and reports can use it without importing zarr.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

__all__ = ["write_atomic"]


def write_atomic(path: Path, *parts) -> None:
    """Write `parts` (bytes-like, one after another) to `path` through a temporary file in the
    same folder, then rename: a reader sees the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{uuid.uuid4().hex}.partial")
    try:
        with open(tmp, "wb") as f:
            for part in parts:
                f.write(part)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
