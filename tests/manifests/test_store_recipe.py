"""A manifest pins down the store's recipe (issue 16, section 5): a clip re-ingested with another
size, crop or frame selection, or whose maps were recomputed by another extractor or with other
parameters, is refused by `prism-train` and flagged by `prism-data inspect`, naming the clip and
what changed; an unchanged store passes. Also: `inspect` of a manifest whose clips are missing
exits non-zero naming them (section 10)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
from prism.manifests.schema import ManifestError, load_manifest
from prism.cli.app import app as data_app
from prism.pipeline.maps.classical import classical_edges
from prism.pipeline.maps.extractors import Extractor, classical_edge_extractor
from prism.pipeline.maps.run import maps_for_clip
from prism.pipeline.store import Store
from prism.cli.train import app as train_app
from tests.cli_errors import assert_one_error_line
from tests.pipeline.ingest_fixtures import hyperkvasir_raw

runner = CliRunner()


@pytest.fixture(scope="module")
def hk_raw(tmp_path_factory) -> Path:
    return hyperkvasir_raw(tmp_path_factory, clips=2, frames=6)


def _data(*args) -> object:
    return runner.invoke(data_app, [str(a) for a in args])


def _ingest(raw: Path, store: Path, *extra) -> None:
    result = _data("ingest", "hyperkvasir", "--root", raw, "--out", store, "--size", 32, "--workers", 1, *extra)
    assert result.exit_code == 0, result.output
    assert _data("maps", "--store", store).exit_code == 0


@pytest.fixture
def built(hk_raw: Path, tmp_path: Path) -> tuple[Path, Path, list[str]]:
    """(store, manifest, clip ids): a 32 px store with classical maps and a manifest on it."""
    store = tmp_path / "s.zarr"
    _ingest(hk_raw, store)
    manifest = tmp_path / "m.json"
    result = _data("sample", "--store", store, "--interval", 1, "--split", "all", "--out", manifest)
    assert result.exit_code == 0, result.output
    return store, manifest, Store(store).clip_ids()


def _train_refusal(manifest: Path, tmp_path: Path) -> str:
    result = runner.invoke(train_app, ["--manifest", str(manifest), "--out", str(tmp_path / "run"), "--device", "cpu",
                                       "--workers", "0"])
    assert result.exit_code == 2, result.output
    return assert_one_error_line(result, str(manifest))


def _inspect_refusal(manifest: Path) -> tuple[str, str]:
    """(the table inspect printed, its one error line): flagged, exit 2."""
    result = _data("inspect", manifest)
    assert result.exit_code == 2, result.output
    return result.stdout, assert_one_error_line(result, str(manifest))


def _row(table: str, clip_id: str) -> list[str]:
    """The cells of `clip_id`'s row in inspect's table."""
    (row,) = [line.split() for line in table.splitlines() if line.split()[:1] == [clip_id]]
    return row


def test_an_unchanged_store_loads_trains_and_inspects_ok(built, hk_raw: Path):
    store, manifest, ids = built
    _ingest(hk_raw, store)  # a rerun skips every clip and map: nothing changes
    assert load_manifest(manifest).clips.keys() == set(ids)
    shown = _data("inspect", manifest)
    assert shown.exit_code == 0, shown.output
    assert "ok: store present, recipe unchanged" in shown.stdout
    assert json.loads(manifest.read_text())["store_recipe"][ids[0]]["size"] == [32, 32]


def test_a_clip_reingested_at_another_size_is_refused_by_train_and_flagged_by_inspect(built, hk_raw, tmp_path):
    store, manifest, ids = built
    _ingest(hk_raw, store, "--overwrite", "--size", 24)
    line = _train_refusal(manifest, tmp_path)
    assert f"clip {ids[0]}: size 32x32 -> 24x24" in line and "(and 1 more clip changed)" in line
    assert "run `prism-data sample` again" in line
    table, error = _inspect_refusal(manifest)
    assert f"clip {ids[0]}: size 32x32 -> 24x24" in error
    for clip_id in ids:  # every changed clip flagged in the table, with what changed
        assert _row(table, clip_id)[-1] == "changed"
        assert f"changed      clip {clip_id}: size 32x32 -> 24x24" in table
    info = json.loads(_data("inspect", manifest, "--json").stdout)
    assert info["store_status"]["status"] == "changed"
    assert info["store_status"]["clips"] == {c: "changed" for c in ids}
    assert info["store_status"]["changes"][ids[1]][0] == "size 32x32 -> 24x24"


def test_another_crop_rule_is_named(built, hk_raw, tmp_path):
    store, manifest, ids = built
    _ingest(hk_raw, store, "--overwrite", "--crop", "auto")
    line = _train_refusal(manifest, tmp_path)
    assert "--crop 'center' -> 'auto'" in line
    assert "--crop 'center' -> 'auto'" in _inspect_refusal(manifest)[1]


def test_another_frame_selection_is_named(built, hk_raw, tmp_path):
    store, manifest, ids = built
    _ingest(hk_raw, store, "--overwrite", "--max-frames", 5)
    line = _train_refusal(manifest, tmp_path)
    assert f"clip {ids[0]}: frames 6 -> 5" in line and "--max-frames none -> 5" in line


def _recompute_edges(store: Path, clip_id: str, info: dict, fn) -> None:
    maps_for_clip(Store(store, "a"), clip_id, [Extractor("edge", info, fn)], batch_size=8, overwrite=True)


def test_maps_recomputed_with_other_parameters_are_refused_naming_the_map_and_the_parameter(built, tmp_path):
    store, manifest, ids = built
    base = classical_edge_extractor().info
    scales = (3.0, 6.0)
    fn = lambda frames, valid: np.stack([classical_edges(f, valid, scales=scales) for f in frames])  # noqa: E731
    _recompute_edges(store, ids[1], {**base, "parameters": {**base["parameters"], "scales": list(scales)}}, fn)
    line = _train_refusal(manifest, tmp_path)
    assert f"clip {ids[1]}: edge maps: parameters.scales [2.0,4.0] -> [3.0,6.0]" in line
    assert "more clip" not in line  # the other clip is unchanged
    table, error = _inspect_refusal(manifest)
    assert "edge maps: parameters.scales" in error
    assert json.loads(_data("inspect", manifest, "--json").stdout)["store_status"]["clips"] == {
        ids[0]: "ok", ids[1]: "changed"}


def test_maps_recomputed_by_another_extractor_are_refused_naming_both(built, tmp_path):
    store, manifest, ids = built
    info = {"extractor": "dexined", "learned": True, "weights_sha256": "ab" * 32, "output": "mean",
            "parameters": {"output": "mean"}}
    _recompute_edges(store, ids[0], info, lambda frames, valid: np.zeros(frames.shape[:3], np.float32))
    line = _train_refusal(manifest, tmp_path)
    assert f"clip {ids[0]}: edge maps: extractor 'classical-edges/2' -> 'dexined'" in line
    assert "weights_sha256 none -> abababababab" in line


def test_a_map_the_manifest_does_not_read_may_change(built, hk_raw, tmp_path):
    store, _, ids = built
    rgb_only = tmp_path / "rgb.json"
    assert _data("sample", "--store", store, "--interval", 1, "--split", "all", "--modalities", "rgb",
                 "--out", rgb_only).exit_code == 0
    _recompute_edges(store, ids[0], {"extractor": "dexined", "weights_sha256": "cd" * 32},
                     lambda frames, valid: np.zeros(frames.shape[:3], np.float32))
    assert load_manifest(rgb_only).modalities == ("rgb",)


def test_a_manifest_without_a_recorded_recipe_is_refused_with_the_advice_to_sample_again(built, tmp_path):
    _, manifest, _ = built
    doc = json.loads(manifest.read_text())
    del doc["store_recipe"]  # as written before recipes were recorded
    manifest.write_text(json.dumps(doc))
    with pytest.raises(ManifestError) as info:
        load_manifest(manifest)
    assert info.value.reason == "outdated" and "no store_recipe" in str(info.value)
    line = _train_refusal(manifest, tmp_path)
    assert "run `prism-data sample` again" in line
    assert "no store_recipe" in _inspect_refusal(manifest)[1]


def test_a_hand_edited_recipe_no_longer_matches_its_fingerprint(built):
    _, manifest, ids = built
    doc = json.loads(manifest.read_text())
    doc["store_recipe"][ids[0]]["size"] = [24, 24]
    manifest.write_text(json.dumps(doc))
    with pytest.raises(ManifestError, match="store_fingerprint is not the sha256 of store_recipe"):
        load_manifest(manifest, check_store=False)


def test_inspect_of_a_manifest_whose_clips_are_missing_exits_non_zero_naming_them(built):
    store, manifest, ids = built
    Store(store, "a").delete_clip(ids[1])
    table, error = _inspect_refusal(manifest)
    assert f"'{ids[1]}'" in error and "not in the store" in error and ids[0] not in error
    assert _row(table, ids[1])[-1] == "missing" and _row(table, ids[0])[-1] == "ok"
    info = json.loads(_data("inspect", manifest, "--json").stdout)
    assert info["store_status"]["status"] == "clips missing"
    assert info["store_status"]["clips"] == {ids[0]: "ok", ids[1]: "missing"}


def test_inspect_of_a_manifest_whose_store_is_gone_exits_non_zero(built):
    store, manifest, _ = built
    shutil.rmtree(store)
    _, error = _inspect_refusal(manifest)
    assert "its store cannot be opened" in error

