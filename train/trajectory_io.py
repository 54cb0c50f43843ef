"""Camera trajectories on disk: TUM and KITTI text files, and timestamp association.

Poses are camera-to-world 4x4 matrices (float64), translations in the file's length unit
(millimetres for C3VD, metres for KITTI/TUM benchmarks); nothing here rescales them.

- TUM: one pose per line, `timestamp tx ty tz qx qy qz qw` (whitespace separated, the
  quaternion unit and scalar-last), lines starting with `#` are comments.
- KITTI: one pose per line, the first three rows of the 4x4 matrix, row-major (12 numbers),
  no timestamps; poses pair by line order.

Every malformed line raises InputError naming `file:line` and what was expected.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from prism.core.errors import InputError, ShapeError

__all__ = [
    "Trajectory",
    "TrajectoryFormat",
    "quat_to_matrix",
    "matrix_to_quat",
    "read_tum",
    "write_tum",
    "read_kitti",
    "write_kitti",
    "detect_format",
    "read_trajectory",
    "associate_indices",
    "repeated_timestamps",
    "associate",
]

logger = logging.getLogger(__name__)

TrajectoryFormat = Literal["tum", "kitti"]

#: Default association window in seconds (evo's `--t_max_diff` default).
DEFAULT_MAX_DIFF_S = 0.01

#: How far a KITTI rotation block may be from orthonormal before the line is rejected. Files
#: written in float32 (e.g. ORB-SLAM's) are off by ~1e-7; anything near this bound is not a
#: rotation at all.
_ROTATION_TOLERANCE = 1e-2

_TUM_FIELDS = "timestamp tx ty tz qx qy qz qw"


@dataclass(frozen=True)
class Trajectory:
    """A camera trajectory.

    Attributes:
        poses: (N, 4, 4) float64 camera-to-world matrices.
        timestamps: (N,) float64 seconds, or None (KITTI files have none).
        source: the file it was read from ("" when built in memory).
        lines: (N,) int64 line of each pose in `source` (1-based), or None when built in memory.
    """

    poses: np.ndarray
    timestamps: np.ndarray | None = None
    source: str = ""
    lines: np.ndarray | None = None

    def __post_init__(self):
        poses = np.asarray(self.poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ShapeError("poses", "(N, 4, 4)", poses.shape)
        object.__setattr__(self, "poses", poses)
        if self.timestamps is not None:
            stamps = np.asarray(self.timestamps, dtype=np.float64)
            if stamps.shape != (len(poses),):
                raise ShapeError("timestamps", f"({len(poses)},)", stamps.shape)
            object.__setattr__(self, "timestamps", stamps)
        if self.lines is not None:
            lines = np.asarray(self.lines, dtype=np.int64)
            if lines.shape != (len(poses),):
                raise ShapeError("lines", f"({len(poses)},)", lines.shape)
            object.__setattr__(self, "lines", lines)

    def __len__(self) -> int:
        return len(self.poses)

    def subset(self, indices: np.ndarray) -> "Trajectory":
        """The poses (and timestamps) at `indices`, in that order."""
        stamps = None if self.timestamps is None else self.timestamps[indices]
        lines = None if self.lines is None else self.lines[indices]
        return Trajectory(self.poses[indices], stamps, self.source, lines)

    def line(self, index: int) -> str:
        """`file:line` of pose `index` (its index when the trajectory was built in memory)."""
        if self.lines is None:
            return f"{self.source or 'trajectory'} pose {index}"
        return f"{self.source}:{self.lines[index]}"


# --- quaternions ------------------------------------------------------------------------------


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices from quaternions (x, y, z, w) (TUM order, scalar last).

    Args:
        q: (..., 4) quaternions; normalised here (files carry a few digits only).
    Returns:
        (..., 3, 3) float64 rotation matrices.
    Raises:
        ShapeError: the last dimension is not 4.
        ValueError: a quaternion has zero or non-finite norm.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise ShapeError("q", "(..., 4)", q.shape)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
        raise ValueError("quaternion with zero or non-finite norm")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    rot = np.empty(q.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1 - 2 * (y * y + z * z)
    rot[..., 0, 1] = 2 * (x * y - z * w)
    rot[..., 0, 2] = 2 * (x * z + y * w)
    rot[..., 1, 0] = 2 * (x * y + z * w)
    rot[..., 1, 1] = 1 - 2 * (x * x + z * z)
    rot[..., 1, 2] = 2 * (y * z - x * w)
    rot[..., 2, 0] = 2 * (x * z - y * w)
    rot[..., 2, 1] = 2 * (y * z + x * w)
    rot[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return rot


def matrix_to_quat(rot) -> np.ndarray:
    """Unit quaternions (x, y, z, w) with w >= 0 from rotation matrices.

    Uses the numerically stable branch per matrix (Shepperd's method: build the quaternion
    from whichever of w, x, y, z is largest, so nothing is divided by a small number).

    Args:
        rot: (..., 3, 3) rotation matrices.
    Returns:
        (..., 4) float64 unit quaternions, scalar last, sign chosen so that w >= 0.
    """
    rot = np.asarray(rot, dtype=np.float64)
    if rot.ndim < 2 or rot.shape[-2:] != (3, 3):
        raise ShapeError("rot", "(..., 3, 3)", rot.shape)
    flat = rot.reshape(-1, 3, 3)
    out = np.empty((len(flat), 4))
    r00, r11, r22 = flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]
    trace = r00 + r11 + r22
    # 4 * (component of the branch)^2 for branches w, x, y, z.
    candidates = np.stack(
        [1 + trace, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], 1
    )
    branch = np.argmax(candidates, axis=1)
    r = flat
    for b in range(4):
        sel = branch == b
        if not np.any(sel):
            continue
        m = r[sel]
        big = np.sqrt(np.maximum(candidates[sel, b], 0.0)) * 2  # 4 * component
        if b == 0:
            w = big / 4
            x = (m[:, 2, 1] - m[:, 1, 2]) / big
            y = (m[:, 0, 2] - m[:, 2, 0]) / big
            z = (m[:, 1, 0] - m[:, 0, 1]) / big
        elif b == 1:
            x = big / 4
            w = (m[:, 2, 1] - m[:, 1, 2]) / big
            y = (m[:, 0, 1] + m[:, 1, 0]) / big
            z = (m[:, 0, 2] + m[:, 2, 0]) / big
        elif b == 2:
            y = big / 4
            w = (m[:, 0, 2] - m[:, 2, 0]) / big
            x = (m[:, 0, 1] + m[:, 1, 0]) / big
            z = (m[:, 1, 2] + m[:, 2, 1]) / big
        else:
            z = big / 4
            w = (m[:, 1, 0] - m[:, 0, 1]) / big
            x = (m[:, 0, 2] + m[:, 2, 0]) / big
            y = (m[:, 1, 2] + m[:, 2, 1]) / big
        out[sel] = np.stack([x, y, z, w], 1)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1
    return out.reshape(rot.shape[:-2] + (4,))


# --- reading ----------------------------------------------------------------------------------


def _data_lines(path: Path):
    """(line number, fields) of each non-empty, non-comment line of a text file."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, "is a folder; expected a TUM or KITTI trajectory file") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (expected a TUM or KITTI trajectory)") from None
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        yield number, stripped.split()


def _numbers(path: Path, number: int, fields: list[str], count: int, expected: str) -> np.ndarray:
    if len(fields) != count:
        raise InputError(
            f"{path}:{number}", f"expected {count} numbers ({expected}), got {len(fields)} fields"
        )
    try:
        values = np.array([float(f) for f in fields])
    except ValueError:
        raise InputError(
            f"{path}:{number}", f"expected {count} numbers ({expected}), got {' '.join(fields)!r}"
        ) from None
    if not np.all(np.isfinite(values)):
        raise InputError(
            f"{path}:{number}", f"expected finite numbers ({expected}), got nan or inf"
        )
    return values


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file (`timestamp tx ty tz qx qy qz qw`, camera-to-world).

    Quaternions are normalised. Timestamps are kept in file order; a warning is logged when
    they do not increase (association still works, by nearest time).

    Raises:
        InputError: the file is missing or empty, or a line (named `file:line`) is not 8
            finite numbers, or its quaternion has zero norm.
    """
    path = Path(path)
    rows, numbers = [], []
    for number, fields in _data_lines(path):
        values = _numbers(path, number, fields, 8, _TUM_FIELDS)
        if np.linalg.norm(values[4:]) < 1e-12:
            raise InputError(f"{path}:{number}", "expected a unit quaternion qx qy qz qw, got zero")
        rows.append(values)
        numbers.append(number)
    if not rows:
        raise InputError(path, f"no poses (expected lines of '{_TUM_FIELDS}')")
    mat = np.stack(rows)
    poses = np.tile(np.eye(4), (len(mat), 1, 1))
    poses[:, :3, :3] = quat_to_matrix(mat[:, 4:8])
    poses[:, :3, 3] = mat[:, 1:4]
    stamps = mat[:, 0]
    if np.any(np.diff(stamps) < 0):
        logger.warning("%s: timestamps do not increase monotonically", path)
    return Trajectory(poses, stamps, str(path), np.asarray(numbers))


def read_kitti(path: str | Path) -> Trajectory:
    """Read a KITTI pose file (12 numbers per line: the 3x4 camera-to-world matrix, row-major).

    Raises:
        InputError: the file is missing or empty, or a line (named `file:line`) is not 12
            finite numbers, or its 3x3 block is not a rotation (within 1e-2).
    """
    path = Path(path)
    poses, numbers = [], []
    for number, fields in _data_lines(path):
        numbers.append(number)
        values = _numbers(path, number, fields, 12, "3x4 pose matrix, row-major")
        pose = np.eye(4)
        pose[:3, :] = values.reshape(3, 4)
        rot = pose[:3, :3]
        off = np.abs(rot.T @ rot - np.eye(3)).max()
        if off > _ROTATION_TOLERANCE or np.linalg.det(rot) <= 0:
            raise InputError(
                f"{path}:{number}",
                f"expected a rotation in the first 3 columns (orthonormal, det +1), "
                f"got max |R^T R - I| = {off:.3g}, det = {np.linalg.det(rot):.3g}",
            )
        poses.append(pose)
    if not poses:
        raise InputError(path, "no poses (expected lines of 12 numbers, a 3x4 matrix row-major)")
    return Trajectory(np.stack(poses), None, str(path), np.asarray(numbers))


def detect_format(path: str | Path) -> TrajectoryFormat:
    """'tum' or 'kitti', by the number of fields on the first data line (8 or 12)."""
    path = Path(path)
    for number, fields in _data_lines(path):
        if len(fields) == 8:
            return "tum"
        if len(fields) == 12:
            return "kitti"
        raise InputError(
            f"{path}:{number}",
            f"cannot tell the trajectory format: expected 8 fields (TUM: {_TUM_FIELDS}) "
            f"or 12 (KITTI: 3x4 matrix), got {len(fields)}",
        )
    raise InputError(path, "no poses (empty file or only comments)")


def read_trajectory(path: str | Path, fmt: TrajectoryFormat | None = None) -> Trajectory:
    """Read a TUM or KITTI file; the format is detected from the content when `fmt` is None."""
    fmt = fmt or detect_format(path)
    if fmt == "tum":
        return read_tum(path)
    if fmt == "kitti":
        return read_kitti(path)
    raise InputError("--format", f"expected 'tum' or 'kitti', got {fmt!r}")


# --- writing ----------------------------------------------------------------------------------


def _check_poses(poses) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ShapeError("poses", "(N, 4, 4)", poses.shape)
    return poses


def _fmt(value: float) -> str:
    # repr is the shortest string that reads back to the same float: exact round trips.
    return repr(float(value))


def write_tum(path: str | Path, poses, timestamps) -> None:
    """Write camera-to-world poses (N, 4, 4) with timestamps (N,) seconds as a TUM file."""
    poses = _check_poses(poses)
    stamps = np.asarray(timestamps, dtype=np.float64)
    if stamps.shape != (len(poses),):
        raise ShapeError("timestamps", f"({len(poses)},)", stamps.shape)
    quats = matrix_to_quat(poses[:, :3, :3])
    lines = [f"# {_TUM_FIELDS}"]
    for stamp, pose, quat in zip(stamps, poses, quats):
        values = [stamp, *pose[:3, 3], *quat]
        lines.append(" ".join(_fmt(v) for v in values))
    Path(path).write_text("\n".join(lines) + "\n")


def write_kitti(path: str | Path, poses) -> None:
    """Write camera-to-world poses (N, 4, 4) as a KITTI file (3x4 row-major per line)."""
    poses = _check_poses(poses)
    lines = [" ".join(_fmt(v) for v in pose[:3, :].reshape(-1)) for pose in poses]
    Path(path).write_text("\n".join(lines) + "\n")


# --- association ------------------------------------------------------------------------------


def associate_indices(
    stamps_ref, stamps_est, max_diff: float = DEFAULT_MAX_DIFF_S
) -> tuple[np.ndarray, np.ndarray]:
    """Pair timestamps by nearest time, as evo's `associate_trajectories` (nearest method).

    The shorter list is the query (the estimate when both are as long): each of its stamps
    takes the nearest stamp of the other list if it lies within `max_diff` seconds (ties go
    to the earlier stamp); query stamps with no partner are dropped. A stamp of the longer
    list may serve more than one query stamp, as in evo.

    Returns:
        (indices into ref, indices into est), equal length, in query order.
    """
    stamps_ref = np.asarray(stamps_ref, dtype=np.float64)
    stamps_est = np.asarray(stamps_est, dtype=np.float64)
    ref_is_query = len(stamps_ref) < len(stamps_est)
    query, other = (stamps_ref, stamps_est) if ref_is_query else (stamps_est, stamps_ref)
    order = np.argsort(other, kind="stable")
    sorted_other = other[order]
    right = np.searchsorted(sorted_other, query, side="right")
    hi = np.clip(right, 0, len(other) - 1)
    lo = np.clip(right - 1, 0, len(other) - 1)
    diff_hi = np.abs(sorted_other[hi] - query)
    diff_lo = np.abs(query - sorted_other[lo])
    pick = np.where(diff_lo <= diff_hi, lo, hi)
    best = np.minimum(diff_lo, diff_hi)
    keep = best <= max_diff
    query_idx = np.flatnonzero(keep)
    other_idx = order[pick[keep]]
    if ref_is_query:
        return query_idx, other_idx
    return other_idx, query_idx


def repeated_timestamps(traj: Trajectory) -> np.ndarray:
    """Indices of the poses whose timestamp a later pose (in file order) has again.

    A repeated timestamp with another pose makes the pairing ambiguous; `associate` uses the
    last pose of each timestamp (the one evo 1.38's binary search pairs in the longer file)
    and leaves these out. Empty for a trajectory without timestamps.
    """
    if traj.timestamps is None or len(traj) == 0:
        return np.zeros(0, dtype=np.int64)
    _, first_from_end = np.unique(traj.timestamps[::-1], return_index=True)
    repeated = np.ones(len(traj), dtype=bool)
    repeated[len(traj) - 1 - first_from_end] = False
    return np.flatnonzero(repeated)


def associate(
    ref: Trajectory, est: Trajectory, max_diff: float = DEFAULT_MAX_DIFF_S
) -> tuple[Trajectory, Trajectory]:
    """The poses of `ref` and `est` whose timestamps pair within `max_diff` seconds.

    A timestamp that several poses of one file share pairs by its last pose; the earlier ones
    are left out (`repeated_timestamps` names them, for a warning). In the longer file this is
    the pose evo pairs too; in the shorter one evo pairs every line on its own (so one reference
    pose twice), which only files with repeated timestamps can tell apart.

    Raises:
        InputError: either trajectory has no timestamps, or no timestamp pairs.
    """
    for traj in (ref, est):
        if traj.timestamps is None:
            raise InputError(
                traj.source or "trajectory",
                "has no timestamps to associate (KITTI files pair by line order)",
            )
    ref, est = (t.subset(np.setdiff1d(np.arange(len(t)), repeated_timestamps(t))) for t in (ref, est))
    idx_ref, idx_est = associate_indices(ref.timestamps, est.timestamps, max_diff)
    if len(idx_ref) == 0:
        raise InputError(
            est.source or "estimate",
            f"no timestamp is within {max_diff} s of one in {ref.source or 'the reference'} "
            f"(estimate spans {est.timestamps.min():.6f}..{est.timestamps.max():.6f} s, "
            f"reference {ref.timestamps.min():.6f}..{ref.timestamps.max():.6f} s)",
        )
    shorter = min(len(ref), len(est))
    if len(idx_ref) < shorter:
        logger.info(
            "associated %d of %d poses (max time difference %g s)", len(idx_ref), shorter, max_diff
        )
    return ref.subset(idx_ref), est.subset(idx_est)
