"""Image-space kernels of the fast renderer (fast.py), numba: projecting points through a
lens's lookup table, rasterising the wall's mesh, fold edges and the display encoding.

Each is a loop over points, triangles or pixels: `project` projects through fast_mesh._Lens's
table (bilinear, error ~1e-3 px); `raster` finds the nearest triangle at each pixel centre (a
tie in distance goes to the lower triangle index); `fold_edges` is edges.fold_edge_map (the
same labels, tested equal) and `encode` render._encode (the gamma power through a table over
the mantissa and one over the octave, both read off the value's bits: relative error < 1e-7,
i.e. < 3e-5 of an 8-bit step).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from prism.datasets.synthetic.edges import JUMP, MIN_FOLD_HEIGHT_MM, MIN_FOLD_LIFT_MM, MIN_JUMP_MM
from prism.datasets.synthetic.jit_scene import INLINE, JIT, unmanaged

_CELL_BITS = 11
_GAMMA_CELLS = 1 << _CELL_BITS  # table cells over a mantissa octave [1, 2)
_GAMMA_OCTAVES = 64  # values below 2^-64 encode as 0 (255 * 2^(-64/2.2) < 1e-6)


@nb.njit(**INLINE)
def project(lut_u, lut_v, scale, sig_max, x, y, z):
    """u, v (pixels) of the direction (x, y, z) (camera frame, any length) through the lens's
    table over the stereographic chart (fast_mesh._Lens); NaN outside the table."""
    den = math.sqrt(x * x + y * y + z * z) + z
    if not den > 0.0:
        return np.nan, np.nan
    inv = scale / den
    return chart_to_pixel(lut_u, lut_v, x * inv + sig_max * scale, y * inv + sig_max * scale)


@nb.njit(**INLINE)
def chart_to_pixel(lut_u, lut_v, gx, gy):
    """u, v (pixels) at the table cell coordinates (gx, gy) of the chart (`project`); NaN
    outside the table (or for NaN)."""
    n = lut_u.shape[0] - 1
    if not (gx >= 0.0 and gx < n and gy >= 0.0 and gy < n):
        return np.nan, np.nan
    ix, iy = int(gx), int(gy)
    fx, fy = gx - ix, gy - iy
    a, b, c, d = lut_u[iy, ix], lut_u[iy, ix + 1], lut_u[iy + 1, ix], lut_u[iy + 1, ix + 1]
    top = a + fx * (b - a)
    u = top + fy * (c + fx * (d - c) - top)
    a, b, c, d = lut_v[iy, ix], lut_v[iy, ix + 1], lut_v[iy + 1, ix], lut_v[iy + 1, ix + 1]
    top = a + fx * (b - a)
    v = top + fy * (c + fx * (d - c) - top)
    return u, v


@nb.njit(**JIT)
def project_points(lut_u, lut_v, scale, sig_max, pts, centre, rot, shift, zoom, uv, dist):
    """Project world points pts (m, 3) seen from `centre` (3,) with camera-to-world rotation
    `rot` into uv (m, 2) pixels (then x zoom + shift: a grid around the image) and their
    distances from the centre into dist (m,)."""
    lut_u, lut_v = unmanaged(lut_u), unmanaged(lut_v)
    for k in range(pts.shape[0]):
        wx, wy, wz = pts[k, 0] - centre[0], pts[k, 1] - centre[1], pts[k, 2] - centre[2]
        x = wx * rot[0, 0] + wy * rot[1, 0] + wz * rot[2, 0]
        y = wx * rot[0, 1] + wy * rot[1, 1] + wz * rot[2, 1]
        z = wx * rot[0, 2] + wy * rot[1, 2] + wz * rot[2, 2]
        u, v = project(lut_u, lut_v, scale, sig_max, x, y, z)
        uv[k, 0] = (u + 0.5) * zoom - 0.5 + shift[0]
        uv[k, 1] = (v + 0.5) * zoom - 0.5 + shift[1]
        dist[k] = math.sqrt(wx * wx + wy * wy + wz * wz)


@nb.njit(**INLINE)
def _span(a, inv_a, b, c, y, lo, hi):
    """Narrow [lo, hi] to the x where a x + b y + c >= 0 on row y (an edge's inside); inv_a is
    1 / a (computed once a triangle: a division on every row cost more than the row's pixels)."""
    rhs = -(b * y + c)
    if a > 0.0:
        lo = max(lo, rhs * inv_a)
    elif a < 0.0:
        hi = min(hi, rhs * inv_a)
    elif rhs > 0.0:
        lo = np.inf
    return lo, hi


@nb.njit(**INLINE)
def _inverse(a):
    """1 / a, 0 for a == 0 (`_span` then never uses it)."""
    return 1.0 / a if a != 0.0 else 0.0


@nb.njit(**JIT)
def raster(uv, dist, tris, use, width, height, zbuf, win, bary):
    """Nearest triangle at every pixel centre of a (height, width) grid.

    uv (n, 2) vertex pixels (NaN: unusable), dist (n,) their distances (the depth test's key),
    tris (m, 3), use (m,) bool triangles to draw. Fills zbuf (H*W,) with the interpolated
    distance (inf: none), win (H*W,) with the winner (-1: none) and bary (H*W, 2) with its
    barycentric weights of vertices 1 and 2; win and bary empty (size 0): the distances only
    (the occlusion raster: its 2.25x larger grid's winners were 5 MB written for nothing). Each triangle is scanned row by row over the
    pixel centres between its edges (1e-7 px of slack: a centre on an edge shared by two
    triangles goes to both; the nearer, or the lower index, wins).
    """
    winners = win.size > 0
    for k in range(tris.shape[0]):
        if not use[k]:
            continue
        i0, i1, i2 = tris[k, 0], tris[k, 1], tris[k, 2]
        x0, y0, x1, y1, x2, y2 = uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if not (abs(area) > 1e-12 and math.isfinite(area)):
            continue
        if max(x0, x1, x2) < 0.0 or min(x0, x1, x2) > width - 1.0:
            continue
        lo_y = max(math.ceil(min(y0, y1, y2)), 0.0)
        hi_y = min(math.floor(max(y0, y1, y2)), height - 1.0)
        if lo_y > hi_y:
            continue
        inv = 1.0 / area
        # Barycentric weights and the distance are affine in (x, y): l = a x + b y + c.
        a1, b1 = (y2 - y0) * inv, -(x2 - x0) * inv
        c1 = -(a1 * x0 + b1 * y0)
        a2, b2 = -(y1 - y0) * inv, (x1 - x0) * inv
        c2 = -(a2 * x0 + b2 * y0)
        d0 = dist[i0]
        e1, e2 = dist[i1] - d0, dist[i2] - d0
        ad, bd, cd = a1 * e1 + a2 * e2, b1 * e1 + b2 * e2, d0 + c1 * e1 + c2 * e2
        a0 = -a1 - a2
        r0, r1, r2 = _inverse(a0), _inverse(a1), _inverse(a2)
        for py in range(int(lo_y), int(hi_y) + 1):
            lo, hi = _span(a1, r1, b1, c1, py, -0.5, width - 0.5)
            lo, hi = _span(a2, r2, b2, c2, py, lo, hi)
            lo, hi = _span(a0, r0, -b1 - b2, 1.0 - c1 - c2, py, lo, hi)
            if not lo <= hi + 2e-7:
                continue
            row = py * width
            for px in range(int(max(math.ceil(lo - 1e-7), 0.0)), int(min(math.floor(hi + 1e-7), width - 1.0)) + 1):
                d = ad * px + bd * py + cd
                q = row + px
                if d > 0.0 and d < zbuf[q]:
                    zbuf[q] = d
                    if not winners:
                        continue
                    win[q] = k
                    bary[q, 0] = a1 * px + b1 * py + c1
                    bary[q, 1] = a2 * px + b2 * py + c2


@nb.njit(**INLINE)
def around(zbuf, width, height, qx, qy):
    """(nearest, farthest, bilinear) distance of zbuf's four pixel centres around (qx, qy)
    (inf where outside the grid)."""
    if not (qx >= 0.0 and qx <= width - 1 and qy >= 0.0 and qy <= height - 1):
        return np.inf, np.inf, np.inf
    fx0 = min(int(math.floor(qx)), width - 2)
    fy0 = min(int(math.floor(qy)), height - 2)
    fx, fy = qx - fx0, qy - fy0
    near, far, bil = np.inf, 0.0, 0.0
    for dy in range(2):
        for dx in range(2):
            d = zbuf[(fy0 + dy) * width + fx0 + dx]
            near = min(near, d)
            far = max(far, d)
            bil += (fx if dx else 1.0 - fx) * (fy if dy else 1.0 - fy) * d
    return near, far, bil


@nb.njit(**JIT)
def fold_edges(t, valid, in_field, rays, fid, x, height, lift, out):
    """edges.fold_edge_map into out (H, W) uint8 (same arguments, same rule)."""
    h, w = t.shape
    for r in range(h):
        for c in range(w):
            for axis in range(2):
                rb, cb = (r + 1, c) if axis == 0 else (r, c + 1)
                if rb >= h or cb >= w or not (in_field[r, c] and in_field[rb, cb]):
                    continue
                va, vb = valid[r, c], valid[rb, cb]
                if not (va or vb):
                    continue
                ta = t[r, c] if va else np.inf
                tb = t[rb, cb] if vb else np.inf
                ang = 0.0
                for k in range(3):
                    dd = rays[r, c, k] - rays[rb, cb, k]
                    ang += dd * dd
                ang = math.sqrt(ang)
                if not math.isfinite(ang):
                    ang = 0.0
                jump = abs(ta - tb) > max(MIN_JUMP_MM, JUMP * min(ta, tb) * ang)
                if jump:
                    ra, ca = (r, c) if ta <= tb else (rb, cb)
                    if valid[ra, ca] and height[ra, ca] >= MIN_FOLD_HEIGHT_MM and lift[ra, ca] >= MIN_FOLD_LIFT_MM:
                        out[ra, ca] = 1
                elif va and vb and height[r, c] >= MIN_FOLD_HEIGHT_MM and height[rb, cb] >= MIN_FOLD_HEIGHT_MM \
                        and fid[r, c] == fid[rb, cb]:
                    xa, xb = x[r, c], x[rb, cb]
                    if (xa <= 0.0 and xb > 0.0) or (xa > 0.0 and xb <= 0.0):
                        if abs(xa) <= abs(xb):
                            out[r, c] = 1
                        else:
                            out[rb, cb] = 1


def gamma_table(gamma: float) -> np.ndarray:
    """The tables of `_gamma` for x -> x^(1/gamma): (GAMMA_CELLS + 1,) values of m^(1/gamma)
    for mantissas m = 1 + i / GAMMA_CELLS on [1, 2], then (GAMMA_OCTAVES,) values of
    2^(e / gamma) for exponents e = -GAMMA_OCTAVES .. -1."""
    m = 1.0 + np.arange(_GAMMA_CELLS + 1) / _GAMMA_CELLS
    e = np.arange(-_GAMMA_OCTAVES, 0, dtype=np.float64)
    return np.concatenate([m ** (1.0 / gamma), 2.0 ** (e / gamma)])


@intrinsic
def _bits(typingctx, x):
    """The IEEE-754 bits of the float64 x as an int64 (a register move, no call)."""
    if not isinstance(x, types.Float) or x.bitwidth != 64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(x), codegen


_SMALLEST = 2.0 ** -_GAMMA_OCTAVES  # below it x^(1/gamma) < 2^(-64/2.2): encodes as 0
_BELOW_ONE = 1.0 - 2.0 ** -53


@nb.njit(**INLINE)
def _gamma(x, table):
    """x^(1/gamma) for any x (0 below 2^-64 and for NaN, 1 from 1 on): x = m 2^e read from its
    bits (mantissa m on [1, 2), e in -64..-1), the table's m^(1/gamma) (linear between cells:
    relative error < 1e-7) times its 2^(e / gamma). Selects, no branches: whether a value is
    dark or saturated is a coin flip for the branch predictor."""
    xc = min(max(x, _SMALLEST), _BELOW_ONE)
    bits = _bits(xc)
    e = (bits >> 52) - 1023
    cell = (bits >> (52 - _CELL_BITS)) & (_GAMMA_CELLS - 1)
    frac = (bits & ((1 << (52 - _CELL_BITS)) - 1)) * (1.0 / (1 << (52 - _CELL_BITS)))
    m = table[cell] + frac * (table[cell + 1] - table[cell])
    y = m * table[_GAMMA_CELLS + 1 + _GAMMA_OCTAVES + e]
    y = 1.0 if x >= 1.0 else y
    return y if x >= _SMALLEST else 0.0


@nb.njit(**JIT)
def encode(linear, in_field, vignetting, exposure, table, noise, read, shot, out):
    """render._encode into out (H, W, 3) uint8: vignetting, exposure, gamma (through
    `gamma_table`'s tables), sensor noise (noise (H, W, 3) standard normals, or an empty
    array for none), black outside the field."""
    h, w = in_field.shape
    table = unmanaged(table)
    # vig * exposure = exposure - fall * (du^2 + dv^2): no division per pixel.
    fall = exposure * vignetting / (0.25 * (w * w + h * h))
    with_noise = noise.size > 0
    read2, shot2 = read * read, shot * shot
    for r in range(h):
        dv = r - (h - 1) / 2.0
        for c in range(w):
            if not in_field[r, c]:
                out[r, c, 0] = out[r, c, 1] = out[r, c, 2] = 0
                continue
            du = c - (w - 1) / 2.0
            gain = exposure - fall * (du * du + dv * dv)
            for k in range(3):
                value = 255.0 * _gamma(linear[r, c, k] * gain, table)
                if with_noise:
                    value += math.sqrt(read2 + shot2 * value) * noise[r, c, k]
                out[r, c, k] = np.uint8(min(max(np.rint(value), 0.0), 255.0))
