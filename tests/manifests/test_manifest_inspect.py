"""`inspect_manifest`: counts per clip and dataset, intervals, modalities and the store's status."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from prism.manifests.inspect import format_manifest_table, inspect_manifest
from prism.manifests.schema import ManifestError, is_manifest_file
from prism.pipeline.store import Store
from prism.samplers.build import SampleOptions, build_manifest
from tests.sampling_stores import make_store, write_clip


@pytest.fixture
def saved(tmp_path: Path) -> Path:
    store = tmp_path / "prism.zarr"
    make_store(store, {"h1": 12, "h2": 8}, dataset="hyperkvasir")
    make_store(store, {"c1": 30}, dataset="c3vd")
    manifest = build_manifest(store, SampleOptions(interval="hyperkvasir=1,c3vd=10", split="all")).manifest
    return manifest.save(tmp_path / "m.json").path


def test_inspect_reports_counts_intervals_modalities_and_an_ok_store(saved: Path):
    info = inspect_manifest(saved)
    assert info["kind"] == "triplets" and info["split"] == "all"
    assert info["intervals"] == {"c3vd": [10], "hyperkvasir": [1]}
    assert info["modalities"] == ["rgb", "edge", "lum"]
    assert info["samples"] == 10 + 6 + 10 and info["samples_per_split"] == {"all": 26}
    assert {c["clip_id"]: c["samples"] for c in info["clips"]} == {"c1": 10, "h1": 10, "h2": 6}
    assert info["datasets"] == {"c3vd": {"clips": 1, "samples": 10}, "hyperkvasir": {"clips": 2, "samples": 16}}
    assert info["store_status"]["status"] == "ok"
    json.dumps(info)  # JSON-ready for --json
    table = format_manifest_table(info)
    assert "c3vd 10, hyperkvasir 1" in table and "ok:" in table
    assert any(line.split()[:4] == ["h2", "hyperkvasir", "8", "6"] for line in table.splitlines())


def test_inspect_shows_a_changed_or_missing_store_instead_of_failing(saved: Path, tmp_path: Path):
    write_clip(Store(tmp_path / "prism.zarr", mode="a"), "h2", 8, dataset="hyperkvasir", source_hash="new")
    status = inspect_manifest(saved)["store_status"]
    assert status["status"] == "changed" and status["fingerprint_now"] != inspect_manifest(saved)["store_fingerprint"]
    shutil.rmtree(tmp_path / "prism.zarr")
    status = inspect_manifest(saved)["store_status"]
    assert status["status"] == "store missing" and status["fingerprint_now"] is None
    assert "store missing" in format_manifest_table(inspect_manifest(saved))


def test_inspect_of_a_broken_file_is_the_loaders_clear_error(tmp_path: Path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "prism-manifest/1", "kind": ')
    with pytest.raises(ManifestError, match="not valid JSON"):
        inspect_manifest(bad)


def test_a_manifest_is_a_file_and_a_store_a_folder(saved: Path, tmp_path: Path):
    assert is_manifest_file(saved)
    assert not is_manifest_file(tmp_path / "prism.zarr")
    assert not is_manifest_file(tmp_path / "absent.json")


def test_inspect_says_which_rule_split_each_dataset_and_names_official_test_clips(tmp_path: Path):
    store = tmp_path / "prism.zarr"
    make_store(store, {"c3vd_cecum_t4_b": 12, "c3vd_cecum_t1_a": 12}, dataset="c3vd")
    make_store(store, {"h1": 12}, dataset="hyperkvasir")
    for name, allow in (("all.json", False), ("allowed.json", True)):
        options = SampleOptions(interval="1", split="all", allow_test_clips_in_train=allow)
        build_manifest(store, options).manifest.save(tmp_path / name)
    info = inspect_manifest(tmp_path / "all.json")
    assert info["official_test_clips"] == ["c3vd_cecum_t4_b"] and info["allows_test_clips"] is False
    lines = format_manifest_table(info).splitlines()
    assert "split of c3vd: official split (2 clips)" in lines
    assert "split of hyperkvasir: video hash, seed 0 (1 clip without an official split)" in lines
    assert ("test clips   1 of an official test split (c3vd_cecum_t4_b): prism-train refuses it "
            "(no --allow-test-clips-in-train record)") in lines
    allowed = format_manifest_table(inspect_manifest(tmp_path / "allowed.json"))
    assert "(c3vd_cecum_t4_b): allowed by its --allow-test-clips-in-train record" in allowed
    test = build_manifest(store, SampleOptions(interval="1", split="test")).manifest.save(tmp_path / "test.json")
    assert "test clips" not in format_manifest_table(inspect_manifest(test.path))  # where they belong
