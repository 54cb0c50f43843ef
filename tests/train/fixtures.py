"""Small stores and manifests for trainer tests: a textured plane seen by a camera moving
sideways, so consecutive frames are related by a known pure pixel shift."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from prism.manifests.schema import ClipEntry, Manifest, save_manifest, store_record
from prism.pipeline.store import Store


def textured_frames(n_frames: int, size: int, shift_px: int, seed: int) -> np.ndarray:
    """(n, size, size, 3) uint8: a smooth random texture translated by `shift_px` per frame."""
    rng = np.random.default_rng(seed)
    width = size + shift_px * n_frames + 8
    noise = rng.random((size // 4 + 2, width // 4 + 2, 3)).astype(np.float32)
    texture = cv2.resize(noise, (width, size), interpolation=cv2.INTER_CUBIC)
    texture = np.clip(0.15 + 0.7 * texture, 0, 1)
    frames = [texture[:, i * shift_px : i * shift_px + size] for i in range(n_frames)]
    return (np.stack(frames) * 255).astype(np.uint8)


def make_store(path: Path, n_clips: int = 2, n_frames: int = 8, size: int = 64, with_gt: bool = True) -> Store:
    store = Store(path, mode="a")
    K = np.array([[0.6 * size, 0, size / 2 - 0.5], [0, 0.6 * size, size / 2 - 0.5], [0, 0, 1]])
    for c in range(n_clips):
        frames = textured_frames(n_frames, size, shift_px=2, seed=c)
        writer = store.begin_clip(f"clip{c}", {"dataset": "synthetic", "K": K, "fps": 25.0, "source_hash": f"h{c}"},
                                  overwrite=True)
        rgb = writer.frame_array("rgb", (size, size, 3), np.uint8)
        edge = writer.frame_array("edge", (size, size), np.uint8)
        lum = writer.frame_array("lum", (size, size), np.uint8)
        depth = writer.frame_array("depth", (size, size), np.float32) if with_gt else None
        for f in frames:
            rgb.append(f)
            grey = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)
            edge.append(cv2.Canny(grey, 30, 90) // 255 * 255)
            lum.append(cv2.GaussianBlur(grey, (0, 0), 3))
            if depth is not None:
                depth.append(np.full((size, size), 50.0, np.float32))
        writer.static_array("valid", np.ones((size, size), np.uint8))
        if with_gt:
            poses = np.tile(np.eye(4), (n_frames, 1, 1))
            poses[:, 0, 3] = np.arange(n_frames) * 2.0 * 50.0 / K[0, 0]  # 2 px per frame at 50 mm
            writer.static_array("pose", poses)
        writer.finish()
    return store


def make_manifest(store: Store, out: Path, interval: int = 1, kind: str = "triplets",
                  modalities=("rgb", "edge", "lum")) -> Manifest:
    clips, samples = {}, []
    for clip_id in store.clip_ids():
        clip = store.clip(clip_id)
        n = clip.n_frames
        clips[clip_id] = ClipEntry("synthetic", n, tuple(tuple(r) for r in clip.K.tolist()), 25.0)
        if kind == "triplets":
            samples += [(clip_id, t) for t in range(interval, n - interval)]
        else:
            samples += [(clip_id, t) for t in range(n)]
    offsets = (-interval, 0, interval) if kind == "triplets" else (0,)
    manifest = Manifest(kind=kind, store_path=store.path.resolve(), **store_record(store, store.clip_ids(), modalities),
                        frame_offsets=offsets, modalities=tuple(modalities), split="train", clips=clips,
                        samples=tuple(samples), created_with={"version": "test", "command": "fixture", "options": {}})
    return save_manifest(manifest, out)
