"""Step 1 of the fast renderer (`fast.py`, whose module doc describes the method): the wall's
parametric mesh, diced for the view (`_plan`, `_mesh`), and what a camera contributes to every
frame (`_Lens`: its rays and a lookup table over the stereographic chart of directions, through
which jit_image.project_points projects the mesh).

Split from fast.py by job: this module makes the mesh; fast.py rasterises it, refines every
pixel on the exact surface, finds occlusion and forms the image (with the jit_* kernels).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from prism.datasets.synthetic.fields import field_mask
from prism.datasets.synthetic.jit_mesh import band_columns, mesh_bands, plan_density, probe_view, wall_grid
from prism.datasets.synthetic.jit_scene import scene_tables
from prism.datasets.synthetic.render import _camera_rays
from prism.datasets.synthetic.scene import FOLD_SUPPORT, ColonScene

_BEHIND_MM = 45.0  # mesh starts this far behind the camera's s (wide lenses see backwards)
_AHEAD_MM = 150.0  # and ends this far ahead (z-depth cap 120 mm plus margin)
_STEP_PX = 8.0  # largest row / column step of the mesh, pixels (6: 3% more CPU a frame at idle)
_SAG_PX = 0.25  # largest chord error of a fold's profile, pixels
_MAX_ROW_MM = 2.0
_LUT_CELLS = 512
_PROBE_COLS = 64
_BAND_ROWS = 16


class _Lens:
    """What a camera contributes to every frame, computed once per (camera, field).

    rays: (H, W, 3) unit rays, camera frame, NaN outside `ok`; ok: (H, W) bool;
    alpha: smallest angle between neighbouring pixel rays, rad (so `_STEP_PX * alpha * d`
    mm at distance d is at most `_STEP_PX` pixels); theta: largest angle of a ray from the
    optical axis, rad; pix: (m,) flat indices of the field's pixels; kernel_tables: a lookup
    table from the stereographic chart sigma = (x, y) / (|p| + z) to pixels, for projecting
    many points fast, and the field's rays, as jit_image.project_points / jit_pixels take them.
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
        lut_scale = n / (2 * self.sig_max)
        self.width, self.height = width, height
        # The field's pixels (flat indices) and their rays, for every frame.
        self.pix = np.nonzero(self.ok.ravel())[0]
        pix_rays = np.ascontiguousarray(self.rays.reshape(-1, 3)[self.pix])
        # What the kernels take: the table as one (n + 1, n + 1, 2) array (u and v of a cell side
        # by side: a lookup reads half the cache lines of two arrays), its scale and extent, and
        # the field's rays (m, 3) (camera frame, at `pix`).
        self.kernel_tables = (np.ascontiguousarray(uv, dtype=np.float64), float(lut_scale), float(self.sig_max),
                              pix_rays)


@functools.lru_cache(maxsize=8)
def _lens(camera, field: str) -> _Lens:
    return _Lens(camera, field)


def _in_frame(a: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """a @ rot for (..., 3) vectors (world -> camera with rot = R, the camera-to-world rotation).

    Written out per column: a BLAS product wakes OpenBLAS's threads, which then spin on the
    other core (CPU time the frame pays for; on 2 busy cores they also slow the main thread).
    """
    return a[..., 0:1] * rot[0] + a[..., 1:2] * rot[1] + a[..., 2:3] * rot[2]


# ---------------------------------------------------------------- the parametric mesh
def _clipped_s(scene: ColonScene, s_rows: np.ndarray) -> np.ndarray:
    """Arc lengths (K,) clipped to the colon, as the jit_mesh kernels take them (float64, C)."""
    return np.ascontiguousarray(np.clip(s_rows, 0.0, scene.s_max), dtype=np.float64)


def _grid(scene: ColonScene, s_rows: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Wall points (K, J, 3), world, mm, of the grid of arc lengths s_rows (K,) (clipped to the
    colon) and angles phi (J,), by jit_mesh.wall_grid without the gradient (the probe's; the
    mesh's vertices and gradients come from jit_mesh.mesh_bands)."""
    s = _clipped_s(scene, s_rows)
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    pts = np.empty((s.size * phi.size, 3))
    wall_grid(scene_tables(scene), s, phi, pts, np.empty((0, 3)))
    return pts.reshape(s.size, phi.size, 3)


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
    pts = _grid(scene, probe_s, np.linspace(0.0, 2 * math.pi, n_probe + 1))
    # jit_mesh.probe_view: the direction from the camera to each probe (camera frame) and how
    # far it turns to the next probe along s (turn_s) and phi (turn_p); a probe counts as seen
    # within a margin of the field's edge as large as those turns, so that nothing seen lies
    # between unseen probes; likewise from `also`, with a wider margin.
    n_s = len(probe_s)
    dist, turn_p = np.empty((n_s, n_probe + 1)), np.empty((n_s, n_probe))
    turn_s = np.empty((n_s - 1, n_probe + 1))
    seen, seen_other = np.empty((n_s, n_probe + 1), dtype=bool), np.empty((n_s, n_probe + 1), dtype=bool)
    probe_view(pts, origin, rot, np.empty(0) if also is None else np.ascontiguousarray(also, dtype=np.float64),
               float(lens.theta), dist, turn_s, turn_p, seen, seen_other)
    seg = np.empty(n_s - 1)  # rows needed per mm in each probe interval
    col_density = np.empty((n_s, n_probe))
    plan_density(seen, seen_other, dist, turn_s, turn_p, probe_s, _fold_curvature(scene, probe_s), float(lens.alpha),
                 _STEP_PX, _SAG_PX, _MAX_ROW_MM, seg, col_density)
    cum = np.concatenate([[0.0], np.cumsum(seg * np.diff(probe_s))])
    n_rows = max(2, int(math.ceil(cum[-1])) + 1)
    s_rows = np.interp(np.linspace(0.0, cum[-1], n_rows), cum, probe_s)
    return s_rows, probe_s, col_density


def _mesh(scene: ColonScene, s_rows: np.ndarray, probe_s: np.ndarray, col_density: np.ndarray):
    """Vertices, gradients, arc lengths, triangles and a cap flag of the whole mesh.

    Rows are cut into bands of `_BAND_ROWS`; a band's columns follow the largest need of
    its probe rows (jit_mesh.band_columns), and it takes one row of each neighbour, so neighbouring
    bands overlap by a strip and leave no crack between them. The far end is closed by a
    fan (the cap) from the last row's centre.
    """
    chunk = np.arange(len(s_rows)) // _BAND_ROWS
    starts = np.concatenate([[0], np.nonzero(np.diff(chunk))[0] + 1])
    ends = np.concatenate([starts[1:], [len(s_rows)]])
    rows, phi_all, phi_at = band_columns(s_rows, probe_s, col_density, np.stack([starts, ends], axis=-1))
    cols = np.diff(phi_at)
    n_verts = int(((rows[:, 1] - rows[:, 0]) * cols).sum())
    n_tris = int((2 * (rows[:, 1] - rows[:, 0] - 1) * (cols - 1)).sum())
    closed = len(rows) > 0 and rows[-1, 1] == len(s_rows)  # the last band reaches the far end
    n_cap = int(cols[-1]) - 1 if closed else 0
    verts = np.empty((n_verts + closed, 3))
    grads = np.empty((n_verts + closed, 3))
    svals = np.empty(n_verts + closed)
    tris = np.empty((n_tris + n_cap, 3), dtype=np.int64)
    s = _clipped_s(scene, s_rows)
    mesh_bands(scene_tables(scene), s, rows, phi_all, phi_at, verts, grads, svals, tris)
    if closed:
        # The cap: a fan from the centre of the last row's ring (it has no gradient).
        m = int(cols[-1])
        ring = np.arange(n_verts - m, n_verts)
        verts[n_verts] = verts[ring].mean(axis=0)
        grads[n_verts] = 0.0
        svals[n_verts] = s[-1]
        tris[n_tris:] = np.stack([np.full(m - 1, n_verts), ring[:-1], ring[1:]], axis=-1)
    is_cap = np.zeros(len(tris), dtype=bool)
    is_cap[n_tris:] = True
    return verts, grads, svals, tris, is_cap
