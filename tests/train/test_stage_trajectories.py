"""The stage picture: several eval runs' estimates of one clip, each Sim(3)-aligned to the ground truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from prism.datasets.synthetic import make_path, make_scene
from prism.datasets.synthetic.path_style import styled
from prism.core.errors import InputError
from prism.train import trajectory_io
from prism.train.stage_trajectories import aligned_series, most_curved_clip, write_stage_picture


def _poses(heading: float, seed: int) -> np.ndarray:
    scene = make_scene(seed, length_mm=500.0, bend_deg=1.4 * heading if heading >= 15 else 0.0)
    return make_path(scene, 120, 0.3, seed, style=styled(heading)).poses


def _similar(poses: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """poses moved by a known similarity: x -> s R x + t (the network's arbitrary frame and scale)."""
    rot = Rotation.random(random_state=seed).as_matrix()
    out = poses.copy()
    out[:, :3, :3] = rot @ poses[:, :3, :3]
    out[:, :3, 3] = scale * poses[:, :3, 3] @ rot.T + np.array([5.0, -3.0, 1.0])
    return out


def _run(folder: Path, clips: dict[str, tuple[np.ndarray, np.ndarray]]) -> Path:
    (folder / "trajectories").mkdir(parents=True)
    for clip, (gt, est) in clips.items():
        stamps = np.arange(len(gt)) / 30.0
        trajectory_io.write_tum(folder / "trajectories" / f"{clip}_gt.tum", gt, stamps)
        trajectory_io.write_tum(folder / "trajectories" / f"{clip}_est.tum", est, stamps)
    return folder


def test_each_estimate_is_aligned_to_the_ground_truth_and_the_curved_clip_is_chosen(tmp_path: Path):
    straight, curved = _poses(5.0, 1), _poses(40.0, 2)
    noisy = curved.copy()
    noisy[:, :3, 3] += np.random.default_rng(0).normal(0, 0.5, (len(curved), 3))
    a = _run(tmp_path / "a", {"straight": (straight, straight), "curved": (curved, _similar(curved, 0.01, 3))})
    b = _run(tmp_path / "b", {"straight": (straight, straight), "curved": (curved, _similar(noisy, 2.0, 4))})
    assert most_curved_clip(a) == "curved"
    gt, series = aligned_series([("untrained", a), ("stage 2", b)], "curved")
    np.testing.assert_allclose(gt, curved[:, :3, 3], atol=1e-5)  # TUM stores 6+ significant digits
    (label_a, pos_a), (label_b, pos_b) = series
    # An exact similarity is undone exactly; its scale is the inverse of the one applied.
    assert label_a == "untrained (scale 100)"
    np.testing.assert_allclose(pos_a, gt, atol=1e-3)
    assert label_b.startswith("stage 2 (scale ")
    assert float(label_b[len("stage 2 (scale "):-1]) == pytest.approx(0.5, rel=0.03)  # noise moves it a little
    assert 0.2 < np.sqrt(((pos_b - gt) ** 2).sum(-1).mean()) < 1.0  # the noise, not the frame, remains
    picture = write_stage_picture([("untrained", a), ("stage 2", b)], "curved", tmp_path / "p.png")
    image = cv2.imread(str(picture))
    assert image is not None and image.ndim == 3 and image.std() > 0


def test_runs_of_different_test_sets_are_refused(tmp_path: Path):
    one, other = _poses(5.0, 1), _poses(5.0, 6)
    a = _run(tmp_path / "a", {"c": (one, one)})
    b = _run(tmp_path / "b", {"c": (other, other)})
    with pytest.raises(InputError, match="not the same test set"):
        aligned_series([("a", a), ("b", b)], "c")
    with pytest.raises(InputError, match="missing"):
        aligned_series([("a", a)], "nothing")
