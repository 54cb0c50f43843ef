"""Training data: a torch Dataset over a manifest and its store, and the typed batch it yields.

Frames and maps travel as uint8 (4x less to copy to the GPU than float32) and are converted on
the device. The store is opened lazily in each worker process (never inherited across a fork),
so several DataLoader workers are safe.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from typing import Any, Sequence

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from prism.core.cameras import scaled_K
from prism.core.errors import InputError
from prism.pipeline.store import Store, StoreError


@dataclass
class Batch:
    """One batch of samples.

    Attributes:
        frames: uint8 (B, F, 3, H, W), the frames of each sample in offset order; for a triplet
            manifest F = 3 and offsets (-k, 0, +k); for a frames manifest F = 1.
        offsets: the frame offsets' signs and order, e.g. (-1, 0, 1); index of 0 is the target.
        maps: {"edge"|"lum": uint8 (B, F, H, W)}, value / 255 in [0, 1].
        valid: uint8 (B, 1, H, W), 1 where the image is scene.
        K: float32 (B, 3, 3) intrinsics in pixels of these frames.
        depth: float32 (B, 1, H, W) ground-truth depth of the target frame, mm, 0 = unknown; or None.
        pose: float64 (B, F, 4, 4) ground-truth camera-to-world poses, mm; or None.
        edge_label: uint8 (B, 1, H, W) fold labels of the target frame (EdgeNet); or None.
        index: int64 (B,) the samples' positions in the manifest.
    """

    frames: torch.Tensor
    offsets: tuple[int, ...]
    maps: dict[str, torch.Tensor]
    valid: torch.Tensor
    K: torch.Tensor
    index: torch.Tensor
    depth: torch.Tensor | None = None
    pose: torch.Tensor | None = None
    edge_label: torch.Tensor | None = None

    @property
    def target_index(self) -> int:
        return self.offsets.index(0)

    def to(self, device: torch.device, non_blocking: bool = True) -> "Batch":
        def move(value: Any) -> Any:
            if isinstance(value, torch.Tensor):
                return value.to(device, non_blocking=non_blocking)
            if isinstance(value, dict):
                return {k: move(v) for k, v in value.items()}
            return value

        return Batch(**{f.name: move(getattr(self, f.name)) for f in fields(self)})

    def pin_memory(self) -> "Batch":
        def pin(value: Any) -> Any:
            if isinstance(value, torch.Tensor):
                return value.pin_memory()
            if isinstance(value, dict):
                return {k: pin(v) for k, v in value.items()}
            return value

        return Batch(**{f.name: pin(getattr(self, f.name)) for f in fields(self)})


def _resize(image: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    if image.shape[0] == size and image.shape[1] == size:
        return image
    if nearest:
        return cv2.resize(image, (size, size), interpolation=cv2.INTER_NEAREST)
    return cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)


def _map_as_uint8(maps: np.ndarray) -> np.ndarray:
    """Maps as stored (uint8 at 1/255 steps, or float in [0, 1]) -> uint8, value / 255 in [0, 1]."""
    if maps.dtype == np.uint8:
        return maps
    return np.rint(np.clip(maps.astype(np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


class ManifestDataset(Dataset):
    """Samples of a manifest read from its store.

    Args:
        manifest: a loaded manifest (prism.manifests), kinds triplets or frames.
        maps: the map arrays each sample needs ("edge", "lum").
        size: resize frames to size x size (None = as stored, which must be square and equal
            across clips to batch).
        ground_truth: also read depth and pose where the clip has them.
        edge_labels: read edge_label (EdgeNet training).
    """

    def __init__(
        self,
        manifest: Any,
        maps: Sequence[str] = (),
        size: int | None = None,
        ground_truth: bool = False,
        edge_labels: bool = False,
    ):
        self.manifest = manifest
        self.store_path = str(manifest.store_path)
        self.maps = tuple(maps)
        self.size = size
        self.ground_truth = ground_truth
        self.edge_labels = edge_labels
        self.samples = [(str(c), int(t)) for c, t in manifest.samples]
        self._store: Store | None = None
        self._pid: int | None = None
        self._cache: dict[str, dict[str, Any]] = {}
        missing = [m for m in self.maps if m not in manifest.modalities]
        if missing:
            raise InputError(
                manifest.path, f"manifest has no {', '.join(missing)} (modalities: {', '.join(manifest.modalities)}); "
                "run `prism-data maps` and sample again with --modalities"
            )

    def __len__(self) -> int:
        return len(self.samples)

    def __getstate__(self) -> dict[str, Any]:
        # What a spawned worker receives: never the parent's open store or cached clips.
        state = dict(self.__dict__)
        state.update(_store=None, _pid=None, _cache={})
        return state

    def _open(self) -> Store:
        # One handle per process: a handle inherited through fork is not used.
        if self._store is None or self._pid != os.getpid():
            self._store = Store(self.store_path)
            self._pid = os.getpid()
            self._cache = {}
        return self._store

    def _clip(self, clip_id: str) -> dict[str, Any]:
        if clip_id not in self._cache:
            clip = self._open().clip(clip_id)
            valid = clip.read("valid") if clip.has("valid") else None
            rgb_shape = clip.array("rgb").shape
            if not np.isfinite(clip.K).all():
                raise InputError(f"{self.store_path}/clips/{clip_id}", f"intrinsics K are not finite: {clip.K.tolist()}")
            # Opened once per clip and worker: opening a Zarr array reads its metadata, which cost
            # more than the frames themselves when it was done on every read.
            names = ["rgb", *self.maps]
            if self.ground_truth and clip.has("depth"):
                names.append("depth")
            if self.edge_labels:
                names.append("edge_label")
            self._cache[clip_id] = {
                "clip": clip,
                "arrays": {name: clip.array(name) for name in names},
                "valid": np.ones(rgb_shape[1:3], np.uint8) if valid is None else valid,
                "K": clip.K,
                "pose": clip.read("pose") if self.ground_truth and clip.has("pose") else None,
                "offsets": tuple(self.manifest.frame_offsets_for(clip_id)),
            }
        return self._cache[clip_id]

    def _read(self, clip_id: str, name: str, frames: int | list[int]) -> np.ndarray:
        """Frame(s) of an opened array: (H, W, ...) for an int, (len, H, W, ...) for a list.

        Raises:
            StoreError: a chunk cannot be read (corrupt, truncated); names clip, array and the frame.
        """
        array = self._cache[clip_id]["arrays"][name]
        try:
            if isinstance(frames, int):
                return np.asarray(array[frames])
            if frames == list(range(frames[0], frames[0] + len(frames))):  # interval 1: one read
                return np.asarray(array[frames[0] : frames[-1] + 1])
            return np.stack([np.asarray(array[i]) for i in frames])
        except Exception as exc:  # zarr raises codec-specific errors on corrupt chunks
            # The sample's frames were read together; name the one that is damaged.
            where = self._cache[clip_id]["clip"].locate_unreadable(array, name, frames)
            raise StoreError(f"{self.store_path}: clip {clip_id}, array {name}, {where}: "
                             f"cannot be read ({type(exc).__name__}: {exc})") from exc

    def __getitem__(self, index: int) -> dict[str, Any]:
        clip_id, t = self.samples[index]
        info = self._clip(clip_id)
        frame_ids = [t + o for o in info["offsets"]]
        rgb = self._read(clip_id, "rgb", frame_ids)
        height, width = rgb.shape[1:3]
        size = self.size
        sample: dict[str, Any] = {"index": index, "offsets": tuple(int(np.sign(o)) for o in info["offsets"])}
        if size is not None:
            rgb = np.stack([_resize(f, size) for f in rgb])
        sample["frames"] = np.ascontiguousarray(rgb.transpose(0, 3, 1, 2))
        sample["maps"] = {}
        for name in self.maps:
            maps = _map_as_uint8(self._read(clip_id, name, frame_ids))
            sample["maps"][name] = np.stack([_resize(m, size) for m in maps]) if size is not None else maps
        valid = info["valid"]
        sample["valid"] = (_resize(valid, size, nearest=True) if size is not None else valid)[None]
        K = info["K"]
        sample["K"] = (scaled_K(K, size / width, size / height) if size is not None else K).astype(np.float32)
        target = t
        if "depth" in info["arrays"]:
            depth = self._read(clip_id, "depth", target).astype(np.float32)
            sample["depth"] = (_resize(depth, size, nearest=True) if size is not None else depth)[None]
        if self.ground_truth and info["pose"] is not None:
            sample["pose"] = info["pose"][frame_ids]
        if self.edge_labels:
            label = self._read(clip_id, "edge_label", target)
            if size is not None:
                # Max-pooling keeps thin fold lines alive through a downscale.
                label = cv2.resize(cv2.dilate(label, np.ones((2, 2), np.uint8)), (size, size), interpolation=cv2.INTER_NEAREST)
            sample["edge_label"] = label[None]
        return sample


def collate(samples: list[dict[str, Any]]) -> Batch:
    """Stack samples into a Batch; all samples must share offsets and image size."""
    offsets = samples[0]["offsets"]

    def stack(key: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([s[key] for s in samples]))

    def optional(key: str) -> torch.Tensor | None:
        if all(key in s for s in samples):
            return stack(key)
        return None

    maps = {name: torch.from_numpy(np.stack([s["maps"][name] for s in samples])) for name in samples[0]["maps"]}
    return Batch(
        frames=stack("frames"),
        offsets=offsets,
        maps=maps,
        valid=stack("valid"),
        K=stack("K"),
        index=torch.tensor([s["index"] for s in samples], dtype=torch.int64),
        depth=optional("depth"),
        pose=optional("pose"),
        edge_label=optional("edge_label"),
    )
