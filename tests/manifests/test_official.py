"""Official test clips in a training manifest: which clips they are, refused without the record."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from prism.manifests.official import (
    ALLOW_FLAG,
    allows_test_clips,
    check_test_clips,
    official_test_clips,
    record_of_test_clips,
    warning_for_test_clips,
)
from prism.manifests.schema import ManifestError
from prism.core.errors import InputError
from prism.samplers.build import SampleOptions, build_manifest
from tests.sampling_stores import make_store


@pytest.fixture
def store_path(tmp_path: Path) -> Path:
    path = tmp_path / "prism.zarr"
    make_store(path, {"c3vd_cecum_t4_b": 12, "c3vd_cecum_t1_a": 12, "c3vd_desc_t4_a": 12}, dataset="c3vd")
    make_store(path, {"new_a": 12}, dataset="newset", attrs={"split": "test"})  # a dataset recording its own test split
    make_store(path, {"new_b": 12}, dataset="newset", attrs={"split": "train"})
    make_store(path, {"h0": 12, "h1": 12}, dataset="hyperkvasir")
    return path


def _sampled(store_path: Path, tmp_path: Path, name: str = "m.json", **options):
    manifest = build_manifest(store_path, SampleOptions(interval="1", **options)).manifest
    return manifest.save(tmp_path / name)


def test_official_test_clips_come_from_names_and_from_recorded_splits(store_path: Path, tmp_path: Path):
    manifest = _sampled(store_path, tmp_path, split="all")
    assert official_test_clips(manifest) == ["c3vd_cecum_t4_b", "c3vd_desc_t4_a", "new_a"]
    # Without the store only the names speak: C3VD's canonical split still finds its sequences.
    assert official_test_clips(replace(manifest, store_path=tmp_path / "gone.zarr")) == ["c3vd_cecum_t4_b", "c3vd_desc_t4_a"]


def test_a_train_manifest_of_todays_sampler_holds_none(store_path: Path, tmp_path: Path):
    for scheme in ("video", "prism", "dataset"):
        manifest = _sampled(store_path, tmp_path, split="train", scheme=scheme)
        assert check_test_clips(manifest) == []


def test_a_split_all_manifest_is_refused_naming_file_clips_and_flag(store_path: Path, tmp_path: Path):
    manifest = _sampled(store_path, tmp_path, split="all")
    with pytest.raises(ManifestError) as info:
        check_test_clips(manifest, "train")
    message = str(info.value)
    assert message.startswith(str(tmp_path / "m.json") + ": holds 3 clips of the official test split of c3vd, newset")
    assert "'c3vd_cecum_t4_b', 'c3vd_desc_t4_a', 'new_a'" in message
    assert "it is a --split all manifest; sample one with --split train" in message
    assert f"or pass {ALLOW_FLAG} to `prism-data sample`" in message and "\n" not in message


def test_a_hand_made_train_manifest_is_refused_and_a_val_manifest_too(store_path: Path, tmp_path: Path):
    manifest = replace(_sampled(store_path, tmp_path, split="all"), split="train")  # as today's bug wrote it
    with pytest.raises(ManifestError, match="which a train manifest must not hold: sample it again"):
        check_test_clips(manifest, "train")
    with pytest.raises(ManifestError, match="which a val manifest must not hold"):
        check_test_clips(replace(manifest, split="val"), "val")


def test_a_test_manifest_is_refused_for_training_as_well(store_path: Path, tmp_path: Path):
    manifest = _sampled(store_path, tmp_path, split="test", scheme="dataset")
    with pytest.raises(ManifestError, match="it is a --split test manifest; sample one with --split train"):
        check_test_clips(manifest, "train")


def test_the_record_allows_them_and_the_warning_and_record_name_them(store_path: Path, tmp_path: Path):
    manifest = _sampled(store_path, tmp_path, split="train", allow_test_clips_in_train=True)
    assert allows_test_clips(manifest)
    held = check_test_clips(manifest, "train")
    assert "c3vd_cecum_t4_b" in held and held == sorted(held)
    line = warning_for_test_clips(manifest, held, "train")
    assert line.startswith(f"{tmp_path / 'm.json'}: the train manifest holds") and "'c3vd_cecum_t4_b'" in line
    assert f"allowed by its {ALLOW_FLAG} record" in line and "\n" not in line
    clean = _sampled(store_path, tmp_path, "clean.json", split="train")
    assert record_of_test_clips({"train": manifest, "val": clean}) == {
        "train": held, "allowed_by": f"prism-data sample {ALLOW_FLAG}"}
    assert record_of_test_clips({"train": clean, "val": None}) == {}


def test_a_record_that_is_not_true_allows_nothing(store_path: Path, tmp_path: Path):
    manifest = _sampled(store_path, tmp_path, split="all")
    for value in ("yes", 1, None):
        options = dict(manifest.created_with["options"], allow_test_clips_in_train=value)
        edited = replace(manifest, created_with=dict(manifest.created_with, options=options))
        assert not allows_test_clips(edited)
        with pytest.raises(ManifestError):
            check_test_clips(edited)


def test_an_unknown_recorded_split_name_is_an_input_error(tmp_path: Path):
    make_store(tmp_path / "s.zarr", {"odd": 12}, dataset="newset")
    manifest = _sampled(tmp_path / "s.zarr", tmp_path, split="all")
    make_store(tmp_path / "s.zarr", {"odd": 12}, dataset="newset", attrs={"split": "holdout"})
    with pytest.raises(InputError, match="clip odd.*'holdout'"):
        official_test_clips(manifest)
