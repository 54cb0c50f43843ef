"""A faster renderer of the procedural colon: the same image formation and ground truth as
`render.render_frame` (the reference, which stays the default everywhere), found by
rasterising the wall's parametric form and refining every pixel on the exact surface.

The wall is a parametric surface: the point of tube coordinates (s, phi) is

    P(s, phi) = c(s) + r(s, phi) (cos phi N(s) + sin phi B(s))           (scene.py, mm)

so instead of marching every ray from the camera (render.py / trace.py), a frame is made in
four steps:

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

import functools
import logging
import math

import numpy as np

from prism.datasets.synthetic.edges import fold_edge_map
from prism.datasets.synthetic.fields import field_mask
from prism.datasets.synthetic.path import CameraPath
from prism.datasets.synthetic.render import (
    RenderedFrame,
    RenderOptions,
    _camera_rays,
    _check_pose,
    _encode,
    _light,
    frame_seed,
)
from prism.datasets.synthetic.scene import FOLD_SUPPORT, ColonScene
from prism.datasets.synthetic.trace import _evaluate, _march_rays, _refine

logger = logging.getLogger(__name__)

_BEHIND_MM = 45.0  # mesh starts this far behind the camera's s (wide lenses see backwards)
_AHEAD_MM = 150.0  # and ends this far ahead (z-depth cap 120 mm plus margin)
_STEP_PX = 6.0  # largest row / column step of the mesh, pixels
_SAG_PX = 0.25  # largest chord error of a fold's profile, pixels
_MAX_ROW_MM = 2.0
_NEWTON_TOL_MM = 1e-3  # last Newton step; the step after it is ~1e-6 mm
_NEWTON_FAST_MM = 0.02
_NEWTON_ITERS = 4
_BRACKET_MM = 3.0  # how far from the seed a grazing ray's crossing is looked for
_BRACKET_STEP_MM = 0.2
_LUT_CELLS = 512
_EXACT_NORMAL_DEG = 4.0  # vertex normals spreading more than this: exact normal at the pixel
_OCC_BEFORE_MM = 1.0  # window around the nearest wall seen, for points by an occluder's outline
_OCC_AFTER_MM = 3.0
_OCC_STEP_MM = 0.1
_OCC_SCALE = 1.0  # resolution of the occlusion raster, relative to the image
_PROBE_COLS = 64
_BAND_ROWS = 16


class _Lens:
    """What a camera contributes to every frame, computed once per (camera, field).

    rays: (H, W, 3) unit rays, camera frame, NaN outside `ok`; ok: (H, W) bool;
    alpha: smallest angle between neighbouring pixel rays, rad (so `_STEP_PX * alpha * d`
    mm at distance d is at most `_STEP_PX` pixels); theta: largest angle of a ray from the
    optical axis, rad; and a lookup table from the stereographic chart
    sigma = (x, y) / (|p| + z) to pixels, for projecting many points fast.
    """

    def __init__(self, camera, field: str):
        width, height = int(camera.width), int(camera.height)
        self.rays, self.ok = _camera_rays(camera, field_mask(width, height, field))
        r = self.rays
        gaps = [np.linalg.norm(r[:, 1:] - r[:, :-1], axis=-1), np.linalg.norm(r[1:] - r[:-1], axis=-1)]
        self.alpha = float(min(np.nanmin(g) for g in gaps))
        # The table covers every direction the full image (not only the field) looks along,
        # with a margin, so the occlusion raster from a nearby centre stays inside it.
        full, full_ok = _camera_rays(camera, np.ones((height, width), np.uint8))
        fr = full[full_ok]
        self.theta = float(np.arccos(np.clip(r[self.ok][:, 2], -1, 1)).max())
        sig = fr[:, :2] / (1.0 + fr[:, 2:3])
        self.sig_max = min(1.0, 1.25 * float(np.abs(sig).max()) + 0.02)
        n = _LUT_CELLS
        g = np.linspace(-self.sig_max, self.sig_max, n + 1)
        sx, sy = np.meshgrid(g, g)
        q = sx * sx + sy * sy
        dirs = np.stack([2 * sx, 2 * sy, 1 - q], axis=-1) / (1 + q)[..., None]
        uv = camera.project(dirs.reshape(-1, 3)).reshape(n + 1, n + 1, 2)
        self.lut_u = np.ascontiguousarray(uv[..., 0]).ravel()
        self.lut_v = np.ascontiguousarray(uv[..., 1]).ravel()
        self.lut_scale = n / (2 * self.sig_max)
        self.width, self.height = width, height
        # The field's pixels (flat indices) and their rays as three columns, for every frame.
        self.pix = np.nonzero(self.ok.ravel())[0]
        self.ray_cols = [np.ascontiguousarray(self.rays.reshape(-1, 3)[self.pix, k]) for k in range(3)]

    def project(self, p: np.ndarray):
        """(m, 3) camera-frame points (any unit) -> u, v (m,) pixels; NaN outside the table
        or the camera's valid field. Bilinear in the table (error ~1e-3 px)."""
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = self.lut_scale / (np.sqrt(x * x + y * y + z * z) + z)
            gx = x * inv + self.sig_max * self.lut_scale
            gy = y * inv + self.sig_max * self.lut_scale
        n = _LUT_CELLS
        inside = (gx >= 0) & (gx < n) & (gy >= 0) & (gy < n)
        np.clip(np.nan_to_num(gx, copy=False), 0.0, n - 1e-9, out=gx)
        np.clip(np.nan_to_num(gy, copy=False), 0.0, n - 1e-9, out=gy)
        ix = gx.astype(np.intp)
        iy = gy.astype(np.intp)
        fx = gx - ix
        fy = gy - iy
        k = iy * (n + 1) + ix
        out = []
        for lut in (self.lut_u, self.lut_v):
            a, b = lut.take(k), lut.take(k + 1)
            c, d = lut.take(k + (n + 1)), lut.take(k + (n + 2))
            top = a + fx * (b - a)
            val = top + fy * (c + fx * (d - c) - top)
            val[~inside] = np.nan
            out.append(val)
        return out[0], out[1]


@functools.lru_cache(maxsize=8)
def _lens(camera, field: str) -> _Lens:
    return _Lens(camera, field)


def _in_frame(a: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """a @ rot for (..., 3) vectors (world -> camera with rot = R, the camera-to-world rotation).

    Written out per column: a BLAS product wakes OpenBLAS's threads, which then spin on the
    other core (CPU time the frame pays for; on 2 busy cores they also slow the main thread).
    """
    return a[..., 0:1] * rot[0] + a[..., 1:2] * rot[1] + a[..., 2:3] * rot[2]


def _camera_s(scene: ColonScene, origin: np.ndarray) -> float:
    """Arc length of the camera centre (3,): scene.tube_coordinates without its BLAS product."""
    nodes = scene.centre[::8]
    start = float(np.argmin(((nodes - origin) ** 2).sum(axis=1))) * 8 * scene.ds_mm
    o = [np.array([float(v)]) for v in origin]
    return float(scene._newton_s(*o, np.array([start]), 12)[0])


# ---------------------------------------------------------------- the parametric mesh
def _rows(scene: ColonScene, s_rows: np.ndarray) -> dict:
    """Every s-dependent factor of P(s, phi) and of its gradient, one value per row (K,)."""
    tab = scene._tab
    s = np.clip(s_rows, 0.0, scene.s_max)
    i, u = scene._index(s)
    inv = 1.0 / scene.ds_mm
    row = {"s": s, "i": i}
    for name in "ctnb":
        row[name] = np.stack([tab[f"{name}{a}"][i] + u * tab[f"d{name}{a}"][i] for a in "xyz"], axis=-1)
    row["dt"] = np.stack([tab[f"dt{a}"][i] * inv for a in "xyz"], axis=-1)
    for name in ("r", "a3c", "a3s"):
        row[name] = tab[name][i] + u * tab["d" + name][i]
        row[name + "_s"] = tab["d" + name][i] * inv
    j = scene.fold_next[i]
    row["folds"] = [[col[k] for col in tab["fold_cols"]] for k in (j - 1, j)]
    row["polyp"] = [col[scene.polyp_near[i]] for col in tab["polyp_cols"]]
    return row


def _grid(scene: ColonScene, s_rows: np.ndarray, phi: np.ndarray, gradient: bool = True):
    """Wall points of the (K rows, J columns) grid of arc lengths s_rows (K,) and angles phi (J,).

    Returns (P, grad, s): P (K, J, 3) world points, mm; grad the same shape, the gradient of
    f (points into the lumen; None unless asked); s (K,) the rows' arc lengths (clipped).
    """
    row = _rows(scene, s_rows)
    cos, sin = np.cos(phi)[None, :], np.sin(phi)[None, :]
    col = lambda a: a[:, None]  # noqa: E731 (a row factor against the columns)
    s = col(row["s"])
    c3 = cos * (4.0 * cos * cos - 3.0)
    s3 = sin * (3.0 - 4.0 * sin * sin)
    tri = 1.0 + col(row["a3c"]) * c3 + col(row["a3s"]) * s3
    r = col(row["r"]) * tri
    if gradient:
        r_s = col(row["r_s"]) * tri + col(row["r"]) * (col(row["a3c_s"]) * c3 + col(row["a3s_s"]) * s3)
        r_p = 3.0 * col(row["r"]) * (col(row["a3s"]) * c3 - col(row["a3c"]) * s3)
    for sk, h, w, cph, sph, clo, inv_rng, tilt_c, tilt_s in row["folds"]:
        sk, h, w, cph, sph, clo, inv_rng, tilt_c, tilt_s = map(col, (sk, h, w, cph, sph, clo, inv_rng, tilt_c, tilt_s))
        a = np.clip((cos * cph + sin * sph - clo) * inv_rng, 0.0, 1.0)
        env = a * a * (3.0 - 2.0 * a)
        x = (s - sk - (sin * tilt_c - cos * tilt_s)) / w
        y = np.maximum(1.0 - x * x * (1.0 / 9.0), 0.0)
        r = r - h * env * (y * y * y)
        if gradient:
            dp = 3.0 * y * y * (-2.0 / 9.0) * x  # dP/dx, 0 outside the support
            denv = 6.0 * a * (1.0 - a) * inv_rng * (cos * sph - sin * cph)
            r_s = r_s - h * env * dp / w
            r_p = r_p - h * (denv * y * y * y - env * dp * (cos * tilt_c + sin * tilt_s) / w)
    sp, cph, sph, a2, hgt, rp = map(col, row["polyp"])
    ds = s - sp
    y = np.maximum(1.0 - (ds * ds + 2.0 * rp * rp * (1.0 - (cos * cph + sin * sph))) / a2, 0.0)
    r = r - hgt * y * y
    n_, b_ = row["n"][:, None, :], row["b"][:, None, :]
    e_rho = cos[..., None] * n_ + sin[..., None] * b_
    pts = row["c"][:, None, :] + r[..., None] * e_rho
    if not gradient:
        return pts, None, row["s"]
    dy = -2.0 * hgt * y / a2
    r_s = r_s - dy * 2.0 * ds
    r_p = r_p - dy * 2.0 * rp * rp * (sin * cph - cos * sph)
    e_phi = -sin[..., None] * n_ + cos[..., None] * b_
    metric = 1.0 - r * np.einsum("kjc,kc->kj", e_rho, row["dt"])
    grad = (r_s / metric)[..., None] * row["t"][:, None, :] + (r_p / r)[..., None] * e_phi - e_rho
    return pts, grad, row["s"]


def _fold_curvature(scene: ColonScene, s: np.ndarray) -> np.ndarray:
    """(K,) the largest crest curvature (2/3) h / w^2 of the folds reaching each s, 1/mm."""
    cols = scene._tab["fold_cols"]
    i, _ = scene._index(np.clip(s, 0.0, scene.s_max))
    j = scene.fold_next[i]
    out = np.zeros(s.shape)
    for k in (j - 1, j):
        sk, h, w = cols[0][k], cols[1][k], cols[2][k]
        reach = FOLD_SUPPORT * w + np.hypot(cols[7][k], cols[8][k])
        out = np.maximum(out, np.where(np.abs(s - sk) <= reach, (2.0 / 3.0) * h / (w * w), 0.0))
    return out


def _shift(a: np.ndarray, k: int) -> np.ndarray:
    """`a` moved k rows down (k > 0) or up, repeating the edge row (no wrap-around)."""
    idx = np.clip(np.arange(a.shape[0]) - k, 0, a.shape[0] - 1)
    return a[idx]


def _plan(scene: ColonScene, lens: _Lens, origin, rot, s_cam: float, also=None):
    """Where the mesh needs rows and columns, from a coarse probe of the wall (1 mm x 64 angles).

    Returns (s_rows, probe_s, col_density): the rows' arc lengths (K,), mm; the probe rows
    (P,), mm; and (P, 64) columns needed per radian in each probe column interval (0 where the
    wall there cannot be seen), so that one mesh step turns the direction to the wall by at
    most `_STEP_PX` pixels. `also`: another centre (3,) whose view of the wall, in the same
    orientation, the mesh must cover too (the next camera's, for the occlusion mask: walls
    beside this camera occlude from behind it); that part is meshed at the coarsest steps.
    """
    s_lo = max(0.0, s_cam - _BEHIND_MM)
    s_hi = min(scene.s_max, s_cam + _AHEAD_MM)
    probe_s = np.linspace(s_lo, s_hi, max(2, int(math.ceil(s_hi - s_lo)) + 1))
    n_probe = _PROBE_COLS
    pts, _, _ = _grid(scene, probe_s, np.linspace(0.0, 2 * math.pi, n_probe + 1), gradient=False)
    cam = _in_frame(pts - origin, rot)  # world -> camera: R^T (p - o)
    dist = np.linalg.norm(cam, axis=-1)
    dirs = cam / dist[..., None]
    # How far the direction to the wall turns between neighbouring probes (rad).
    turn_s = np.linalg.norm(dirs[1:] - dirs[:-1], axis=-1)  # (P - 1, 65)
    turn_p = np.linalg.norm(dirs[:, 1:] - dirs[:, :-1], axis=-1)  # (P, 64)
    # A probe counts as seen within a margin of the field's edge as large as those turns, so
    # that nothing seen lies between unseen probes.
    ts = np.maximum(np.concatenate([turn_s, turn_s[-1:]]), np.concatenate([turn_s[:1], turn_s]))
    tp = np.maximum(np.concatenate([turn_p, turn_p[:, :1]], axis=1), np.concatenate([turn_p[:, -1:], turn_p], axis=1))
    seen = np.arccos(np.clip(dirs[..., 2], -1.0, 1.0)) <= lens.theta + ts + tp + 0.02
    if also is not None:
        other = _in_frame(pts - also, rot)
        other /= np.linalg.norm(other, axis=-1, keepdims=True)
        seen_other = np.arccos(np.clip(other[..., 2], -1.0, 1.0)) <= lens.theta + ts + tp + 0.1
    else:
        seen_other = np.zeros_like(seen)
    seen_p = seen[:, 1:] | seen[:, :-1]  # (P, 64) a column interval is seen at either end
    seen_p = seen_p | np.roll(seen_p, 1, axis=1) | np.roll(seen_p, -1, axis=1)
    seen_p = seen_p | _shift(seen_p, 1) | _shift(seen_p, -1)
    seen_s = seen[1:] | seen[:-1]  # (P - 1, 65)

    d = np.where(seen, dist, np.inf).min(axis=1)
    d = np.minimum(d, np.minimum(_shift(d, 1), _shift(d, -1)))
    mm_per_px = lens.alpha * np.where(np.isfinite(d), d, 1e3)
    kappa = _fold_curvature(scene, probe_s)
    # The fold's chord error kappa ds^2 / 8 stays below _SAG_PX pixels at the row's distance.
    dens = np.sqrt(kappa / (8.0 * _SAG_PX * mm_per_px))
    seg = np.maximum(dens[1:], dens[:-1])
    rate_s = np.where(seen_s, turn_s, 0.0).max(axis=1) / np.diff(probe_s)
    seg = np.maximum(seg, rate_s / (_STEP_PX * lens.alpha))
    seg = np.where(seen_s.any(axis=1), np.maximum(seg, 1.0 / _MAX_ROW_MM), 1.0 / _MAX_ROW_MM)
    cum = np.concatenate([[0.0], np.cumsum(seg * np.diff(probe_s))])
    n_rows = max(2, int(math.ceil(cum[-1])) + 1)
    s_rows = np.interp(np.linspace(0.0, cum[-1], n_rows), cum, probe_s)
    col_density = np.where(seen_p, turn_p * (n_probe / (2 * math.pi)) / (_STEP_PX * lens.alpha), 0.0)
    if also is not None:
        # What only the other centre sees gets one column per probe interval.
        extra = seen_other[:, 1:] | seen_other[:, :-1]
        extra = extra | np.roll(extra, 1, axis=1) | np.roll(extra, -1, axis=1)
        extra = extra | _shift(extra, 1) | _shift(extra, -1)
        col_density = np.where(extra & ~seen_p, 64.0 / (2 * math.pi), col_density)
    return s_rows, probe_s, col_density


def _columns(density: np.ndarray):
    """Angles (J,) of a band's columns, rad, from its (64,) columns-per-radian need (0: unseen).

    The columns span the shortest arc holding every seen probe interval; inside it they are
    spaced by the need (at least one per probe interval), so the mesh is fine only where it has
    to be. None when nothing is seen.
    """
    mask = density > 0
    n = mask.size
    if not mask.any():
        return None
    step = 2 * math.pi / n
    if mask.all():
        first, count = 0, n
    else:
        # The arc is the complement of the longest circular run of unseen intervals.
        m2 = np.concatenate([mask, mask]).astype(np.int8)
        edges = np.flatnonzero(np.diff(np.concatenate([[1], m2, [1]])))
        starts, ends = edges[0::2], edges[1::2]
        longest = np.argmax(ends - starts)
        first, count = int(ends[longest]), int(starts[longest] + n - ends[longest])
    k = (first + np.arange(count)) % n
    need = np.maximum(density[k] * step, 1.0)  # columns in each probe interval of the arc
    cum = np.concatenate([[0.0], np.cumsum(need)])
    n_cols = int(math.ceil(cum[-1]))
    at = np.interp(np.linspace(0.0, cum[-1], n_cols + 1), cum, np.arange(count + 1, dtype=np.float64))
    return (first + at) * step


def _mesh(scene: ColonScene, s_rows: np.ndarray, probe_s: np.ndarray, col_density: np.ndarray):
    """Vertices, gradients, arc lengths, triangles and a cap flag of the whole mesh.

    Rows are cut into bands of `_BAND_ROWS`; a band's columns follow the largest need of
    its probe rows (`_columns`), and it takes one row of each neighbour, so neighbouring
    bands overlap by a strip and leave no crack between them. The far end is closed by a
    fan (the cap) from the last row's centre.
    """
    chunk = np.arange(len(s_rows)) // _BAND_ROWS
    starts = np.concatenate([[0], np.nonzero(np.diff(chunk))[0] + 1])
    ends = np.concatenate([starts[1:], [len(s_rows)]])
    verts, grads, svals, tris = [], [], [], []
    base = 0
    last = None
    for a, b in zip(starts, ends):
        a0, b0 = max(a - 1, 0), min(b + 1, len(s_rows))
        lo = max(int(np.searchsorted(probe_s, s_rows[a0])) - 1, 0)
        hi = int(np.searchsorted(probe_s, s_rows[b0 - 1])) + 1
        phi = _columns(col_density[lo:hi].max(axis=0))
        if b0 - a0 < 2 or phi is None:
            continue
        pts, grad, s = _grid(scene, s_rows[a0:b0], phi)
        k, m = pts.shape[:2]
        idx = base + np.arange(k * m).reshape(k, m)
        q00, q01, q10, q11 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
        tris.append(np.stack([q00, q10, q01], axis=-1).reshape(-1, 3))
        tris.append(np.stack([q10, q11, q01], axis=-1).reshape(-1, 3))
        verts.append(pts.reshape(-1, 3))
        grads.append(grad.reshape(-1, 3))
        svals.append(np.repeat(s, m))
        base += k * m
        last = (pts[-1], idx[-1], s[-1]) if b0 == len(s_rows) else None
    if last is not None:
        ring_pts, ring_idx, s_end = last
        verts.append(ring_pts.mean(axis=0)[None])
        grads.append(np.zeros((1, 3)))
        svals.append(np.array([s_end]))
        tris.append(np.stack([np.full(len(ring_idx) - 1, base), ring_idx[:-1], ring_idx[1:]], axis=-1))
    n_wall = sum(len(t) for t in tris) - (len(tris[-1]) if last is not None else 0)
    tris = np.concatenate(tris)
    is_cap = np.zeros(len(tris), dtype=bool)
    is_cap[n_wall:] = True
    return np.concatenate(verts), np.concatenate(grads), np.concatenate(svals), tris, is_cap


# ---------------------------------------------------------------- rasterisation
def _raster(u, v, dist, tris, width: int, height: int, front=None, query=None):
    """Nearest triangle at each pixel centre of a (height, width) grid.

    Args:
        u, v: (n,) vertex positions, pixels (NaN: unusable vertex, its triangles are skipped).
        dist: (n,) vertex distances from the projection centre, mm (the depth test's key).
        tris: (m, 3) vertex indices.
        front: (n,) bool, the wall faces the projection centre at the vertex; triangles with
            no such vertex are skipped (seen from inside the lumen the first wall a ray meets
            always faces it). None: keep all.
        query: optional (qx, qy), (k,) positions, pixels: return instead, for each, the
            nearest and the farthest of the distances seen at the four pixel centres around
            it and their bilinear interpolation, (3, k) (inf where none / outside the grid).

    Returns:
        (tri, l1, l2, depth, q_depth): per pixel (height * width,) the winning triangle (-1:
        none), its barycentric weights of vertices 1 and 2 and the interpolated distance
        there (inf: none), q_depth None; or, with `query`, four Nones and q_depth (3, k).
    """
    x0, x1, x2 = u[tris[:, 0]], u[tris[:, 1]], u[tris[:, 2]]
    y0, y1, y2 = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    with np.errstate(invalid="ignore", divide="ignore"):
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        keep = np.isfinite(area) & (np.abs(area) > 1e-12)
        lo_y = np.minimum(np.minimum(y0, y1), y2)
        hi_y = np.maximum(np.maximum(y0, y1), y2)
        keep &= (np.maximum(np.maximum(x0, x1), x2) >= 0) & (np.minimum(np.minimum(x0, x1), x2) <= width - 1)
        keep &= (hi_y >= 0) & (lo_y <= height - 1)
    if front is not None:
        keep &= front[tris[:, 0]] | front[tris[:, 1]] | front[tris[:, 2]]
    t_id = np.nonzero(keep)[0]
    x0, y0, x1, y1, x2, y2 = (a[t_id] for a in (x0, y0, x1, y1, x2, y2))
    inv = 1.0 / area[t_id]
    # Barycentric weights and the distance are affine in (x, y): l = A x + B y + C.
    a1, b1 = (y2 - y0) * inv, -(x2 - x0) * inv
    c1 = -(a1 * x0 + b1 * y0)
    a2, b2 = -(y1 - y0) * inv, (x1 - x0) * inv
    c2 = -(a2 * x0 + b2 * y0)
    d0 = dist[tris[t_id, 0]]
    e1, e2 = dist[tris[t_id, 1]] - d0, dist[tris[t_id, 2]] - d0
    ad, bd, cd = a1 * e1 + a2 * e2, b1 * e1 + b2 * e2, d0 + c1 * e1 + c2 * e2
    n_out = width * height
    # Scan rows: each (triangle, row) pair covers the centres between its three edges.
    cy0 = np.clip(np.ceil(lo_y[t_id]), 0, height - 1).astype(np.int64)
    cy1 = np.clip(np.floor(hi_y[t_id]), 0, height - 1).astype(np.int64)
    ny = np.maximum(cy1 - cy0 + 1, 0)
    rep = np.repeat(np.arange(t_id.size), ny)
    yy = (cy0[rep] + np.arange(rep.size) - np.repeat(np.cumsum(ny) - ny, ny)).astype(np.float64)
    lo = np.full(rep.size, -0.5)
    hi = np.full(rep.size, width - 0.5)
    for a, b, c in ((a1, b1, c1), (a2, b2, c2), (-a1 - a2, -b1 - b2, 1.0 - c1 - c2)):
        ar = a[rep]
        rhs = -(b[rep] * yy + c[rep])  # a x >= rhs on the inside of this edge
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = rhs / ar
        lo = np.where(ar > 0, np.maximum(lo, bound), lo)
        hi = np.where(ar < 0, np.minimum(hi, bound), hi)
        lo = np.where((ar == 0) & (rhs > 0), np.inf, lo)
    # 1e-7 px of slack: a centre on an edge shared by two triangles goes to both.
    cx0 = np.clip(np.ceil(lo - 1e-7), 0, width).astype(np.int64)
    cx1 = np.clip(np.floor(hi + 1e-7), -1, width - 1).astype(np.int64)
    nx = np.maximum(cx1 - cx0 + 1, 0)
    rep2 = np.repeat(np.arange(rep.size), nx)
    xs = cx0[rep2] + np.arange(rep2.size) - np.repeat(np.cumsum(nx) - nx, nx)
    tri = rep[rep2]
    ys = yy[rep2]
    depth = ad[tri] * xs + bd[tri] * ys + cd[tri]
    good = np.isfinite(depth) & (depth > 0)
    tri, depth = tri[good], depth[good]
    sample = ys[good].astype(np.int64) * width + xs[good]
    # One integer key per candidate: the depth in 1e-4 mm above the triangle's index, so a
    # single minimum per pixel picks the nearest triangle (ties: the lower index).
    key = (np.rint(np.minimum(depth, 1e6) * 1e4).astype(np.int64) << 27) | tri
    empty = np.iinfo(np.int64).max
    best = np.full(n_out, empty, dtype=np.int64)
    np.minimum.at(best, sample, key)
    found = np.nonzero(best != empty)[0]
    k = best[found] & ((1 << 27) - 1)
    if query is None:
        win = np.full(n_out, -1, dtype=np.int64)
        win[found] = t_id[k]
        px, py = (found % width).astype(np.float64), (found // width).astype(np.float64)
        out_l1 = np.zeros(n_out)
        out_l2 = np.zeros(n_out)
        out_d = np.full(n_out, np.inf)
        out_l1[found] = a1[k] * px + b1[k] * py + c1[k]
        out_l2[found] = a2[k] * px + b2[k] * py + c2[k]
        out_d[found] = ad[k] * px + bd[k] * py + cd[k]
        return win, out_l1, out_l2, out_d, None
    else:
        qx, qy = query
        with np.errstate(invalid="ignore"):
            inside = (qx >= 0) & (qx <= width - 1) & (qy >= 0) & (qy <= height - 1)
        centre_d = np.where(best != empty, (best >> 27) * 1e-4, np.inf)
        qi = np.nonzero(inside)[0]
        fx0 = np.minimum(np.floor(qx[qi]), width - 2).astype(np.int64)
        fy0 = np.minimum(np.floor(qy[qi]), height - 2).astype(np.int64)
        near4 = np.full(qi.size, np.inf)
        far4 = np.zeros(qi.size)
        bil = np.zeros(qi.size)
        fx, fy = qx[qi] - fx0, qy[qi] - fy0
        for dx_, dy_ in ((0, 0), (1, 0), (0, 1), (1, 1)):
            d = centre_d[(fy0 + dy_) * width + fx0 + dx_]
            near4 = np.minimum(near4, d)
            far4 = np.maximum(far4, d)
            bil = bil + (fx if dx_ else 1 - fx) * (fy if dy_ else 1 - fy) * d
        q_depth = np.full((3, qx.size), np.inf)
        q_depth[0, qi], q_depth[1, qi], q_depth[2, qi] = near4, far4, bil
        return None, None, None, None, q_depth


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
        from prism.pipeline.errors import InputError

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
