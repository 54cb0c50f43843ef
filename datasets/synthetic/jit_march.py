"""The fast renderer's fallback for the few rays its mesh cannot settle (fast.py), numba: the
reference tracer's method (trace.py), one ray at a time.

- `settle`: for a ray whose Newton refinement failed (it grazes the wall near the mesh's
  seed), f is sampled every `BRACKET_STEP_MM` from `BRACKET_MM` before the seed to as far
  after it, and the first crossing (f > 0 to f <= 0) is refined. Without a crossing there,
  or without a seed at all (no triangle, a near cap), the ray is marched: from the window's
  start when that is inside the lumen (nothing nearer than the mesh's wall), else from the
  camera, by steps that stay inside a ball free of wall (trace.py's global ball from the
  scene's lower bounds of r over windows of s, and its local ball f / L), at least
  trace.MIN_STEP_MM + trace.MIN_STEP_PER_MM * t; the first step beyond the wall brackets
  the crossing.
- Crossings are refined by the Illinois variant of regula falsi to trace._T_TOL (or
  |f| < trace._F_TOL), as trace._refine does.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_scene import INLINE, JIT, gradient, unmanaged, unmanaged_scene
from prism.datasets.synthetic.jit_scene import evaluate_call as evaluate
from prism.datasets.synthetic.scene import LOCAL_WINDOW_MM, RMIN_WINDOWS_MM, ColonScene
from prism.datasets.synthetic.trace import _F_TOL, _MAX_MARCH, _REFINE_ITERS, _SAFETY, _T_TOL, MIN_STEP_MM, \
    MIN_STEP_PER_MM

BRACKET_MM = 3.0
BRACKET_STEP_MM = 0.2


def march_tables(scene: ColonScene) -> tuple:
    """(bounds, params) for `settle`: bounds (n, 8) per centreline sample the lower bounds of r
    over the RMIN_WINDOWS_MM windows (6), then the bounds of |dr/ds| and |dr/dphi|; params
    the windows (6, mm), then gamma and LOCAL_WINDOW_MM. Built once per scene."""
    cached = scene.__dict__.get("_jit_march")
    if cached is None:
        bounds = np.ascontiguousarray(np.concatenate(
            [scene.rmin_windows, scene.slope_s[None], scene.slope_phi[None]]).T)
        params = np.array([*RMIN_WINDOWS_MM, scene.gamma, LOCAL_WINDOW_MM])
        cached = (bounds, params)
        object.__setattr__(scene, "_jit_march", cached)
    return cached


@nb.njit(**INLINE)
def free_radius(bounds, params, i, rho, f):
    """trace._free_radius: the radius (mm) of a ball around a point that holds no wall, from
    `march_tables`' bounds and params, the table index i of the point's s, its rho and f."""
    gamma = params[6]
    ball = -np.inf
    for k in range(6):
        ball = max(ball, min(bounds[i, k] - rho, params[k] * gamma))
    rho_lo = max(0.75 * rho, 1e-3)
    lip = math.sqrt(1.0 + (bounds[i, 6] / gamma) ** 2 + (bounds[i, 7] / rho_lo) ** 2)
    local = min(f / lip, 0.25 * rho, gamma * params[7])
    return _SAFETY * max(ball, local)


@nb.njit(**INLINE)
def _free_step(bounds, params, i, rho, f, t):
    """`free_radius`, at least the smallest step."""
    return max(free_radius(bounds, params, i, rho, f), MIN_STEP_MM + MIN_STEP_PER_MM * t)


@nb.njit(**JIT)
def _at(cl, folds, fold_next, polyps, polyp_near, geo, o, d, t, s, iters):
    """evaluate at the point o + t d of a ray. Callers pass iters as np.int64(k): a bare
    constant is typed as a literal, and each value was a compile of its own (~2 s each, once
    per machine)."""
    return evaluate(cl, folds, fold_next, polyps, polyp_near, geo, o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2],
                    s, iters)


@nb.njit(**JIT)
def _regula_falsi(cl, folds, fold_next, polyps, polyp_near, geo, o, d, lo, hi, flo, fhi, s):
    """The crossing in [lo, hi] (f(lo) > 0 >= f(hi)), trace._refine's Illinois iteration.
    Returns (t, s)."""
    side = 0
    t_best, s_best = hi, s
    for _ in range(_REFINE_ITERS):
        tm = lo + flo * (hi - lo) / (flo - fhi)
        if not (tm > lo and tm < hi):
            tm = 0.5 * (lo + hi)
        e = _at(cl, folds, fold_next, polyps, polyp_near, geo, o, d, tm, s_best, np.int64(2))
        fm = e[0]
        t_best, s_best = tm, e[1]
        if fm > 0.0:
            lo, flo = tm, fm
            if side == 1:
                fhi *= 0.5
            side = 1
        else:
            hi, fhi = tm, fm
            if side == -1:
                flo *= 0.5
            side = -1
        if hi - lo < _T_TOL or abs(fm) < _F_TOL:
            break
    return t_best, s_best


@nb.njit(**JIT)
def settle(tabs, march, origin, dirs, t_seed, s_seed, has_seed, s_cam, t_max, t_out, s_out, state, hit):
    """First hits of the rays the mesh could not settle (module doc).

    dirs (m, 3) unit world rays from origin (3,); t_seed, s_seed (m,) the mesh's guesses
    where has_seed[k]; s_cam the camera's arc length; t_max (m,) mm. Writes t_out, s_out (m,),
    hit (m,) bool and, for hits, state (m, 6) as jit_pixels.trace_pixels does (cos phi, sin phi,
    table index, unit normal at the hit).
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    bounds, params = unmanaged(march[0]), unmanaged(march[1])
    o = unmanaged(origin)
    n_win = int(round(2.0 * BRACKET_MM / BRACKET_STEP_MM))
    s_end = (geo[1] - 1.0) * geo[0] - 1.0  # trace._march_rays' end of the colon
    for k in range(dirs.shape[0]):
        d = dirs[k]
        hit[k] = False
        # The window around the seed, then the march from where the ray is known to be free.
        t, s, step = 0.0, s_cam, -1.0
        if has_seed[k]:
            t = max(t_seed[k] - BRACKET_MM, 1e-3)
            e = _at(cl, folds, fold_next, polyps, polyp_near, geo, o, d, t, s_seed[k], np.int64(3))
            if e[0] > 0.0:
                step = BRACKET_STEP_MM
            else:
                t = 0.0
        e = _at(cl, folds, fold_next, polyps, polyp_near, geo, o, d, t, s if step < 0.0 else s_seed[k], np.int64(4))
        f, s = e[0], e[1]
        start = (t, f, s, e)
        window_end = t + n_win * BRACKET_STEP_MM if step > 0.0 else -1.0
        for _ in range(_MAX_MARCH + n_win):
            if step > 0.0 and t >= window_end - 1e-9:
                # No crossing in the window: march from its start (0.2 mm samples can step
                # over a sliver of wall that the march's smaller steps would meet).
                t, f, s, e = start
                step = -1.0
            if t >= t_max[k] or s <= 0.0 or s >= s_end:
                break
            t_next = min(t + (step if step > 0.0 else _free_step(bounds, params, e[5], e[2], f, t)), t_max[k])
            e = _at(cl, folds, fold_next, polyps, polyp_near, geo, o, d, t_next, s, np.int64(2))
            if e[0] <= 0.0:
                t_hit, s_hit = _regula_falsi(cl, folds, fold_next, polyps, polyp_near, geo, o, d, t, t_next, f, e[0],
                                             s)
                hit[k] = t_hit <= t_max[k]
                e = _at(cl, folds, fold_next, polyps, polyp_near, geo, o, d, t_hit, s_hit, np.int64(2))
                gx, gy, gz = gradient(cl, geo, e)
                gn = math.sqrt(gx * gx + gy * gy + gz * gz)
                t_out[k], s_out[k] = t_hit, e[1]
                state[k, 0], state[k, 1], state[k, 2] = e[3], e[4], e[5]
                state[k, 3], state[k, 4], state[k, 5] = gx / gn, gy / gn, gz / gn
                break
            t, f, s = t_next, e[0], e[1]
