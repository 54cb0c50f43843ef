"""What made a model's maps: the record prism-train writes and the check prism-eval makes with it.

The evaluation side (prism-eval run / predict refusing maps of another kind) is tested in
test_eval_run.py; here the training side (a manifest mixing extractors is refused, a checkpoint
records the store's map attributes) and the comparison rules of prism.train.map_record.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from prism.core.errors import InputError
from prism.pipeline.maps import classical
from prism.pipeline.maps.extractors import Extractor, classical_edge_extractor
from prism.pipeline.maps.learned import DEXINED_EXTRACTOR
from prism.pipeline.maps.run import maps_for_clip
from prism.pipeline.store import Store
from prism.train import map_record
from prism.train.checkpoint import load_checkpoint
from prism.cli.train import app
from tests.cli_errors import assert_only_error_line as assert_one_error_line
from tests.train.eval_fixtures import make_manifest, make_synthetic_store

runner = CliRunner()


def train(*args):
    return runner.invoke(app, [str(a) for a in args])


def remake_edges(store: Store, clip_id: str, info: dict, scales=(2.0, 4.0)) -> None:
    """Rewrite a clip's edge maps as `prism-data maps --overwrite` would, with an extractor whose
    provenance is `info` (classical edges underneath: what matters here is what the store says)."""
    def fn(frames, valid):
        return np.stack([classical.classical_edges(f, valid, scales=scales) for f in frames])

    maps_for_clip(Store(store.path, mode="a"), clip_id, [Extractor("edge", info, fn)], batch_size=8, overwrite=True)


def dexined_info(weights: str = "/weights/10_model.pth", sha: str = "ab" * 32) -> dict:
    return {"extractor": DEXINED_EXTRACTOR, "learned": True, "weights": weights, "weights_sha256": sha,
            "output": "mean", "parameters": {"output": "mean"}, "device": "cpu", "precision": "fp32"}


# --- training: the record and the refusal -------------------------------------------------------


def test_prism_train_refuses_a_manifest_whose_clips_have_edge_maps_of_two_kinds(tmp_path: Path):
    store = make_synthetic_store(tmp_path / "s.zarr", n_clips=2, n_frames=4)
    # clip 1's edges recomputed with other parameters: `prism-data maps --overwrite` after a change.
    info = {**classical_edge_extractor().info, "parameters": {"scales": [2.0], "thin": True}}
    remake_edges(store, "c3vd-synth1", info, scales=(2.0,))
    manifest = make_manifest(Store(store.path), tmp_path / "m.json", kind="triplets")
    out = tmp_path / "run"
    result = train("--manifest", manifest.path, "--preset", "dlpe", "--max-steps", 1, "--workers", 0,
                   "--device", "cpu", "--out", out)
    assert_one_error_line(result, str(manifest.path), "clips c3vd-synth0 and c3vd-synth1 have 'edge' maps of "
                          "different kinds", "scales [2.0, 4.0]", "scales [2.0]", "prism-data maps --edges SPEC")
    assert not out.exists()  # refused before anything is written


def test_a_trained_checkpoint_records_the_stores_map_attributes(tmp_path: Path):
    store = make_synthetic_store(tmp_path / "s.zarr", n_clips=2, n_frames=4)
    for clip_id in store.clip_ids():  # learned edges: the record must carry their weights' hash
        remake_edges(store, clip_id, dexined_info())
    store = Store(store.path)
    manifest = make_manifest(store, tmp_path / "m.json", kind="triplets")
    out = tmp_path / "run"
    try:
        result = train("--manifest", manifest.path, "--preset", "dlpe", "--max-steps", 1, "--workers", 0,
                       "--device", "cpu", "--out", out, "--no-tensorboard")
        assert result.exit_code == 0, result.output
        record = load_checkpoint(out / "stage2.pt")[map_record.RECORD_KEY]
    finally:
        shutil.rmtree(out, ignore_errors=True)  # checkpoints with Adam state are hundreds of MB
    attrs = store.clip("c3vd-synth0").attrs["arrays"]
    assert set(record) == {"edge", "lum"}
    for name in record:
        for key in ("extractor", "parameters", "weights_sha256", "weights"):
            assert record[name][key] == attrs[name].get(key), (name, key)
        assert record[name]["n_clips"] == 2
    assert record["edge"]["weights_sha256"] == "ab" * 32 and record["lum"]["extractor"] == classical.LUM_EXTRACTOR


# --- the comparison rules -----------------------------------------------------------------------


def check(trained: dict, used: dict, allow: bool = False) -> map_record.MapsCheck:
    return map_record.check_maps("ckpt.pt", {"edge": trained}, ["edge"], {"edge": {"clip": used}}, allow,
                                 where=lambda clip: f"clip {clip}", fix=lambda name, prov: "remake them")


def test_maps_of_one_extractor_with_other_parameters_are_another_kind():
    trained = map_record.provenance(classical_edge_extractor().info)
    other = {**trained, "parameters": {"scales": [2.0], "thin": True}}
    assert map_record.differences(trained, other) == ["parameters"]
    with pytest.raises(InputError, match=r"clip clip: has 'edge' maps made by classical-edges/2 \(scales \[2.0\]"):
        check(trained, other)


def test_other_weights_are_another_kind_but_another_path_to_the_same_weights_is_not():
    trained = map_record.provenance(dexined_info())
    assert check(trained, map_record.provenance(dexined_info(weights="/elsewhere/copy.pth"))).doc["verified"]
    with pytest.raises(InputError, match="sha256 cdcdcdcdcdcd.*trained on .*sha256 abababababab"):
        check(trained, map_record.provenance(dexined_info(sha="cd" * 32)))


def test_maps_stored_before_parameters_were_recorded_compare_by_their_output():
    trained = map_record.provenance(dexined_info())
    old = {key: value for key, value in dexined_info().items() if key != "parameters"}  # "output" only
    assert check(trained, map_record.provenance(old)).doc["verified"]
    fused = map_record.provenance({**old, "output": "fused"})
    assert map_record.differences(trained, fused) == ["parameters"]


def test_allowed_problems_become_warnings_and_are_recorded():
    trained = map_record.provenance(dexined_info())
    used = map_record.provenance(classical_edge_extractor().info)
    result = check(trained, used, allow=True)
    assert result.doc["allow_other_maps"] and not result.doc["verified"]
    assert result.doc["used"] == {"edge": [{**used, "clips": ["clip"]}]}
    assert len(result.warnings) == 1 and result.warnings[0].endswith(f"({map_record.ALLOW_FLAG})")


def test_extractor_specs_and_maps_options_remake_a_provenance():
    fused = map_record.provenance({**dexined_info(), "parameters": {"output": "fused"}})
    assert map_record.extractor_spec(fused) == "dexined:/weights/10_model.pth"
    assert map_record.maps_options("edge", fused) == "--edges dexined:/weights/10_model.pth --edge-output fused"
    assert map_record.maps_options("lum", map_record.provenance({"extractor": classical.LUM_EXTRACTOR})) == \
        "--lum classical"
    assert map_record.extractor_spec({"extractor": "someone-else/1"}) == "SPEC"
