"""The fast renderer's mesh kernels (numba; fast_mesh.py plans and calls them): the wall's
points on a grid of tube coordinates, the probe's view of them, and the triangles of the
whole mesh in one pass.

Written as loops because the numpy they replace spent most of its time between operations:
the probe of a frame (~200 x 65 points) went through ~40 array operations of 10-60 us each,
and the mesh through ten bands of a dozen small ones (plan and mesh 12.3 ms of a 360x288
frame on the 2-core Zen 1 VM, now ~4.3). The arithmetic is the numpy code's, in its order
(no fastmath): the plan and mesh agree with it to 1e-12 (norms summed in another order);
tests/datasets/test_synthetic_mesh.py checks each kernel against an array statement of it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_scene import PRECISE, evaluate_call, gradient, index, radius, unmanaged, unmanaged_scene


@nb.njit(**PRECISE)  # called a row at a time, by wall_grid and mesh_bands: one compiled copy
def _wall_row(cl, folds, fold_next, polyps, polyp_near, geo, s, phi, cphi, sphi, pts, grads, at):
    """Row s of the grid: the wall points of angles phi (J,) (cos and sin given) into rows
    at .. at + J - 1 of pts (V, 3), mm, and the gradient of f there into grads (V, 3) (or
    nothing when grads has no rows).

    The frame of the row (c, N, B at s) is read once and q is kept in scalars (a 3-vector
    allocated per point cost half the time).
    """
    i, u = index(s, geo)
    cx, cy, cz = cl[i, 0] + u * cl[i, 3], cl[i, 1] + u * cl[i, 4], cl[i, 2] + u * cl[i, 5]
    nx, ny, nz = cl[i, 12] + u * cl[i, 15], cl[i, 13] + u * cl[i, 16], cl[i, 14] + u * cl[i, 17]
    bx, by, bz = cl[i, 18] + u * cl[i, 21], cl[i, 19] + u * cl[i, 22], cl[i, 20] + u * cl[i, 23]
    for b in range(phi.shape[0]):
        c, sn = cphi[b], sphi[b]
        r, r_s, r_p = radius(cl, folds, fold_next, polyps, polyp_near, geo, s, c, sn, i, u)
        qx, qy, qz = r * (c * nx + sn * bx), r * (c * ny + sn * by), r * (c * nz + sn * bz)
        v = at + b
        pts[v, 0], pts[v, 1], pts[v, 2] = cx + qx, cy + qy, cz + qz
        if grads.shape[0]:
            g = gradient(cl, geo, (0.0, s, r, c, sn, i, u, r_s, r_p, qx, qy, qz))
            grads[v, 0], grads[v, 1], grads[v, 2] = g


@nb.njit(**PRECISE)  # with fastmath a vertex's gradient moved 1.3e-3 from f's (tested within 1e-3)
def wall_grid(tabs, s_rows, phi, pts, grads):
    """Wall points P(s, phi) = c(s) + r(s, phi) (cos phi N + sin phi B) of the grid of arc
    lengths s_rows (K,) (within [0, s_max]) and angles phi (J,) into pts (K * J, 3), mm
    (row-major), and the gradient of f there into grads (K * J, 3); grads of shape (0, 3)
    skips the gradient (fast_mesh._grid, the probe's points)."""
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    cphi, sphi = np.cos(phi), np.sin(phi)
    for a in range(s_rows.shape[0]):
        _wall_row(cl, folds, fold_next, polyps, polyp_near, geo, s_rows[a], phi, cphi, sphi, pts, grads,
                  a * phi.shape[0])


@nb.njit(**dict(PRECISE, inline="always"))
def _direction(pts, a, b, origin, rot):
    """The unit direction (camera frame) from origin (3,) to pts[a, b] and its distance, mm:
    (x, y, z, d) (fast_mesh._in_frame and _norm's arithmetic, in their order)."""
    wx, wy, wz = pts[a, b, 0] - origin[0], pts[a, b, 1] - origin[1], pts[a, b, 2] - origin[2]
    x = wx * rot[0, 0] + wy * rot[1, 0] + wz * rot[2, 0]
    y = wx * rot[0, 1] + wy * rot[1, 1] + wz * rot[2, 1]
    z = wx * rot[0, 2] + wy * rot[1, 2] + wz * rot[2, 2]
    d = math.sqrt(x * x + y * y + z * z)
    return x / d, y / d, z / d, d


@nb.njit(**dict(PRECISE, inline="always"))
def _gap(dirs, a, b, c, d):
    """|dirs[:, a, b] - dirs[:, c, d]|: how far the direction turns between two probes, rad (chord)."""
    x, y, z = dirs[0, a, b] - dirs[0, c, d], dirs[1, a, b] - dirs[1, c, d], dirs[2, a, b] - dirs[2, c, d]
    return math.sqrt(x * x + y * y + z * z)


@nb.njit(**PRECISE)
def probe_view(pts, origin, rot, also, theta, dist, turn_s, turn_p, seen, seen_other):
    """What the camera at origin (3,) with camera-to-world rotation rot (3, 3) sees of the
    probe points pts (P, J + 1, 3) (fast_mesh._plan, which documents the rule).

    Writes dist (P, J + 1), mm; turn_s (P - 1, J + 1) and turn_p (P, J), rad, the turns of the
    direction to the wall between neighbouring probes; seen (P, J + 1) bool, within theta
    (the lens's largest ray angle, rad) plus those turns plus 0.02 rad of the optical axis;
    and seen_other the same from the centre `also` (3,) with a margin of 0.1 rad (all False
    when also is empty).
    """
    cl_pts, o, r, oth = unmanaged(pts), unmanaged(origin), unmanaged(rot), unmanaged(also)
    n_p, n_j = pts.shape[0], pts.shape[1]
    dirs = np.empty((3, n_p, n_j))
    for a in range(n_p):
        for b in range(n_j):
            dirs[0, a, b], dirs[1, a, b], dirs[2, a, b], dist[a, b] = _direction(cl_pts, a, b, o, r)
    for a in range(n_p - 1):
        for b in range(n_j):
            turn_s[a, b] = _gap(dirs, a + 1, b, a, b)
    for a in range(n_p):
        for b in range(n_j - 1):
            turn_p[a, b] = _gap(dirs, a, b + 1, a, b)
    for a in range(n_p):
        for b in range(n_j):
            # The larger turn on either side of the probe, along s and along phi (the ends
            # repeat their one neighbour's; phi wraps around).
            ts = max(turn_s[min(a, n_p - 2), b], turn_s[max(a - 1, 0), b])
            tp = max(turn_p[a, b if b < n_j - 1 else 0], turn_p[a, b - 1 if b > 0 else n_j - 2])
            reach = theta + ts + tp
            seen[a, b] = math.acos(min(max(dirs[2, a, b], -1.0), 1.0)) <= reach + 0.02
            seen_other[a, b] = False
            if also.shape[0]:
                z = _direction(cl_pts, a, b, oth, r)[2]
                seen_other[a, b] = math.acos(min(max(z, -1.0), 1.0)) <= reach + 0.1


@nb.njit(**PRECISE)
def _dilate(mask):
    """mask (P, J) dilated by one probe interval either way in phi (wrapping around), then by
    one probe row either way in s (the ends repeat): np.roll along phi, then a clipped shift."""
    n_p, n_j = mask.shape
    wide, out = np.empty_like(mask), np.empty_like(mask)
    for a in range(n_p):
        for b in range(n_j):
            wide[a, b] = mask[a, b] or mask[a, b - 1 if b > 0 else n_j - 1] or mask[a, b + 1 if b < n_j - 1 else 0]
    for a in range(n_p):
        lo, hi = max(a - 1, 0), min(a + 1, n_p - 1)
        for b in range(n_j):
            out[a, b] = wide[lo, b] or wide[a, b] or wide[hi, b]
    return out


@nb.njit(**PRECISE)
def plan_density(seen, seen_other, dist, turn_s, turn_p, probe_s, kappa, alpha, step_px, sag_px, max_row_mm, seg,
                 col_density):
    """The mesh's needs from probe_view's output (fast_mesh._plan, which documents the rule).

    seen, seen_other, dist (P, J + 1), turn_s (P - 1, J + 1), turn_p (P, J) as probe_view
    writes them; probe_s (P,) the probe rows, mm; kappa (P,) the folds' crest curvature there,
    1/mm; alpha the lens's smallest angle between neighbouring pixels, rad; step_px, sag_px
    the largest mesh step and fold chord error, pixels; max_row_mm the largest row step.
    Writes seg (P - 1,) rows needed per mm in each probe interval and col_density (P, J)
    columns needed per radian in each probe column interval (0 where not seen from the camera;
    J / 2 pi where only seen from `also`).
    """
    n_p, n_j = turn_p.shape
    # A column interval counts as seen when either end is, dilated by one interval and row.
    ends, ends_other = np.empty((n_p, n_j), np.bool_), np.empty((n_p, n_j), np.bool_)
    for a in range(n_p):
        for b in range(n_j):
            ends[a, b] = seen[a, b + 1] or seen[a, b]
            ends_other[a, b] = seen_other[a, b + 1] or seen_other[a, b]
    near = np.empty(n_p)
    for a in range(n_p):
        near[a] = np.inf
        for b in range(n_j + 1):
            if seen[a, b]:
                near[a] = min(near[a], dist[a, b])
    dens = np.empty(n_p)
    for a in range(n_p):
        d = min(near[a], min(near[max(a - 1, 0)], near[min(a + 1, n_p - 1)]))
        mm_per_px = alpha * (d if math.isfinite(d) else 1e3)
        # The fold's chord error kappa ds^2 / 8 stays below sag_px pixels at the row's distance.
        dens[a] = math.sqrt(kappa[a] / (8.0 * sag_px * mm_per_px))
    for a in range(n_p - 1):
        rate, any_seen = 0.0, False
        for b in range(n_j + 1):
            if seen[a + 1, b] or seen[a, b]:
                any_seen = True
                rate = max(rate, turn_s[a, b])
        need = max(max(dens[a + 1], dens[a]), rate / (probe_s[a + 1] - probe_s[a]) / (step_px * alpha))
        seg[a] = max(need, 1.0 / max_row_mm) if any_seen else 1.0 / max_row_mm
    seen_p, seen_other_p = _dilate(ends), _dilate(ends_other)
    for a in range(n_p):
        for b in range(n_j):
            if seen_p[a, b]:
                col_density[a, b] = turn_p[a, b] * (n_j / (2 * math.pi)) / (step_px * alpha)
            elif seen_other_p[a, b]:
                col_density[a, b] = n_j / (2 * math.pi)  # only the other centre sees it: one column
            else:
                col_density[a, b] = 0.0


@nb.njit(**PRECISE)
def _arc(density):
    """The arc of a band's columns from its (n,) columns-per-radian need (0: unseen): (first,
    count), the probe intervals first .. first + count - 1 (mod n), the shortest arc holding
    every seen interval (the complement of the longest circular run of unseen ones, the first
    if several tie); count 0 when nothing is seen."""
    n = density.shape[0]
    n_seen = 0
    for k in range(n):
        n_seen += density[k] > 0
    if n_seen == n or n_seen == 0:
        return 0, (n if n_seen else 0)
    best, first, run = -1, 0, 0
    for k in range(2 * n):  # the mask twice over: a run across phi = 0 is whole once
        if density[k % n] > 0:
            run = 0
            continue
        run += 1
        if run > best and (k + 1 == 2 * n or density[(k + 1) % n] > 0):
            best, first = run, k + 1
    return first, n - best


@nb.njit(**PRECISE)
def _columns(density, first, count, out):
    """The column angles of the arc (first, count) of `_arc`, rad, into out (J,) (J - 1 the
    ceiling of the arc's total need; J = 0 writes nothing): spaced by the need, at least one
    column per probe interval, so the mesh is fine only where it has to be. Returns J."""
    n = density.shape[0]
    if count == 0:
        return 0
    step = 2 * math.pi / n
    cum = np.empty(count + 1)
    cum[0] = 0.0
    for k in range(count):
        cum[k + 1] = cum[k] + max(density[(first + k) % n] * step, 1.0)  # columns in each interval
    n_cols = int(math.ceil(cum[count]))
    if out.shape[0] == 0:
        return n_cols + 1
    # Evenly spaced over the cumulative need, mapped back to intervals (np.interp's slope form).
    j = 0
    for c in range(n_cols + 1):
        x = cum[count] * c / n_cols if c < n_cols else cum[count]
        while j < count - 1 and x >= cum[j + 1]:
            j += 1
        at = (1.0 / (cum[j + 1] - cum[j])) * (x - cum[j]) + j
        out[c] = (first + at) * step
    return n_cols + 1


@nb.njit(**PRECISE)
def band_columns(s_rows, probe_s, col_density, band_rows):
    """The mesh's bands: rows a .. b - 1 of band_rows (n, 2) each take one row of their
    neighbours (so that they overlap by a strip) and the columns of the largest need
    col_density (P, J) of the probe rows they span (`_arc`, `_columns`). Returns (rows (m, 2)
    the bands kept (at least two rows, something seen), phi_all, phi_at (m + 1,)): band k's
    column angles are phi_all[phi_at[k]:phi_at[k + 1]], rad (mesh_bands' input)."""
    k_rows, n_b = s_rows.shape[0], band_rows.shape[0]
    rows = np.empty((n_b, 2), np.int64)
    need = np.zeros((n_b, col_density.shape[1]))
    arcs = np.empty((n_b, 2), np.int64)
    phi_at = np.zeros(n_b + 1, np.int64)
    none = np.empty(0)
    kept = 0
    for k in range(n_b):
        a0, b0 = max(band_rows[k, 0] - 1, 0), min(band_rows[k, 1] + 1, k_rows)
        lo = max(np.searchsorted(probe_s, s_rows[a0]) - 1, 0)
        hi = min(np.searchsorted(probe_s, s_rows[b0 - 1]) + 1, col_density.shape[0])
        for p in range(lo, hi):
            for b in range(col_density.shape[1]):
                need[kept, b] = max(need[kept, b], col_density[p, b])
        first, count = _arc(need[kept])
        if b0 - a0 < 2 or count == 0:
            need[kept] = 0.0
            continue
        rows[kept, 0], rows[kept, 1] = a0, b0
        arcs[kept, 0], arcs[kept, 1] = first, count
        phi_at[kept + 1] = phi_at[kept] + _columns(need[kept], first, count, none)
        kept += 1
    phi_all = np.empty(phi_at[kept])
    for k in range(kept):
        _columns(need[k], arcs[k, 0], arcs[k, 1], phi_all[phi_at[k]:phi_at[k + 1]])
    return rows[:kept].copy(), phi_all, phi_at[:kept + 1].copy()


@nb.njit(**PRECISE)
def mesh_bands(tabs, s_rows, band_rows, phi_all, phi_at, verts, grads, svals, tris):
    """The wall's triangles, band by band (fast_mesh._mesh, which documents the bands).

    s_rows (K,) row arc lengths, mm (within [0, s_max]); band_rows (n, 2) each band's first
    and end row (end excluded); its column angles phi_all[phi_at[k]:phi_at[k + 1]], rad.
    Writes each band's vertices (rows x columns, row-major, bands in turn) into verts and
    grads (V, 3) and their arc lengths svals (V,), and its cells' two triangles into tris
    (T, 3): first every cell's (q00, q10, q01), then every cell's (q10, q11, q01), q_rc the
    cell's corners. V and T must be the sums over bands of rows x columns and
    2 (rows - 1)(columns - 1).
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    base, t = 0, 0
    for k in range(band_rows.shape[0]):
        a0, b0 = band_rows[k, 0], band_rows[k, 1]
        phi = phi_all[phi_at[k]:phi_at[k + 1]]
        rows, m = b0 - a0, phi.shape[0]
        n = rows * m
        cphi, sphi = np.cos(phi), np.sin(phi)
        for a in range(rows):
            _wall_row(cl, folds, fold_next, polyps, polyp_near, geo, s_rows[a0 + a], phi, cphi, sphi, verts, grads,
                      base + a * m)
            svals[base + a * m:base + (a + 1) * m] = s_rows[a0 + a]
        for half in range(2):
            for a in range(rows - 1):
                for b in range(m - 1):
                    q00 = base + a * m + b
                    q01, q10, q11 = q00 + 1, q00 + m, q00 + m + 1
                    if half == 0:
                        tris[t, 0], tris[t, 1], tris[t, 2] = q00, q10, q01
                    else:
                        tris[t, 0], tris[t, 1], tris[t, 2] = q10, q11, q01
                    t += 1
        base += n


@nb.njit(**PRECISE)
def camera_tube(tabs, origin, step):
    """(s, f) of the camera centre origin (3,), mm: its arc length (scene.tube_coordinates:
    the nearest centreline node of every `step`-th sample, then 12 Newton steps) and f there
    (f > 0 inside the lumen), where the plan and trace.check_inside need them. One point
    through numpy's array code cost ~3 ms a frame in call overheads; here ~2 us."""
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    best, start = np.inf, 0.0
    for k in range(0, int(geo[1]), step):
        dx, dy, dz = cl[k, 0] - origin[0], cl[k, 1] - origin[1], cl[k, 2] - origin[2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best:
            best, start = d2, k * geo[0]
    e = evaluate_call(cl, folds, fold_next, polyps, polyp_near, geo, origin[0], origin[1], origin[2], start, 12)
    return e[1], e[0]
