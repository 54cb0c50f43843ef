"""Fixtures of the ingest tests: an analytic colon (a textured tube with fold rings) as a frame
source for the synthetic layout writers, and helpers to compare stores.

The tube is rendered exactly (ray-surface intersection through any camera model), so the same
scene can be rendered through the source camera (written to disk by the layout writers) and
directly through the target pinhole (the truth an ingested clip must equal). Its texture is
smooth at the sizes the tests use, so resampling differences stay small and any geometric
error (a wrong crop, a wrong camera scale, a flipped axis) shows up as a large error.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prism.pipeline.store import Store

TUBE_RADIUS_MM = 20.0
FOLD_SPACING_MM = 30.0
FOLD_INNER_MM = 13.0
SPEED_MM = 1.5


@dataclass(frozen=True)
class TubeFrame:
    """The fields the layout writers read from a rendered frame."""

    rgb: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    occlusion: np.ndarray
    fold_edges: np.ndarray
    pose: np.ndarray


def tube_pose(i: int, seed: int = 0) -> np.ndarray:
    """Camera-to-world pose of frame i (mm): forward along the tube with a slow lateral wobble."""
    phase = 0.37 * seed
    c2w = np.eye(4)
    yaw = 0.05 * np.sin(0.11 * i + phase)
    c, s = np.cos(yaw), np.sin(yaw)
    c2w[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    c2w[:3, 3] = [3.0 * np.sin(0.07 * i + phase), 2.0 * np.cos(0.05 * i + phase), 5.0 + SPEED_MM * i + 7.0 * seed]
    return c2w


def render_tube(camera, pose: np.ndarray, field: str = "circle", seed: int = 0) -> TubeFrame:
    """Render the tube through `camera` (any prism camera model) at camera-to-world `pose`."""
    w, h = int(camera.width), int(camera.height)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = camera.unproject(np.stack([u, v], axis=-1))
    ok = np.all(np.isfinite(rays), axis=-1) & (rays[..., 2] > 1e-6)
    rays = np.where(ok[..., None], rays, [0.0, 0.0, 1.0])
    d = rays @ pose[:3, :3].T
    o = pose[:3, 3]
    # Tube wall x^2 + y^2 = R^2: the positive root.
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = 2 * (o[0] * d[..., 0] + o[1] * d[..., 1])
    cc = o[0] ** 2 + o[1] ** 2 - TUBE_RADIUS_MM ** 2
    disc = np.sqrt(np.maximum(b * b - 4 * a * cc, 0))
    s_wall = (-b + disc) / np.maximum(2 * a, 1e-12)
    s_wall[a < 1e-12] = 1e6
    # Fold rings: planes z = k * spacing, hit where FOLD_INNER < radius < R, nearest in front.
    s_best = s_wall.copy()
    on_fold = np.zeros(s_wall.shape, bool)
    dz = d[..., 2]
    k0 = int(np.floor(o[2] / FOLD_SPACING_MM)) + 1
    for k in range(k0, k0 + 4):
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (k * FOLD_SPACING_MM - o[2]) / dz
        p = o + s[..., None] * d
        r = np.hypot(p[..., 0], p[..., 1])
        hit = (s > 0) & (r > FOLD_INNER_MM) & (r < TUBE_RADIUS_MM) & (s < s_best)
        s_best[hit] = s[hit]
        on_fold |= hit
    p = o + s_best[..., None] * d
    theta = np.arctan2(p[..., 1], p[..., 0])
    z = p[..., 2]
    depth = (s_best * rays[..., 2]).astype(np.float32)  # z-depth: distance along the optical axis
    albedo = 0.6 + 0.2 * np.sin(3 * theta + 0.15 * z) + 0.15 * np.cos(0.21 * z - 2 * theta)
    albedo = np.where(on_fold, albedo * 0.85 + 0.1, albedo)
    light = 1.0 / (1.0 + (depth / 45.0) ** 2)
    shade = np.clip(albedo * light, 0, 1)
    rgb = np.stack([235 * shade + 12, 120 * shade + 8, 90 * shade + 6], axis=-1)
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    if field == "circle":
        inside = np.hypot(u - cx, v - cy) <= 0.47 * min(w, h)
    else:
        inside = np.ones((h, w), bool)
    inside &= ok
    valid = inside & (depth > 0) & (depth < 100)
    rgb = np.where(inside[..., None], rgb, 0).round().clip(0, 255).astype(np.uint8)
    depth = np.where(valid, depth, 0).astype(np.float32)
    # Fold edges: where the surface jumps (the ring's inner rim in front of the wall behind).
    dd = np.zeros((h, w), bool)
    dd[:, 1:] |= np.abs(np.diff(depth, axis=1)) > 3
    dd[1:, :] |= np.abs(np.diff(depth, axis=0)) > 3
    edges = (dd & valid).astype(np.uint8)
    return TubeFrame(rgb=rgb, depth=depth, valid=valid.astype(np.uint8),
                     occlusion=np.where(valid, 0, 255).astype(np.uint8), fold_edges=edges, pose=pose)


def tube_source(request):
    """A FrameSource for `prism.datasets.synthetic.writers.write_dataset`: the tube, frame by frame."""
    for i in range(request.n_frames):
        yield render_tube(request.camera, tube_pose(i, request.index), field=request.field
                          if request.field in ("circle", "none") else "circle", seed=request.index)


def write_layout(layout: str, out: Path, clips: int, frames: int, size: tuple[int, int], seed: int = 0):
    """Write a small synthetic dataset in `layout` from the tube (fast, exact)."""
    from prism.datasets.synthetic.writers import write_dataset

    return write_dataset(layout, out, clips, frames, size, seed=seed, source=tube_source)


def hyperkvasir_raw(tmp_path_factory, clips: int, frames: int) -> Path:
    """A small Hyper-Kvasir layout (96x80 videos) in a new temporary folder, for module fixtures."""
    root = tmp_path_factory.mktemp("raw") / "hk"
    write_layout("hyperkvasir", root, clips=clips, frames=frames, size=(96, 80))
    return root


def store_contents(path: Path) -> dict:
    """{clip id: (attrs, {array: sha256 of its bytes, shape, dtype})} of the complete clips."""
    store = Store(path)
    out = {}
    for clip_id in store.clip_ids():
        clip = store.clip(clip_id)
        arrays = {}
        for name in clip.array_names():
            data = clip.read(name)
            arrays[name] = (hashlib.sha256(np.ascontiguousarray(data).tobytes()).hexdigest(), data.shape,
                            str(data.dtype))
        out[clip_id] = (clip.attrs, arrays)
    return out
