"""A small C3VD-like store rendered by the synthetic colon, and an oracle predictor.

The store is written directly with the Store API: per clip rgb, valid, depth (mm, 0 unknown),
pose (camera-to-world mm), K, fps, and the classical edge and lum maps (as `prism-data maps`
writes them), at 64x64 so that ResNet-18 networks run fast on two CPU cores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prism.datasets.synthetic import make_path, make_scene, render_sequence
from prism.manifests.schema import ClipEntry, Manifest, save_manifest, store_record
from prism.core.cameras import PinholeRadTan
from prism.pipeline.maps.extractors import classical_edge_extractor, classical_lum_extractor
from prism.pipeline.maps.run import maps_for_clip
from prism.pipeline.store import Store
from prism.train.evaluate import FrameBatch

SIZE = 64
FPS = 25.0


def camera(size: int = SIZE) -> PinholeRadTan:
    return PinholeRadTan(size, size, 0.62 * size, 0.62 * size, size / 2 - 0.5, size / 2 - 0.5)


def make_synthetic_store(path: Path, n_clips: int = 2, n_frames: int = 6, maps: tuple[str, ...] = ("edge", "lum"),
                         poses: np.ndarray | None = None, size: int = SIZE) -> Store:
    """Clips `c3vd-synth<k>` rendered from seeds k; `poses` (N, 4, 4) replaces the rendered ones."""
    store = Store(path, mode="a")
    cam = camera(size)
    for c in range(n_clips):
        scene = make_scene(c, length_mm=400.0)
        cam_path = make_path(scene, n_frames, 1.5, seed=c)
        clip_id = f"c3vd-synth{c}"
        writer = store.begin_clip(clip_id, {"dataset": "c3vd", "K": cam.K, "fps": FPS, "source_hash": f"synth{c}"},
                                  overwrite=True)
        rgb = writer.frame_array("rgb", (size, size, 3), np.uint8)
        depth = writer.frame_array("depth", (size, size), np.float32)
        rendered_poses, valid = [], np.ones((size, size), bool)
        for frame in render_sequence(scene, cam, cam_path, seed=c):
            rgb.append(frame.rgb)
            depth.append(frame.depth.astype(np.float32))
            rendered_poses.append(frame.pose)
            valid &= frame.field > 0
        writer.static_array("valid", valid.astype(np.uint8))
        writer.static_array("frame_index", np.arange(n_frames, dtype=np.int64))
        writer.static_array("pose", np.stack(rendered_poses) if poses is None else np.asarray(poses, np.float64))
        writer.finish({"dataset": "c3vd", "K": cam.K, "fps": FPS, "source_hash": f"synth{c}"})
        extractors = [e for e in (classical_edge_extractor(), classical_lum_extractor()) if e.map_name in maps]
        if extractors:
            maps_for_clip(store, clip_id, extractors, batch_size=8, overwrite=False)
    return Store(path)


def make_manifest(store: Store, out: Path, kind: str = "sequence", modalities=("rgb", "edge", "lum"),
                  clip_ids=None) -> Manifest:
    """A manifest over the store's clips: every frame (sequence, frames) or interval-1 triplets."""
    clips, samples = {}, []
    clip_ids = list(clip_ids or store.clip_ids())
    for clip_id in clip_ids:
        clip = store.clip(clip_id)
        n = clip.n_frames
        clips[clip_id] = ClipEntry("c3vd", n, tuple(tuple(r) for r in clip.K.tolist()), FPS)
        targets = range(1, n - 1) if kind == "triplets" else range(n)
        samples += [(clip_id, t) for t in targets]
    offsets = (-1, 0, 1) if kind == "triplets" else (0,)
    manifest = Manifest(kind=kind, store_path=store.path.resolve(), **store_record(store, clip_ids, modalities),
                        frame_offsets=offsets, modalities=tuple(modalities), split="test", clips=clips,
                        samples=tuple(samples), created_with={"version": "test", "command": "fixture", "options": {}})
    return save_manifest(manifest, out)


def invert(T: np.ndarray) -> np.ndarray:
    return np.linalg.inv(T)


class OraclePredictor:
    """Answers from the store's ground truth, optionally with known errors.

    Args:
        store: the store the evaluated clips live in.
        depth_scale: predicted depth = depth_scale x ground truth (median scaling undoes it).
        translation_scale: relative translations multiplied by this (Sim(3) alignment undoes it).
        drift_mm: (3,) added to every relative translation, in camera b's frame.
        depth_maps, pose_maps: the maps it asks for (checked like a checkpoint's).
    """

    def __init__(self, store: Store, depth_scale: float = 1.0, translation_scale: float = 1.0,
                 drift_mm=(0.0, 0.0, 0.0), depth_maps=(), pose_maps=()):
        self.store = store
        self.depth_scale = depth_scale
        self.translation_scale = translation_scale
        self.drift = np.asarray(drift_mm, dtype=np.float64)
        self.depth_maps = tuple(depth_maps)
        self.pose_maps = tuple(pose_maps)
        self.depth_calls: list[int] = []

    def predict_depth(self, batch: FrameBatch) -> np.ndarray:
        self.depth_calls.append(len(batch))
        gt = self.store.clip(batch.clip_id).read("depth", slice(int(batch.frames[0]), int(batch.frames[-1]) + 1))
        gt = gt[batch.frames - batch.frames[0]].astype(np.float64)
        # Unknown ground truth gets some positive value, as a network's output would.
        return np.where(gt > 0, gt, 50.0) * self.depth_scale

    def predict_relative_pose(self, a: FrameBatch, b: FrameBatch) -> np.ndarray:
        poses = self.store.clip(a.clip_id).read("pose")
        out = []
        for fa, fb in zip(a.frames, b.frames):
            T = invert(poses[fb]) @ poses[fa]  # T_{a -> b}: camera a's points into camera b's frame
            T[:3, 3] = self.translation_scale * T[:3, 3] + self.drift
            out.append(T)
        return np.stack(out)

    def describe(self) -> dict:
        return {"kind": "oracle", "depth_scale": self.depth_scale, "translation_scale": self.translation_scale}
