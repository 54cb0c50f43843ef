"""Camera paths through the procedural colon.

The camera moves along the centreline with a lateral offset that wanders slowly (a fraction
of the local radius), looks down the lumen (at the centreline ~25 mm ahead) with a small
extra yaw/pitch wobble, and rolls slowly about its optical axis. The path is a fixed 3D
curve; without a style it is sampled at equal arc length, so consecutive camera centres are
exactly `speed_mm_per_frame` apart (to < 0.01%), e.g. fast like Hyper-Kvasir (~3-6 mm/frame).
With a `PathStyle` (path_style.py, which says where each figure comes from) the camera moves
like C3VD's: a varying speed of 0.1-0.7 mm a frame with frame-to-frame jitter, pauses, a
withdrawal (it backs up along the same curve, still looking ahead, and comes forward again),
gentler wobble and roll, and a start where the colon turns by the heading change asked for.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from prism.datasets.synthetic.path_style import PathStyle, heading_start, signed_steps
from prism.datasets.synthetic.scene import ColonScene, _series, _smooth_series
from prism.core.errors import InputError

logger = logging.getLogger(__name__)

PATH_START_MM = 45.0  # centreline behind the first camera: wide lenses see backwards a little
VIEW_AHEAD_MM = 140.0  # centreline needed beyond the last camera (depth cap 120 mm + margin)
LOOK_AHEAD_MM = 25.0
_MIN_CLEARANCE_MM = 2.5


@dataclass(frozen=True, eq=False)
class CameraPath:
    """A camera trajectory through a `ColonScene`.

    Attributes:
        poses: (N, 4, 4) float64 camera-to-world, mm (camera frame x right, y down, z forward).
        s_mm: (N,) float64 arc length of the centreline point each camera is beside, mm.
        speed_mm_per_frame: mean distance between consecutive camera centres, mm (every one
            of them without a style).
        seed: the seed the path was drawn with.
    """

    poses: np.ndarray = field(repr=False)
    s_mm: np.ndarray = field(repr=False)
    speed_mm_per_frame: float
    seed: int

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) camera centres, mm, world frame."""
        return self.poses[:, :3, 3]


def required_length_mm(n_frames: int, speed_mm_per_frame: float) -> float:
    """Centreline length a scene needs for such a path (for `make_scene(length_mm=...)`)."""
    return PATH_START_MM + 1.1 * max(n_frames - 1, 0) * speed_mm_per_frame + VIEW_AHEAD_MM + 10.0


def _rotate(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of vectors v (n, 3) about unit axes (n, 3) by angles (n,)."""
    c = np.cos(angle)[:, None]
    s = np.sin(angle)[:, None]
    dot = np.einsum("ij,ij->i", axis, v)[:, None]
    return v * c + np.cross(axis, v) * s + axis * dot * (1 - c)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def make_path(scene: ColonScene, n_frames: int, speed_mm_per_frame: float, seed: int, *,
              wobble: float = 1.0, roll: float = 1.0, style: PathStyle | None = None) -> CameraPath:
    """Draw a camera path of `n_frames` poses through `scene`.

    Args:
        scene: the colon (long enough: see `required_length_mm`).
        n_frames: number of poses (>= 1).
        speed_mm_per_frame: distance between consecutive camera centres, mm (> 0).
        seed: seed of the path's randomness (independent of the scene's).
        wobble: scale of the lateral offset and of the yaw/pitch wobble (0: on the centreline,
            looking ahead).
        roll: scale of the roll about the optical axis (0: no roll).
        style: how the camera moves (None: at one constant speed). Its wobble and roll
            multiply `wobble` and `roll`.

    Returns:
        CameraPath whose consecutive camera centres are `speed_mm_per_frame` apart (on
        average, with a style).
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise InputError("n_frames", f"expected a positive integer, got {n_frames!r}")
    if not (isinstance(speed_mm_per_frame, (int, float, np.floating)) and math.isfinite(speed_mm_per_frame)
            and speed_mm_per_frame > 0):
        raise InputError("speed_mm_per_frame", f"expected a positive number of mm, got {speed_mm_per_frame!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("seed", f"expected a non-negative integer, got {seed!r}")
    for name, value in (("wobble", wobble), ("roll", roll)):
        if not (math.isfinite(value) and value >= 0):
            raise InputError(name, f"expected a finite scale >= 0, got {value!r}")
    need = required_length_mm(int(n_frames), float(speed_mm_per_frame))
    if need > scene.s_max:
        raise InputError(
            "speed_mm_per_frame",
            f"{n_frames} frames at {speed_mm_per_frame} mm/frame need a colon of {need:.0f} mm, "
            f"this scene is {scene.s_max:.0f} mm; build it with make_scene(seed, length_mm={math.ceil(need)})",
        )
    rng = np.random.default_rng([int(seed), 0xCA3])
    speed = float(speed_mm_per_frame)
    s_begin = PATH_START_MM + rng.uniform(0.0, 5.0)
    if style is None:
        target = np.arange(n_frames) * speed  # arc length along the path of each camera, mm
    else:
        # Its own generator: an unstyled path's draws stay those of earlier versions.
        motion = np.random.default_rng([int(seed), 0xCA3, 1])
        target = np.concatenate([[0.0], np.cumsum(signed_steps(motion, int(n_frames), speed, style))])
        target -= target.min()
        wobble, roll = wobble * style.wobble, roll * style.roll
        if style.heading_deg is not None:
            s_begin = _start_for_heading(scene, float(target.max()), style.heading_deg, motion)
    path_len = float(target.max())
    # Offsets toward the inside of a bend shorten the path by at most kappa * offset (< 10%).
    s_end = min(s_begin + 1.1 * path_len + 1.0, scene.s_max - VIEW_AHEAD_MM)
    step = min(0.1, max(speed / 8.0, 0.01))
    sig = np.arange(s_begin, s_end + step, step)

    off_a = _smooth_series(rng, 3, 40.0, 160.0)
    off_b = _smooth_series(rng, 3, 40.0, 160.0)
    off_amp = wobble * rng.uniform(0.12, 0.28)
    yaw = _smooth_series(rng, 3, 30.0, 120.0)
    pitch = _smooth_series(rng, 3, 30.0, 120.0)
    ang_amp = wobble * math.radians(rng.uniform(3.0, 10.0))
    roll_coef = _smooth_series(rng, 3, 50.0, 250.0)
    roll_amp = roll * rng.uniform(0.3, 1.2)
    roll0 = rng.uniform(-math.pi, math.pi)

    c, t_, n_, b_ = scene.centreline(sig)
    r_here = np.interp(sig, np.arange(scene.n_samples) * scene.ds_mm, scene.radius)
    for shrink in (1.0, 0.6, 0.3, 0.0):
        a = shrink * off_amp * r_here * _series(off_a, sig)
        b = shrink * off_amp * r_here * _series(off_b, sig)
        curve = c + a[:, None] * n_ + b[:, None] * b_
        clearance = scene.surface_residual(curve[::10], s_guess=sig[::10])
        if clearance.min() > _MIN_CLEARANCE_MM:
            break
    else:
        raise InputError("scene", f"scene {scene.seed} is too narrow for a camera path (clearance "
                                  f"{clearance.min():.2f} mm)")
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=-1))])
    if arc[-1] < path_len:
        raise InputError("speed_mm_per_frame", f"path of {path_len:.1f} mm does not fit the scene")
    sig_k = np.interp(target, arc, sig)
    pos = np.stack([np.interp(target, arc, curve[:, k]) for k in range(3)], axis=-1)

    ahead, _, _, _ = scene.centreline(sig_k + LOOK_AHEAD_MM)
    _, t_k, n_k, b_k = scene.centreline(sig_k)
    z = _unit(ahead - pos)
    # yaw about the local B axis, pitch about the local N axis (small angles)
    z = _unit(_rotate(z, _unit(b_k), ang_amp * _series(yaw, sig_k)))
    z = _unit(_rotate(z, _unit(n_k), ang_amp * _series(pitch, sig_k)))
    x0 = _unit(n_k - np.einsum("ij,ij->i", n_k, z)[:, None] * z)
    y0 = np.cross(z, x0)
    psi = roll0 + roll_amp * _series(roll_coef, sig_k)
    cp, sp = np.cos(psi)[:, None], np.sin(psi)[:, None]
    x = cp * x0 + sp * y0
    y = np.cross(z, x)
    poses = np.zeros((n_frames, 4, 4))
    poses[:, :3, 0] = x
    poses[:, :3, 1] = y
    poses[:, :3, 2] = z
    poses[:, :3, 3] = pos
    poses[:, 3, 3] = 1.0
    logger.debug("path seed %d: %d frames, %.2f mm/frame, s %.1f-%.1f mm", seed, n_frames, speed,
                 sig_k.min(), sig_k.max())
    return CameraPath(poses=poses, s_mm=sig_k, speed_mm_per_frame=speed, seed=int(seed))


def _start_for_heading(scene: ColonScene, extent_mm: float, heading_deg: float, rng: np.random.Generator) -> float:
    """Arc length to start a path of `extent_mm` at so the centreline turns by ~`heading_deg` over it.

    The camera looks at the centreline `LOOK_AHEAD_MM` ahead, so its heading follows the
    tangent about half that far ahead of where it is.
    """
    last = scene.s_max - VIEW_AHEAD_MM - 1.1 * extent_mm - 1.0
    starts = np.arange(PATH_START_MM, max(last, PATH_START_MM) + 1e-9, 1.0)
    lead = 0.5 * LOOK_AHEAD_MM
    _, t0, _, _ = scene.centreline(starts + lead)
    _, t1, _, _ = scene.centreline(starts + lead + extent_mm)
    turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", t0, t1), -1.0, 1.0)))
    return heading_start(turn, starts, heading_deg, rng)
