"""The procedural colon's geometry as compiled per-point kernels (numba), for the fast
renderer (fast.py); its texture is jit_texture.py, the shading jit_shade.py.

Every formula is the one in scene.py (tube coordinates by Newton's method on
(p - c(s)) . T(s) = 0, the wall radius r(s, phi) with its folds and polyps, f = r - rho),
written for one point at a time so that a whole frame's pixels go through one loop without
temporary arrays. Two differences, both far below the agreement tests' tolerances: the
gradient of f uses the analytic derivatives of r, not the reference's central differences
(they agree to 2e-5 of |grad f| except where a difference straddles a table sample, tested),
and a float64 sum is ordered differently here and there.

The scene is packed once (`scene_tables`, cached on the scene object) into:
    cl: (n, 30) float64 per centreline sample: c, dc, T, dT, N, dN, B, dB (3 each), then
        R, dR, a3c, da3c, a3s, da3s (the "d" columns: difference to the next sample);
    folds (k, 9), fold_next (n,), polyps (m, 6), polyp_near (n,): the scene's own arrays,
        with the fold widths replaced by their inverses (column 2);
    geo: (ds_mm, n, 1 / ds_mm) as float64.
Compiled with cache=True: the first process to use a kernel compiles it into __pycache__
(all the renderer's kernels: 34 CPU-seconds on an idle 2-core AMD EPYC Zen 5 VM, once per
machine; fast.warm_up spreads them over two processes, jit_warm.py), later processes load it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba.core import cgutils, types
from numba.extending import intrinsic

from prism.datasets.synthetic.scene import ColonScene

# fastmath without "nnan" and "ninf": the kernels test for NaN and infinity (math.isfinite,
# `not x < y` on purpose), which those flags would let LLVM fold away. The rest (fused
# multiply-add, reciprocals, reassociation) took the kernels of a 360x288 frame from 32.0 to
# 26.6 ms (encode 3.8 -> 1.8, the shading 7.4 -> 6.4; bench/RESULTS.md "synth renderers").
PRECISE = dict(cache=True, nogil=True, error_model="numpy")
JIT = dict(PRECISE, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
# Helpers called per point are inlined by numba (LLVM leaves them as calls that pass every
# array as a 7-word struct through memory: measured, more than the arithmetic).
INLINE = dict(JIT, inline="always")


@intrinsic
def _address(typingctx, src):
    """The integer address src as a void pointer (for `unmanaged`)."""
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)
    return types.voidptr(src), codegen


@nb.njit(**JIT)
def unmanaged(a):
    """A view of array `a` that numba does not reference-count.

    Every kernel passes its arrays through this before its loops: passing a managed array to
    a helper costs an atomic increment and decrement of its count, and those serialise the
    processor's pipeline (measured: an evaluation of f took ~100 ns instead of ~50). The view
    is only valid while `a` is alive, which the kernel's own argument guarantees.
    """
    return nb.carray(_address(a.ctypes.data), a.shape, a.dtype)


@nb.njit(**JIT)
def unmanaged_scene(tabs):
    """`scene_tables`' arrays as unmanaged views (see `unmanaged`)."""
    cl, folds, fold_next, polyps, polyp_near, geo = tabs
    return (unmanaged(cl), unmanaged(folds), unmanaged(fold_next), unmanaged(polyps), unmanaged(polyp_near),
            unmanaged(geo))


def scene_tables(scene: ColonScene) -> tuple:
    """The scene's tables for the kernels (see module doc), built once per scene."""
    cached = scene.__dict__.get("_jit_tables")
    if cached is not None:
        return cached
    n = scene.n_samples
    cl = np.zeros((n, 30))
    for k, arr in enumerate((scene.centre, scene.tangent, scene.normal, scene.binormal)):
        cl[:, 6 * k:6 * k + 3] = arr
        cl[:, 6 * k + 3:6 * k + 6] = np.diff(arr, axis=0, append=arr[-1:])
    for k, arr in enumerate((scene.radius, scene.tri[:, 0], scene.tri[:, 1])):
        cl[:, 24 + 2 * k] = arr
        cl[:, 25 + 2 * k] = np.diff(arr, append=arr[-1:])
    folds = scene.folds.copy()
    folds[:, 2] = 1.0 / folds[:, 2]
    tabs = (np.ascontiguousarray(cl), np.ascontiguousarray(folds), scene.fold_next.astype(np.int64),
            np.ascontiguousarray(scene.polyps), scene.polyp_near.astype(np.int64),
            np.array([scene.ds_mm, float(n), 1.0 / scene.ds_mm]))
    object.__setattr__(scene, "_jit_tables", tabs)
    return tabs


# ---------------------------------------------------------------- geometry of one point
# The tables go to these helpers as separate arrays and small results come back as tuples of
# floats: a tuple of arrays unpacked, or a scratch array sliced, per call costs atomic
# reference counts (~100 ns a point, measured), more than the arithmetic.
@nb.njit(**INLINE)
def index(s, geo):
    """Table index i and fraction u of arc length s (scene._index)."""
    f = s * geo[2]
    top = geo[1] - 2.0
    if f < 0.0:
        f = 0.0
    elif f > top:
        f = top
    i = int(math.floor(f))
    return i, f - i


@nb.njit(**INLINE)
def newton_s(cl, geo, px, py, pz, s, iters):
    """Arc length of the centreline point closest to p, from s (scene._newton_s)."""
    s_max = (geo[1] - 1.0) * geo[0]
    inv_ds = geo[2]
    for _ in range(iters):
        i, u = index(s, geo)
        qx = px - (cl[i, 0] + u * cl[i, 3])
        qy = py - (cl[i, 1] + u * cl[i, 4])
        qz = pz - (cl[i, 2] + u * cl[i, 5])
        tx = cl[i, 6] + u * cl[i, 9]
        ty = cl[i, 7] + u * cl[i, 10]
        tz = cl[i, 8] + u * cl[i, 11]
        g = qx * tx + qy * ty + qz * tz
        dg = (qx * cl[i, 9] + qy * cl[i, 10] + qz * cl[i, 11] - (cl[i, 3] * tx + cl[i, 4] * ty + cl[i, 5] * tz)) * inv_ds
        step = g / min(dg, -0.2)
        step = min(max(step, -20.0), 20.0)
        s = min(max(s - step, 0.0), s_max)
    return s


@nb.njit(**INLINE)
def _fold(folds, k, s, c, sn):
    """Fold k at (s, phi): its angular envelope's argument a in [0, 1] and x (scene._fold_lift)."""
    a = min(max(((c * folds[k, 3] + sn * folds[k, 4]) - folds[k, 5]) * folds[k, 6], 0.0), 1.0)
    x = (s - folds[k, 0] - (sn * folds[k, 7] - c * folds[k, 8])) * folds[k, 2]
    return a, x


@nb.njit(**INLINE)
def tri_radius(cl, geo, c, sn, i, u):
    """The tube's radius with its three-lobed section, before folds and polyps: r, r_s, r_phi
    at phi (as cos, sin) of the table index i and fraction u (see `radius`)."""
    inv_ds = geo[2]
    c3 = c * (4.0 * c * c - 3.0)
    s3 = sn * (3.0 - 4.0 * sn * sn)
    rr = cl[i, 24] + u * cl[i, 25]
    a3c = cl[i, 26] + u * cl[i, 27]
    a3s = cl[i, 28] + u * cl[i, 29]
    tri = 1.0 + a3c * c3 + a3s * s3
    r = rr * tri
    r_s = cl[i, 25] * inv_ds * tri + rr * (cl[i, 27] * inv_ds * c3 + cl[i, 29] * inv_ds * s3)
    r_p = 3.0 * rr * (a3s * c3 - a3c * s3)
    return r, r_s, r_p


@nb.njit(**INLINE)
def less_folds(folds, fold_next, s, c, sn, i, r, r_s, r_p):
    """(r, r_s, r_phi) less the two folds around table index i at (s, phi) (see `radius`)."""
    j = fold_next[i]
    for k in range(j - 1, j + 1):
        a, x = _fold(folds, k, s, c, sn)
        y = 1.0 - x * x * (1.0 / 9.0)
        if y <= 0.0 or a == 0.0:
            continue
        h, inv_w = folds[k, 1], folds[k, 2]
        env = a * a * (3.0 - 2.0 * a)
        r -= h * env * (y * y * y)
        dp = 3.0 * y * y * (-2.0 / 9.0) * x
        denv = 6.0 * a * (1.0 - a) * folds[k, 6] * (c * folds[k, 4] - sn * folds[k, 3])
        r_s -= h * env * dp * inv_w
        r_p -= h * (denv * y * y * y - env * dp * (c * folds[k, 7] + sn * folds[k, 8]) * inv_w)
    return r, r_s, r_p


@nb.njit(**INLINE)
def less_polyp(polyps, polyp_near, s, c, sn, i, r, r_s, r_p):
    """(r, r_s, r_phi) less the polyp nearest table index i at (s, phi) (see `radius`)."""
    p = polyp_near[i]
    ds = s - polyps[p, 0]
    rp2 = polyps[p, 5] * polyps[p, 5]
    y = 1.0 - (ds * ds + 2.0 * rp2 * (1.0 - (c * polyps[p, 1] + sn * polyps[p, 2]))) / polyps[p, 3]
    if y > 0.0:
        hgt = polyps[p, 4]
        r -= hgt * y * y
        dy = -2.0 * hgt * y / polyps[p, 3]
        r_s -= dy * 2.0 * ds
        r_p -= dy * 2.0 * rp2 * (sn * polyps[p, 1] - c * polyps[p, 2])
    return r, r_s, r_p


@nb.njit(**INLINE)
def radius(cl, folds, fold_next, polyps, polyp_near, geo, s, c, sn, i, u):
    """r(s, phi) and its partial derivatives r_s, r_phi (mm, mm/mm, mm/rad) from cos, sin of phi."""
    r, r_s, r_p = tri_radius(cl, geo, c, sn, i, u)
    r, r_s, r_p = less_folds(folds, fold_next, s, c, sn, i, r, r_s, r_p)
    return less_polyp(polyps, polyp_near, s, c, sn, i, r, r_s, r_p)


@nb.njit(**INLINE)
def tube(cl, geo, px, py, pz, s):
    """p's offset from the centreline point at arc length s and its polar coordinates in the
    (N, B) plane there: (i, u, rho, cos, sin, qx, qy, qz), i and u the table index and fraction
    of s, rho mm, phi as cos and sin, q = p - c(s) (world, mm)."""
    i, u = index(s, geo)
    qx = px - (cl[i, 0] + u * cl[i, 3])
    qy = py - (cl[i, 1] + u * cl[i, 4])
    qz = pz - (cl[i, 2] + u * cl[i, 5])
    xn = qx * (cl[i, 12] + u * cl[i, 15]) + qy * (cl[i, 13] + u * cl[i, 16]) + qz * (cl[i, 14] + u * cl[i, 17])
    yb = qx * (cl[i, 18] + u * cl[i, 21]) + qy * (cl[i, 19] + u * cl[i, 22]) + qz * (cl[i, 20] + u * cl[i, 23])
    rho = math.sqrt(xn * xn + yb * yb)
    if rho > 0.0:
        inv = 1.0 / rho
        c, sn = xn * inv, yb * inv
    else:
        c, sn = 1.0, 0.0
    return i, u, rho, c, sn, qx, qy, qz


@nb.njit(**INLINE)
def evaluate(cl, folds, fold_next, polyps, polyp_near, geo, px, py, pz, s, iters):
    """f at p (mm) after `iters` Newton steps on s from s, with what the gradient needs.

    Returns (f, s, rho, cos, sin, i, u, r_s, r_phi, qx, qy, qz): f mm, the tube coordinates
    (s, rho mm, phi as cos and sin), the table index and fraction of s, r's partial
    derivatives and q = p - c(s) (world, mm).
    """
    s = newton_s(cl, geo, px, py, pz, s, iters)
    i, u, rho, c, sn, qx, qy, qz = tube(cl, geo, px, py, pz, s)
    r, r_s, r_p = radius(cl, folds, fold_next, polyps, polyp_near, geo, s, c, sn, i, u)
    return r - rho, s, rho, c, sn, i, u, r_s, r_p, qx, qy, qz


# The same, called rather than inlined: for kernels that run on a few rays a frame, where
# another inlined copy would only add compile time (~2 s each, once per machine).
evaluate_call = nb.njit(**JIT)(evaluate.py_func)


@nb.njit(**INLINE)
def _gradient_axis(cl, i, u, k, a, b, c, sn):
    nn = cl[i, 12 + k] + u * cl[i, 15 + k]
    bb = cl[i, 18 + k] + u * cl[i, 21 + k]
    return a * (cl[i, 6 + k] + u * cl[i, 9 + k]) + b * (c * bb - sn * nn) - (c * nn + sn * bb)


@nb.njit(**INLINE)
def gradient(cl, geo, e):
    """grad f (world, into the lumen) at a point from evaluate's result e, as (gx, gy, gz)
    (scene._surface_gradient: r_s T / (1 - q . T') + r_phi e_phi / rho - e_rho)."""
    _, _, rho, c, sn, i, u, r_s, r_p, qx, qy, qz = e
    metric = 1.0 - (qx * cl[i, 9] + qy * cl[i, 10] + qz * cl[i, 11]) * geo[2]
    a = r_s / metric
    b = r_p / max(rho, 1e-9)
    return (_gradient_axis(cl, i, u, 0, a, b, c, sn), _gradient_axis(cl, i, u, 1, a, b, c, sn),
            _gradient_axis(cl, i, u, 2, a, b, c, sn))
