"""Trajectory metrics: the one implementation used by evaluation and by validation.

Computed in NumPy float64; inputs may be NumPy arrays or torch tensors (detached and copied to
the CPU). Depth metrics are in prism.train.depth_metrics.

Pose (trajectories as (N, 4, 4) camera-to-world arrays, same length, index-paired), by protocol:
  - "prism" (default; evo's `evo_ape/evo_rpe --align --correct_scale`): Umeyama alignment of
    the estimate's positions to the reference (sim3, se3, scale or none), then ATE (evo APE,
    translation part), RTE (evo RPE translation part) and ROT (evo RPE rotation angle, degrees)
    on consecutive pairs (0, d), (d, 2d), ... of delta d frames. As in evo, the RPE is computed
    on the aligned estimate, so only the alignment's scale changes it.
  - "simcol" (SimCol3D challenge): both trajectories re-expressed from their first pose, one
    global scale fitted by least squares on the consecutive relative translations, medians
    as the headline; RTE not normalised, ROT in degrees, pairs (i, i + d) for every i.
  - "sfmlearner" (SfMLearner / Monodepth2 odometry ATE): 5-frame snippets, each re-expressed
    from its first pose, first positions aligned, one least-squares scale per snippet, snippet
    error sqrt(sum |s p - g|^2) / 5 (their definition: not an RMSE), mean over snippets.
Every result dict names its protocol and options. Statistics follow evo: rmse, mean, median,
std (population, ddof 0), min, max.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from prism.core.errors import InputError, PrismError, ShapeError
from prism.train.numeric import as_float64

__all__ = [
    "ALIGNMENTS",
    "PROTOCOLS",
    "AlignmentError",
    "Similarity",
    "umeyama",
    "align_trajectory",
    "rotation_angle_deg",
    "error_stats",
    "ate_errors",
    "rpe_errors",
    "trajectory_metrics",
    "prism_trajectory_metrics",
    "simcol_trajectory_metrics",
    "sfmlearner_ate",
]

logger = logging.getLogger(__name__)

Alignment = Literal["sim3", "se3", "scale", "none"]
Protocol = Literal["prism", "simcol", "sfmlearner"]
ALIGNMENTS: tuple[str, ...] = ("sim3", "se3", "scale", "none")
PROTOCOLS: tuple[str, ...] = ("prism", "simcol", "sfmlearner")


class AlignmentError(PrismError):
    """A trajectory alignment or scale fit has no unique solution (degenerate input)."""


@dataclass(frozen=True)
class Similarity:
    """x -> scale * rotation @ x + translation (a Sim(3) transform).

    Attributes:
        rotation: (3, 3) proper rotation.
        translation: (3,) in the trajectory's length unit.
        scale: positive factor.
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix [[s R, t], [0, 1]]."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m


def umeyama(src, dst, with_scale: bool = True) -> Similarity:
    """Least-squares similarity taking `src` points onto `dst` (Umeyama 1991).

    Minimises sum_i |dst_i - (s R src_i + t)|^2 over proper rotations R (det +1: when the
    best orthogonal matrix would be a reflection, the axis of the smallest singular value
    is flipped), t, and s > 0 if `with_scale` (else s = 1).

    Args:
        src, dst: (N, 3) corresponding points.
    Raises:
        ShapeError: shapes differ or are not (N, 3).
        AlignmentError: the points do not determine a rotation (fewer than 2 non-zero
            singular values of the cross-covariance, e.g. all points on one line).
    """
    src = as_float64(src, "src")
    dst = as_float64(dst, "dst")
    if src.ndim != 2 or src.shape[1] != 3:
        raise ShapeError("src", "(N, 3)", src.shape)
    if dst.shape != src.shape:
        raise ShapeError("dst", str(src.shape), dst.shape)
    n = len(src)
    mu_src, mu_dst = src.mean(0), dst.mean(0)
    a, b = src - mu_src, dst - mu_dst
    var_src = float(np.sum(a * a)) / n
    cov = b.T @ a / n  # (3, 3): sum_i (dst_i - mu)(src_i - mu)^T / n
    u, d, vt = np.linalg.svd(cov)
    if n < 2 or d[0] <= 0 or d[1] <= d[0] * 1e-12:
        raise AlignmentError(
            f"Umeyama alignment is degenerate ({n} points, singular values {d.tolist()}): "
            "the trajectory needs motion in at least two directions"
        )
    s_diag = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s_diag[2] = -1.0
    rotation = (u * s_diag) @ vt
    scale = float(np.sum(d * s_diag) / var_src) if with_scale else 1.0
    translation = mu_dst - scale * rotation @ mu_src
    return Similarity(rotation, translation, scale)


def _check_pair(ref, est) -> tuple[np.ndarray, np.ndarray]:
    ref = as_float64(ref, "ref")
    est = as_float64(est, "est")
    for name, poses in (("ref", ref), ("est", est)):
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ShapeError(name, "(N, 4, 4)", poses.shape)
        if not np.all(np.isfinite(poses)):
            raise InputError(name, "poses contain nan or inf")
    if len(ref) != len(est):
        raise InputError(
            "trajectories",
            f"expected the same number of poses, got ref {len(ref)} and est {len(est)}",
        )
    if len(ref) < 2:
        raise InputError("trajectories", f"expected at least 2 poses, got {len(ref)}")
    return ref, est


def _apply(sim: Similarity, poses: np.ndarray, rotate: bool = True) -> np.ndarray:
    """Poses moved by `sim`: positions s R p + t, orientations R R_i (rotate=False: scale only)."""
    out = poses.copy()
    if rotate:
        out[:, :3, :3] = sim.rotation @ poses[:, :3, :3]
        out[:, :3, 3] = sim.scale * poses[:, :3, 3] @ sim.rotation.T + sim.translation
    else:
        out[:, :3, 3] = sim.scale * poses[:, :3, 3]
    return out


def align_trajectory(ref, est, mode: Alignment = "sim3") -> tuple[np.ndarray, Similarity]:
    """Align the estimate to the reference as evo does.

    Modes: "sim3" (Umeyama with scale, `--align --correct_scale`), "se3" (Umeyama without
    scale, `--align`), "scale" (the Sim(3) fit's scale only, applied about the world origin,
    `--correct_scale` alone), "none".

    Args:
        ref, est: (N, 4, 4) camera-to-world poses, index-paired.
    Returns:
        (aligned estimate (N, 4, 4), the Similarity applied; for "scale" its rotation and
        translation are reported as identity and zero since only the scale is applied).
    """
    ref, est = _check_pair(ref, est)
    if mode not in ALIGNMENTS:
        raise InputError("--align", f"expected one of {', '.join(ALIGNMENTS)}, got {mode!r}")
    if mode == "none":
        return est, Similarity()
    sim = umeyama(est[:, :3, 3], ref[:, :3, 3], with_scale=mode != "se3")
    if mode == "scale":
        return _apply(sim, est, rotate=False), Similarity(scale=sim.scale)
    return _apply(sim, est), sim


def _project_to_so3(rot: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius) to each (..., 3, 3) matrix, via SVD."""
    u, _, vt = np.linalg.svd(rot)
    fix = np.ones(rot.shape[:-2] + (3,))
    fix[..., 2] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[..., None, :]) @ vt


def rotation_angle_deg(rot) -> np.ndarray:
    """Rotation angle |log(R)| in degrees of (..., 3, 3) matrices.

    Matrices are first projected onto SO(3) (files store rotations to ~7 digits; scipy, which
    evo uses, does the same). atan2 of the sine (from the skew part) and the cosine (from the
    trace) keeps full precision at small angles, where arccos((tr - 1) / 2) loses half the
    digits.
    """
    r = _project_to_so3(as_float64(rot, "rot"))
    sin = 0.5 * np.linalg.norm(
        np.stack(
            [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]],
            -1,
        ),
        axis=-1,
    )
    cos = 0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1.0)
    return np.degrees(np.arctan2(sin, cos))


def error_stats(errors) -> dict[str, float]:
    """evo's statistics of an error array: rmse, mean, median, std (population), min, max, n."""
    e = as_float64(errors, "errors").reshape(-1)
    if e.size == 0:
        raise InputError("errors", "no error values to summarise")
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "n": int(e.size),
    }


def ate_errors(ref, est) -> np.ndarray:
    """|p_est - p_ref| per pose (N,), for already aligned (N, 4, 4) trajectories."""
    ref, est = _check_pair(ref, est)
    return np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)


def _inverse(poses: np.ndarray) -> np.ndarray:
    """Inverses of rigid (M, 4, 4) transforms."""
    inv = np.tile(np.eye(4), (len(poses), 1, 1))
    rt = np.transpose(poses[:, :3, :3], (0, 2, 1))
    inv[:, :3, :3] = rt
    inv[:, :3, 3] = -np.einsum("nij,nj->ni", rt, poses[:, :3, 3])
    return inv


def _pairs(
    n: int, delta: int, pairs: Literal["consecutive", "all"]
) -> tuple[np.ndarray, np.ndarray]:
    if delta < 1:
        raise InputError("--delta", f"expected a positive number of frames, got {delta}")
    if pairs == "consecutive":  # evo's default: (0, d), (d, 2d), ...
        ids = np.arange(0, n, delta)
        i, j = ids[:-1], ids[1:]
    elif pairs == "all":  # every (i, i + d)
        i = np.arange(0, n - delta)
        j = i + delta
    else:
        raise InputError("pairs", f"expected 'consecutive' or 'all', got {pairs!r}")
    if len(i) == 0:
        raise InputError("--delta", f"delta {delta} leaves no pose pair in {n} poses")
    return i, j


def rpe_errors(
    ref, est, delta: int = 1, pairs: Literal["consecutive", "all"] = "consecutive"
) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose errors over pairs of poses `delta` frames apart (evo's RPE).

    E_i = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) with Q the reference and P the estimate.

    Returns:
        (|translation of E_i| (M,), rotation angle of E_i in degrees (M,)).
    """
    ref, est = _check_pair(ref, est)
    i, j = _pairs(len(ref), int(delta), pairs)
    q_rel = _inverse(ref[i]) @ ref[j]
    p_rel = _inverse(est[i]) @ est[j]
    e = _inverse(q_rel) @ p_rel
    return np.linalg.norm(e[:, :3, 3], axis=1), rotation_angle_deg(e[:, :3, :3])


def prism_trajectory_metrics(ref, est, align: Alignment = "sim3", delta: int = 1) -> dict:
    """The paper's protocol (evo APE and RPE after the same alignment); see the module doc."""
    ref, est = _check_pair(ref, est)
    aligned, sim = align_trajectory(ref, est, align)
    rte, rot = rpe_errors(ref, aligned, delta, "consecutive")
    return {
        "protocol": "prism",
        "alignment": align,
        "delta_frames": int(delta),
        "pairs": "consecutive",
        "headline": "rmse",
        "n_poses": len(ref),
        "scale": sim.scale,
        "alignment_sim3": sim.matrix().tolist(),
        "ate": error_stats(ate_errors(ref, aligned)),
        "rte": error_stats(rte),
        "rot": error_stats(rot),
    }


def _from_first(poses: np.ndarray) -> np.ndarray:
    """Poses expressed in the frame of the first one: P_0^-1 P_i."""
    return _inverse(poses[:1]) @ poses


def simcol_trajectory_metrics(ref, est, delta: int = 1) -> dict:
    """The SimCol3D challenge's pose protocol; see the module doc.

    The scale s = sum_i <t_ref_i, t_est_i> / sum_i |t_est_i|^2 over the translations of the
    consecutive relative poses (frame i to i + 1), applied to the estimate re-expressed from
    its first pose. ATE per pose after that (no rotation fit); RTE and ROT over (i, i + delta)
    for every i.
    """
    ref, est = _check_pair(ref, est)
    ref0, est0 = _from_first(ref), _from_first(est)
    t_ref = (_inverse(ref0[:-1]) @ ref0[1:])[:, :3, 3]
    t_est = (_inverse(est0[:-1]) @ est0[1:])[:, :3, 3]
    denom = float(np.sum(t_est**2))
    if denom == 0:
        raise AlignmentError(
            "SimCol scale fit: the estimate does not move (all relative translations are zero)"
        )
    scale = float(np.sum(t_ref * t_est)) / denom
    scaled = est0.copy()
    scaled[:, :3, 3] *= scale
    rte, rot = rpe_errors(ref0, scaled, delta, "all")
    return {
        "protocol": "simcol",
        "alignment": "first pose + global scale on relative translations",
        "delta_frames": int(delta),
        "pairs": "all",
        "headline": "median",
        "n_poses": len(ref),
        "scale": scale,
        "ate": error_stats(ate_errors(ref0, scaled)),
        "rte": error_stats(rte),
        "rot": error_stats(rot),
    }


def sfmlearner_ate(ref, est, snippet: int = 5) -> dict:
    """SfMLearner's snippet ATE (as Monodepth2 evaluates odometry); see the module doc.

    Snippets start at every frame i with i + snippet <= N. In each, positions are taken in
    the snippet's first camera frame (P_i^-1 P_{i+k}), the estimate is shifted so its first
    position matches, scaled by s = sum <g, p> / sum |p|^2, and the snippet's error is
    sqrt(sum_k |s p_k - g_k|^2) / snippet.
    """
    ref, est = _check_pair(ref, est)
    if snippet < 2:
        raise InputError("snippet", f"expected at least 2 frames, got {snippet}")
    n_snippets = len(ref) - snippet + 1
    if n_snippets < 1:
        raise InputError(
            "trajectories",
            f"expected at least {snippet} poses for {snippet}-frame snippets, got {len(ref)}",
        )
    starts = np.arange(n_snippets)
    window = starts[:, None] + np.arange(snippet)[None, :]  # (S, L)

    def local_positions(poses: np.ndarray) -> np.ndarray:
        first_inv = _inverse(poses[starts])  # (S, 4, 4)
        local = first_inv[:, None] @ poses[window]  # (S, L, 4, 4)
        return local[..., :3, 3]

    g = local_positions(ref)
    p = local_positions(est)
    p = p + (g[:, :1] - p[:, :1])
    denom = np.sum(p**2, axis=(1, 2))
    if np.any(denom == 0):
        bad = int(np.flatnonzero(denom == 0)[0])
        raise AlignmentError(
            f"SfMLearner ATE: the estimate does not move in the snippet starting at frame {bad}"
        )
    scales = np.sum(g * p, axis=(1, 2)) / denom
    errors = np.sqrt(np.sum((scales[:, None, None] * p - g) ** 2, axis=(1, 2))) / snippet
    return {
        "protocol": "sfmlearner",
        "alignment": "per-snippet first position + scale",
        "snippet_frames": int(snippet),
        "headline": "mean",
        "n_poses": len(ref),
        "n_snippets": int(n_snippets),
        "scale_median": float(np.median(scales)),
        "ate": error_stats(errors),
    }


def trajectory_metrics(
    ref,
    est,
    *,
    protocol: Protocol = "prism",
    align: Alignment | None = None,
    delta: int | None = None,
) -> dict:
    """Pose metrics of an estimate against a reference under a named protocol.

    Args:
        ref, est: (N, 4, 4) camera-to-world poses, index-paired (associate TUM files first).
        protocol: "prism" (default), "simcol" or "sfmlearner".
        align: only for "prism" (default "sim3"); the other protocols fix their own.
        delta: RPE frame distance for "prism" and "simcol" (default 1); not for "sfmlearner".
    Returns:
        a dict naming the protocol and its options, with "ate" (and "rte", "rot" except for
        sfmlearner) statistics; lengths in the trajectories' unit, angles in degrees.
    """
    if protocol not in PROTOCOLS:
        raise InputError("--protocol", f"expected one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    if protocol != "prism" and align is not None:
        raise InputError(
            "--align", f"protocol {protocol!r} fixes its own alignment; leave --align out"
        )
    if protocol == "sfmlearner" and delta not in (None, 1):
        raise InputError(
            "--delta", "protocol 'sfmlearner' uses 5-frame snippets; leave --delta out"
        )
    if protocol == "prism":
        return prism_trajectory_metrics(ref, est, align or "sim3", 1 if delta is None else delta)
    if protocol == "simcol":
        return simcol_trajectory_metrics(ref, est, 1 if delta is None else delta)
    return sfmlearner_ate(ref, est)
