"""Statistics of a camera trajectory, to compare synthetic paths with real C3VD ones.

    stats = trajectory_stats(read_pose_txt("cecum_t1_a/pose.txt"))

On the real C3VD `cecum_t1_a` these are: 276 frames, travel 54.70 mm, steps median 0.174 mm
(5th-95th percentile 0.051-0.427, largest 0.703), heading change 6.5 degrees, roll 0.6
degrees, 16 of 275 steps backwards along the optical axis, no pause (no run of 5 steps
under 0.02 mm). `path_style.py` says which of these its paths copy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from prism.core.errors import InputError

#: A step shorter than this is the camera standing still, mm.
STILL_MM = 0.02
#: A pause is at least this many consecutive still steps.
PAUSE_STEPS = 5


@dataclass(frozen=True)
class TrajectoryStats:
    """What a trajectory does (lengths in mm, angles in degrees).

    Attributes:
        frames: number of poses.
        travel_mm: sum of the distances between consecutive camera centres.
        net_mm: distance from the first camera centre to the farthest one along the way.
        step_median_mm, step_p05_mm, step_p95_mm, step_max_mm: the steps' distribution.
        heading_deg: angle between the first and the last optical axis.
        max_turn_deg: largest angle between the first optical axis and any later one.
        roll_deg: range (max - min) of the accumulated rotation about the optical axis.
        backward_steps: steps whose displacement along the optical axis is negative.
        longest_backward_run: most consecutive such steps (a withdrawal, not jitter).
        pause_steps: steps inside runs of >= PAUSE_STEPS steps shorter than STILL_MM.
    """

    frames: int
    travel_mm: float
    net_mm: float
    step_median_mm: float
    step_p05_mm: float
    step_p95_mm: float
    step_max_mm: float
    heading_deg: float
    max_turn_deg: float
    roll_deg: float
    backward_steps: int
    longest_backward_run: int
    pause_steps: int

    def as_dict(self) -> dict:
        return asdict(self)


def read_pose_txt(path: str | Path) -> np.ndarray:
    """C3VD's pose.txt (16 comma-separated values a line, column-major) -> (N, 4, 4) camera-to-world, mm."""
    path = Path(path)
    rows = []
    for number, line in enumerate(path.read_text(encoding="ascii").splitlines(), 1):
        if not line.strip():
            continue
        values = line.split(",")
        if len(values) != 16:
            raise InputError(path, f"line {number}: {len(values)} values, expected 16")
        rows.append([float(v) for v in values])
    if not rows:
        raise InputError(path, "no poses; expected one line of 16 values per frame")
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)))


def _longest_run(flags: np.ndarray) -> int:
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def _runs_at_least(flags: np.ndarray, least: int) -> int:
    total = run = 0
    for f in list(flags) + [False]:
        if f:
            run += 1
        else:
            total += run if run >= least else 0
            run = 0
    return total


def trajectory_stats(poses_c2w: np.ndarray) -> TrajectoryStats:
    """Statistics of (N, 4, 4) camera-to-world poses (mm; camera z is the optical axis), N >= 2."""
    poses = np.asarray(poses_c2w, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 2:
        raise InputError("poses", f"expected (N >= 2, 4, 4) camera-to-world matrices, got {poses.shape}")
    centres = poses[:, :3, 3]
    rot = poses[:, :3, :3]
    delta = np.diff(centres, axis=0)
    steps = np.linalg.norm(delta, axis=-1)
    axes = rot[:, :, 2]
    # Rotation from frame i to i+1 in frame i's axes; its rotation vector's z part is the roll.
    rel = np.einsum("nji,njk->nik", rot[:-1], rot[1:])
    angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    w = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    sin = np.sin(angle)
    scale = np.where(sin > 1e-12, angle / (2.0 * np.where(sin > 1e-12, sin, 1.0)), 0.5)
    roll = np.concatenate([[0.0], np.cumsum(np.degrees(w[:, 2] * scale))])
    forward = np.einsum("ni,ni->n", delta, axes[:-1])
    backward = forward < 0
    return TrajectoryStats(
        frames=int(len(poses)),
        travel_mm=float(steps.sum()),
        net_mm=float(np.linalg.norm(centres - centres[0], axis=-1).max()),
        step_median_mm=float(np.median(steps)),
        step_p05_mm=float(np.percentile(steps, 5)),
        step_p95_mm=float(np.percentile(steps, 95)),
        step_max_mm=float(steps.max()),
        heading_deg=float(_angle_deg(axes[0], axes[-1])),
        max_turn_deg=float(_angle_deg(axes[0][None], axes).max()),
        roll_deg=float(roll.max() - roll.min()),
        backward_steps=int(backward.sum()),
        longest_backward_run=_longest_run(backward),
        pause_steps=_runs_at_least(steps < STILL_MM, PAUSE_STEPS),
    )
