"""What ingest writes is pinned: the bytes of every file of an ingested store (shards, array
metadata, attributes less the machine-specific ones), so that a change made for speed (the
pipelined threads, the shard writer) cannot change the stored content unnoticed.

Two checks:
- a literal digest of a small store in three layouts (a video with undistortion and more frames
  than a shard, depth + occlusion + poses, fold labels without undistortion). It depends on the
  codecs that wrote and decoded the synthetic videos and on OpenCV's arithmetic, so it is pinned
  for the library versions it was computed with and skipped under others (recompute it there
  with `store_digest` and compare against a run of the previous code);
- version-independent equalities: a clip's stored frames equal the straightforward sequential
  path (decode, `FramePlan.rgb` frame by frame); two workers, and stages run one after another
  instead of overlapped, write the same bytes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import av
import cv2
import numcodecs
import numpy as np
import pytest
import zarr

from prism.datasets.registry import enumerate_dataset
from prism.datasets.hyperkvasir import paper_target_pinhole
from prism.core.frames import center_square_crop, plan_frames
from prism.pipeline.ingest import INGEST_FORMAT, IngestOptions, run_ingest
from prism.pipeline.store import Store
from tests.pipeline.ingest_fixtures import write_layout

#: Attributes that name this machine's paths and file times, not the content.
MACHINE_ATTRS = ("source", "source_stat")
#: `store_digest` of the store of `_ingest_all`, computed with the versions below by the code
#: before the overlapped stages, the direct shard writer and the one-write attributes (f5c79b2),
#: and unchanged by them: 6e0ffda64f37ac6432575505d90df3a5250ed4ac2e98c6f0eed961c7095aa2bd.
#: Colour frames were then stored uncompressed through Blosc at level 0 (cde2db3d869c6594...),
#: then as chunks of plain bytes (6fbda6adc4ebf191...): each of those changed the rgb shards'
#: bytes and codec metadata only; every array and attribute read back was the previous code's.
#: Video frames are now resampled as YUV planes and converted after (`FramePlan.rgb_from_yuv`),
#: which changes the videos' rgb values (mean 1.6 grey levels at this tiny size, closer to an
#: exact conversion: tests/pipeline/test_frames.py) and so their valid masks' statistics
#: (72eac942c9bead88...). C3VD's camera then took the renderer's stretch matrix, [[c, e], [d, 1]]
#: (4d28814): the synthetic C3VD frames are rendered through that camera and ingest undistorts
#: with it, so the C3VD clip's rgb, depth, occlusion and valid shards changed, and its `camera`
#: attribute gained `stretch_order`. With `C3VD_CAMERA` set back to row-major, only that
#: attribute differed from 72eac942...; the Hyper-Kvasir and SegCol clips' files are unchanged.
#: Each clip's `valid_mask` attribute then gained the mask rules' thresholds (`rules`, part of
#: the store recipe, issue 16): with them dropped the digest is f03b8862... again (5c4584f3...).
#: Each clip then recorded `ingest_format` 1 (INGEST_FORMAT): only that attribute changed.
#: The digest is pinned per INGEST_FORMAT: a change of the stored bytes must bump it.
#: Format 2 (SegCol's tool labels mask the instrument; the synthetic SegCol clip has no tool
#: pixels): only the recorded `ingest_format` changed, the store digest at 1 was still 5dbf2c7d....
PINNED_DIGESTS = {1: "5dbf2c7dbe8c414c4430ae74b523649eb6604984e2a7aabbd11b8b7a3701a2d7",
                  2: "90584643f146c10f8c79e4e02a94e7d179d391c0a7d437678c218194d99b1b93"}
PINNED_VERSIONS = {"av": "18.1.1", "cv2": "5.1.0", "numpy": "2.4.6", "zarr": "3.1.6", "numcodecs": "0.16.6"}


def _versions() -> dict:
    return {"av": av.__version__, "cv2": cv2.__version__, "numpy": np.__version__, "zarr": zarr.__version__,
            "numcodecs": numcodecs.__version__}


def store_digest(path: Path) -> str:
    """sha256 over every file of the store (relative path and bytes), with each clip group's
    metadata less `MACHINE_ATTRS` (in the stored key order) in place of its zarr.json."""
    digest = hashlib.sha256()
    for file in sorted(p for p in path.rglob("*") if p.is_file()):
        rel = file.relative_to(path).as_posix()
        data = file.read_bytes()
        parts = file.relative_to(path).parts
        if len(parts) == 3 and parts[0] == "clips" and parts[2] == "zarr.json":
            meta = json.loads(data)
            for key in MACHINE_ATTRS:
                meta["attributes"].pop(key, None)
            data = json.dumps(meta).encode()  # in the stored order
        digest.update(f"{rel}\t{len(data)}\n".encode())
        digest.update(data)
    return digest.hexdigest()


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("content_raw")
    # 45 frames: one full shard of 32 and a partial one.
    write_layout("hyperkvasir", root / "hk", clips=2, frames=45, size=(96, 80))
    write_layout("c3vd", root / "c3vd", clips=1, frames=5, size=(135, 108))
    write_layout("segcol", root / "segcol", clips=1, frames=3, size=(160, 120))
    return root


def _ingest_all(raw: Path, out: Path, workers: int = 1, threads: int | None = None, overlap: bool = True) -> Path:
    for dataset, folder in (("hyperkvasir", "hk"), ("c3vd", "c3vd"), ("segcol", "segcol")):
        sources, _ = enumerate_dataset(dataset, raw / folder)
        summary = run_ingest(sources, out, IngestOptions(size=40), workers=workers, threads=threads, overlap=overlap)
        assert summary.ok, [r.message for r in summary.results]
    return out


@pytest.fixture(scope="module")
def store(raw, tmp_path_factory) -> Path:
    return _ingest_all(raw, tmp_path_factory.mktemp("content_store") / "s.zarr")


def test_stored_bytes_equal_the_pinned_digest(store):
    if _versions() != PINNED_VERSIONS:
        pytest.skip(f"digest pinned for {PINNED_VERSIONS}, running {_versions()}")
    digest = store_digest(store)
    assert digest == PINNED_DIGESTS.get(INGEST_FORMAT), (
        f"ingest now stores other bytes than format {INGEST_FORMAT} was pinned with: if the change is "
        f"meant, bump INGEST_FORMAT (pipeline/ingest.py) and pin {digest} under the new number, so that "
        "stores and manifests made before it are told apart"
    )


def test_stored_frames_equal_the_sequential_decode_and_plan(raw, store):
    from prism.datasets.hyperkvasir import default_camera
    from prism.core.decode import decode_frames

    videos = sorted((raw / "hk").rglob("*.avi"))
    assert len(videos) == 2
    for video in videos:
        clip = Store(store).clip(f"hyperkvasir-{video.stem}")
        frames = list(decode_frames(video))
        h, w = frames[0].rgb.shape[:2]
        plan = plan_frames(w, h, center_square_crop(w, h), 40, default_camera(w, h), paper_target_pinhole(40))
        assert all(f.yuv is not None for f in frames)  # stored from the planes, not from RGB
        expected = np.stack([plan.rgb_from_yuv(f.yuv) for f in frames])
        assert clip.n_frames == len(frames) == 45
        np.testing.assert_array_equal(clip.read("rgb"), expected)
        np.testing.assert_array_equal(clip.read("frame_index"), [f.index for f in frames])


def test_two_workers_with_one_thread_each_write_the_same_bytes(raw, store, tmp_path):
    other = _ingest_all(raw, tmp_path / "w2.zarr", workers=2, threads=1)
    assert store_digest(other) == store_digest(store)


def test_stages_one_after_another_write_the_same_bytes_as_overlapped(raw, store, tmp_path):
    other = _ingest_all(raw, tmp_path / "serial.zarr", threads=1, overlap=False)
    assert store_digest(other) == store_digest(store)
