"""Per-pixel kernels of the fast renderer (fast.py), numba: each pixel's hit on the exact
surface with its shading and ground truth, and the occlusion test.

- `trace_pixels`: Newton's method along the pixel's ray on f (scene.py's definition of the
  wall), from the mesh's interpolated distance and arc length, with the exact gradient at
  every iterate. After a step e the distance left to the wall is at most
  kappa e^2 / (2 cos), kappa the wall's curvature (< KAPPA_MAX) and cos the cosine of the
  incidence; a ray is settled once that bound is below `NEWTON_ERR_MM` (1.2 evaluations of
  f a pixel on average at 360x288). A settled pixel is shaded (in a second pass) from that
  last evaluation: its normal, texture and fold coordinates are those of a point at most
  sqrt(2 NEWTON_ERR_MM / KAPPA_MAX) = 0.03 mm from the hit along the ray; its depth and light
  falloff use the final t. A ray that grazes the wall, leaves the seed's
  neighbourhood (1 mm) or does not settle in `NEWTON_ITERS` steps is left to
  jit_march.settle.
- `occluded`: whether the wall hides a point from another centre (f sampled every
  `OCC_STEP_MM` along the segment around the nearest wall the mesh shows there).

The shading of every hit is a pass of its own (jit_shade.shade_pixels).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_image import around, chart_to_pixel
from prism.datasets.synthetic.jit_scene import (
    INLINE,
    JIT,
    evaluate,
    gradient,
    unmanaged,
    unmanaged_scene,
)

NEWTON_ERR_MM = 1e-3  # bound on the depth error a settled ray is left with
KAPPA_MAX = 2.0  # 1/mm, the largest curvature of the wall (fold crests: (2/3) h / w^2 < 2)
NEWTON_ITERS = 6
OCC_BEFORE_MM = 1.0  # the window around the nearest wall seen (points by an occluder's outline)
OCC_AFTER_MM = 3.0
OCC_STEP_MM = 0.1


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
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    o, r, rv = unmanaged(origin), unmanaged(rot), unmanaged(rays)
    zb, wn, by, tr, sv, cap = unmanaged(zbuf), unmanaged(win), unmanaged(bary), unmanaged(tris), unmanaged(svals), \
        unmanaged(is_cap)
    d = np.empty(3)
    for k in range(rv.shape[0]):
        q = pix[k]
        rz = rv[k, 2]
        for j in range(3):
            d[j] = r[j, 0] * rv[k, 0] + r[j, 1] * rv[k, 1] + r[j, 2] * rv[k, 2]
        tri = wn[q]
        if tri < 0 or cap[tri]:
            # No triangle, or the far cap: nothing nearer than the mesh's end unless it is
            # nearer than the depth cap.
            status[k] = 4 if tri < 0 or zb[q] * rz < max_depth else 0
            continue
        l1, l2 = by[q, 0], by[q, 1]
        tk = zb[q]
        sk = (1.0 - l1 - l2) * sv[tr[tri, 0]] + l1 * sv[tr[tri, 1]] + l2 * sv[tr[tri, 2]]
        t[k], s[k] = tk, sk
        t0 = tk
        status[k] = 2
        for it in range(NEWTON_ITERS):
            e = evaluate(cl, folds, fold_next, polyps, polyp_near, geo, o[0] + tk * d[0], o[1] + tk * d[1],
                         o[2] + tk * d[2], sk, 1)  # the seed's s is exact at the vertices
            sk = e[1]
            gx, gy, gz = gradient(cl, geo, e)
            slope = gx * d[0] + gy * d[1] + gz * d[2]
            gn = math.sqrt(gx * gx + gy * gy + gz * gz)
            if not slope < -1e-3 * gn:  # grazing or facing away: Newton is ill-conditioned
                break
            step = e[0] / slope
            tk -= step
            if not (math.isfinite(tk) and abs(tk - t0) <= 1.0 and tk > 0.0):
                break
            if step * step * KAPPA_MAX <= 2.0 * NEWTON_ERR_MM * (-slope / gn):
                status[k] = 0
                if tk <= max_depth / rz:
                    status[k] = 1
                    t[k], s[k] = tk, sk
                    state[k, 0], state[k, 1], state[k, 2] = e[3], e[4], e[5]
                    state[k, 3], state[k, 4], state[k, 5] = gx / gn, gy / gn, gz / gn
                break


@nb.njit(**INLINE)
def _from_centre(origin, centre, rot, rays, t, i):
    """The hit origin + t[i] rot rays[i] as seen from `centre`: its offset from it (3 floats, mm)."""
    ax, ay, az = rays[i, 0], rays[i, 1], rays[i, 2]
    ti = t[i]
    return (origin[0] - centre[0] + ti * (rot[0, 0] * ax + rot[0, 1] * ay + rot[0, 2] * az),
            origin[1] - centre[1] + ti * (rot[1, 0] * ax + rot[1, 1] * ay + rot[1, 2] * az),
            origin[2] - centre[2] + ti * (rot[2, 0] * ax + rot[2, 1] * ay + rot[2, 2] * az))


@nb.njit(**JIT)
def occluded(tabs, lut_u, lut_v, scale, sig_max, zbuf, grid_w, grid_h, shift, zoom, centre, origin, rot,
             rays, t, s, idx, hidden):
    """hidden[j] = the wall hides the hit of ray idx[j] from `centre`: the point origin + t[i]
    R rays[i] (i = idx[j]; rays (m, 3) camera frame, unit; t, s (m,) its distance and arc
    length, mm).

    zbuf (grid_h * grid_w,) is the mesh's distance from `centre` rasterised on a grid (the
    image's pixels x zoom + shift (2,), in the current camera's orientation `rot`, through the
    lens's table lut_u, lut_v, scale, sig_max). A point is looked at when the wall seen at its
    projection is nearer than `reach` (its distance less max(0.3 mm, 1%), the reference's
    margin, render._hidden_from), or when the four grid distances around it jump (an outline)
    with a nearer one; f is then sampled along the segment (module doc).
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    lu, lv, zb, r = unmanaged(lut_u), unmanaged(lut_v), unmanaged(zbuf), unmanaged(rot)
    o, c, rv, tv = unmanaged(origin), unmanaged(centre), unmanaged(rays), unmanaged(t)
    n_steps = int(math.ceil((OCC_BEFORE_MM + OCC_AFTER_MM) / OCC_STEP_MM)) + 1
    cx, cy, cz = centre[0], centre[1], centre[2]
    m = idx.shape[0]
    # Three passes (loop fission): the points in the next camera's frame and their chart
    # coordinates, a loop without branches that the compiler turns into SIMD code; the
    # table lookups that pick the few points worth a walk; the walks. (One fused loop was a
    # long serial chain a point: 5.1 ms a 360x288 frame against 4.0 ms.)
    gx, gy, dist = np.empty(m), np.empty(m), np.empty(m)
    half = sig_max * scale
    for k in range(m):
        wx, wy, wz = _from_centre(o, c, r, rv, tv, idx[k])
        d = math.sqrt(wx * wx + wy * wy + wz * wz)
        x = wx * r[0, 0] + wy * r[1, 0] + wz * r[2, 0]
        y = wx * r[0, 1] + wy * r[1, 1] + wz * r[2, 1]
        z = wx * r[0, 2] + wy * r[1, 2] + wz * r[2, 2]
        inv = scale / (d + z)  # the chart (project): |(x, y, z)| = d; den <= 0 gives inf or NaN
        gx[k], gy[k], dist[k] = x * inv + half, y * inv + half, d
    walk, walk_near = np.empty(m, dtype=np.int64), np.empty(m)
    n_walk = 0
    for k in range(m):
        hidden[k] = False
        d = dist[k]
        reach = d - max(0.3, 0.01 * d)
        if not reach > 0.0:
            continue
        u, v = chart_to_pixel(lu, lv, gx[k], gy[k])
        near, far, mid = around(zb, grid_w, grid_h, (u + 0.5) * zoom - 0.5 + shift[0],
                                (v + 0.5) * zoom - 0.5 + shift[1])
        jump = far - near > max(1.0, 0.05 * d)  # False where no wall is seen at all (inf - inf)
        if mid < reach or (jump and near < reach):
            walk[n_walk], walk_near[n_walk] = k, near
            n_walk += 1
    for w in range(n_walk):
        k, near = walk[w], walk_near[w]
        i, d = idx[k], dist[k]
        reach = d - max(0.3, 0.01 * d)
        wx, wy, wz = _from_centre(o, c, r, rv, tv, i)
        dx, dy, dz = wx / d, wy / d, wz / d
        start = max(near - OCC_BEFORE_MM, 0.0)
        stop = min(near + OCC_AFTER_MM, reach)
        sk = s[i]  # the window ends within a few mm of the point: a close start
        for j in range(n_steps):
            tj = min(start + j * OCC_STEP_MM, stop)
            e = evaluate(cl, folds, fold_next, polyps, polyp_near, geo, cx + tj * dx, cy + tj * dy, cz + tj * dz,
                         sk, 4 if j == 0 else 2)
            sk = e[1]
            if e[0] <= 0.0:
                hidden[k] = True
                break
            if tj >= stop:  # the window ends at the point's reach: the samples left repeat this one
                break
