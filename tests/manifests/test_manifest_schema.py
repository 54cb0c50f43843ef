"""The manifest file: round trips, determinism, relative store paths, one clear error per problem."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from prism.manifests.schema import MANIFEST_SCHEMA, ClipEntry, Manifest, ManifestError, load_manifest
from prism.core.errors import PrismError
from prism.pipeline.store import Store
from prism.samplers.build import SampleOptions, build_manifest
from tests.sampling_stores import K_TEST, make_store, write_clip


@pytest.fixture
def store_path(tmp_path: Path) -> Path:
    make_store(tmp_path / "data" / "prism.zarr", {"a": 12, "b": 9, "c": 15})
    return tmp_path / "data" / "prism.zarr"


def _manifest(store_path: Path, **kwargs) -> Manifest:
    options = SampleOptions(interval="2", split="all", **kwargs)
    return build_manifest(store_path, options).manifest


def test_saved_manifest_loads_back_equal_with_an_absolute_store_path(store_path: Path, tmp_path: Path):
    manifest = _manifest(store_path)
    path = tmp_path / "m" / "train.json"
    manifest.save(path)
    loaded = load_manifest(path)
    assert loaded.samples == manifest.samples
    assert loaded.clips == manifest.clips
    assert loaded.frame_offsets == (-2, 0, 2)
    assert loaded.store_path == store_path.resolve()
    assert loaded.store_path.is_absolute()
    assert loaded.modalities == ("rgb", "edge", "lum")
    assert loaded.kind == "triplets" and loaded.split == "all"
    assert loaded.frame_offsets_for("a") == (-2, 0, 2)
    assert loaded.clips["a"].K == tuple(tuple(row) for row in K_TEST.tolist())
    assert loaded.clips["a"].fps == 25.0


def test_store_is_recorded_relative_so_moving_both_together_keeps_the_manifest_valid(store_path: Path, tmp_path: Path):
    path = tmp_path / "data" / "manifests" / "m.json"
    _manifest(store_path).save(path)
    assert json.loads(path.read_text())["store"] == "../prism.zarr"
    moved = tmp_path / "elsewhere"
    shutil.move(str(tmp_path / "data"), str(moved))
    loaded = load_manifest(moved / "manifests" / "m.json")
    assert loaded.store_path == (moved / "prism.zarr").resolve()


def test_same_store_and_options_give_a_byte_identical_file(store_path: Path, tmp_path: Path):
    first, second = tmp_path / "1.json", tmp_path / "2.json"
    _manifest(store_path).save(first)
    _manifest(store_path).save(second)
    assert first.read_bytes() == second.read_bytes()
    text = first.read_text()
    doc = json.loads(text)
    assert list(doc) == sorted(doc)
    assert set(doc["created_with"]) == {"version", "command", "options", "split_rules"}
    assert "time" not in text and "date" not in text
    assert text.count("\n") > len(doc["samples"])  # one sample per line, readable diffs


def test_save_is_atomic_and_leaves_no_temporary_file(store_path: Path, tmp_path: Path):
    path = tmp_path / "m.json"
    path.write_text("old")
    _manifest(store_path).save(path)
    assert json.loads(path.read_text())["schema"] == MANIFEST_SCHEMA
    assert [p.name for p in tmp_path.iterdir() if p.is_file()] == ["m.json"]


def _saved(store_path: Path, tmp_path: Path, **kwargs) -> Path:
    path = tmp_path / "m.json"
    _manifest(store_path, **kwargs).save(path)
    return path


def _rewrite(path: Path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def _one_clear_error(path: Path, *fragments: str, reason: str | None = None) -> ManifestError:
    with pytest.raises(ManifestError) as info:
        load_manifest(path)
    message = str(info.value)
    assert isinstance(info.value, PrismError)
    assert message.startswith(str(path)), message
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, message
    if reason is not None:
        assert info.value.reason == reason
    return info.value


def test_manifest_pointing_at_a_missing_clip_is_one_clear_error(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    Store(store_path, mode="a").delete_clip("b")
    _one_clear_error(path, "'b'", "not in the store", reason="clips missing")


def test_changed_store_is_detected_by_the_fingerprint(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    # Re-ingest clip a from a changed source: same id and length, new content hash.
    write_clip(Store(store_path, mode="a"), "a", 12, source_hash="another-source")
    _one_clear_error(path, "changed since", "clip a: source sha256 hash-a -> another-sour", "prism-data sample",
                     reason="changed")


def test_clip_of_another_length_is_detected_by_the_fingerprint(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    write_clip(Store(store_path, mode="a"), "c", 20, source_hash="hash-c")
    _one_clear_error(path, "clip c: frames 15 -> 20", reason="changed")


def test_unknown_schema_version_is_one_clear_error(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d.update(schema="prism-manifest/9"))
    _one_clear_error(path, "prism-manifest/9", MANIFEST_SCHEMA, reason="schema")


def test_missing_modality_is_one_clear_error(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d.update(modalities=["rgb", "depth"]))
    _one_clear_error(path, "'depth'", "missing", reason="modality missing")


def test_truncated_file_is_one_clear_error(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    _one_clear_error(path, "not valid JSON", "truncated", reason="unreadable")


def test_missing_file_and_missing_store_are_clear_errors(store_path: Path, tmp_path: Path):
    _one_clear_error(tmp_path / "nothing.json", "does not exist")
    path = _saved(store_path, tmp_path)
    shutil.rmtree(store_path)
    _one_clear_error(path, "store cannot be opened", reason="store missing")


def test_sample_whose_offsets_leave_the_clip_is_rejected(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d["samples"].append(["b", 8]))  # b has 9 frames: 8 + 2 is outside
    _one_clear_error(path, "clip 'b'", "leaves the clip")


def test_sample_of_an_unlisted_clip_and_wrong_types_are_rejected(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d["samples"].append(["zzz", 3]))
    _one_clear_error(path, "'zzz'", "not listed")
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d["samples"].append(["a", "3"]))
    _one_clear_error(path, "samples[")
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d.pop("store_fingerprint"))
    _one_clear_error(path, "lacks field(s) store_fingerprint")


def test_per_clip_offsets_override_the_missing_top_level_offsets(tmp_path: Path):
    entry = dict(dataset="x", n_frames=10, K=tuple(map(tuple, K_TEST.tolist())))
    manifest = Manifest(
        kind="triplets",
        store_path=tmp_path / "s.zarr",
        store_fingerprint="f",
        frame_offsets=None,
        modalities=("rgb",),
        split="train",
        clips={"a": ClipEntry(**entry, frame_offsets=(-1, 0, 1)), "b": ClipEntry(**entry, frame_offsets=(-3, 0, 3))},
        samples=(("a", 1), ("b", 3)),
    )
    assert manifest.frame_offsets_for("a") == (-1, 0, 1)
    assert manifest.interval_for("b") == 3
    manifest.check()
    path = manifest.save(tmp_path / "m.json").path
    doc = json.loads(path.read_text())
    assert doc["frame_offsets"] is None
    assert doc["clips"]["b"]["frame_offsets"] == [-3, 0, 3]
    loaded = load_manifest(path, check_store=False)
    assert loaded.frame_offsets_for("b") == (-3, 0, 3)
    # A clip with neither its own offsets nor the manifest's is invalid.
    _rewrite(path, lambda d: d["clips"]["a"].pop("frame_offsets"))
    with pytest.raises(ManifestError, match="clip 'a' has no frame_offsets"):
        load_manifest(path, check_store=False)


def test_save_removes_temporaries_of_dead_writers_and_keeps_live_ones(tmp_path):
    import os
    import subprocess
    import sys

    from prism.manifests.schema import _remove_stale_temporaries

    target = tmp_path / "m.json"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".m.json.{int(dead.stdout)}.tmp"
    live = tmp_path / f".m.json.{os.getpid()}.tmp"
    other = tmp_path / ".n.json.1.tmp"
    for f in (stale, live, other):
        f.write_text("{")
    _remove_stale_temporaries(target)
    assert not stale.exists() and live.exists() and other.exists()


# --- hand-edited numbers (issue 16, section 10) ------------------------------------------------


def test_a_frame_index_too_large_for_int64_is_one_clear_error_not_an_overflow(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d["samples"].append(["b", 10**30]))
    _one_clear_error(path, "clip 'b'", f"sample frame {10**30}", "leaves the clip's 9 frames", reason="invalid")
    # The same with the store left alone (what `prism-data inspect` reads first).
    with pytest.raises(ManifestError, match="leaves the clip's 9 frames"):
        load_manifest(path, check_store=False)


def test_an_offset_too_large_for_int64_is_one_clear_error(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d.update(frame_offsets=[-(10**30), 0, 2]))
    _one_clear_error(path, "clip 'a'", "leaves the clip's 12 frames")


@pytest.mark.parametrize("fps", [-1, 0, -0.5, True, "25", 10**400])
def test_a_frame_rate_that_is_not_positive_is_refused_naming_the_field(store_path: Path, tmp_path: Path, fps):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d["clips"]["a"].update(fps=fps))
    _one_clear_error(path, "clips['a'].fps is", "expected a positive frame rate")


def test_a_non_finite_frame_rate_is_refused(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    # json.dumps writes NaN and Infinity, which json.loads reads back as floats.
    for fps in (float("nan"), float("inf")):
        _rewrite(path, lambda d: d["clips"]["a"].update(fps=fps))
        _one_clear_error(path, "clips['a'].fps is", "expected a positive frame rate")


def test_a_null_frame_rate_still_loads(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)
    _rewrite(path, lambda d: d["clips"]["a"].update(fps=None))
    assert load_manifest(path).clips["a"].fps is None


def test_n_frames_beyond_the_stores_clip_is_refused_naming_the_field(store_path: Path, tmp_path: Path):
    path = _saved(store_path, tmp_path)

    def longer(doc):  # n_frames edited and a sample past the stored clip's end, which check() alone accepts
        doc["clips"]["b"]["n_frames"] = 100000
        doc["samples"].append(["b", 5000])

    _rewrite(path, longer)
    assert load_manifest(path, check_store=False).clips["b"].n_frames == 100000
    _one_clear_error(path, "clips['b'].n_frames is 100000", "has 9 frames in the store", reason="invalid")
