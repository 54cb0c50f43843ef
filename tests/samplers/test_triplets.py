"""Sampling counts: exactly the triplets asked for, frozen frames out exactly, frames and sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prism.core.errors import InputError
from prism.samplers.build import SampleOptions, build_manifest
from prism.samplers.clips import ClipInfo
from prism.samplers.splits import SplitPart
from prism.samplers.triplets import sample_clip
from tests.sampling_stores import make_store

LENGTHS = {"a": 25, "b": 7, "c": 40, "d": 3, "e": 11}


@pytest.fixture(scope="module")
def store_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("triplets") / "prism.zarr"
    make_store(path, LENGTHS)
    return path


def _build(store_path: Path, **kwargs):
    kwargs.setdefault("split", "all")
    return build_manifest(store_path, SampleOptions(**kwargs))


@pytest.mark.parametrize("k", [1, 2, 3, 5, 10, 12, 13, 20])
def test_triplet_count_is_the_sum_of_n_minus_2k(store_path: Path, k: int):
    manifest = _build(store_path, interval=str(k)).manifest
    assert len(manifest.samples) == sum(max(0, n - 2 * k) for n in LENGTHS.values())
    assert manifest.frame_offsets == (-k, 0, k)
    for clip_id, t in manifest.samples:
        assert 0 <= t - k and t + k < LENGTHS[clip_id]
    # Only clips with samples are listed (and fingerprinted).
    assert set(manifest.clips) == {c for c, n in LENGTHS.items() if n > 2 * k}


def test_clips_too_short_for_the_interval_are_reported(store_path: Path):
    summary = _build(store_path, interval="4").summary
    assert summary.skipped_clips == {"d": "3 frames are too few for interval 4", "b": "7 frames are too few for interval 4"}
    # Every other candidate frame within k of an end is counted: 2k per clip (or all of a short one).
    assert summary.skipped["too close to a clip end for the interval"] == sum(min(n, 8) for n in LENGTHS.values())
    assert "skipped clip d: 3 frames are too few for interval 4" in summary.lines()


def _frozen_clip(tmp_path: Path, frozen: list[int], n: int = 30) -> Path:
    path = tmp_path / "frozen.zarr"
    make_store(path, {"f": n}, attrs={"frozen": frozen})
    return path


def test_skip_frozen_excludes_exactly_the_triplets_touching_a_frozen_frame(tmp_path: Path):
    frozen, n = [4, 5, 13, 29], 30
    path = _frozen_clip(tmp_path, frozen, n)
    for k in (1, 3, 7):
        expected = [t for t in range(k, n - k) if not {t - k, t, t + k} & set(frozen)]
        result = _build(path, interval=str(k), skip_frozen=True)
        assert [t for _, t in result.manifest.samples] == expected
        assert result.summary.skipped["a frame of the sample is frozen (--skip-frozen)"] == (n - 2 * k) - len(expected)
        # Without the option frozen frames stay in.
        assert len(_build(path, interval=str(k)).manifest.samples) == n - 2 * k


def test_frames_kind_gives_single_frames_and_drops_frozen_ones_on_request(tmp_path: Path):
    path = _frozen_clip(tmp_path, [2, 3, 9], 12)
    manifest = _build(path, kind="frames").manifest
    assert manifest.kind == "frames" and manifest.frame_offsets == (0,)
    assert [t for _, t in manifest.samples] == list(range(12))
    skipped = _build(path, kind="frames", skip_frozen=True).manifest
    assert [t for _, t in skipped.samples] == [0, 1, 4, 5, 6, 7, 8, 10, 11]


def test_sequence_kind_keeps_every_frame_of_every_clip_in_order(store_path: Path):
    manifest = _build(store_path, kind="sequence", modalities=("rgb",)).manifest
    assert manifest.samples == tuple((c, t) for c in sorted(LENGTHS) for t in range(LENGTHS[c]))
    with pytest.raises(InputError, match="--skip-frozen"):
        _build(store_path, kind="sequence", skip_frozen=True)


def test_max_frames_limits_targets_and_neighbours_to_the_first_frames(store_path: Path):
    manifest = _build(store_path, interval="2", max_frames=10).manifest
    assert len(manifest.samples) == sum(max(0, min(n, 10) - 4) for n in LENGTHS.values())
    assert max(t for _, t in manifest.samples) + 2 < 10


def test_interval_is_required_for_triplets_and_refused_for_frames(store_path: Path):
    with pytest.raises(InputError, match="--interval.*required"):
        _build(store_path)
    with pytest.raises(InputError, match="--interval.*triplets only"):
        _build(store_path, kind="frames", interval="3")


def test_missing_modality_names_the_clips_and_the_fix(tmp_path: Path):
    path = tmp_path / "s.zarr"
    make_store(path, {"x": 10, "y": 10}, maps=())
    with pytest.raises(InputError, match=r"x, y .*'edge'.*prism-data maps"):
        _build(path, interval="1")
    assert len(_build(path, interval="1", modalities=("rgb",)).manifest.samples) == 16


def test_dataset_filter_and_unknown_dataset(tmp_path: Path):
    path = tmp_path / "s.zarr"
    make_store(path, {"h1": 10, "h2": 12}, dataset="hyperkvasir")
    make_store(path, {"c1": 30}, dataset="c3vd")
    manifest = _build(path, interval="1", datasets=("c3vd",)).manifest
    assert set(manifest.clips) == {"c1"} and len(manifest.samples) == 28
    with pytest.raises(InputError, match="segcol.*it has c3vd, hyperkvasir"):
        _build(path, interval="1", datasets=("segcol",))


def test_sample_clip_counts_its_exclusions():
    clip = ClipInfo("z", "x", 20, frozen=frozenset({10}))
    part = SplitPart("z", np.arange(20), 20)
    samples = sample_clip(part, clip, "triplets", interval=3, skip_frozen=True, max_frames=15)
    assert samples.candidates == 20 and samples.beyond_max_frames == 5
    assert samples.out_of_clip == 6  # 0, 1, 2 and 12, 13, 14 of the first 15
    assert samples.frozen == 2  # targets 7 and 10 touch frame 10 (13 was already out)
    assert samples.targets.tolist() == [3, 4, 5, 6, 8, 9, 11]
