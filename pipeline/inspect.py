"""What is in a store, clip by clip: the rows `prism-data inspect` prints (or emits as JSON)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import zarr

from prism.pipeline.store import COMPLETE, Store, StoreError

#: The status of a clip whose group metadata cannot be read (ingest's rerun rewrites it).
DAMAGED = "damaged"

#: Table columns, in order, with their headings.
COLUMNS = (("clip", "clip"), ("dataset", "dataset"), ("frames", "frames"), ("size", "size"), ("fps", "fps"),
           ("bbps", "BBPS"), ("split", "split"), ("arrays", "arrays"), ("status", "status"))


def _bbps_text(bbps: Any) -> str:
    if not isinstance(bbps, dict) or bbps.get("category") is None:
        return ""
    score = bbps.get("score")
    return f"{bbps['category']}" + (f" ({score})" if score is not None else "")


def describe_store(path: str | Path) -> dict:
    """A JSON-able description of a store: its schema and one row per clip (complete or not).

    Row fields: clip, dataset, frames (None while unfinished), size "HxW", fps, bbps
    ({"category", "score"} or None), split, arrays (names of the complete arrays), status
    ("complete", "writing", ... or "damaged" with the reason in `problem`). The listing goes on
    past a damaged clip; `damaged` lists their reasons.

    Raises:
        StoreError: no store at `path`.
    """
    store = Store(path)
    rows = []
    for clip_id in store.all_clip_ids():
        problem = None
        try:
            status = store.status(clip_id)
        except StoreError as exc:
            status, problem = DAMAGED, str(exc)
        if status == COMPLETE:
            clip = store.clip(clip_id)
            attrs = clip.attrs
            arrays = clip.array_names()
        elif status == DAMAGED:
            attrs, arrays = {}, []
        else:
            group = zarr.open_group(str(store.path / "clips" / clip_id), mode="r")
            attrs = dict(group.attrs)
            arrays = []
        size = attrs.get("size")
        row = {
            "clip": clip_id,
            "dataset": attrs.get("dataset"),
            "frames": attrs.get("n_frames") if status == COMPLETE else None,
            "size": f"{size[0]}x{size[1]}" if isinstance(size, (list, tuple)) and len(size) == 2 else None,
            "fps": attrs.get("fps"),
            "bbps": attrs.get("bbps"),
            "split": attrs.get("split"),
            "arrays": arrays,
            "status": status,
        }
        if problem is not None:
            row["problem"] = problem
        rows.append(row)
    return {
        "store": str(store.path),
        "schema": store.root.attrs.get("schema"),
        "created_by": store.root.attrs.get("created_by"),
        "clips": rows,
        "complete": sum(1 for r in rows if r["status"] == COMPLETE),
        "frames": sum(r["frames"] or 0 for r in rows),
        "damaged": [r["problem"] for r in rows if r["status"] == DAMAGED],
    }


def _cell(key: str, value: Any) -> str:
    if value is None:
        return ""
    if key == "bbps":
        return _bbps_text(value)
    if key == "arrays":
        return ",".join(value)
    if key == "fps" and isinstance(value, float):
        return f"{value:.3f}".rstrip("0").rstrip(".")
    return str(value)


def format_table(rows: Sequence[dict], columns=COLUMNS) -> str:
    """Rows as an aligned plain-text table (one header line, one line per row)."""
    cells = [[heading for _, heading in columns]]
    cells += [[_cell(key, row.get(key)) for key, _ in columns] for row in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in cells)
