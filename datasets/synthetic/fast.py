"""A faster renderer of the procedural colon: the same image formation and ground truth as
`render.render_frame` (the reference, which stays the default everywhere), found by
rasterising the wall's parametric form and refining every pixel on the exact surface.

The wall is a parametric surface: the point of tube coordinates (s, phi) is

    P(s, phi) = c(s) + r(s, phi) (cos phi N(s) + sin phi B(s))           (scene.py, mm)

so instead of marching every ray from the camera (render.py / trace.py), a frame is made in
four steps (1 and 2 in `fast_mesh.py`, 3 and 4 here):

1. Dice (`_plan`, `_mesh`). A probe of the wall (1 mm x 64 angles) says how fast the
   direction to the wall turns with s and phi and what the lens can see. Rows of constant
   s run from 45 mm behind the camera to 150 mm ahead, spaced so that a row step turns the
   view by at most `_STEP_PX` pixels and, on folds, so that the chord of the fold's profile
   stays within `_SAG_PX` of it; bands of `_BAND_ROWS` rows get columns of phi spaced the same
   way over the arc they can see. Bands overlap by a row, so the mesh has no cracks.
   Vertices and their exact gradient of f (analytic derivatives of r) are evaluated on each
   band's (rows x columns) grid by broadcasting: every s-dependent factor is one value per
   row. The far end is closed by a cap (a pixel that sees it sees no wall before the mesh
   ends).
2. Rasterise (`_raster`). Vertices go through the camera model by a lookup table over the
   stereographic chart of directions (`_Lens`, built once per camera and field); triangles
   facing away from the camera are dropped (from inside the lumen the first wall a ray meets
   faces it), each remaining one is scanned row by row over the pixel centres it covers, and
   the nearest wins the pixel (one integer minimum per pixel).
3. Refine (`_newton`, `_bracket`, `_trace_from`). From the winner's interpolated distance,
   Newton's method along the pixel's own ray on the scene's f (the function the reference
   tracer finds the zeros of, `trace._evaluate`) gives t to ~1e-3 mm or better; rays that
   graze the wall are bracketed near the seed and refined by the reference's regula falsi;
   rays the mesh cannot settle (no triangle, a near cap, no crossing near the seed) are
   marched by the reference's per-ray march from where the mesh says they are still in the
   lumen. Depth, tube and fold coordinates are those of the exact hit. The normal is
   interpolated from the vertices where their normals agree within `_EXACT_NORMAL_DEG`, and
   the exact gradient (the reference's) elsewhere.
4. Occlusion (`_hidden_from`). The mesh is rasterised again from the next camera centre;
   where it shows a wall nearer than a point (or an outline next to it), f is sampled along
   the segment from that centre to the point, and a sample beyond the wall hides the point
   (the reference's margin: the segment stops max(0.3 mm, 1%) short of the point).

Lighting (`render._light`), fold edges (`edges.fold_edge_map`) and encoding (vignetting,
gamma, sensor noise: `render._encode`) are the reference's own functions on the refined hits.
Deterministic: the same arguments give byte-identical arrays; a frame rendered alone equals
the same frame of a sequence.

How it compares (tests/datasets/test_synthetic_fast.py; bench/RESULTS.md "synth renderers"):
clean renders agree with the reference to 44-62 dB PSNR, depth to < 1e-3 mm (median) and
within 0.1 mm off contours, fold edges within a pixel; both differ on a few contour pixels
where a ray grazes a fold's crest, and the fast occlusion also marks points whose segment
dips < 0.1 mm into a crest, which the reference's march steps past. It takes 2.6-3.5x fewer
CPU-seconds a frame than the reference at 360x288 on the shared 2-core VM (~0.2 s against
0.47-0.71 s), not the 30x issue 17 asks for: the time is now in per-pixel numpy passes
(occlusion, texture, the evaluations of f, encoding), each a few ms at ~100k pixels.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from prism.datasets.synthetic.edges import fold_edge_map
from prism.datasets.synthetic.fast_mesh import _in_frame, _Lens, _lens, _mesh, _plan, _raster
from prism.datasets.synthetic.path import CameraPath
from prism.datasets.synthetic.render import (
    RenderedFrame,
    RenderOptions,
    _check_pose,
    _encode,
    _light,
    frame_seed,
)
from prism.datasets.synthetic.scene import ColonScene
from prism.datasets.synthetic.trace import _evaluate, _march_rays, _refine

logger = logging.getLogger(__name__)

_NEWTON_TOL_MM = 1e-3  # last Newton step; the step after it is ~1e-6 mm
_NEWTON_FAST_MM = 0.02
_NEWTON_ITERS = 4
_BRACKET_MM = 3.0  # how far from the seed a grazing ray's crossing is looked for
_BRACKET_STEP_MM = 0.2
_EXACT_NORMAL_DEG = 4.0  # vertex normals spreading more than this: exact normal at the pixel
_OCC_BEFORE_MM = 1.0  # window around the nearest wall seen, for points by an occluder's outline
_OCC_AFTER_MM = 3.0
_OCC_STEP_MM = 0.1
_OCC_SCALE = 1.0  # resolution of the occlusion raster, relative to the image


def _camera_s(scene: ColonScene, origin: np.ndarray) -> float:
    """Arc length of the camera centre (3,): scene.tube_coordinates without its BLAS product."""
    nodes = scene.centre[::8]
    start = float(np.argmin(((nodes - origin) ** 2).sum(axis=1))) * 8 * scene.ds_mm
    o = [np.array([float(v)]) for v in origin]
    return float(scene._newton_s(*o, np.array([start]), 12)[0])



# ---------------------------------------------------------------- the frame
def render_frame_fast(scene: ColonScene, camera, pose_c2w, *, seed: int, field: str = "circle",
                      options: RenderOptions = RenderOptions(), next_pose=None) -> RenderedFrame:
    """`render.render_frame` by rasterisation and per-pixel refinement (see module doc).

    Same arguments and the same RenderedFrame (shapes, dtypes, units, conventions) as the
    reference; the values agree with it to within the tests' tolerances
    (tests/datasets/test_synthetic_fast.py), not bit for bit.
    """
    pose = _check_pose(pose_c2w)
    nxt = None if next_pose is None else _check_pose(next_pose)
    lens = _lens(camera, field)
    width, height = lens.width, lens.height
    rot, origin = pose[:3, :3], pose[:3, 3]
    s_cam = _camera_s(scene, origin)
    f0 = float(scene.surface_residual(origin[None], s_guess=np.array([s_cam]))[0])
    if not f0 > 0:
        from prism.core.errors import InputError

        raise InputError("pose", f"camera centre {origin.tolist()} is not inside the colon (f = {f0:.3f} mm)")

    also = nxt[:3, 3] if nxt is not None and options.occlusion else None
    verts, grads, svals, tris, is_cap = _mesh(scene, *_plan(scene, lens, origin, rot, s_cam, also))
    cam_v = _in_frame(verts - origin, rot)
    u, v = lens.project(cam_v)
    front = (np.einsum("ij,ij->i", grads, verts - origin) < 0) | _cap_centres(tris, is_cap, len(verts))
    win, l1, l2, t_seed, _ = _raster(u, v, np.sqrt(np.einsum("ij,ij->i", cam_v, cam_v)), tris, width, height,
                                     front=front)

    ok = lens.ok
    n_pix = width * height
    pix = lens.pix
    rx, ry, rz = lens.ray_cols
    # R d per component: three columns are cheaper than a (m, 3) @ (3, 3) product.
    d_world = np.stack([rot[k, 0] * rx + rot[k, 1] * ry + rot[k, 2] * rz for k in range(3)], axis=-1)
    t_max = options.max_depth_mm / rz
    w = win[pix]
    wall = (w >= 0) & ~is_cap[np.maximum(w, 0)]
    cap = (w >= 0) & is_cap[np.maximum(w, 0)]

    # Seeds: the winner triangle's interpolated distance, arc length and gradient of f.
    t_seed = t_seed[pix]
    tw = tris[np.where(wall, w, 0)]
    b1, b2 = l1[pix], l2[pix]
    b0 = 1.0 - b1 - b2
    s_seed = b0 * svals[tw[:, 0]] + b1 * svals[tw[:, 1]] + b2 * svals[tw[:, 2]]
    grad = b0[:, None] * grads[tw[:, 0]] + b1[:, None] * grads[tw[:, 1]] + b2[:, None] * grads[tw[:, 2]]
    seed_ok = wall & np.isfinite(t_seed)

    t_hit, s_hit, cos_hit, sin_hit, i_hit, good = _newton(scene, origin, d_world, t_seed.copy(), s_seed.copy(),
                                                          grad, seed_ok)
    # Newton's method is ill-conditioned on rays that graze the wall (f' ~ 0): bracket their
    # crossing near the seed instead.
    t_free = np.zeros(pix.size)  # the ray is known to be inside the lumen up to here
    s_free = np.full(pix.size, s_cam)
    hard = np.nonzero(seed_ok & ~good)[0]
    if hard.size:
        res = _bracket(scene, origin, d_world[hard], t_seed[hard], s_seed[hard])
        fixed = hard[res[5]]
        for arr, val in zip((t_hit, s_hit, cos_hit, sin_hit, i_hit, good), res[:6]):
            arr[fixed] = val[res[5]]
        # No crossing near the seed, inside the lumen before it: the ray passes the wall the
        # mesh put there (a contour the mesh rounds off); nothing is nearer than the mesh.
        free = hard[res[6]]
        t_free[free], s_free[free] = res[7][res[6]], res[8][res[6]]
    hit = good & (t_hit <= t_max)
    # A cap nearer than the depth cap, a pixel with no triangle or a ray the refinement could
    # not settle: marched by the reference tracer (a few rays a frame).
    redo = (seed_ok & ~good) | (~wall & ~cap) | (cap & (t_seed * rz < options.max_depth_mm))
    normal = grad / np.linalg.norm(np.where(hit[:, None], grad, 1.0), axis=-1, keepdims=True)
    # The interpolated normal is good where the wall is flat over the triangle; where its
    # vertex normals spread by more than _EXACT_NORMAL_DEG (fold crests, polyps) the exact
    # gradient is computed instead, as the reference does.
    curved = np.nonzero(hit & ~redo & _curved_triangles(grads, tris)[np.where(wall, w, 0)])[0]
    if curved.size:
        normal[curved] = _exact_normal(scene, origin, d_world[curved], t_hit[curved], s_hit[curved])
    if redo.any():
        r_idx = np.nonzero(redo)[0]
        res = _trace_from(scene, origin, d_world[r_idx], t_free[r_idx], s_free[r_idx], t_max[r_idx])
        got = res[5]
        h_idx = r_idx[got]
        hit[r_idx] = got
        for arr, val in zip((t_hit, s_hit, cos_hit, sin_hit, i_hit, normal), res[:5] + (res[6],)):
            arr[h_idx] = val[got]
        logger.debug("fast render: %d rays marched (%d unsettled, %d without a triangle, %d on a near cap)",
                     r_idx.size, int((seed_ok & ~good).sum()), int((~wall & ~cap).sum()),
                     int((redo & cap).sum()))

    hp = np.nonzero(hit)[0]
    hit_pix = pix[hp]
    t = t_hit[hp]
    dh = d_world[hp]
    nh = normal[hp]
    s, cs, sn, ih = s_hit[hp], cos_hit[hp], sin_hit[hp], i_hit[hp]
    shading, albedo, specular, linear = _light(scene, s, np.arctan2(sn, cs), nh, dh, t, options)

    shape = (height, width)

    def image(values, dtype, channels=0):
        out = np.zeros((n_pix, channels) if channels else n_pix, dtype=dtype)
        out[hit_pix] = values
        return out.reshape(shape + ((channels,) if channels else ()))

    depth = image(t * rz[hp], np.float32)
    valid = image(1, np.uint8)
    fid, fx, fh, fl = scene._fold_info(s, cs, sn, ih)
    edges = fold_edge_map(image(t, np.float64), valid.astype(bool), ok, lens.rays, image(fid, np.int64),
                          image(fx, np.float64), image(fh, np.float64), image(fl, np.float64))
    occlusion = np.zeros(n_pix, dtype=np.uint8)
    if nxt is not None and options.occlusion and hp.size:
        pts = origin + t[:, None] * dh
        hidden = _hidden_from(scene, lens, verts, grads, tris, is_cap, nxt[:3, 3], rot, pts, s)
        occlusion[hit_pix[hidden]] = 255
    rgb = _encode(image(linear, np.float64, 3), ok, options, seed)
    return RenderedFrame(
        rgb=rgb, depth=depth, pose=pose.copy(), valid=valid, occlusion=occlusion.reshape(shape),
        fold_edges=edges, shading=image(shading, np.float32), albedo=image(albedo, np.float32, 3),
        specular=image(specular, np.float32), normals=image(_in_frame(nh, rot), np.float32, 3),
        field=ok.astype(np.uint8),
    )


def _newton(scene, origin, d_world, t, s, grad, active):
    """Newton's method on f(o + t d) = 0 from t (m,), s (m,) guesses, f' = grad . d.

    Returns t, s, cos phi, sin phi, the table index at the hit, and `good` (m,) bool: the
    refinement converged without leaving the seed's neighbourhood (1 mm).
    """
    m = t.size
    t = np.where(active, t, 0.0)
    t0 = t.copy()
    s = np.where(active, s, 0.0)
    out_c = np.ones(m)
    out_s = np.zeros(m)
    out_i = np.zeros(m, dtype=np.intp)
    good = np.zeros(m, dtype=bool)
    slope = np.einsum("ij,ij->i", grad, d_world)
    with np.errstate(invalid="ignore", divide="ignore"):
        facing = -slope / np.linalg.norm(grad, axis=-1)  # cos of the incidence
    # After a step of e mm the next is ~ kappa e^2 / (2 cos) (kappa < 2/mm on fold crests): a
    # step below _NEWTON_TOL_MM, or below _NEWTON_FAST_MM where the ray meets the wall at
    # less than ~70 degrees, leaves t within ~1e-3 mm once taken.
    fast_ok = np.where(facing > 0.34, _NEWTON_FAST_MM, _NEWTON_TOL_MM)
    idx = np.nonzero(active & (slope < -1e-3))[0]
    o = origin
    for it in range(_NEWTON_ITERS):
        if not idx.size:
            break
        d = d_world[idx]
        # The first pass (every ray) runs in float32, which is twice as fast: f is then good
        # to ~1e-4 mm (coordinates of up to 1.5 m), the later passes are float64.
        dt = np.float32 if it == 0 else np.float64
        s_new, geo, f = _evaluate(scene, o.astype(dt), *(np.ascontiguousarray(d[:, k], dtype=dt) for k in range(3)),
                                  t[idx].astype(dt), s[idx].astype(dt), 1)
        step = f.astype(np.float64) / slope[idx]
        t_new = t[idx] - step
        s[idx] = s_new
        done = np.abs(step) < fast_ok[idx]
        lost = ~np.isfinite(t_new) | (np.abs(t_new - t0[idx]) > 1.0) | (t_new <= 0)
        t[idx] = t_new
        fin = idx[done & ~lost]
        dn = done & ~lost
        out_c[fin], out_s[fin], out_i[fin] = geo["cos"][dn], geo["sin"][dn], geo["i"][dn]
        good[fin] = True
        idx = idx[~done & ~lost]
    return t, s, out_c, out_s, out_i, good


def _bracket(scene, origin, d, t_seed, s_seed):
    """The first crossing of f within `_BRACKET_MM` of each seed, for rays Newton cannot settle.

    f is sampled every `_BRACKET_STEP_MM` from `_BRACKET_MM` before the seed to as far after
    it; the first step from f > 0 to f <= 0 (after f > 0 at the start) is refined by the
    reference tracer's regula falsi (trace._refine). Returns t, s, cos phi, sin phi, the table
    index, ok (m,) bool (False: no such crossing; the caller traces those rays), and where
    no crossing was found but the window started inside the lumen: that flag and the
    window's start t, s (the ray is free up to there).
    """
    m = t_seed.size
    offsets = np.arange(-_BRACKET_MM, _BRACKET_MM + 1e-9, _BRACKET_STEP_MM)
    dx, dy, dz = (np.ascontiguousarray(d[:, k]) for k in range(3))
    t_prev = np.maximum(t_seed + offsets[0], 1e-3)
    s_cur, _, f_prev = _evaluate(scene, origin, dx, dy, dz, t_prev, s_seed, 3)
    lo = np.full(m, np.nan)
    hi = np.full(m, np.nan)
    s_lo = s_cur.copy()
    open_ = f_prev > 0  # still looking, and the start was inside the lumen
    start_in, t_start, s_start = open_.copy(), t_prev.copy(), s_cur.copy()
    for off in offsets[1:]:
        t_now = np.maximum(t_seed + off, 1e-3)
        s_new, _, f_now = _evaluate(scene, origin, dx, dy, dz, t_now, s_cur, 2)
        crossed = open_ & (f_now <= 0)
        lo[crossed], hi[crossed], s_lo[crossed] = t_prev[crossed], t_now[crossed], s_cur[crossed]
        open_ &= ~crossed
        t_prev, s_cur, f_prev = t_now, s_new, f_now
    found = np.isfinite(lo)
    out = [np.zeros(m), np.zeros(m), np.ones(m), np.zeros(m), np.zeros(m, dtype=np.intp), np.zeros(m, dtype=bool),
           start_in & ~found, t_start, s_start]
    if found.any():
        k = np.nonzero(found)[0]
        t, s, phi, _, _, ok = _refine(scene, origin, d[k], lo[k], hi[k], s_lo[k])
        k, t, s, phi = k[ok], t[ok], s[ok], phi[ok]
        out[0][k], out[1][k], out[2][k], out[3][k] = t, s, np.cos(phi), np.sin(phi)
        out[4][k] = scene._index(s)[0]
        out[5][k] = True
    return tuple(out)


def _trace_from(scene, origin, d, t_start, s_start, t_max):
    """The reference tracer's per-ray march and refinement (trace.py) from t_start (m,) on,
    a part of each ray (m, 3, unit, world) already known to be inside the lumen.

    Returns t, s, cos phi, sin phi, the table index, hit (m,) bool and the exact unit normal
    (m, 3) (scene._surface_gradient, as the reference renderer computes it).
    """
    m = t_start.size
    hit, lo, hi, s_lo, _ = _march_rays(scene, origin, d, t_start, s_start, t_max)
    out = [np.zeros(m), np.zeros(m), np.ones(m), np.zeros(m), np.zeros(m, dtype=np.intp), np.zeros(m, dtype=bool),
           np.zeros((m, 3))]
    h = np.nonzero(hit)[0]
    if h.size:
        t, _, _, _, _, ok = _refine(scene, origin, d[h], lo[h], hi[h], s_lo[h])
        h, t = h[ok], t[ok]
        pts = origin + t[:, None] * d[h]
        px, py, pz = (np.ascontiguousarray(pts[:, k]) for k in range(3))
        s = scene._newton_s(px, py, pz, s_lo[h], 3)
        geo = scene._frame_coords(px, py, pz, s)
        g = scene._surface_gradient(s, geo)
        out[0][h], out[1][h], out[2][h], out[3][h], out[4][h] = t, s, geo["cos"], geo["sin"], geo["i"]
        out[5][h] = True
        out[6][h] = g / np.linalg.norm(g, axis=-1, keepdims=True)
    return tuple(out)


def _curved_triangles(grads, tris) -> np.ndarray:
    """(m,) bool per triangle: its vertex normals spread by more than _EXACT_NORMAL_DEG."""
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = grads / np.linalg.norm(grads, axis=-1, keepdims=True)
    n0, n1, n2 = (unit[tris[:, k]] for k in range(3))
    low = np.minimum(np.minimum(np.einsum("ij,ij->i", n0, n1), np.einsum("ij,ij->i", n0, n2)),
                     np.einsum("ij,ij->i", n1, n2))
    return ~(low >= math.cos(math.radians(_EXACT_NORMAL_DEG)))  # NaN (the cap) counts as curved


def _exact_normal(scene, origin, d, t, s) -> np.ndarray:
    """(m, 3) unit normals of f at o + t d (the reference renderer's scene._surface_gradient)."""
    pts = origin + t[:, None] * d
    px, py, pz = (np.ascontiguousarray(pts[:, k]) for k in range(3))
    s = scene._newton_s(px, py, pz, s, 2)
    g = scene._surface_gradient(s, scene._frame_coords(px, py, pz, s))
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def _cap_centres(tris, is_cap, n_verts: int) -> np.ndarray:
    """(n_verts,) bool: the vertex is a cap's centre (it has no wall gradient)."""
    out = np.zeros(n_verts, dtype=bool)
    out[tris[is_cap, 0]] = True
    return out


def _hidden_from(scene, lens: _Lens, verts, grads, tris, is_cap, centre, rot, pts, s_pts) -> np.ndarray:
    """(m,) bool: the wall hides each point of `pts` (m, 3, world, mm; arc lengths s_pts (m,))
    from `centre` (3,).

    A point is hidden when the segment from `centre` meets the wall before `reach`, the
    point's distance less max(0.3 mm, 1% of it) (the reference's margin, render._hidden_from).
    The mesh (without its cap) is rasterised from `centre`, through the current camera's
    orientation and lens, on a grid of `_OCC_SCALE` times the image's resolution and a quarter
    image wider on each side. A point is looked at
    when the distance seen there (bilinear over the four surrounding pixel centres) is below
    `reach`, or when those four distances jump (an outline) and one is below it; then f is
    sampled along the segment every `_OCC_STEP_MM` around the nearest wall seen, and a sample
    beyond the wall hides the point (the mesh only says where to look).
    """
    # The grid: the image's pixels scaled by _OCC_SCALE (it only says where to look), plus
    # a margin of a quarter image each side.
    k = _OCC_SCALE
    gw, gh = int(math.ceil(lens.width * k)), int(math.ceil(lens.height * k))
    mx, my = gw // 4, gh // 4

    def grid(a, b):
        return (a + 0.5) * k - 0.5 + mx, (b + 0.5) * k - 0.5 + my

    cam_v = _in_frame(verts - centre, rot)
    u, v = grid(*lens.project(cam_v))
    front = np.einsum("ij,ij->i", grads, verts - centre) < 0
    vec = pts - centre
    cam_p = _in_frame(vec, rot)
    pu, pv = grid(*lens.project(cam_p))
    dist = np.sqrt(np.einsum("ij,ij->i", vec, vec))
    *_, (near, far, mid) = _raster(u, v, np.sqrt(np.einsum("ij,ij->i", cam_v, cam_v)), tris[~is_cap],
                                   gw + 2 * mx, gh + 2 * my, front=front, query=(pu, pv))
    reach = dist - np.maximum(0.3, 0.01 * dist)
    hidden = np.zeros(dist.size, dtype=bool)
    # Worth a look: a wall nearer than reach at the point's projection, or by an outline (the
    # four centres' distances jump) with a nearer wall at one of them.
    with np.errstate(invalid="ignore"):  # inf - inf where no wall is seen at all
        jump = far - near > np.maximum(1.0, 0.05 * dist)
    unsure = np.nonzero(((mid < reach) | (jump & (near < reach))) & (reach > 0))[0]
    if unsure.size:
        d = vec[unsure] / dist[unsure, None]
        dx, dy, dz = (np.ascontiguousarray(d[:, k]) for k in range(3))
        start = np.maximum(near[unsure] - _OCC_BEFORE_MM, 0.0)
        stop = np.minimum(near[unsure] + _OCC_AFTER_MM, reach[unsure])
        s = s_pts[unsure]  # the window ends within a few mm of the point: a close start
        crossed = np.zeros(unsure.size, dtype=bool)
        for k in range(int(math.ceil((_OCC_BEFORE_MM + _OCC_AFTER_MM) / _OCC_STEP_MM)) + 1):
            t = np.minimum(start + k * _OCC_STEP_MM, stop)
            s, _, f = _evaluate(scene, centre, dx, dy, dz, t, s, 4 if k == 0 else 2)
            crossed |= f <= 0
        hidden[unsure[crossed]] = True
    return hidden


def render_sequence_fast(scene: ColonScene, camera, path: CameraPath, *, seed: int, field: str = "circle",
                         options: RenderOptions = RenderOptions()):
    """`render.render_sequence` with `render_frame_fast` (frame i seeded with frame_seed(seed, i))."""
    n = len(path)
    for i in range(n):
        yield render_frame_fast(scene, camera, path.poses[i], seed=frame_seed(seed, i), field=field,
                                options=options, next_pose=path.poses[i + 1] if i + 1 < n else None)
