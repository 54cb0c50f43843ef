"""Ray casting against the procedural colon: the first zero of f along each ray.

Each ray p(t) = o + t d (o inside the lumen, |d| = 1) is marched from t = 0 by steps that
stay inside a ball known to be free of wall:

- a global ball: every point within l of p has |s' - s| <= l / gamma and rho' <= rho + l,
  so no wall is closer than min(rmin(s +- W) - rho, gamma W) for any window W (the scene
  keeps lower bounds of r over windows of s);
- a local ball of radius f / L, where L bounds |grad f| near p (from the scene's local
  bounds of |dr/ds| and |dr/dphi|).

Bundles of neighbouring rays (image tiles) are first marched together as cones: a bundle
with centre ray d_c and spread alpha = max |d_i - d_c| advances from t by
(b - alpha t) / (1 + alpha), b the free-ball radius at the centre, which keeps every ray of
the bundle inside the ball. Then each ray is marched alone, at least 0.08 mm + 0.25% of t
per step (only a sliver of wall thinner than that along the ray could be stepped over); a
step that ends beyond the wall (f <= 0) brackets the crossing [t_lo, t_hi], which is
refined in float64 by the Illinois variant of regula falsi to 1e-4 mm (or |f| < 1e-6 mm).
The per-ray march runs in float32 (three times faster), the brackets are re-checked in
float64 before refinement. Everything is vectorised over the active rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prism.datasets.synthetic.scene import LOCAL_WINDOW_MM, RMIN_WINDOWS_MM, ColonScene
from prism.core.errors import InputError, ShapeError

MIN_STEP_MM = 0.08
MIN_STEP_PER_MM = 0.0025
_SAFETY = 0.95
_MAX_MARCH = 4000
_REFINE_ITERS = 30
_T_TOL = 1e-4
_F_TOL = 1e-6


@dataclass(frozen=True)
class RayHits:
    """First intersections of rays with the wall.

    All arrays (m,), one entry per ray; entries where `hit` is False are 0.
        hit: bool, the ray met the wall before its t_max.
        t: float64, distance from the origin along the unit ray, mm.
        s, phi, rho: tube coordinates of the hit point (mm, rad, mm).
        residual: f at the hit point, mm (|residual| < 1e-4 mm on hits).
        steps: int, per-ray marching steps (bundle steps not counted; for benchmarks).
    """

    hit: np.ndarray
    t: np.ndarray
    s: np.ndarray
    phi: np.ndarray
    rho: np.ndarray
    residual: np.ndarray
    steps: np.ndarray


def _evaluate(scene: ColonScene, o, dx, dy, dz, t, s, newton_iters: int):
    px = o[0] + t * dx
    py = o[1] + t * dy
    pz = o[2] + t * dz
    s = scene._newton_s(px, py, pz, s, newton_iters)
    geo = scene._frame_coords(px, py, pz, s)
    f = scene._radius(s, geo["cos"], geo["sin"], geo["i"], geo["u"]) - geo["rho"]
    return s, geo, f


def _free_radius(scene: ColonScene, tab: dict, i, rho, f, gamma: float):
    """Radius of a ball around p that holds no wall (see module doc)."""
    rmin = tab["rmin"]
    ball = np.minimum(rmin[0][i] - rho, RMIN_WINDOWS_MM[0] * gamma)
    for k in range(1, len(rmin)):
        np.maximum(ball, np.minimum(rmin[k][i] - rho, RMIN_WINDOWS_MM[k] * gamma), out=ball)
    # |grad f| <= L over the ball, where rho >= 0.75 rho_now (the ball is at most 0.25 rho).
    rho_lo = np.maximum(0.75 * rho, 1e-3)
    lip = np.sqrt(1.0 + (tab["slope_s"][i] * (1.0 / gamma)) ** 2 + (tab["slope_phi"][i] / rho_lo) ** 2)
    local = np.minimum(np.minimum(f / lip, 0.25 * rho), gamma * LOCAL_WINDOW_MM)
    return _SAFETY * np.maximum(ball, local)


def check_inside(scene: ColonScene, origin: np.ndarray, s_origin: float, f: float | None = None) -> None:
    """Raise InputError (naming the pose) unless the camera centre `origin` (3,), mm, whose arc
    length is `s_origin` (mm), lies inside the lumen (f > 0): every ray starts there. `f`: the
    wall function there (mm) when the caller has it already (the fast renderer's kernels)."""
    f0 = float(scene.surface_residual(origin[None], s_guess=np.array([s_origin]))[0]) if f is None else float(f)
    if not f0 > 0:
        raise InputError("pose", f"camera centre {origin.tolist()} is not inside the colon (f = {f0:.3f} mm)")


def trace_rays(scene: ColonScene, origin, directions, t_max, *, s_origin: float | None = None,
               bundles=()) -> RayHits:
    """Cast rays from one origin and return their first hits on the wall.

    Args:
        scene: the colon.
        origin: (3,) mm, world frame; must be inside the lumen (f > 0).
        directions: (m, 3) unit vectors, world frame.
        t_max: scalar or (m,) largest distance to search along each ray, mm.
        s_origin: arc length of the origin if known (else found by a coarse search).
        bundles: sequence of (m,) int label arrays, coarse to fine: rays with the same
            label are marched together as a cone first (neighbouring pixels). Optional;
            the result is the same without them, only slower.

    Returns:
        RayHits.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (3,):
        raise ShapeError("origin", "(3,)", np.shape(origin))
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ShapeError("directions", "(m, 3)", d.shape)
    m = d.shape[0]
    tmax = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (m,)).copy()
    if s_origin is None:
        s_origin = float(scene.tube_coordinates(o[None])[0][0])
    s0 = float(scene._newton_s(o[:1].copy(), o[1:2].copy(), o[2:3].copy(), np.array([float(s_origin)]), 10)[0])
    check_inside(scene, o, s0)

    t_start = np.zeros(m)
    s_start = np.full(m, s0)
    for labels in bundles:
        t_start, s_start = _march_bundles(scene, o, d, t_start, s_start, np.asarray(labels), tmax)

    hit, lo, hi, s_lo, steps = _march_rays(scene, o, d, t_start, s_start, tmax)
    h = np.nonzero(hit)[0]
    res = _refine(scene, o, d[h], lo[h], hi[h], s_lo[h])
    ok = res[5]
    hit[h[~ok]] = False
    h_ok = h[ok]
    out = [np.zeros(m) for _ in range(5)]
    for arr, val in zip(out, res[:5]):
        arr[h_ok] = val[ok]
    t_out, s_out, phi_out, rho_out, r_out = out
    return RayHits(hit=hit, t=t_out, s=s_out, phi=phi_out, rho=rho_out, residual=r_out, steps=steps)


def _march_bundles(scene, o, d, t_ray, s_ray, labels, tmax):
    """Advance every bundle of rays as a cone; returns per-ray start t and s."""
    uniq, lab = np.unique(labels, return_inverse=True)
    g = uniq.size
    dc = np.stack([np.bincount(lab, weights=d[:, k], minlength=g) for k in range(3)], axis=-1)
    dc /= np.linalg.norm(dc, axis=-1, keepdims=True)
    spread = np.zeros(g)
    np.maximum.at(spread, lab, np.linalg.norm(d - dc[lab], axis=-1))
    t = np.full(g, np.inf)
    np.minimum.at(t, lab, t_ray)
    s = np.zeros(g)
    s[lab] = s_ray  # any ray's s is a good enough Newton start for its bundle
    tm = np.full(g, np.inf)
    np.minimum.at(tm, lab, tmax)
    gamma = scene.gamma
    idx = np.arange(g)
    t_out, s_out = t.copy(), s.copy()
    dx, dy, dz = (np.ascontiguousarray(dc[:, k]) for k in range(3))
    alpha = spread
    for _ in range(_MAX_MARCH):
        if not idx.size:
            break
        s, geo, f = _evaluate(scene, o, dx, dy, dz, t, s, 3)
        t_out[idx], s_out[idx] = t, s
        ball = _free_radius(scene, scene._tab, geo["i"], geo["rho"], f, gamma)
        step = (ball - alpha * t) / (1.0 + alpha)
        go = (step > np.maximum(0.3, 0.02 * t)) & (t < tm) & (f > 0)
        idx, dx, dy, dz, t, s, alpha, tm, step = (a[go] for a in (idx, dx, dy, dz, t, s, alpha, tm, step))
        t = np.minimum(t + step, tm)
    return t_out[lab], s_out[lab]


def _march_rays(scene, o, d, t_start, s_start, tmax):
    """Per-ray float32 march; returns hit, bracket (lo, hi), s at lo and step counts."""
    m = d.shape[0]
    f32 = np.float32
    tab = scene._tab32
    gamma = scene.gamma
    out_hit = np.zeros(m, dtype=bool)
    out_lo = np.zeros(m)
    out_hi = np.zeros(m)
    out_slo = np.zeros(m)
    out_steps = np.zeros(m, dtype=np.int64)
    idx = np.arange(m)
    dx, dy, dz = (d[:, k].astype(f32) for k in range(3))
    t = t_start.astype(f32)
    s = s_start.astype(f32)
    tm = tmax.astype(f32)
    t_prev, s_prev = t.copy(), s.copy()
    s_hi = scene.s_max - 1.0
    o32 = o.astype(f32)
    steps = 0
    while idx.size and steps < _MAX_MARCH:
        steps += 1
        s, geo, f = _evaluate(scene, o32, dx, dy, dz, t, s, 2)
        rho = geo["rho"]
        i = geo["i"]
        crossed = f <= 0
        done = crossed | (t >= tm) | (s <= 0.0) | (s >= s_hi)
        if done.any():
            c = np.nonzero(crossed)[0]
            ci = idx[c]
            out_hit[ci] = True
            out_lo[ci], out_hi[ci], out_slo[ci] = t_prev[c], t[c], s_prev[c]
            out_steps[idx[done]] = steps
            keep = ~done
            idx, dx, dy, dz, t, s, f, rho, tm, i = (
                a[keep] for a in (idx, dx, dy, dz, t, s, f, rho, tm, i))
            if not idx.size:
                break
        step = _free_radius(scene, tab, i, rho, f, gamma)
        np.maximum(step, f32(MIN_STEP_MM) + f32(MIN_STEP_PER_MM) * t, out=step)
        t_prev, s_prev = t, s
        t = np.minimum(t + step, tm)
    return out_hit, out_lo, out_hi, out_slo, out_steps


def _refine(scene, o, d, lo, hi, s):
    """Illinois regula falsi in float64 on brackets from the float32 march.

    Returns t, s, phi, rho, f and `ok` (False where no float64 bracket could be formed).
    """
    dx, dy, dz = (np.ascontiguousarray(d[:, k]) for k in range(3))
    n = lo.size
    s_lo, _, flo = _evaluate(scene, o, dx, dy, dz, lo, s, 2)
    s_hi, _, fhi = _evaluate(scene, o, dx, dy, dz, hi, s_lo, 2)
    # float32 rounding (~1e-3 mm) can put an end on the wrong side: move it out a little.
    for _ in range(8):
        bad_lo = flo <= 0
        bad_hi = fhi > 0
        if not (bad_lo.any() or bad_hi.any()):
            break
        if bad_lo.any():
            b = np.nonzero(bad_lo)[0]
            hi[b], fhi[b], s_hi[b] = lo[b], flo[b], s_lo[b]
            lo[b] = np.maximum(lo[b] - 0.02, 0.0)
            s_lo[b], _, flo[b] = _evaluate(scene, o, dx[b], dy[b], dz[b], lo[b], s_lo[b], 3)
        if bad_hi.any():
            b = np.nonzero(bad_hi & ~bad_lo)[0]
            lo[b], flo[b], s_lo[b] = hi[b], fhi[b], s_hi[b]
            hi[b] = hi[b] + 0.02
            s_hi[b], _, fhi[b] = _evaluate(scene, o, dx[b], dy[b], dz[b], hi[b], s_hi[b], 3)
    ok = (flo > 0) & (fhi <= 0)
    t_best = np.where(ok, hi, lo)
    f_best = fhi.copy()
    s_best = s_hi.copy()
    active = np.nonzero(ok)[0]
    side = np.zeros(n, dtype=np.int8)  # which end was replaced last (for the Illinois halving)
    for _ in range(_REFINE_ITERS):
        if not active.size:
            break
        a, b, fa, fb = lo[active], hi[active], flo[active], fhi[active]
        denom = fa - fb  # > 0
        tm = a + fa * (b - a) / denom
        stuck = ~((tm > a) & (tm < b))
        tm = np.where(stuck, 0.5 * (a + b), tm)
        sm, _, fm = _evaluate(scene, o, dx[active], dy[active], dz[active], tm, s_best[active], 2)
        pos = fm > 0
        sd = side[active]
        new_lo = np.where(pos, tm, a)
        new_hi = np.where(pos, b, tm)
        # Illinois: when the same end survives twice, halve its f so the next point moves toward it.
        new_flo = np.where(pos, fm, np.where(sd == -1, 0.5 * fa, fa))
        new_fhi = np.where(pos, np.where(sd == 1, 0.5 * fb, fb), fm)
        side[active] = np.where(pos, 1, -1)
        lo[active], hi[active], flo[active], fhi[active] = new_lo, new_hi, new_flo, new_fhi
        t_best[active], f_best[active], s_best[active] = tm, fm, sm
        conv = (new_hi - new_lo < _T_TOL) | (np.abs(fm) < _F_TOL)
        active = active[~conv]
    s_fin, geo, f_fin = _evaluate(scene, o, dx, dy, dz, t_best, s_best, 3)
    phi = np.arctan2(geo["sin"], geo["cos"])
    return t_best, s_fin, phi, geo["rho"], f_fin, ok
