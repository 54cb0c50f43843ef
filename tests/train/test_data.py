"""The training Dataset: lazy per-worker store handles, resizing with K, stored map encodings."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import zarr
from torch.utils.data import DataLoader

from prism.core.errors import InputError
from prism.pipeline.store import StoreError
from prism.train.data import ManifestDataset, _map_as_uint8, collate
from prism.train.geometry import scale_intrinsics
from prism.train.loaders import worker_init
from tests.train.fixtures import make_manifest, make_store


@pytest.fixture
def manifest(tmp_path: Path):
    store = make_store(tmp_path / "s.zarr", n_clips=2, n_frames=6, size=64)
    return make_manifest(store, tmp_path / "m.json")


def _batches(dataset, workers: int) -> list:
    loader = DataLoader(dataset, batch_size=3, sampler=[5, 0, 7, 2, 6, 1, 3], num_workers=workers,
                        collate_fn=collate, worker_init_fn=worker_init if workers else None,
                        multiprocessing_context="spawn" if workers else None)
    return list(loader)


def _assert_same_batch(a, b) -> None:
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, dict):
            assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x), f.name
        elif isinstance(x, torch.Tensor):
            assert torch.equal(x, y), f.name
        else:
            assert x == y, f.name


def test_two_spawned_workers_give_the_same_batches_as_none(manifest):
    dataset = ManifestDataset(manifest, maps=("edge", "lum"), ground_truth=True)
    dataset[0]  # the parent opens the store first: workers must not inherit its handle
    serial, parallel = _batches(dataset, 0), _batches(dataset, 2)
    assert [len(b.index) for b in serial] == [3, 3, 1]
    for a, b in zip(serial, parallel, strict=True):
        _assert_same_batch(a, b)
    assert serial[0].index.tolist() == [5, 0, 7]
    assert serial[0].depth is not None and serial[0].pose.shape == (3, 3, 4, 4)


def test_resized_samples_carry_intrinsics_scaled_as_geometry_scales_them(manifest):
    group = zarr.open_group(str(manifest.store_path / "clips" / "clip0"), mode="r+")
    K = np.array([[38.4, 0.25, 30.2], [0.0, 36.0, 33.1], [0.0, 0.0, 1.0]])
    group.attrs["K"] = K.tolist()  # a skew and an off-centre principal point
    stored = ManifestDataset(manifest, maps=("lum",), ground_truth=True)[0]
    small = ManifestDataset(manifest, maps=("lum",), size=32, ground_truth=True)[0]
    expected = scale_intrinsics(torch.from_numpy(K)[None], 0.5, 0.5)[0]
    np.testing.assert_allclose(small["K"], expected.numpy(), rtol=1e-6)
    np.testing.assert_allclose(stored["K"], K, rtol=1e-6)
    assert small["frames"].shape == (3, 3, 32, 32) and small["maps"]["lum"].shape == (3, 32, 32)
    first = stored["frames"][0].transpose(1, 2, 0)
    np.testing.assert_array_equal(small["frames"][0].transpose(1, 2, 0), cv2.resize(first, (32, 32), interpolation=cv2.INTER_AREA))
    assert small["valid"].shape == (1, 32, 32) and small["depth"].shape == (1, 32, 32)
    assert set(np.unique(small["depth"])) <= set(np.unique(stored["depth"]))  # nearest: no blended depths


def test_a_missing_map_is_named_with_the_command_that_makes_it(tmp_path: Path):
    store = make_store(tmp_path / "s.zarr", n_clips=1, n_frames=4, size=32)
    manifest = make_manifest(store, tmp_path / "m.json", modalities=("rgb", "edge"))
    with pytest.raises(InputError, match=r"manifest has no lum .*prism-data maps"):
        ManifestDataset(manifest, maps=("edge", "lum"))


def test_float_maps_are_read_as_uint8_at_1_255_steps():
    stored = np.array([[0.0, 0.5, 1.0, 1.0 / 255.0], [0.2, 0.999, 1.2, -0.1]], dtype=np.float16)
    got = _map_as_uint8(stored)
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, [[0, 128, 255, 1], [51, 255, 255, 0]])
    same = np.arange(256, dtype=np.uint8).reshape(16, 16)
    assert _map_as_uint8(same) is same


def test_a_corrupt_chunk_names_the_clip_array_and_frames(manifest):
    dataset = ManifestDataset(manifest, maps=("edge",))
    dataset[0]  # arrays opened and cached before the damage
    shard = next(p for p in (manifest.store_path / "clips" / "clip0" / "rgb" / "c").rglob("*") if p.is_file())
    data = bytearray(shard.read_bytes())
    keep = 32 * 16 + 4  # the shard index at the end: 32 frames per shard x (offset, length), crc
    data[: len(data) - keep] = bytes(len(data) - keep)  # every frame's compressed bytes
    shard.write_bytes(bytes(data))
    # Every frame of the shard is damaged: the first of the sample's frames is named.
    with pytest.raises(StoreError, match=r"clip clip0, array rgb, frame 0: cannot be read"):
        dataset[0]
