"""The shading pass of the fast renderer (fast.py), numba: each hit pixel's image formation
(render._light), texture (jit_texture.albedo_wet_block), z-depth, camera-frame normal and fold
coordinates (scene._fold_info), from the hit that jit_pixels.trace_pixels (or
jit_march.settle) found.

The hits go through in blocks of `BLOCK` pixels, each step of the shading a loop of its own
over the block's rows (structure of arrays, all in L1): gather the hits' t, s, state and
rays; the geometry (ray direction, cos, falloff, phi); the shininess power; the six noise
layers and the albedo; then the fold coordinates and the writes to the images. Short loop
bodies without calls or branches let the compiler use SIMD where it can and the processor
overlap neighbouring pixels' independent chains where it cannot. The shading of a 360x288
frame (95k hits): 9.5 ms against 17.5 ms for one loop a pixel with a libm atan2 and the six
lookups one after the other (bench: the kernel alone on six captured frames, interleaved).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_scene import INLINE, JIT, _fold, unmanaged, unmanaged_scene
from prism.datasets.synthetic.jit_texture import albedo_wet_block, unmanaged_texture

BLOCK = 128  # hits a block: 33 rows of 128 float64 (33 KB), about the 32 KB L1 data cache

# Rows of the block's scratch (ROWS, BLOCK) float64.
_T, _S, _C, _SN, _I, _NX, _NY, _NZ, _RX, _RY, _RZ = range(11)  # gathered: t, s, cos, sin phi, table index,
_PHI, _COS, _FALL, _POW, _X = range(11, 16)  # normal, ray; phi (rad), cos of incidence, falloff, cos ** n, scratch
_FOLD = 16  # the dominant fold's id, x, height, lift
_LAYERS, _ALBEDO = 20, 29  # six noise values and the noise's scratch (3); albedo r, g, b and wetness
ROWS = 33

# atan on [-0.21, 0.66]: Cephes' atan rational approximation (relative error ~1e-16).
_P0, _P1, _P2, _P3, _P4 = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
                           -1.228866684490136173410e2, -6.485021904942025371773e1)
_Q0, _Q1, _Q2, _Q3, _Q4 = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
                           4.853903996359136964868e2, 1.945506571482613964425e2)


@nb.njit(**INLINE)
def atan2(y, x):
    """math.atan2(y, x) without calls or branches (so a loop of it is SIMD code), rad.

    |error| < 1e-15 rad (tested); the sign of a zero y is not kept (atan2(-0.0, -1) gives pi,
    not -pi: the same direction, and phi feeds only periodic lookups). Reduction: the smaller
    of |x|, |y| over the larger (in [0, 1]), and above 0.66 Cephes' (q - 1) / (q + 1) with pi/4
    added, so the rational approximation only sees [-0.21, 0.66].
    """
    ax, ay = abs(x), abs(y)
    hi, lo = max(ax, ay), min(ax, ay)
    big = lo > 0.66 * hi
    num = lo - hi if big else lo
    den = max(lo + hi if big else hi, 1e-300)  # atan2(0, 0) = 0, as math's
    z = num / den
    zz = z * z
    p = (((_P0 * zz + _P1) * zz + _P2) * zz + _P3) * zz + _P4
    q = ((((zz + _Q0) * zz + _Q1) * zz + _Q2) * zz + _Q3) * zz + _Q4
    r = (0.25 * math.pi if big else 0.0) + (z + z * zz * p / q)
    r = 0.5 * math.pi - r if ay > ax else r
    r = math.pi - r if x < 0.0 else r
    return -r if y < 0.0 else r


@nb.njit(**INLINE)
def _gather(kk, n, t, s, st, rv, w):
    """The block's hits k = kk[p], p < n: their t, s, state (cos phi, sin phi, table index,
    normal) and camera-frame ray into w's rows."""
    for p in range(n):
        k = kk[p]
        w[_T, p], w[_S, p] = t[k], s[k]
        w[_C, p], w[_SN, p], w[_I, p] = st[k, 0], st[k, 1], st[k, 2]
        w[_NX, p], w[_NY, p], w[_NZ, p] = st[k, 3], st[k, 4], st[k, 5]
        w[_RX, p], w[_RY, p], w[_RZ, p] = rv[k, 0], rv[k, 1], rv[k, 2]


@nb.njit(**INLINE)
def _geometry(r, light_mm, n, w):
    """phi, the cosine of incidence (the world ray r @ ray against the normal) and the light's
    falloff (light_mm / t)^2 of the block's n hits."""
    for p in range(n):
        rx, ry, rz = w[_RX, p], w[_RY, p], w[_RZ, p]
        dx = r[0, 0] * rx + r[0, 1] * ry + r[0, 2] * rz
        dy = r[1, 0] * rx + r[1, 1] * ry + r[1, 2] * rz
        dz = r[2, 0] * rx + r[2, 1] * ry + r[2, 2] * rz
        w[_COS, p] = min(max(-(w[_NX, p] * dx + w[_NY, p] * dy + w[_NZ, p] * dz), 0.0), 1.0)
        f = light_mm / w[_T, p]
        w[_FALL, p] = f * f
        w[_PHI, p] = atan2(w[_SN, p], w[_C, p])


@nb.njit(**INLINE)
def _power(shininess, whole, n, w):
    """w[_POW] = w[_COS] ** shininess for the block's n hits. A whole shininess up to 1024
    (`whole`) by repeated squaring, bit by bit of the exponent over the whole block (the same
    products for every pixel: loops without branches); any other by pow."""
    if not whole:
        for p in range(n):
            w[_POW, p] = w[_COS, p] ** shininess
        return
    for p in range(n):
        w[_POW, p] = 1.0
        w[_X, p] = w[_COS, p]
    k = int(shininess)
    while k:
        if k & 1:
            for p in range(n):
                w[_POW, p] *= w[_X, p]
        k >>= 1
        if k:
            for p in range(n):
                w[_X, p] *= w[_X, p]


@nb.njit(**INLINE)
def _folds(folds, fold_next, n, w):
    """The dominant fold (scene._fold_info, jit_scene.fold_info) at the block's n hits: its
    id, x, height and lift, the two candidates side by side and the winner by selects."""
    for p in range(n):
        j = fold_next[int(w[_I, p])]
        s, c, sn = w[_S, p], w[_C, p], w[_SN, p]
        a0, x0 = _fold(folds, j - 1, s, c, sn)
        a1, x1 = _fold(folds, j, s, c, sn)
        h0 = folds[j - 1, 1] * a0 * a0 * (3.0 - 2.0 * a0)
        h1 = folds[j, 1] * a1 * a1 * (3.0 - 2.0 * a1)
        y0 = max(1.0 - x0 * x0 * (1.0 / 9.0), 0.0)
        y1 = max(1.0 - x1 * x1 * (1.0 / 9.0), 0.0)
        lift0, lift1 = h0 * y0 * y0 * y0, h1 * y1 * y1 * y1
        second = lift1 > lift0  # a tie keeps the first, as fold_info
        w[_FOLD, p] = j if second else j - 1
        w[_FOLD + 1, p] = x1 if second else x0
        w[_FOLD + 2, p] = h1 if second else h0
        w[_FOLD + 3, p] = lift1 if second else lift0


@nb.njit(**INLINE)
def _write(r, lt, pix, kk, n, w, o32, o64, v32, lin, fid):
    """The block's outputs at pixels q = pix[kk[p]] (the images of `shade_pixels`)."""
    for p in range(n):
        q = pix[kk[p]]
        t, cos, fall = w[_T, p], w[_COS, p], w[_FALL, p]
        shading = min(max(cos * fall, 0.0), 1.0)
        spec = min(max(lt[4] * w[_ALBEDO + 3, p] * w[_POW, p] * fall, 0.0), 1.0)
        ar, ag, ab = w[_ALBEDO, p], w[_ALBEDO + 1, p], w[_ALBEDO + 2, p]
        o32[0, q] = t * w[_RZ, p]
        o32[1, q] = shading
        o32[2, q] = spec
        v32[0, q, 0], v32[0, q, 1], v32[0, q, 2] = ar, ag, ab
        nx, ny, nz = w[_NX, p], w[_NY, p], w[_NZ, p]
        for j in range(3):
            v32[1, q, j] = nx * r[0, j] + ny * r[1, j] + nz * r[2, j]
        lin[q, 0] = ar * lt[1] * shading + spec
        lin[q, 1] = ag * lt[2] * shading + spec
        lin[q, 2] = ab * lt[3] * shading + spec
        fid[q] = int(w[_FOLD, p])
        o64[0, q], o64[1, q], o64[2, q], o64[3, q] = t, w[_FOLD + 1, p], w[_FOLD + 2, p], w[_FOLD + 3, p]


@nb.njit(**JIT)
def shade_pixels(tabs, tex, rot, rays, pix, status, t, s, state, light, out32, out64, vec32, linear, fold_id):
    """Shade the hits (status 1) of `trace_pixels` (and of jit_march.settle) from their t, s
    and state (see trace_pixels; the same arguments). tex: jit_texture.texture_tables; light
    (6,): light_mm, light RGB (3), specular k_s, shininess. Writes the flat images at pix:
    out32 (3, H*W) float32 z-depth, shading, specular; out64 (4, H*W) float64 t, fold x, fold
    height, fold lift; vec32 (2, H*W, 3) float32 albedo and camera-frame normal; linear
    (H*W, 3) float64 linear RGB; fold_id (H*W,) int64.

    In blocks of BLOCK hits (module doc). A pass of its own, after Newton's method for every
    pixel.
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    texv = unmanaged_texture(tex)
    r, rv, st = unmanaged(rot), unmanaged(rays), unmanaged(state)
    lt, o32, o64, v32, lin, fid = unmanaged(light), unmanaged(out32), unmanaged(out64), unmanaged(vec32), \
        unmanaged(linear), unmanaged(fold_id)
    w = np.empty((ROWS, BLOCK))  # (helpers get these once a block: their reference counts cost nothing)
    kk = np.empty(BLOCK, dtype=np.int64)
    shininess = lt[5]
    whole = shininess == math.floor(shininess) and 0.0 <= shininess <= 1024.0
    m = rv.shape[0]
    k = 0
    while k < m:
        n = 0
        while k < m and n < BLOCK:  # the next BLOCK hits, without a branch on status
            kk[n] = k
            n += status[k] == 1
            k += 1
        _gather(kk, n, t, s, st, rv, w)
        _geometry(r, lt[0], n, w)
        _power(shininess, whole, n, w)
        albedo_wet_block(texv, w[_S], w[_PHI], n, w[_LAYERS:_ALBEDO], w[_ALBEDO:_ALBEDO + 4])
        _folds(folds, fold_next, n, w)
        _write(r, lt, pix, kk, n, w, o32, o64, v32, lin, fid)
