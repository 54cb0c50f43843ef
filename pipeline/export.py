"""Export a store for tools that do not read Zarr: one HDF5 file, or PNG frame folders.

HDF5 (`export_hdf5`): the store's layout, one group per clip (`/clips/<clip_id>/rgb`, `valid`,
`frame_index`, `depth`, `pose`, `edge_label`, maps), frames chunked one per chunk, gzip level 1.
Attributes: scalars and strings as they are, `K` as a 3x3 float64 array, anything nested
(camera, options, bbps, ...) as a JSON string under the same name, listed in the group's
`json_attrs` attribute so a reader knows which to decode. Root attrs: `schema`
"prism-store/1", `exported_from`, `store_fingerprint`.

PNG (`export_png`), laid out for Monodepth2-style loaders (a folder per sequence, frames named
by a zero-padded index, a split file of `folder index side` lines)::

    OUT/<clip_id>/0000000000.png ...   RGB frames (stored index, consecutive)
    OUT/<clip_id>/valid.png            the valid mask, 0/255
    OUT/<clip_id>/depth/0000000000.png depth, uint16 C3VD encoding: v = round(mm / 100 * 65535), 0 unknown
    OUT/<clip_id>/edge_label/..., edge/..., lum/...   0/255 (labels) or value*255 (maps)
    OUT/<clip_id>/pose.txt             camera-to-world, mm, 16 values a line, column-major (C3VD's format)
    OUT/<clip_id>/intrinsics.json      K (pixels), K_normalised (Monodepth2's 4x4: fx/W, cx/W, fy/H, cy/H),
                                       fps, frame_index (the source index of each frame), attrs
    OUT/files.txt                      "<clip_id> <index> l" for every frame with both neighbours

Both stream one shard of frames at a time (memory flat in the clip length) and are atomic: a
clip folder (PNG) or the file (HDF5) is written under a temporary name and renamed when done.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import cv2
import numpy as np

from prism.core.errors import InputError, PrismError
from prism.datasets.c3vd_depth import encode_depth
from prism.pipeline.store import DEFAULT_SHARD_FRAMES, Clip, Store

log = logging.getLogger(__name__)

FORMATS = ("hdf5", "png")


def _blocks(n: int, step: int = DEFAULT_SHARD_FRAMES) -> Iterable[slice]:
    for start in range(0, n, step):
        yield slice(start, min(n, start + step))


def _clips(store: Store, clip_ids: Sequence[str] | None) -> list[str]:
    ids = store.clip_ids() if clip_ids is None else list(clip_ids)
    missing = [c for c in ids if c not in set(store.clip_ids())]
    if missing:
        raise InputError("--clips", f"not complete in {store.path}: {missing}")
    return ids


def _per_frame(clip: Clip, name: str) -> bool:
    array = clip.array(name)
    return array.ndim >= 1 and array.shape[0] == clip.n_frames and name not in ("frame_index", "pose")


def export_hdf5(store_path: str | Path, out: str | Path, clip_ids: Sequence[str] | None = None,
                progress: Callable[[int], None] | None = None) -> Path:
    """Write the store's complete clips (or `clip_ids`) into one HDF5 file; returns its path."""
    import h5py

    store = Store(store_path)
    ids = _clips(store, clip_ids)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = str(store.root.attrs.get("schema"))
            f.attrs["exported_from"] = str(store.path.resolve())
            f.attrs["store_fingerprint"] = store.fingerprint(ids)
            clips = f.create_group("clips")
            for clip_id in ids:
                clip = store.clip(clip_id)
                group = clips.create_group(clip_id)
                _write_attrs(group, clip.attrs)
                for name in clip.array_names():
                    array = clip.array(name)
                    if _per_frame(clip, name):
                        ds = group.create_dataset(name, shape=array.shape, dtype=array.dtype,
                                                  chunks=(1, *array.shape[1:]), compression="gzip",
                                                  compression_opts=1)
                        for block in _blocks(clip.n_frames):
                            ds[block] = clip.read(name, block)
                    else:
                        group.create_dataset(name, data=clip.read(name))
                if progress is not None:
                    progress(clip.n_frames)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out


def _write_attrs(group, attrs: dict[str, Any]) -> None:
    encoded = []
    for key, value in attrs.items():
        if key == "K" and value is not None:
            group.attrs[key] = np.asarray(value, dtype=np.float64)
        elif isinstance(value, (bool, int, float, str)):
            group.attrs[key] = value
        else:
            group.attrs[key] = json.dumps(value)
            encoded.append(key)
    group.attrs["json_attrs"] = json.dumps(sorted(encoded))


def read_hdf5_attrs(group) -> dict[str, Any]:
    """The clip attributes of an exported HDF5 group, JSON-encoded ones decoded."""
    encoded = set(json.loads(group.attrs.get("json_attrs", "[]")))
    out = {}
    for key, value in group.attrs.items():
        if key == "json_attrs":
            continue
        if key in encoded:
            out[key] = json.loads(value)
        elif key == "K":
            out[key] = np.asarray(value).tolist()
        elif isinstance(value, np.generic):
            out[key] = value.item()
        else:
            out[key] = value
    return out


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise PrismError(f"{path}: could not write the image")


def _as_png(name: str, frame: np.ndarray) -> np.ndarray:
    if name == "rgb":
        return cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
    if name == "depth":
        return encode_depth(frame)
    data = np.asarray(frame)
    if data.dtype == np.uint8 and data.max(initial=0) <= 1 and name in ("edge_label", "occlusion"):
        return data * np.uint8(255)
    if np.issubdtype(data.dtype, np.floating):
        return np.clip(np.rint(data * 255), 0, 255).astype(np.uint8)
    return data


def export_png(store_path: str | Path, out: str | Path, clip_ids: Sequence[str] | None = None,
               progress: Callable[[int], None] | None = None) -> Path:
    """Write the store's complete clips (or `clip_ids`) as PNG frame folders; returns `out`."""
    store = Store(store_path)
    ids = _clips(store, clip_ids)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = []
    for clip_id in ids:
        clip = store.clip(clip_id)
        final = out / clip_id
        tmp = out / f".{clip_id}.partial"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        try:
            for name in clip.array_names():
                if not _per_frame(clip, name):
                    continue
                folder = tmp if name == "rgb" else tmp / name
                folder.mkdir(exist_ok=True)
                for block in _blocks(clip.n_frames):
                    frames = clip.read(name, block)
                    for k, frame in zip(range(block.start, block.stop), frames):
                        _write_png(folder / f"{k:010d}.png", _as_png(name, frame))
            if clip.has("valid"):
                _write_png(tmp / "valid.png", (clip.read("valid") != 0).astype(np.uint8) * 255)
            if clip.has("pose"):
                poses = clip.read("pose")
                text = "".join(",".join(repr(float(v)) for v in p.T.flatten()) + "\n" for p in poses)
                (tmp / "pose.txt").write_text(text)
            attrs = clip.attrs
            h, w = clip.array("rgb").shape[1:3]
            K = np.asarray(attrs["K"], dtype=np.float64)
            K4 = np.eye(4)
            K4[0, :3] = K[0] / w
            K4[1, :3] = K[1] / h
            (tmp / "intrinsics.json").write_text(json.dumps({
                "K": K.tolist(), "K_normalised": K4.tolist(), "width": int(w), "height": int(h),
                "fps": attrs.get("fps"),
                "frame_index": clip.read("frame_index").tolist() if clip.has("frame_index") else None,
                "attrs": attrs,
            }, indent=1, default=str))
            shutil.rmtree(final, ignore_errors=True)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        lines += [f"{clip_id} {k} l\n" for k in range(1, clip.n_frames - 1)]
        if progress is not None:
            progress(clip.n_frames)
    (out / "files.txt").write_text("".join(lines))
    return out
