"""Camera paths like the real C3VD ones: statistics measured from written pose.txt files.

The figures the synthetic paths copy were measured on the real cecum_t1_a (see
`path_style.py`); the first test pins `trajectory_stats` to them, the others measure the
written synthetic sequences with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from prism.datasets.c3vd import split_of
from prism.datasets.synthetic import make_path, make_scene
from prism.datasets.synthetic.path_stats import STILL_MM, read_pose_txt, trajectory_stats
from prism.datasets.synthetic.path_style import signed_steps, styled
from prism.datasets.synthetic.scene import MAX_CURVATURE
from prism.datasets.synthetic.writers import plan_clips, write_dataset
from prism.datasets.synthetic.writers.common import scene_and_path
from prism.cli.data import app
from prism.core.errors import InputError

REAL_POSES = Path(__file__).resolve().parents[3] / "shared" / "data" / "c3vd" / "cecum_t1_a" / "pose.txt"


def _check_like_c3vd(stats, *, frames: int) -> None:
    """The issue's C3VD-like statistics (speeds 0.1-0.7 mm a frame at the default mean 0.2)."""
    assert stats.frames == frames >= 250
    assert stats.travel_mm >= 40.0
    assert 0.1 <= stats.step_median_mm <= 0.7 and stats.step_p95_mm <= 0.7 and stats.step_max_mm <= 0.71
    assert 5.0 <= stats.heading_deg <= 60.0
    assert stats.roll_deg >= 1.0  # roll about the optical axis
    assert stats.longest_backward_run >= 10  # a withdrawal, not registration jitter
    assert stats.pause_steps >= 5  # the camera stood still for a while


@pytest.mark.skipif(not REAL_POSES.is_file(), reason="needs ../shared/data (the real C3VD pose file)")
def test_stats_of_the_real_cecum_t1_a_are_the_ones_the_paths_copy():
    stats = trajectory_stats(read_pose_txt(REAL_POSES))
    # Measured once with plain numpy on the same file (and quoted in path_style.py).
    assert stats.frames == 276
    assert stats.travel_mm == pytest.approx(54.7007, abs=1e-3)
    assert stats.step_median_mm == pytest.approx(0.17435, abs=1e-4)
    assert stats.step_max_mm == pytest.approx(0.70329, abs=1e-4)
    assert stats.heading_deg == pytest.approx(6.4986, abs=1e-3)
    assert stats.backward_steps == 16 and stats.pause_steps == 0


def test_roll_and_heading_agree_with_scipy_on_a_styled_path():
    scene = make_scene(3, length_mm=400.0, bend_deg=30.0)
    poses = make_path(scene, 200, 0.2, 3, style=styled(30.0)).poses
    stats = trajectory_stats(poses)
    rot = poses[:, :3, :3]
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", rot[:-1], rot[1:])).as_rotvec()
    roll = np.degrees(np.concatenate([[0.0], np.cumsum(rel[:, 2])]))
    assert stats.roll_deg == pytest.approx(roll.max() - roll.min(), rel=1e-6)
    heading = np.degrees(Rotation.from_matrix(rot[0].T @ rot[-1]).as_rotvec())
    # The optical axis's turn is the rotation's tilt of z, not its full angle.
    z_last = (rot[0].T @ rot[-1])[:, 2]
    assert stats.heading_deg == pytest.approx(np.degrees(np.arccos(z_last[2])), abs=1e-6)
    assert stats.heading_deg <= np.linalg.norm(heading) + 1e-9


def test_prism_data_synth_c3vd_writes_a_real_length_c3vd_like_sequence_by_default(tmp_path: Path):
    out = tmp_path / "c3vd"
    result = CliRunner().invoke(app, ["synth", "c3vd", str(out), "--clips", "1", "--size", "16x16",
                                      "--workers", "1"])
    assert result.exit_code == 0, result.output
    poses = read_pose_txt(out / "cecum_t1_a" / "pose.txt")
    assert len(list((out / "cecum_t1_a").glob("*_color.png"))) == len(poses)
    stats = trajectory_stats(poses)
    _check_like_c3vd(stats, frames=276)  # the real cecum_t1_a's frame count
    # Kept off the wall: the written centres are >= 2.5 mm inside the colon they were rendered in.
    (clip,) = plan_clips("c3vd", 1, None, (16, 16))
    scene, _ = scene_and_path(clip.request)
    assert scene.surface_residual(poses[:, :3, 3]).min() > 2.5


@dataclass
class _PoseOnly:
    """A frame with the path's pose and blank images: the pose.txt is the writer's, rendering skipped."""

    rgb: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    occlusion: np.ndarray
    pose: np.ndarray


def _pose_only(request):
    _, path = scene_and_path(request)
    h, w = request.size[1], request.size[0]
    for pose in path.poses:
        yield _PoseOnly(np.zeros((h, w, 3), np.uint8), np.full((h, w), 30.0), np.ones((h, w), np.uint8),
                        np.zeros((h, w), np.uint8), pose)


def test_the_default_test_sequence_curves_by_30_degrees(tmp_path: Path):
    summary = write_dataset("c3vd", tmp_path, clips=2, size=(16, 16), source=_pose_only)
    assert [c.name for c in summary.clips] == ["cecum_t1_a", "cecum_t4_b"]
    assert split_of("cecum_t4_b") == "test"
    stats = trajectory_stats(read_pose_txt(tmp_path / "cecum_t4_b" / "pose.txt"))
    _check_like_c3vd(stats, frames=425)
    assert stats.heading_deg >= 30.0


@pytest.mark.parametrize("seed", [2, 12])  # the seeds of prism-demo's and bench/learning.py's test sets
def test_the_curved_sequence_curves_at_the_seeds_the_demo_and_bench_use(seed: int):
    _, path = scene_and_path(plan_clips("c3vd", 2, None, (16, 16), None, seed)[1].request)
    assert trajectory_stats(path.poses).heading_deg >= 30.0


def test_endomapper_like_paths_follow_the_same_statistics():
    for clip in plan_clips("endomapper", 3, None, (16, 16)):
        scene, path = scene_and_path(clip.request)
        _check_like_c3vd(trajectory_stats(path.poses), frames=300)
        assert scene.surface_residual(path.positions).min() > 2.5


def test_signed_steps_keep_the_mean_travel_and_the_speed_range():
    for seed in range(5):
        steps = signed_steps(np.random.default_rng(seed), 400, 0.2, styled(20.0, pauses=2))
        assert np.abs(steps).sum() == pytest.approx(399 * 0.2, rel=1e-12)
        assert np.abs(steps).max() <= 0.7 * 1.01
        assert (steps < 0).sum() >= 10 and (np.abs(steps) < STILL_MM).sum() >= 2 * 5
    # Too short for episodes: no pause, no withdrawal.
    assert (signed_steps(np.random.default_rng(0), 30, 0.2, styled(20.0)) > 0).all()


def test_an_unstyled_path_and_an_unbent_scene_are_those_of_earlier_versions():
    scene = make_scene(5, length_mm=400.0)
    assert np.array_equal(scene.centre, make_scene(5, length_mm=400.0, bend_deg=0.0).centre)
    path = make_path(scene, 30, 0.5, 5)
    assert np.allclose(np.linalg.norm(np.diff(path.positions, axis=0), axis=-1), 0.5, rtol=1e-4)


def test_a_bent_colon_turns_more_and_keeps_its_curvature_bounded():
    plain, bent = make_scene(7, length_mm=700.0), make_scene(7, length_mm=700.0, bend_deg=60.0)

    def most_turn(scene, window_mm=60.0):
        k = int(window_mm / scene.ds_mm)
        t = scene.tangent
        return np.degrees(np.arccos(np.clip((t[:-k] * t[k:]).sum(-1), -1, 1))).max()

    assert most_turn(bent) > most_turn(plain) + 10.0
    kappa = np.linalg.norm(np.diff(bent.tangent, axis=0), axis=-1) / bent.ds_mm
    assert kappa.max() <= 1.5 * MAX_CURVATURE * 1.01
    with pytest.raises(InputError, match="bend_deg"):
        make_scene(7, bend_deg=95.0)
