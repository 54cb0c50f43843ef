"""Intervals: one for all, one per dataset in a single manifest, or chosen from measured motion."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from prism.manifests.schema import load_manifest
from prism.core.errors import InputError
from prism.samplers.build import SampleOptions, build_manifest, default_manifest_name
from prism.samplers.clips import ClipInfo
from prism.samplers.intervals import closest_interval, parse_interval, resolve_intervals
from tests.sampling_stores import make_store


def test_parse_interval_forms():
    assert parse_interval("10").default == 10 and not parse_interval("10").per_dataset
    spec = parse_interval(" hyperkvasir=1, c3vd=10 ")
    assert spec.default is None and dict(spec.per_dataset) == {"hyperkvasir": 1, "c3vd": 10}
    assert spec.text == "c3vd=10,hyperkvasir=1"
    mixed = parse_interval("5,c3vd=auto")
    assert mixed.for_dataset("segcol") == 5 and mixed.for_dataset("c3vd") == "auto" and mixed.uses_auto
    for bad, fragment in (("0", ">= 1"), ("ten", "not an interval"), ("c3vd=1,c3vd=2", "twice"), ("1,2", "two intervals"), ("", "empty")):
        with pytest.raises(InputError, match=fragment):
            parse_interval(bad)


def test_per_dataset_intervals_in_one_manifest(tmp_path: Path):
    path = tmp_path / "s.zarr"
    make_store(path, {"hk1": 20, "hk2": 9}, dataset="hyperkvasir")
    make_store(path, {"c1": 30, "c2": 25}, dataset="c3vd")
    result = build_manifest(path, SampleOptions(interval="hyperkvasir=1,c3vd=10", split="all"))
    manifest = result.manifest
    per_clip = manifest.samples_per_clip()
    assert per_clip == {"c1": 30 - 20, "c2": 25 - 20, "hk1": 20 - 2, "hk2": 9 - 2}
    assert manifest.frame_offsets is None
    assert manifest.frame_offsets_for("hk1") == (-1, 0, 1) and manifest.frame_offsets_for("c2") == (-10, 0, 10)
    assert result.summary.intervals == {"c3vd": [10], "hyperkvasir": [1]}
    saved = manifest.save(tmp_path / "m.json")
    doc = json.loads(saved.path.read_text())
    assert doc["frame_offsets"] is None and doc["clips"]["c1"]["frame_offsets"] == [-10, 0, 10]
    assert load_manifest(saved.path).frame_offsets_for("hk2") == (-1, 0, 1)
    assert doc["created_with"]["options"]["interval"] == "c3vd=10,hyperkvasir=1"


def test_one_interval_keeps_the_top_level_offsets_and_none_per_clip(tmp_path: Path):
    path = tmp_path / "s.zarr"
    make_store(path, {"hk1": 20}, dataset="hyperkvasir")
    make_store(path, {"c1": 30}, dataset="c3vd")
    manifest = build_manifest(path, SampleOptions(interval="hyperkvasir=3,c3vd=3", split="all")).manifest
    assert manifest.frame_offsets == (-3, 0, 3)
    assert all(e.frame_offsets is None for e in manifest.clips.values())


def test_a_dataset_without_an_interval_is_an_error_naming_it(tmp_path: Path):
    path = tmp_path / "s.zarr"
    make_store(path, {"hk1": 20}, dataset="hyperkvasir")
    make_store(path, {"s1": 20}, dataset="segcol")
    with pytest.raises(InputError, match="no interval for dataset.*segcol"):
        build_manifest(path, SampleOptions(interval="hyperkvasir=1", split="all"))
    manifest = build_manifest(path, SampleOptions(interval="4,hyperkvasir=1", split="all")).manifest
    assert manifest.frame_offsets_for("s1") == (-4, 0, 4)


def _motion(medians: dict[int, float], unreliable=()) -> dict:
    return {"intervals": {str(k): {"median": v, "reliable": k not in unreliable} for k, v in medians.items()}}


def test_closest_interval_prefers_the_smaller_on_ties_and_never_an_unreliable_one():
    motion = _motion({1: 1.0, 2: 2.0, 5: 5.0, 10: 10.0, 20: 12.0, 30: 3.0}, unreliable={30})
    assert closest_interval(motion, 4.0) == 5
    assert closest_interval(motion, 1.5) == 1  # 1.0 and 2.0 are equally close
    assert closest_interval(motion, 3.0) == 2  # 30 measures 3.0 but its flow failed
    assert closest_interval(motion, 100.0) == 20
    assert closest_interval({}, 3.0) is None


def test_auto_needs_a_target_and_statistics():
    clips = [ClipInfo("a", "x", 50, attrs={"motion": _motion({1: 0.5, 5: 2.6, 10: 5.1})}), ClipInfo("b", "x", 50)]
    spec = parse_interval("auto")
    with pytest.raises(InputError, match="--target-motion"):
        resolve_intervals(spec, clips)
    with pytest.raises(InputError, match="clip.*b have no reliable motion statistics; run `prism-data stats`"):
        resolve_intervals(spec, clips, 5.0)
    assert resolve_intervals(spec, clips[:1], 5.0) == {"a": 10}


def test_default_manifest_names_say_dataset_interval_and_split():
    assert default_manifest_name(SampleOptions(interval="10", datasets=("c3vd",))) == "c3vd_k10_train.json"
    assert default_manifest_name(SampleOptions(interval="hyperkvasir=1,c3vd=10")) == "all_kc3vd10-hyperkvasir1_train.json"
    assert default_manifest_name(SampleOptions(interval="auto", target_motion=3.5, split="val")) == "all_kauto-3.5px_val.json"
    assert (
        default_manifest_name(SampleOptions(kind="sequence", scheme="dataset", split="test", datasets=("c3vd",)))
        == "c3vd_sequence_dataset_test.json"
    )
