"""prism.train.evaluate: the run core, with oracle predictors built from the store's ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from prism.core.errors import InputError
from prism.pipeline.store import Store
from prism.train import depth_metrics
from prism.train.evaluate import (
    ClipSpec,
    EvalOptions,
    chain_poses,
    clips_from_manifest,
    evaluate,
)
from tests.train.eval_fixtures import OraclePredictor, make_manifest, make_synthetic_store

N_FRAMES = 6


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Store:
    return make_synthetic_store(tmp_path_factory.mktemp("eval") / "s.zarr", n_clips=2, n_frames=N_FRAMES)


def specs_of(store: Store) -> list[ClipSpec]:
    return [ClipSpec(c, tuple(range(store.clip(c).n_frames))) for c in store.clip_ids()]


@pytest.mark.parametrize("n_clips, named", [(1, "clip clip0"), (2, "clips clip0, clip1")])
def test_clips_without_any_ground_truth_are_refused_by_name(tmp_path, n_clips, named):
    from tests.train.fixtures import make_store

    bare = make_store(tmp_path / "bare.zarr", n_clips=n_clips, n_frames=4, with_gt=False)
    with pytest.raises(InputError, match=rf"no ground truth \(depth or pose\) in {named}; nothing to evaluate"):
        evaluate(bare, specs_of(bare), OraclePredictor(bare), EvalOptions())


DEPTH_ERRORS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "mae", "medae")


def test_a_perfect_predictor_gives_zero_errors(store):
    result = evaluate(store, specs_of(store), OraclePredictor(store), EvalOptions(batch_size=4))
    doc = result.to_json()
    overall = doc["overall"]
    for key in DEPTH_ERRORS:
        assert overall["depth"][key] == pytest.approx(0.0, abs=1e-9), key
    assert overall["depth"]["a1"] == 1.0
    for key in ("ate", "rte", "rot"):
        assert overall["pose"][key]["rmse"] == pytest.approx(0.0, abs=1e-9), key
    assert overall["depth"]["n_frames"] == 2 * N_FRAMES
    assert set(doc["per_clip"]) == set(store.clip_ids())
    assert doc["protocol"] == "prism" and doc["options"]["pose"]["align"] == "sim3"
    assert doc["options"]["depth"] == {"scaling": "median", "min_depth": 1e-3, "max_depth": 100.0}


def test_a_depth_scale_error_vanishes_under_median_scaling_but_not_without(store):
    scaled = OraclePredictor(store, depth_scale=2.5)
    median = evaluate(store, specs_of(store), scaled, EvalOptions())
    assert median.depth_summary()["overall"]["abs_rel"] == pytest.approx(0.0, abs=1e-9)
    assert median.depth_summary()["overall"]["scale_median"] == pytest.approx(1 / 2.5)
    unscaled = evaluate(store, specs_of(store), scaled,
                        EvalOptions(depth=depth_metrics.DepthOptions(100.0, scaling="none")))
    # Without scaling every valid prediction is 2.5 x gt, capped to 100 mm: abs_rel from the formula.
    per_frame = []
    for clip_id in store.clip_ids():
        clip = store.clip(clip_id)
        for gt in clip.read("depth").astype(np.float64):
            g = gt[(gt > 0) & (gt <= 100.0) & (clip.read("valid") > 0)]
            per_frame.append(np.mean(np.abs(np.minimum(2.5 * g, 100.0) - g) / g))
    assert unscaled.depth_summary()["overall"]["abs_rel"] == pytest.approx(np.mean(per_frame), rel=1e-9)
    assert unscaled.depth_summary()["overall"]["abs_rel"] > 0.5


def test_translations_off_by_a_scale_give_zero_ate_after_sim3_alignment(store):
    result = evaluate(store, specs_of(store), OraclePredictor(store, translation_scale=3.0), EvalOptions())
    for clip in result.clips:
        assert clip.pose["scale"] == pytest.approx(1 / 3.0)
        assert clip.pose["ate"]["rmse"] == pytest.approx(0.0, abs=1e-9)
        # Chained from the ground-truth first pose: frame 0 is exact, the rest 3x the motion.
        np.testing.assert_allclose(clip.est_poses[0], clip.gt_poses[0])
        moved = clip.gt_poses[:, :3, 3] - clip.gt_poses[0, :3, 3]
        np.testing.assert_allclose(clip.est_poses[:, :3, 3] - clip.gt_poses[0, :3, 3], 3.0 * moved, atol=1e-9)


def test_a_constant_drift_gives_the_hand_computed_ate_and_rte(tmp_path: Path):
    # Pure translation along a curve, so the drift adds up in world coordinates: est_i = gt_i - i d.
    i = np.arange(N_FRAMES, dtype=np.float64)
    poses = np.tile(np.eye(4), (N_FRAMES, 1, 1))
    poses[:, :3, 3] = np.c_[2.0 * i, 0.3 * i**2, 10.0 * i]
    store = make_synthetic_store(tmp_path / "s.zarr", n_clips=1, n_frames=N_FRAMES, maps=(), poses=poses)
    drift = np.array([0.1, -0.2, 0.05])
    oracle = OraclePredictor(store, drift_mm=drift)
    result = evaluate(store, specs_of(store), oracle, EvalOptions(align="none"))
    (clip,) = result.clips
    np.testing.assert_allclose(clip.est_poses[:, :3, 3], poses[:, :3, 3] - i[:, None] * drift, atol=1e-12)
    norm = float(np.linalg.norm(drift))
    assert clip.pose["ate"]["rmse"] == pytest.approx(norm * math.sqrt(np.mean(i**2)), rel=1e-12)
    assert clip.pose["ate"]["max"] == pytest.approx(norm * (N_FRAMES - 1), rel=1e-12)
    assert clip.pose["rte"]["rmse"] == pytest.approx(norm, rel=1e-12)
    assert clip.pose["rot"]["max"] == pytest.approx(0.0, abs=1e-9)
    assert result.to_json()["overall"]["table"]["ATE"] == pytest.approx(clip.pose["ate"]["rmse"])


@pytest.mark.parametrize("batch_size", [1, 4, 5, 6, 100])
def test_every_frame_and_consecutive_pair_is_predicted_once_whatever_the_batch_size(store, batch_size):
    oracle = OraclePredictor(store, translation_scale=2.0)
    spec = specs_of(store)[:1]
    result = evaluate(store, spec, oracle, EvalOptions(batch_size=batch_size))
    assert sum(oracle.depth_calls) == N_FRAMES
    assert max(oracle.depth_calls) == min(batch_size, N_FRAMES)
    (clip,) = result.clips
    assert clip.relative.shape == (N_FRAMES - 1, 4, 4)
    gt = store.clip(spec[0].clip_id).read("pose")
    for k in range(N_FRAMES - 1):
        expected = np.linalg.inv(gt[k + 1]) @ gt[k]
        expected[:3, 3] *= 2.0
        np.testing.assert_allclose(clip.relative[k], expected, atol=1e-9)
    assert [r.frame for r in clip.depth_frames] == list(range(N_FRAMES))


def test_chain_poses_inverts_relative_poses_from_the_first():
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (5, 1, 1))
    for k in range(1, 5):
        angle = rng.normal(scale=0.2, size=3)
        theta = np.linalg.norm(angle)
        axis = angle / theta
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        step = np.eye(4)
        step[:3, :3] = np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K
        step[:3, 3] = rng.normal(size=3)
        poses[k] = poses[k - 1] @ step
    relative = np.stack([np.linalg.inv(poses[k + 1]) @ poses[k] for k in range(4)])
    np.testing.assert_allclose(chain_poses(poses[0], relative), poses, atol=1e-12)


def test_triplet_manifests_evaluate_every_frame_and_sequence_manifests_their_listed_frames(store, tmp_path: Path):
    triplets = make_manifest(store, tmp_path / "t.json", kind="triplets")
    assert [s.frames for s in clips_from_manifest(triplets)] == [tuple(range(N_FRAMES))] * 2
    sequence = make_manifest(store, tmp_path / "q.json", kind="sequence")
    specs = clips_from_manifest(sequence)
    assert [s.clip_id for s in specs] == store.clip_ids()
    assert all(s.frames == tuple(range(N_FRAMES)) for s in specs)


def test_a_predictor_needing_a_map_the_store_lacks_is_a_clear_error(tmp_path: Path):
    store = make_synthetic_store(tmp_path / "s.zarr", n_clips=1, n_frames=3, maps=("lum",))
    oracle = OraclePredictor(store, depth_maps=("lum",), pose_maps=("edge",))
    with pytest.raises(InputError, match=r"has no 'edge' \(model.pose_maps\) map.*prism-data maps"):
        evaluate(store, specs_of(store), oracle, EvalOptions())


def test_clips_without_any_ground_truth_are_refused(tmp_path: Path):
    store = Store(tmp_path / "s.zarr", mode="a")
    writer = store.begin_clip("videos-a", {"dataset": "videos", "K": np.eye(3), "fps": 25.0, "source_hash": "a"})
    rgb = writer.frame_array("rgb", (32, 32, 3), np.uint8)
    for _ in range(3):
        rgb.append(np.zeros((32, 32, 3), np.uint8))
    writer.static_array("valid", np.ones((32, 32), np.uint8))
    writer.finish({"dataset": "videos", "K": np.eye(3), "fps": 25.0, "source_hash": "a"})
    with pytest.raises(InputError, match="no ground truth.*prism-eval predict"):
        evaluate(Store(store.path), specs_of(store), OraclePredictor(store), EvalOptions())


def test_a_clip_too_short_for_the_protocol_is_noted_not_failed(store):
    spec = [ClipSpec(store.clip_ids()[0], (0, 1, 2))]
    result = evaluate(store, spec, OraclePredictor(store), EvalOptions(protocol="sfmlearner"))
    (clip,) = result.clips
    assert clip.pose is None and any("at least 5" in n for n in clip.notes)
    assert result.to_json()["overall"]["table"]["ATE"] is None
    assert result.to_json()["overall"]["table"]["RMSE"] == pytest.approx(0.0, abs=1e-9)
