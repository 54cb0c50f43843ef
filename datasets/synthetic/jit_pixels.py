"""Per-pixel kernels of the fast renderer (fast.py), numba: each pixel's hit on the exact
surface with its shading and ground truth, and the occlusion test.

- `trace_pixels`: Newton's method along the pixel's ray on f (scene.py's definition of the
  wall), from the mesh's interpolated distance and arc length, with the exact gradient at
  every iterate. After a step e the distance left to the wall is at most
  kappa e^2 / (2 cos), kappa the wall's curvature (< KAPPA_MAX) and cos the cosine of the
  incidence; a ray is settled once that bound is below `NEWTON_ERR_MM` (1.13-1.16
  evaluations of f a pixel on three 360x288 frames with the 8-pixel mesh step: 14-17% of
  pixels need a second). A settled pixel is shaded (in a second pass) from that
  last evaluation: its normal, texture and fold coordinates are those of a point at most
  sqrt(2 NEWTON_ERR_MM / KAPPA_MAX) = 0.03 mm from the hit along the ray; its depth and light
  falloff use the final t. A ray that grazes the wall, leaves the seed's
  neighbourhood (1 mm) or does not settle in `NEWTON_ITERS` steps is left to
  jit_march.settle.
- `occluded`: whether the wall hides a point from another centre (f sampled every
  `OCC_STEP_MM` along the segment around the nearest wall the mesh shows there, less the
  samples inside the ball free of wall around the last one).

The shading of every hit is a pass of its own (jit_shade.shade_pixels).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_image import chart_to_pixel, corner_cell, corners_in, far_and_bilinear, nearest
from prism.datasets.synthetic.jit_march import free_radius
from prism.datasets.synthetic.jit_scene import (
    INLINE,
    JIT,
    gradient,
    less_folds,
    less_polyp,
    newton_s,
    tri_radius,
    tube,
    unmanaged,
    unmanaged_scene,
)

NEWTON_ERR_MM = 1e-3  # bound on the depth error a settled ray is left with
KAPPA_MAX = 2.0  # 1/mm, the largest curvature of the wall (fold crests: (2/3) h / w^2 < 2)
NEWTON_ITERS = 6
TRACE_BLOCK = 64  # pixels a block of trace_pixels' loops
OCC_BEFORE_MM = 1.0  # the window around the nearest wall seen (points by an occluder's outline)
OCC_AFTER_MM = 3.0
OCC_STEP_MM = 0.1
OCC_BLOCK = 64  # walks a block of occluded's loops


@nb.njit(**INLINE)
def _f_lanes(cl, folds, fold_next, polyps, polyp_near, geo, n, pl, sl, iters, ti, ev):
    """jit_scene.evaluate at n points at once: points pl (n, 3) mm, arc lengths sl (n,) mm
    (updated: `iters` Newton steps on s). Writes ti (n,) the table index of s and ev (n, 10)
    f, rho, cos phi, sin phi, the table fraction u, r_s, r_phi, q (3) (evaluate's values).

    A loop over the points for each part of f, each writing the next one's inputs: f at one
    point is a long chain of dependent operations, and short loops of independent
    iterations let the processor overlap several points (15.3 ms a 360x288 frame of
    trace_pixels with f in one loop a point, 12.3 with these, measured)."""
    for j in range(n):
        sl[j] = newton_s(cl, geo, pl[j, 0], pl[j, 1], pl[j, 2], sl[j], iters)
    for j in range(n):
        i, u, rho, c, sn, qx, qy, qz = tube(cl, geo, pl[j, 0], pl[j, 1], pl[j, 2], sl[j])
        ti[j] = i
        ev[j, 1], ev[j, 2], ev[j, 3], ev[j, 4] = rho, c, sn, u
        ev[j, 7], ev[j, 8], ev[j, 9] = qx, qy, qz
    for j in range(n):
        ev[j, 0], ev[j, 5], ev[j, 6] = tri_radius(cl, geo, ev[j, 2], ev[j, 3], ti[j], ev[j, 4])
    for j in range(n):
        ev[j, 0], ev[j, 5], ev[j, 6] = less_folds(folds, fold_next, sl[j], ev[j, 2], ev[j, 3], ti[j], ev[j, 0],
                                                  ev[j, 5], ev[j, 6])
    for j in range(n):
        r, r_s, r_p = less_polyp(polyps, polyp_near, sl[j], ev[j, 2], ev[j, 3], ti[j], ev[j, 0], ev[j, 5], ev[j, 6])
        ev[j, 0], ev[j, 5], ev[j, 6] = r - ev[j, 1], r_s, r_p


@nb.njit(**INLINE)
def _gradient_lanes(cl, geo, n, sl, ti, ev, gr):
    """jit_scene.gradient of the n points of `_f_lanes` (its sl, ti, ev) into gr (n, 3)."""
    for j in range(n):
        e = (ev[j, 0], sl[j], ev[j, 1], ev[j, 2], ev[j, 3], ti[j], ev[j, 4], ev[j, 5], ev[j, 6], ev[j, 7], ev[j, 8],
             ev[j, 9])
        gr[j, 0], gr[j, 1], gr[j, 2] = gradient(cl, geo, e)


@nb.njit(**INLINE)
def _seed_lanes(r, rv, pix, zb, wn, by, tr, sv, cap, max_depth, first, last, t, s, status, lane, tl, t0, sl, dl):
    """The mesh's seeds of rays first..last-1 (trace_pixels' arguments): t, s and status 2
    where there is one (else status 0 or 4), and those rays as lanes: their index lane, the
    seed's distance tl and t0 (mm) and arc length sl (mm), the world direction dl (n, 3).
    Returns their number n."""
    n = 0
    for k in range(first, last):
        q = pix[k]
        rz = rv[k, 2]
        tri = wn[q]
        if tri < 0 or cap[tri]:
            # No triangle, or the far cap: nothing nearer than the mesh's end unless it is
            # nearer than the depth cap.
            status[k] = 4 if tri < 0 or zb[q] * rz < max_depth else 0
            continue
        for j in range(3):
            dl[n, j] = r[j, 0] * rv[k, 0] + r[j, 1] * rv[k, 1] + r[j, 2] * rv[k, 2]
        l1, l2 = by[q, 0], by[q, 1]
        tk = zb[q]
        sk = (1.0 - l1 - l2) * sv[tr[tri, 0]] + l1 * sv[tr[tri, 1]] + l2 * sv[tr[tri, 2]]
        t[k], s[k] = tk, sk
        status[k] = 2
        lane[n], tl[n], t0[n], sl[n] = k, tk, tk, sk
        n += 1
    return n


@nb.njit(**INLINE)
def _step_lanes(n, lane, tl, t0, sl, dl, ti, ev, gr, rv, max_depth, t, s, state, status):
    """Newton's step on t for the n lanes of `_seed_lanes` from f (`_f_lanes`' ti, ev) and
    its gradient gr (n, 3): a settled ray's t, s, state and status (0 or 1) are written, a
    grazing or lost one is left (status 2), the others stay as lanes, moved to the front
    with their new tl and sl. Returns their number."""
    n_next = 0
    for j in range(n):
        k = lane[j]
        gx, gy, gz = gr[j, 0], gr[j, 1], gr[j, 2]
        slope = gx * dl[j, 0] + gy * dl[j, 1] + gz * dl[j, 2]
        gn = math.sqrt(gx * gx + gy * gy + gz * gz)
        if not slope < -1e-3 * gn:  # grazing or facing away: Newton is ill-conditioned
            continue
        step = ev[j, 0] / slope
        tk = tl[j] - step
        if not (math.isfinite(tk) and abs(tk - t0[j]) <= 1.0 and tk > 0.0):
            continue
        if step * step * KAPPA_MAX <= 2.0 * NEWTON_ERR_MM * (-slope / gn):
            status[k] = 0
            if tk <= max_depth / rv[k, 2]:
                status[k] = 1
                t[k], s[k] = tk, sl[j]
                state[k, 0], state[k, 1], state[k, 2] = ev[j, 2], ev[j, 3], ti[j]
                state[k, 3], state[k, 4], state[k, 5] = gx / gn, gy / gn, gz / gn
            continue
        lane[n_next], tl[n_next], t0[n_next], sl[n_next] = k, tk, t0[j], sl[j]
        for a in range(3):
            dl[n_next, a] = dl[j, a]
        n_next += 1
    return n_next


@nb.njit(**JIT)
def trace_pixels(tabs, origin, rot, rays, pix, zbuf, win, bary, tris, svals, is_cap, max_depth, t, s, state, status):
    """Seed and refine every pixel of the field (module doc).

    tabs: jit_scene.scene_tables; origin (3,) mm; rot (3, 3) camera-to-world; rays (m, 3) the
    field's unit rays (camera frame) at flat pixel indices pix (m,); zbuf, win, bary:
    jit_image.raster's output for the frame's mesh (tris (n, 3), vertex arc lengths svals,
    is_cap (n,) bool); max_depth the z-depth cap, mm.

    Writes t, s (m,) (the hit, or the mesh's seed where status is 2), status (m,) int8: 1 a
    hit; 0 no wall within the depth cap; 2 Newton's method failed near a seed; 4 no triangle
    or a cap nearer than the depth cap (no seed); and for hits state (m, 6): cos phi, sin phi,
    the table index of s, the unit normal (world), for `shade_pixels`.

    Pixels go by blocks of TRACE_BLOCK: a Newton step is taken for all the block's unsettled
    rays at once, by loops over them (`_f_lanes`).
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    o, r, rv = unmanaged(origin), unmanaged(rot), unmanaged(rays)
    zb, wn, by, tr, sv, cap = unmanaged(zbuf), unmanaged(win), unmanaged(bary), unmanaged(tris), unmanaged(svals), \
        unmanaged(is_cap)
    nb_ = TRACE_BLOCK
    lane, ti = np.empty(nb_, dtype=np.int64), np.empty(nb_, dtype=np.int64)
    tl, t0, sl, dl, pl = np.empty(nb_), np.empty(nb_), np.empty(nb_), np.empty((nb_, 3)), np.empty((nb_, 3))
    ev = np.empty((nb_, 10))  # f, rho, cos, sin, u, r_s, r_phi, q (3)
    gr = np.empty((nb_, 3))  # grad f
    m = rv.shape[0]
    for first in range(0, m, nb_):
        n = _seed_lanes(r, rv, pix, zb, wn, by, tr, sv, cap, max_depth, first, min(first + nb_, m), t, s, status, lane,
                        tl, t0, sl, dl)
        for _ in range(NEWTON_ITERS):
            for j in range(n):
                for a in range(3):
                    pl[j, a] = o[a] + tl[j] * dl[j, a]
            # the seed's s is exact at the vertices: one step on s
            _f_lanes(cl, folds, fold_next, polyps, polyp_near, geo, n, pl, sl, 1, ti, ev)
            _gradient_lanes(cl, geo, n, sl, ti, ev, gr)
            n = _step_lanes(n, lane, tl, t0, sl, dl, ti, ev, gr, rv, max_depth, t, s, state, status)


@nb.njit(**INLINE)
def _from_centre(origin, centre, rot, rays, t, i):
    """The hit origin + t[i] rot rays[i] as seen from `centre`: its offset from it (3 floats, mm)."""
    ax, ay, az = rays[i, 0], rays[i, 1], rays[i, 2]
    ti = t[i]
    return (origin[0] - centre[0] + ti * (rot[0, 0] * ax + rot[0, 1] * ay + rot[0, 2] * az),
            origin[1] - centre[1] + ti * (rot[1, 0] * ax + rot[1, 1] * ay + rot[1, 2] * az),
            origin[2] - centre[2] + ti * (rot[2, 0] * ax + rot[2, 1] * ay + rot[2, 2] * az))


@nb.njit(**INLINE)
def _reach(d):
    """How far (mm) along the segment from the other centre to a point d mm away the wall may
    be without hiding it: d less the reference's margin max(0.3 mm, 1%) (render._hidden_from)."""
    return d - max(0.3, 0.01 * d)


@nb.njit(**JIT)
def occlusion_targets(lut, scale, sig_max, grid_w, grid_h, shift, zoom, centre, origin, rot, rays, t, idx, work):
    """Where the hits of rays idx (m,) fall on `occluded`'s grid seen from `centre`, and the
    window of that grid its lookups read (the occlusion raster is drawn only there).

    The point of ray i is origin + t[i] R rays[i] (rays (n, 3) camera frame, unit; t (n,) mm;
    R = rot camera-to-world); the grid is the image's pixels x zoom + shift (2,) in the current
    orientation through the lens's table lut, scale, sig_max (fast_mesh._Lens). Writes work
    (3, n) (a caller's scratch): at the rays of idx their grid column and row (work[0],
    work[1]) and every ray's distance from `centre` (work[2], mm). Returns (x, y, w, h): the
    columns x..x + w - 1 and rows y..y + h - 1 holding the four grid cells around every point
    that `occluded` looks up (those with a positive reach inside the grid); w = h = 0 if none.
    """
    lt, r = unmanaged(lut), unmanaged(rot)
    o, c, rv, tv = unmanaged(origin), unmanaged(centre), unmanaged(rays), unmanaged(t)
    m = idx.shape[0]
    # Two passes (loop fission): the points in the next camera's frame and their chart
    # coordinates, a loop without branches over every ray (not just idx: contiguous loads)
    # that the compiler turns into SIMD code (through idx it did not: 7.5 ms a 360x288 frame
    # against 7.1); then the table lookups. (One fused loop with `occluded`'s tests was a
    # long serial chain a point: 5.1 ms a 360x288 frame against 4.0 ms.)
    n_all = tv.shape[0]
    gx, gy, dist = work[0], work[1], work[2]
    half = sig_max * scale
    ox, oy, oz = o[0] - c[0], o[1] - c[1], o[2] - c[2]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r[0, 0], r[0, 1], r[0, 2], r[1, 0], r[1, 1], r[1, 2], r[2, 0], \
        r[2, 1], r[2, 2]
    for i in range(n_all):
        ax, ay, az = rv[i, 0], rv[i, 1], rv[i, 2]
        ti = tv[i]
        wx = ox + ti * (r00 * ax + r01 * ay + r02 * az)
        wy = oy + ti * (r10 * ax + r11 * ay + r12 * az)
        wz = oz + ti * (r20 * ax + r21 * ay + r22 * az)
        d = math.sqrt(wx * wx + wy * wy + wz * wz)
        x = wx * r00 + wy * r10 + wz * r20
        y = wx * r01 + wy * r11 + wz * r21
        z = wx * r02 + wy * r12 + wz * r22
        inv = scale / (d + z)  # the chart (to_chart): |(x, y, z)| = d; den <= 0 gives inf or NaN
        gx[i], gy[i], dist[i] = x * inv + half, y * inv + half, d
    lo_x, lo_y, hi_x, hi_y = grid_w, grid_h, -1, -1
    for k in range(m):
        i = idx[k]
        u, v = chart_to_pixel(lt, gx[i], gy[i])
        qx, qy = (u + 0.5) * zoom - 0.5 + shift[0], (v + 0.5) * zoom - 0.5 + shift[1]
        gx[i], gy[i] = qx, qy
        d = dist[i]
        if not _reach(d) > 0.0:
            continue
        cx, cy = corner_cell(grid_w, grid_h, qx, qy)
        if cx >= 0:
            lo_x, hi_x, lo_y, hi_y = min(lo_x, cx), max(hi_x, cx + 1), min(lo_y, cy), max(hi_y, cy + 1)
    if hi_x < 0:
        return 0, 0, 0, 0
    return lo_x, lo_y, hi_x - lo_x + 1, hi_y - lo_y + 1


@nb.njit(**JIT)
def occluded(tabs, march, zbuf, grid_w, grid_h, window, centre, origin, rot, rays, t, s, idx, work, hidden):
    """hidden[j] = the wall hides the hit of ray idx[j] from `centre`: the point origin + t[i]
    R rays[i] (i = idx[j]; rays (m, 3) camera frame, unit; t, s (m,) its distance and arc
    length, mm), with `occlusion_targets`' work (3, m) (their grid cells and distances; a
    caller's array kept between frames: fresh, its 2.3 MB were page faults, 0.8 ms a 360x288
    frame).

    zbuf is the mesh's distance from `centre` rasterised on `occlusion_targets`' grid of
    (grid_h, grid_w) cells, in its window (x, y, w) = `window` (w columns from column x, row
    y). A point is looked at when the wall seen at its projection is nearer than `reach` (its
    distance less max(0.3 mm, 1%), the reference's margin, render._hidden_from), or when the
    four grid distances around it jump (an outline) with a nearer one; f is then sampled
    along the segment (module doc; march: jit_march.march_tables, for the free balls).
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    zb, r = unmanaged(zbuf), unmanaged(rot)
    bd, pr = unmanaged(march[0]), unmanaged(march[1])
    o, c, rv, tv = unmanaged(origin), unmanaged(centre), unmanaged(rays), unmanaged(t)
    m = idx.shape[0]
    # The table lookups that pick the few points worth a walk, then the walks.
    qx, qy, dist = work[0], work[1], work[2]
    win_x, win_y, win_w = window[0], window[1], window[2]
    walk, walk_near = np.empty(m, dtype=np.int64), np.empty(m)
    n_walk = 0
    for k in range(m):
        hidden[k] = False
        i = idx[k]
        d = dist[i]
        reach = _reach(d)
        if not reach > 0.0:
            continue
        z00, z01, z10, z11, fx, fy = corners_in(zb, grid_w, grid_h, win_x, win_y, win_w, qx[i], qy[i])
        near = nearest(z00, z01, z10, z11)
        # Most points see their own wall (near ~ d > reach): both tests below need near < reach
        # or the blend (mid) < reach, and mid >= near (1 - 1e-15) (weights in [0, 1] summing to
        # 1, rounding a few ulps), so no walk; the blend and the far corner are not needed.
        if near * (1.0 - 1e-12) >= reach:
            continue
        far, mid = far_and_bilinear(z00, z01, z10, z11, fx, fy)
        jump = far - near > max(1.0, 0.05 * d)  # False where no wall is seen at all (inf - inf)
        if mid < reach or (jump and near < reach):
            walk[n_walk], walk_near[n_walk] = k, near
            n_walk += 1
    lanes = (np.empty(OCC_BLOCK, dtype=np.int64), np.empty(OCC_BLOCK, dtype=np.int64),
             np.empty(OCC_BLOCK, dtype=np.int64), np.empty(OCC_BLOCK), np.empty(OCC_BLOCK), np.empty(OCC_BLOCK),
             np.empty(OCC_BLOCK), np.empty((OCC_BLOCK, 3)), np.empty((OCC_BLOCK, 3)), np.empty((OCC_BLOCK, 10)))
    for first in range(0, n_walk, OCC_BLOCK):
        n = 0
        for w in range(first, min(first + OCC_BLOCK, n_walk)):
            k, near = walk[w], walk_near[w]
            i = idx[k]
            d = dist[i]
            reach = _reach(d)
            wx, wy, wz = _from_centre(o, c, r, rv, tv, i)
            # the window ends within a few mm of the point: its s is a close start
            _add_walk(lanes, n, k, wx / d, wy / d, wz / d, max(near - OCC_BEFORE_MM, 0.0),
                      min(near + OCC_AFTER_MM, reach), s[i])
            n += 1
        _walk_lanes(cl, folds, fold_next, polyps, polyp_near, geo, bd, pr, c, n, lanes, hidden)


@nb.njit(**INLINE)
def _add_walk(lanes, n, k, dx, dy, dz, t_lo, t_hi, s):
    """Lane n of `_walk_lanes`: point k's walk along the unit direction (dx, dy, dz) from the
    next centre, over [t_lo, t_hi] mm, from arc length s (mm)."""
    lane, jl, ti, tlo, thi, tl, sl, dl, pl, ev = lanes
    lane[n], jl[n], tlo[n], thi[n], tl[n], sl[n] = k, 0, t_lo, t_hi, t_lo, s
    dl[n, 0], dl[n, 1], dl[n, 2] = dx, dy, dz


@nb.njit(**INLINE)
def _walk_lanes(cl, folds, fold_next, polyps, polyp_near, geo, bd, pr, centre, n, lanes, hidden):
    """The n walks of `lanes` (`_add_walk`) side by side, a sample of each at a time (see
    _f_lanes): hidden[k] where a sample has f <= 0.

    The samples are the reference's, every OCC_STEP_MM from t_lo and t_hi last, but those
    within the ball free of wall around the last one (jit_march.free_radius, the reference
    march's) are passed over: they would not hide the point (a third of the samples, with the
    same verdicts on every point of 8 frames)."""
    lane, jl, ti, t_lo, t_hi, tl, sl, dl, pl, ev = lanes
    iters = 4
    while n > 0:
        for a in range(n):
            for b in range(3):
                pl[a, b] = centre[b] + tl[a] * dl[a, b]
        _f_lanes(cl, folds, fold_next, polyps, polyp_near, geo, n, pl, sl, iters, ti, ev)
        iters = 2
        n_next = 0
        for a in range(n):
            if ev[a, 0] <= 0.0:
                hidden[lane[a]] = True
                continue
            ball = free_radius(bd, pr, ti[a], ev[a, 1], ev[a, 0])
            free = tl[a] + (ball if ball > 0.0 else 0.0)  # (NaN: none passed over)
            j = max(jl[a] + 1, int(math.ceil((free - t_lo[a]) * (1.0 / OCC_STEP_MM))))
            if t_lo[a] + j * OCC_STEP_MM < free:  # rounding
                j += 1
            tj = min(t_lo[a] + j * OCC_STEP_MM, t_hi[a])
            if tl[a] >= t_hi[a] or tj < free:  # the window ends at the point's reach
                continue
            _add_walk(lanes, n_next, lane[a], dl[a, 0], dl[a, 1], dl[a, 2], t_lo[a], t_hi[a], sl[a])
            jl[n_next], tl[n_next] = j, tj
            n_next += 1
        n = n_next
