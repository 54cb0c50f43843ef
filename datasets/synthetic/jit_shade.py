"""The shading pass of the fast renderer (fast.py), numba: each hit pixel's image formation
(render._light), texture (jit_texture.albedo_wet_block), z-depth, camera-frame normal and fold
coordinates (scene._fold_info), from the hit that jit_pixels.trace_pixels (or
jit_march.settle) found.

The hits go through in blocks of `BLOCK` pixels, each step of the shading a loop of its own
over the block's rows (structure of arrays, in L2): gather the hits' t, s, state and
rays; the geometry (ray direction, cos, falloff, phi); the shininess power; the six noise
layers and the albedo; then the fold coordinates and the writes to the images. Short loop
bodies without calls or branches let the compiler use SIMD where it can and the processor
overlap neighbouring pixels' independent chains where it cannot. The shading of a 360x288
frame (95k hits): 8.4 ms against 17.8 ms for one loop a pixel with a libm atan2 and the six
lookups one after the other (the kernel alone on six captured frames, interleaved; 2-core
Zen 1 VM under load).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_scene import INLINE, JIT, unmanaged, unmanaged_scene
from prism.datasets.synthetic.jit_texture import albedo_wet_block, unmanaged_texture

BLOCK = 256  # hits a block: 33 rows of 256 float64 (68 KB, in L2; measured 4% faster than 128)
# The scratch's rows are BLOCK + 8 long. Unpadded, rows 1, 2 or 4 KB apart (BLOCK 128, 256,
# 512) put every row's p-th value in the same few sets of the 8-way L1 cache, and a loop over
# many rows evicts its own data (BLOCK 512 unpadded: 40% slower, measured).
ROW = BLOCK + 8

# Rows of the block's scratch (ROWS, ROW) float64.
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
def _rotation(r):
    """The 3 x 3 matrix r's entries row by row, as floats: a loop keeps them in registers
    instead of reloading them after every store (the compiler cannot tell r from the stores'
    arrays)."""
    return r[0, 0], r[0, 1], r[0, 2], r[1, 0], r[1, 1], r[1, 2], r[2, 0], r[2, 1], r[2, 2]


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
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation(r)
    for p in range(n):
        rx, ry, rz = w[_RX, p], w[_RY, p], w[_RZ, p]
        dx = r00 * rx + r01 * ry + r02 * rz
        dy = r10 * rx + r11 * ry + r12 * rz
        dz = r20 * rx + r21 * ry + r22 * rz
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
def _fold_at(fold, s, c, sn):
    """One fold's x, height and lift at (s, phi) (scene._fold_info's candidates, the formula
    of jit_scene._fold); fold: its 9 table values as floats, so that a loop over pixels keeps
    them in registers."""
    s0, h, inv_w, cph, sph, lo, inv_range, tilt_c, tilt_s = fold
    a = min(max(((c * cph + sn * sph) - lo) * inv_range, 0.0), 1.0)
    x = (s - s0 - (sn * tilt_c - c * tilt_s)) * inv_w
    height = h * a * a * (3.0 - 2.0 * a)
    y = max(1.0 - x * x * (1.0 / 9.0), 0.0)
    return x, height, height * y * y * y


@nb.njit(**INLINE)
def _fold_row(folds, k):
    return (folds[k, 0], folds[k, 1], folds[k, 2], folds[k, 3], folds[k, 4], folds[k, 5], folds[k, 6], folds[k, 7],
            folds[k, 8])


@nb.njit(**INLINE)
def _fold_run(first, second, j, p0, m, w):
    """Hits p0 .. p0 + m - 1 (p0 unsigned: the indices are then known to be >= 0, which the
    vectoriser needs) between the same two folds j - 1 (first) and j (second): the dominant
    one's id, x, height and lift into w's rows _FOLD.. (a tie keeps the first, as
    scene._fold_info)."""
    for i in range(m):
        p = p0 + np.uint64(i)
        s, c, sn = w[_S, p], w[_C, p], w[_SN, p]
        x0, h0, lift0 = _fold_at(first, s, c, sn)
        x1, h1, lift1 = _fold_at(second, s, c, sn)
        later = lift1 > lift0
        w[_FOLD, p] = j if later else j - 1.0
        w[_FOLD + 1, p] = x1 if later else x0
        w[_FOLD + 2, p] = h1 if later else h0
        w[_FOLD + 3, p] = lift1 if later else lift0


@nb.njit(**INLINE)
def _folds(folds, fold_next, n, w, jj):
    """The dominant fold (scene._fold_info) at the block's n hits, of the two next to the
    table sample (fold_next). By runs of hits with the same two folds (~2.5 runs a 128 hits,
    ~50 hits a run), each a SIMD loop with the folds' values in registers: 1.0 ms a frame
    against 1.7 for a loop that looks them up pixel by pixel (measured)."""
    for p in range(n):
        jj[p] = fold_next[int(w[_I, p])]
    p0 = 0
    while p0 < n:
        j = jj[p0]
        p1 = p0 + 1
        while p1 < n and jj[p1] == j:
            p1 += 1
        _fold_run(_fold_row(folds, j - 1), _fold_row(folds, j), float(j), np.uint64(p0), p1 - p0, w)
        p0 = p1


@nb.njit(**INLINE)
def _write(r, lt, pix, kk, n, w, o32, o64, v32, lin, fid):
    """render._light's shading, specular term and linear RGB, the z-depth, the camera-frame
    normal and the fold coordinates of the block's n hits, written to the images of
    `shade_pixels` at pixels q = pix[kk[p]] (unsigned: no negative-index wraparound to test).
    One loop: the stores are most of its cost, and a loop of the arithmetic into rows
    first, then one of the stores, was slower (2.3 against 1.9 ms a frame, measured)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation(r)
    k_s, red, green, blue = lt[4], lt[1], lt[2], lt[3]
    for p in range(n):
        q = np.uint64(pix[kk[p]])
        t, cos, fall = w[_T, p], w[_COS, p], w[_FALL, p]
        shading = min(max(cos * fall, 0.0), 1.0)
        spec = min(max(k_s * w[_ALBEDO + 3, p] * w[_POW, p] * fall, 0.0), 1.0)
        ar, ag, ab = w[_ALBEDO, p], w[_ALBEDO + 1, p], w[_ALBEDO + 2, p]
        o32[0, q], o32[1, q], o32[2, q] = t * w[_RZ, p], shading, spec
        v32[0, q, 0], v32[0, q, 1], v32[0, q, 2] = ar, ag, ab
        nx, ny, nz = w[_NX, p], w[_NY, p], w[_NZ, p]
        v32[1, q, 0] = nx * r00 + ny * r10 + nz * r20
        v32[1, q, 1] = nx * r01 + ny * r11 + nz * r21
        v32[1, q, 2] = nx * r02 + ny * r12 + nz * r22
        lin[q, 0] = ar * red * shading + spec
        lin[q, 1] = ag * green * shading + spec
        lin[q, 2] = ab * blue * shading + spec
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
    tv, sv, px = unmanaged(t), unmanaged(s), unmanaged(pix)
    lt, o32, o64, v32, lin, fid = unmanaged(light), unmanaged(out32), unmanaged(out64), unmanaged(vec32), \
        unmanaged(linear), unmanaged(fold_id)
    w = np.empty((ROWS, ROW))  # (helpers get these once a block: their reference counts cost nothing)
    # The hits' indices unsigned (as the pixel indices in _write): no negative-index wraparound
    # to test at every lookup.
    kk, jj = np.empty(BLOCK, dtype=np.uint64), np.empty(BLOCK, dtype=np.int64)
    shininess = lt[5]
    whole = shininess == math.floor(shininess) and 0.0 <= shininess <= 1024.0
    m = rv.shape[0]
    k = 0
    while k < m:
        n = 0
        while k < m and n < BLOCK:  # the next BLOCK hits, without a branch on status
            kk[n] = np.uint64(k)
            n += status[k] == 1
            k += 1
        _gather(kk, n, tv, sv, st, rv, w)
        _geometry(r, lt[0], n, w)
        _power(shininess, whole, n, w)
        albedo_wet_block(texv, w, n, _S, _PHI, _LAYERS, _ALBEDO)
        _folds(folds, fold_next, n, w, jj)
        _write(r, lt, px, kk, n, w, o32, o64, v32, lin, fid)
