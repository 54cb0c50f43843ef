"""prism.train.trajectory_metrics: pose metrics against evo and the protocols' definitions."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from prism.core.errors import InputError
from prism.train import trajectory_metrics as m
from prism.train.trajectory_io import quat_to_matrix
from tests.conftest import shared_data_dir

# The real sample files, wherever they are (../shared/data or $PRISM_SHARED_DATA); absent: tests skip.
EVO_DATA = (shared_data_dir() or Path("/nonexistent")) / "trajectories" / "evo"


# --- helpers ------------------------------------------------------------------------------------


def random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    return quat_to_matrix(q)


def axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def make_poses(rotations, positions):
    poses = np.tile(np.eye(4), (len(rotations), 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = positions
    return poses


def random_trajectory(rng, n=60):
    return make_poses(random_rotations(rng, n), rng.normal(scale=5.0, size=(n, 3)))


def smooth_trajectory(rng, n=200):
    poses = [np.eye(4)]
    for _ in range(n - 1):
        step = np.eye(4)
        step[:3, :3] = axis_angle(rng.normal(size=3), rng.normal(scale=0.02))
        step[:3, 3] = np.array([0.0, 0.0, 1.0]) + rng.normal(scale=0.2, size=3)
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def perturbed_estimate(rng, gt, noise=0.1, rot_noise=0.01):
    """gt moved by a similarity (scale 0.3), with noise on positions and orientations."""
    rot = axis_angle([1, 2, 3], 0.7)
    scale, shift = 0.3, np.array([4.0, -2.0, 1.0])
    est = gt.copy()
    est[:, :3, :3] = rot @ gt[:, :3, :3]
    est[:, :3, 3] = scale * gt[:, :3, 3] @ rot.T + shift
    est[:, :3, 3] += rng.normal(scale=noise * scale, size=(len(gt), 3))
    for i in range(len(est)):
        est[i, :3, :3] = est[i, :3, :3] @ axis_angle(
            rng.normal(size=3), rng.normal(scale=rot_noise)
        )
    return est


def evo_metrics(gt, est, align, delta=1):
    """ATE/RTE/ROT statistics computed by evo's Python API."""
    pytest.importorskip("evo")
    from evo.core import metrics as em
    from evo.core.trajectory import PosePath3D

    ref = PosePath3D(poses_se3=list(copy.deepcopy(gt)))
    traj = PosePath3D(poses_se3=list(copy.deepcopy(est)))
    if align != "none":
        traj.align(
            ref, correct_scale=align in ("sim3", "scale"), correct_only_scale=align == "scale"
        )
    out = {}
    for key, metric in (
        ("ate", em.APE(em.PoseRelation.translation_part)),
        ("rte", em.RPE(em.PoseRelation.translation_part, delta, em.Unit.frames)),
        ("rot", em.RPE(em.PoseRelation.rotation_angle_deg, delta, em.Unit.frames)),
    ):
        metric.process_data((ref, traj))
        out[key] = metric.get_all_statistics()
    return out


def assert_rel(actual, expected, rel=1e-6):
    assert actual == pytest.approx(expected, rel=rel, abs=1e-12)


# --- Umeyama --------------------------------------------------------------------------------------


def test_umeyama_recovers_a_known_similarity_exactly():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(40, 3))
    rot, t, s = axis_angle([0.3, -1, 2], 2.1), np.array([1.0, -3.0, 0.5]), 2.7
    dst = s * src @ rot.T + t
    sim = m.umeyama(src, dst, with_scale=True)
    np.testing.assert_allclose(sim.rotation, rot, atol=1e-9)
    np.testing.assert_allclose(sim.translation, t, atol=1e-9)
    assert sim.scale == pytest.approx(s, abs=1e-9)
    rigid = m.umeyama(src, src @ rot.T + t, with_scale=False)
    np.testing.assert_allclose(rigid.rotation, rot, atol=1e-9)
    assert rigid.scale == 1.0


def test_umeyama_returns_a_proper_rotation_for_mirrored_points():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(30, 3)) * [3.0, 2.0, 0.5]
    mirror = np.diag([1.0, 1.0, -1.0]) @ axis_angle([1, 1, 0], 0.4)
    dst = src @ mirror.T
    # Without the determinant fix the SVD solution would be this reflection.
    u, _, vt = np.linalg.svd((dst - dst.mean(0)).T @ (src - src.mean(0)))
    assert np.linalg.det(u @ vt) < 0
    sim = m.umeyama(src, dst, with_scale=True)
    assert np.linalg.det(sim.rotation) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(sim.rotation.T @ sim.rotation, np.eye(3), atol=1e-12)

    def cost(rot, scale, t):
        return np.sum((dst - (scale * src @ rot.T + t)) ** 2)

    best = cost(sim.rotation, sim.scale, sim.translation)
    for _ in range(200):  # no nearby proper rotation (re-fitting t) does better
        r = axis_angle(rng.normal(size=3), rng.normal(scale=0.05)) @ sim.rotation
        t = dst.mean(0) - sim.scale * r @ src.mean(0)
        assert cost(r, sim.scale, t) >= best - 1e-9
    evo_geometry = pytest.importorskip("evo.core.geometry")
    r_evo, t_evo, s_evo = evo_geometry.umeyama_alignment(src.T, dst.T, True)
    np.testing.assert_allclose(sim.rotation, r_evo, atol=1e-12)
    np.testing.assert_allclose(sim.translation, t_evo, atol=1e-12)
    assert sim.scale == pytest.approx(s_evo, rel=1e-12)


def test_umeyama_rejects_collinear_points():
    src = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    with pytest.raises(m.AlignmentError, match="degenerate"):
        m.umeyama(src, src * 2)


# --- rotation angle and statistics -----------------------------------------------------------------


@pytest.mark.parametrize("angle", [1e-8, 1e-3, 0.5, 2.0, np.pi - 1e-6])
def test_rotation_angle_is_exact_from_tiny_to_near_180_degrees(angle):
    rot = axis_angle([0.2, -0.5, 1.0], angle)
    assert m.rotation_angle_deg(rot) == pytest.approx(np.degrees(angle), rel=1e-9)


def test_error_stats_follow_evo_with_population_std():
    stats = m.error_stats([1.0, 2.0, 3.0, 10.0])
    assert stats["rmse"] == pytest.approx(np.sqrt((1 + 4 + 9 + 100) / 4))
    assert stats["std"] == pytest.approx(np.std([1, 2, 3, 10], ddof=0))
    assert (stats["median"], stats["min"], stats["max"], stats["n"]) == (2.5, 1.0, 10.0, 4)


# --- pose metrics against evo ----------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["random", "smooth"])
@pytest.mark.parametrize("align", ["sim3", "se3", "scale", "none"])
def test_prism_protocol_agrees_with_evo(kind, align):
    rng = np.random.default_rng(10 if kind == "random" else 11)
    gt = random_trajectory(rng) if kind == "random" else smooth_trajectory(rng)
    est = perturbed_estimate(rng, gt)
    ours = m.trajectory_metrics(gt, est, protocol="prism", align=align)
    theirs = evo_metrics(gt, est, align)
    assert ours["protocol"] == "prism" and ours["alignment"] == align
    for key in ("ate", "rte", "rot"):
        for stat in ("rmse", "mean", "median", "std", "min", "max"):
            assert_rel(ours[key][stat], theirs[key][stat])


def test_rpe_with_delta_uses_evos_consecutive_pairs():
    rng = np.random.default_rng(12)
    gt = smooth_trajectory(rng, 101)
    est = perturbed_estimate(rng, gt)
    ours = m.trajectory_metrics(gt, est, align="sim3", delta=7)
    theirs = evo_metrics(gt, est, "sim3", delta=7)
    assert ours["rte"]["n"] == 100 // 7
    for key in ("rte", "rot"):
        for stat in ("rmse", "mean", "median"):
            assert_rel(ours[key][stat], theirs[key][stat])


def test_kitti_00_orb_ape_matches_evos_stored_result():
    if not EVO_DATA.is_dir():
        pytest.skip("evo test data absent")
    from prism.train.trajectory_io import read_kitti

    stored = json.loads((EVO_DATA / "orb_ape_extracted.json").read_text())["stats"]
    gt = read_kitti(EVO_DATA / "KITTI_00_gt.txt").poses
    est = read_kitti(EVO_DATA / "KITTI_00_ORB.txt").poses
    ate = m.trajectory_metrics(gt, est, align="se3")["ate"]
    assert_rel(ate["rmse"], 1.3034497, rel=1e-7)
    assert_rel(ate["mean"], 1.1569971, rel=1e-7)
    assert_rel(ate["median"], 1.0656248, rel=1e-7)
    for stat in ("rmse", "mean", "median", "std", "min", "max"):
        assert_rel(ate[stat], stored[stat], rel=1e-9)


def test_constant_drift_gives_the_hand_computed_errors():
    rng = np.random.default_rng(13)
    gt = smooth_trajectory(rng, 50)
    drift = np.array([0.3, -0.4, 0.0])  # 0.5 per frame
    est = gt.copy()
    est[:, :3, 3] += np.arange(50)[:, None] * drift
    result = m.trajectory_metrics(gt, est, align="none")
    i = np.arange(50)
    assert result["ate"]["rmse"] == pytest.approx(0.5 * np.sqrt(np.mean(i**2)), rel=1e-12)
    assert result["ate"]["mean"] == pytest.approx(0.5 * 49 / 2, rel=1e-12)
    assert result["ate"]["max"] == pytest.approx(0.5 * 49, rel=1e-12)
    # Each step adds the same world-frame error of length 0.5 and no rotation error.
    assert result["rte"]["min"] == pytest.approx(0.5, rel=1e-9)
    assert result["rte"]["max"] == pytest.approx(0.5, rel=1e-9)
    assert result["rot"]["max"] == pytest.approx(0.0, abs=1e-6)
    offset = gt.copy()
    offset[:, :3, 3] += [1.0, 2.0, 2.0]
    const = m.trajectory_metrics(gt, offset, align="none")["ate"]
    assert (const["rmse"], const["std"]) == (pytest.approx(3.0), pytest.approx(0.0, abs=1e-12))
    assert m.trajectory_metrics(gt, offset, align="se3")["ate"]["rmse"] == pytest.approx(
        0.0, abs=1e-9
    )


# --- SimCol3D and SfMLearner protocols -------------------------------------------------------------


def reference_simcol(gt, pred):
    """The SimCol3D evaluation written out: relative poses, chained from identity, one scale."""
    inv = np.linalg.inv
    gt_rel = [inv(gt[i]) @ gt[i + 1] for i in range(len(gt) - 1)]
    pr_rel = [inv(pred[i]) @ pred[i + 1] for i in range(len(pred) - 1)]
    g, p = [np.eye(4)], [np.eye(4)]
    for a, b in zip(gt_rel, pr_rel):
        g.append(g[-1] @ a)
        p.append(p[-1] @ b)
    g, p = np.stack(g), np.stack(p)
    gt_t = np.stack(gt_rel)[:, :3, 3]
    pr_t = np.stack(pr_rel)[:, :3, 3]
    scale = np.sum(gt_t * pr_t) / np.sum(pr_t**2)
    p[:, :3, 3] *= scale
    trans, rot = [], []
    for i in range(len(p) - 1):
        e = inv(inv(g[i]) @ g[i + 1]) @ (inv(p[i]) @ p[i + 1])
        trans.append(np.linalg.norm(e[:3, 3]))
        rot.append(np.degrees(np.arccos(np.clip((np.trace(e[:3, :3]) - 1) / 2, -1, 1))))
    ate = np.median(np.linalg.norm(g[:, :3, 3] - p[:, :3, 3], axis=1))
    return scale, ate, np.median(trans), np.median(rot)


def test_simcol_protocol_matches_the_challenge_definition():
    rng = np.random.default_rng(14)
    gt = smooth_trajectory(rng, 80)
    est = perturbed_estimate(rng, gt, rot_noise=0.05)
    result = m.trajectory_metrics(gt, est, protocol="simcol")
    scale, ate, rte, rot = reference_simcol(gt, est)
    assert result["protocol"] == "simcol" and result["headline"] == "median"
    assert result["scale"] == pytest.approx(scale, rel=1e-9)
    assert result["ate"]["median"] == pytest.approx(ate, rel=1e-9)
    assert result["rte"]["median"] == pytest.approx(rte, rel=1e-9)
    assert result["rot"]["median"] == pytest.approx(rot, rel=1e-6)


def reference_sfmlearner(gt, pred, length=5):
    errors = []
    for start in range(len(gt) - length + 1):
        g = np.stack([(np.linalg.inv(gt[start]) @ gt[start + k])[:3, 3] for k in range(length)])
        p = np.stack([(np.linalg.inv(pred[start]) @ pred[start + k])[:3, 3] for k in range(length)])
        p = p + (g[0] - p[0])
        s = np.sum(g * p) / np.sum(p**2)
        errors.append(np.sqrt(np.sum((s * p - g) ** 2)) / length)
    return np.array(errors)


def test_sfmlearner_snippet_ate_matches_its_definition_and_ignores_scale():
    rng = np.random.default_rng(15)
    gt = smooth_trajectory(rng, 40)
    est = perturbed_estimate(rng, gt, noise=0.3)
    result = m.trajectory_metrics(gt, est, protocol="sfmlearner")
    expected = reference_sfmlearner(gt, est)
    assert result["protocol"] == "sfmlearner" and result["n_snippets"] == 36
    assert result["ate"]["mean"] == pytest.approx(expected.mean(), rel=1e-9)
    assert result["ate"]["std"] == pytest.approx(expected.std(), rel=1e-9)
    scaled = gt.copy()
    scaled[:, :3, 3] *= 0.01
    assert m.trajectory_metrics(gt, scaled, protocol="sfmlearner")["ate"]["max"] == pytest.approx(
        0.0, abs=1e-12
    )


def test_protocol_options_are_checked_and_named():
    rng = np.random.default_rng(16)
    gt = smooth_trajectory(rng, 20)
    with pytest.raises(InputError, match="fixes its own alignment"):
        m.trajectory_metrics(gt, gt, protocol="simcol", align="se3")
    with pytest.raises(InputError, match="--delta"):
        m.trajectory_metrics(gt, gt, protocol="sfmlearner", delta=2)
    with pytest.raises(InputError, match="--protocol"):
        m.trajectory_metrics(gt, gt, protocol="kitti")
    with pytest.raises(InputError, match="same number of poses"):
        m.trajectory_metrics(gt, gt[:-1])
    with pytest.raises(InputError, match="leaves no pose pair"):
        m.trajectory_metrics(gt, gt, delta=20)
    assert m.trajectory_metrics(gt, gt)["alignment"] == "sim3"
