"""Image-space kernels of the fast renderer (fast.py), numba: projecting points through a
lens's lookup table, rasterising the wall's mesh, fold edges and the display encoding.

Each is a loop over points, triangles or pixels: `project_points` projects through
fast_mesh._Lens's table (bilinear, error ~1e-3 px; `to_chart` then `chart_to_pixel`);
`raster` finds the nearest triangle at each pixel centre (a tie in distance goes to the lower
triangle index), or only the nearest distance; `fold_edges` is edges.fold_edge_map (the
same labels, tested equal) and `encode` render._encode (the gamma power through a table over
the mantissa and one over the octave, both read off the value's bits: relative error < 1e-7,
i.e. < 3e-5 of an 8-bit step).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from prism.datasets.synthetic.edges import JUMP, MIN_FOLD_HEIGHT_MM, MIN_FOLD_LIFT_MM, MIN_JUMP_MM
from prism.datasets.synthetic.jit_scene import INLINE, JIT, unmanaged

_CELL_BITS = 11
_GAMMA_CELLS = 1 << _CELL_BITS  # table cells over a mantissa octave [1, 2)
_GAMMA_OCTAVES = 64  # values below 2^-64 encode as 0 (255 * 2^(-64/2.2) < 1e-6)


@nb.njit(**INLINE)
def to_chart(scale, sig_max, x, y, z):
    """Table cell coordinates (gx, gy) over the stereographic chart (fast_mesh._Lens) of the
    direction (x, y, z) (camera frame, any length); NaN where the chart has none."""
    den = math.sqrt(x * x + y * y + z * z) + z
    inv = scale / den if den > 0.0 else np.nan
    return x * inv + sig_max * scale, y * inv + sig_max * scale


@nb.njit(**INLINE)
def chart_to_pixel(lut, gx, gy):
    """u, v (pixels) at the table cell coordinates (gx, gy) of the chart (`to_chart`); NaN
    outside the table (or for NaN). lut (n + 1, n + 1, 2): u and v side by side, so a lookup's
    eight values lie in two runs of 32 bytes (one cache line each, mostly), not four."""
    n = lut.shape[0] - 1
    if not (gx >= 0.0 and gx < n and gy >= 0.0 and gy < n):
        return np.nan, np.nan
    ix, iy = int(gx), int(gy)
    fx, fy = gx - ix, gy - iy
    a, b, c, d = lut[iy, ix, 0], lut[iy, ix + 1, 0], lut[iy + 1, ix, 0], lut[iy + 1, ix + 1, 0]
    top = a + fx * (b - a)
    u = top + fy * (c + fx * (d - c) - top)
    a, b, c, d = lut[iy, ix, 1], lut[iy, ix + 1, 1], lut[iy + 1, ix, 1], lut[iy + 1, ix + 1, 1]
    top = a + fx * (b - a)
    v = top + fy * (c + fx * (d - c) - top)
    return u, v


@intrinsic
def _prefetch(typingctx, arr, i, j):
    """Ask the processor to fetch arr[i, j] (arr[i, j, 0] for a 3-D array; indices in range)
    into its caches (llvm.prefetch: no fault, no wait)."""
    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        index = [args[1], args[2]] + [context.get_constant(types.intp, 0)] * (aryty.ndim - 2)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, index, wraparound=False)
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        # read, keep in all cache levels, data
        builder.call(fn, [builder.bitcast(ptr, i8p), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()
    return types.void(arr, i, j), codegen


@nb.njit(**INLINE)
def _cell(g, n):
    """The table row or column of chart coordinate g for a prefetch (0 outside [0, n) or NaN)."""
    return int(g) if (g >= 0.0 and g < n) else 0


_AHEAD = 16  # points between a lookup's prefetch and the lookup


@nb.njit(**JIT)
def project_points(lut, scale, sig_max, pts, grads, centre, rot, shift, zoom, uv, dist, front):
    """Project world points pts (m, 3) seen from `centre` (3,) with camera-to-world rotation
    `rot` into uv (m, 2) pixels (then x zoom + shift: a grid around the image), their
    distances from the centre into dist (m,), and into front (m,) bool whether the gradient
    grads (m, 3) there faces the centre (grad . (p - centre) < 0).

    Two passes: the chart coordinates of every point first (kept in uv), then the table
    lookups, each point's four cells prefetched _AHEAD points before. The table (4 MB) is out
    of L2: the lookups of one pass took 70 ns a point, waiting on memory in turn."""
    lut = unmanaged(lut)
    m, n = pts.shape[0], lut.shape[0] - 1
    for k in range(m):
        wx, wy, wz = pts[k, 0] - centre[0], pts[k, 1] - centre[1], pts[k, 2] - centre[2]
        x = wx * rot[0, 0] + wy * rot[1, 0] + wz * rot[2, 0]
        y = wx * rot[0, 1] + wy * rot[1, 1] + wz * rot[2, 1]
        z = wx * rot[0, 2] + wy * rot[1, 2] + wz * rot[2, 2]
        uv[k, 0], uv[k, 1] = to_chart(scale, sig_max, x, y, z)
        dist[k] = math.sqrt(wx * wx + wy * wy + wz * wz)
        front[k] = grads[k, 0] * wx + grads[k, 1] * wy + grads[k, 2] * wz < 0.0
    for k in range(m):
        j = min(k + _AHEAD, m - 1)
        ix, iy = _cell(uv[j, 0], n), _cell(uv[j, 1], n)
        _prefetch(lut, iy, ix)
        _prefetch(lut, iy + 1, ix)
        u, v = chart_to_pixel(lut, uv[k, 0], uv[k, 1])
        uv[k, 0] = (u + 0.5) * zoom - 0.5 + shift[0]
        uv[k, 1] = (v + 0.5) * zoom - 0.5 + shift[1]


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


_SLACK = 1e-7  # px: a pixel centre this near a triangle's edge counts as inside it


@nb.njit(**INLINE)
def _triangle(uv, dist, tris, k, win_x, win_y, width, height):
    """Triangle k's setup for `raster`: (ok, lo_x, hi_x, lo_y, hi_y, a1, b1, c1, a2, b2, c2,
    ad, bd, cd). Its pixel centres lie in columns lo_x..hi_x, rows lo_y..hi_y (clipped to the
    window of columns win_x..win_x + width - 1 and rows win_y..win_y + height - 1; ok False: none, or
    degenerate, or a vertex NaN); the barycentric weights of vertices 1 and 2 and the distance
    are affine in the pixel (x, y): l = a x + b y + c."""
    i0, i1, i2 = tris[k, 0], tris[k, 1], tris[k, 2]
    x0, y0, x1, y1, x2, y2 = uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    # Early outs before the setup: a third of a frame's triangles are off the grid or NaN.
    if not (abs(area) > 1e-12 and math.isfinite(area)):
        return False, 0, -1, 0, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    lo_x = max(math.ceil(min(x0, x1, x2) - _SLACK), float(win_x))
    hi_x = min(math.floor(max(x0, x1, x2) + _SLACK), win_x + width - 1.0)
    lo_y = max(math.ceil(min(y0, y1, y2)), float(win_y))
    hi_y = min(math.floor(max(y0, y1, y2)), win_y + height - 1.0)
    if lo_x > hi_x or lo_y > hi_y:
        return False, 0, -1, 0, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / area
    a1, b1 = (y2 - y0) * inv, -(x2 - x0) * inv
    c1 = -(a1 * x0 + b1 * y0)
    a2, b2 = -(y1 - y0) * inv, (x1 - x0) * inv
    c2 = -(a2 * x0 + b2 * y0)
    d0 = dist[i0]
    e1, e2 = dist[i1] - d0, dist[i2] - d0
    ad, bd, cd = a1 * e1 + a2 * e2, b1 * e1 + b2 * e2, d0 + c1 * e1 + c2 * e2
    return True, int(lo_x), int(hi_x), int(lo_y), int(hi_y), a1, b1, c1, a2, b2, c2, ad, bd, cd


@nb.njit(**INLINE)
def _box_depth(zbuf, lo_x, hi_x, lo_y, hi_y, win_x, win_y, width, a1, b1, c1, a2, b2, c2, ad, bd, cd):
    """A triangle's distances into zbuf: every pixel of its bounding box, row by row, inside
    or not by its three edge functions, kept by a min. No branch in a row (a triangle of the
    occlusion raster covers ~6 pixels over ~4 rows: branches on the edges' spans and on the
    depth test mispredicted), and each row's terms hoisted (the flattened box loop spilled
    them): 4.8 -> 3.6 ms a frame's 540x432 grid, measured, the same distances. With winners
    to store too this loop is slower than the row spans."""
    a0, b0, c0 = -a1 - a2, -b1 - b2, 1.0 - c1 - c2
    # Inside: l >= -|a| _SLACK for all three, the centre within _SLACK px (along the row) of
    # each edge's inside; the slack goes into the constant terms.
    c0, c1, c2 = c0 + abs(a0) * _SLACK, c1 + abs(a1) * _SLACK, c2 + abs(a2) * _SLACK
    for py in range(lo_y, hi_y + 1):
        fy = float(py)
        r0, r1, r2, rd = b0 * fy + c0, b1 * fy + c1, b2 * fy + c2, bd * fy + cd
        row = (py - win_y) * width - win_x
        fx = float(lo_x)
        for px in range(lo_x, hi_x + 1):
            inside = min(a0 * fx + r0, a1 * fx + r1, a2 * fx + r2) >= 0.0
            d = ad * fx + rd
            zbuf[row + px] = min(zbuf[row + px], d if inside & (d > 0.0) else np.inf)
            fx += 1.0


@nb.njit(**JIT)
def raster(uv, dist, front, tris, use, width, height, zbuf, win, bary, window=(0, 0)):
    """Nearest triangle at every pixel centre of a (height, width) grid.

    uv (n, 2) vertex pixels (NaN: unusable), dist (n,) their distances (the depth test's key),
    front (n,) bool whether each vertex faces the camera (project_points), tris (m, 3), use
    (m,) bool triangles that may be drawn: those with a vertex in front are. Fills zbuf (H*W,)
    with the interpolated distance (inf: none), win (H*W,) with the winner (-1: none) and bary
    (H*W, 2) with its barycentric weights of vertices 1 and 2; win and bary empty (size 0):
    the distances only (the occlusion raster: its 2.25x larger grid's winners were 5 MB
    written for nothing). A pixel centre within 1e-7 px of an edge (along its row) is inside:
    a centre on an edge shared by two triangles goes to both, the nearer (or for winners the
    lower index) wins. window (x, y): for the distances only, the grid is the (height, width)
    window at column x, row y of the pixels uv is in (the occlusion raster drawn only where
    it is read: the same pixels drawn as on the whole grid, their distances to rounding,
    within 1e-14, as fastmath lets the compiler step a row's distances from where it starts).
    """
    if win.size > 0:  # one loop each, written out: as an inlined helper, the rows ran 1.3x slower
        for k in range(tris.shape[0]):
            if not (use[k] and (front[tris[k, 0]] or front[tris[k, 1]] or front[tris[k, 2]])):
                continue
            ok, _, _, lo_y, hi_y, a1, b1, c1, a2, b2, c2, ad, bd, cd = _triangle(uv, dist, tris, k, 0, 0, width, height)
            if not ok:
                continue
            a0 = -a1 - a2
            r0, r1, r2 = _inverse(a0), _inverse(a1), _inverse(a2)
            for py in range(lo_y, hi_y + 1):  # the centres between its edges, row by row
                lo, hi = _span(a1, r1, b1, c1, py, -0.5, width - 0.5)
                lo, hi = _span(a2, r2, b2, c2, py, lo, hi)
                lo, hi = _span(a0, r0, -b1 - b2, 1.0 - c1 - c2, py, lo, hi)
                if not lo <= hi + 2e-7:
                    continue
                row = py * width
                for px in range(int(max(math.ceil(lo - _SLACK), 0.0)), int(min(math.floor(hi + _SLACK), width - 1.0)) + 1):
                    d = ad * px + bd * py + cd
                    q = row + px
                    if d > 0.0 and d < zbuf[q]:
                        zbuf[q] = d
                        win[q] = k
                        bary[q, 0] = a1 * px + b1 * py + c1
                        bary[q, 1] = a2 * px + b2 * py + c2
    else:
        wx, wy = window[0], window[1]
        for k in range(tris.shape[0]):
            if use[k] and (front[tris[k, 0]] or front[tris[k, 1]] or front[tris[k, 2]]):
                ok, lo_x, hi_x, lo_y, hi_y, a1, b1, c1, a2, b2, c2, ad, bd, cd = _triangle(uv, dist, tris, k, wx, wy,
                                                                                        width, height)
                if ok:
                    _box_depth(zbuf, lo_x, hi_x, lo_y, hi_y, wx, wy, width, a1, b1, c1, a2, b2, c2, ad, bd, cd)


@nb.njit(**INLINE)
def corner_cell(width, height, qx, qy):
    """The first of the four pixel centres of a (height, width) grid around (qx, qy): column
    floor(qx), row floor(qy), the last column and row clamped one back; (-1, -1) outside the
    grid (or NaN)."""
    if not (qx >= 0.0 and qx <= width - 1 and qy >= 0.0 and qy <= height - 1):
        return -1, -1
    return min(int(math.floor(qx)), width - 2), min(int(math.floor(qy)), height - 2)


@nb.njit(**INLINE)
def corners_in(zbuf, width, height, win_x, win_y, win_w, qx, qy):
    """`corners` of a (height, width) grid of which zbuf holds the window of win_w columns
    from column win_x, row win_y (it must hold the four centres read: `corner_cell`)."""
    fx0, fy0 = corner_cell(width, height, qx, qy)
    if fx0 < 0:
        return np.inf, np.inf, np.inf, np.inf, 0.0, 0.0
    q = (fy0 - win_y) * win_w + fx0 - win_x
    return zbuf[q], zbuf[q + 1], zbuf[q + win_w], zbuf[q + win_w + 1], qx - fx0, qy - fy0


@nb.njit(**INLINE)
def corners(zbuf, width, height, qx, qy):
    """zbuf's four pixel centres around (qx, qy) and the offsets from the first:
    (z00, z01, z10, z11, fx, fy), z_yx at column floor(qx) + x, row floor(qy) + y (the last
    column and row clamped one back: fx, fy in [0, 1]); all inf (offsets 0) outside the grid."""
    return corners_in(zbuf, width, height, 0, 0, width, qx, qy)


@nb.njit(**INLINE)
def nearest(z00, z01, z10, z11):
    """The smallest of `corners`' four distances (inf where outside the grid)."""
    return min(min(z00, z01), min(z10, z11))


@nb.njit(**INLINE)
def far_and_bilinear(z00, z01, z10, z11, fx, fy):
    """The largest of `corners`' four distances (at least 0) and their bilinear blend at the
    offsets fx, fy (inf or NaN where a corner is inf: 0 x inf, outside the grid too)."""
    far = max(max(max(0.0, z00), z01), max(z10, z11))
    bil = (1.0 - fx) * (1.0 - fy) * z00
    bil += fx * (1.0 - fy) * z01
    bil += (1.0 - fx) * fy * z10
    bil += fx * fy * z11
    return far, bil


@nb.njit(**INLINE)
def around(zbuf, width, height, qx, qy):
    """(nearest, farthest, bilinear) distance of zbuf's four pixel centres around (qx, qy)
    (inf where outside the grid): `corners`, `nearest`, `far_and_bilinear`."""
    if not (qx >= 0.0 and qx <= width - 1 and qy >= 0.0 and qy <= height - 1):
        return np.inf, np.inf, np.inf  # (the blend of four inf corners would be NaN: 0 x inf)
    z00, z01, z10, z11, fx, fy = corners(zbuf, width, height, qx, qy)
    far, bil = far_and_bilinear(z00, z01, z10, z11, fx, fy)
    return nearest(z00, z01, z10, z11), far, bil


@nb.njit(**INLINE)
def _edge_pair(t, valid, in_field, rays, fid, x, height, lift, out, r, c, rb, cb):
    """edges.fold_edge_map's rule for the neighbours (r, c) and (rb, cb), into out."""
    if not in_field[rb, cb]:
        return
    va, vb = valid[r, c], valid[rb, cb]
    if not (va or vb):
        return
    ta = t[r, c] if va else np.inf
    tb = t[rb, cb] if vb else np.inf
    gap = abs(ta - tb)
    # A jump needs gap > max(MIN_JUMP_MM, JUMP min(ta, tb) ang): below MIN_JUMP_MM (most
    # neighbours) the angle between the rays (three loads each, a square root) is not needed.
    jump = False
    if gap > MIN_JUMP_MM:
        ang = 0.0
        for k in range(3):
            dd = rays[r, c, k] - rays[rb, cb, k]
            ang += dd * dd
        ang = math.sqrt(ang)
        if not math.isfinite(ang):
            ang = 0.0
        jump = gap > max(MIN_JUMP_MM, JUMP * min(ta, tb) * ang)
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


@nb.njit(**JIT)
def fold_edges(t, valid, in_field, rays, fid, x, height, lift, out):
    """edges.fold_edge_map into out (H, W) uint8 (same arguments, same rule): each pixel
    against its neighbours below and to the right."""
    h, w = t.shape
    t, valid, in_field, rays, fid = unmanaged(t), unmanaged(valid), unmanaged(in_field), unmanaged(rays), unmanaged(fid)
    x, height, lift, out = unmanaged(x), unmanaged(height), unmanaged(lift), unmanaged(out)
    for r in range(h):
        for c in range(w):
            if not in_field[r, c]:
                continue
            if r + 1 < h:
                _edge_pair(t, valid, in_field, rays, fid, x, height, lift, out, r, c, r + 1, c)
            if c + 1 < w:
                _edge_pair(t, valid, in_field, rays, fid, x, height, lift, out, r, c, r, c + 1)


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
    array for none), black outside the field. linear (H, W, 3), noise and out C-contiguous.

    Row by row in two loops: the gamma's table lookups, then the noise, rounding and
    clipping, a loop without lookups or calls that the compiler vectorises (its square
    roots four at a time; 2.75 -> 2.33 ms a 360x288 frame)."""
    h, w = in_field.shape
    table = unmanaged(table)
    # vig * exposure = exposure - fall * (du^2 + dv^2): no division per pixel.
    fall = exposure * vignetting / (0.25 * (w * w + h * h))
    read2, shot2 = read * read, shot * shot
    lin, rgb = linear.reshape(h, 3 * w), out.reshape(h, 3 * w)
    noisy = noise.size > 0
    normals = noise.reshape(h, 3 * w) if noisy else np.zeros((1, 3 * w))  # no noise: one row of 0
    value = np.empty(3 * w)
    for r in range(h):
        dv = r - (h - 1) / 2.0
        for c in range(w):
            du = c - (w - 1) / 2.0
            gain = exposure - fall * (du * du + dv * dv)
            for k in range(3):
                value[3 * c + k] = 255.0 * _gamma(lin[r, 3 * c + k] * gain, table)
        row = r if noisy else 0
        for j in range(3 * w):
            v = value[j] + math.sqrt(read2 + shot2 * value[j]) * normals[row, j]
            rgb[r, j] = np.uint8(min(max(np.rint(v), 0.0), 255.0))
        for c in range(w):
            if not in_field[r, c]:
                rgb[r, 3 * c] = rgb[r, 3 * c + 1] = rgb[r, 3 * c + 2] = 0
