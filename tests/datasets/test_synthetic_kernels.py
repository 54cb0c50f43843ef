"""The fast renderer's compiled kernels (jit_scene, jit_texture, jit_shade, jit_image, jit_noise)
against the numpy code they re-state: scene.py's wall and gradient, texture.py's albedo, math's
atan2, edges.py's fold edges and render.py's encoding, point by point; the sensor noise's normal
draws against N(0, 1)."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest
from scipy import stats

from prism.datasets.synthetic import RenderOptions, make_scene
from prism.datasets.synthetic.edges import fold_edge_map
from prism.datasets.synthetic.fast_mesh import _lens
from prism.datasets.synthetic.jit_image import around, corners, corners_in, encode, fold_edges, gamma_table, nearest, project_points, raster
from prism.datasets.synthetic.jit_noise import standard_normals
from prism.datasets.synthetic.jit_scene import evaluate, gradient, scene_tables, unmanaged_scene
from prism.datasets.synthetic.jit_shade import atan2
from prism.datasets.synthetic.jit_texture import albedo_wet_block, texture_tables, unmanaged_texture
from prism.datasets.synthetic.render import _encode, frame_seed


@pytest.fixture(scope="module")
def scene():
    return make_scene(3, length_mm=600.0)


@nb.njit
def _evaluate_many(tabs, pts, s0):
    """(f, s, phi) and grad f of each point (m, 3) from evaluate/gradient, 8 Newton steps on s."""
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    out = np.empty((pts.shape[0], 6))
    for k in range(pts.shape[0]):
        e = evaluate(cl, folds, fold_next, polyps, polyp_near, geo, pts[k, 0], pts[k, 1], pts[k, 2], s0[k], 8)
        g = gradient(cl, geo, e)
        out[k, 0], out[k, 1], out[k, 2] = e[0], e[1], np.arctan2(e[4], e[3])
        out[k, 3], out[k, 4], out[k, 5] = g
    return out


@nb.njit
def _albedo_many(tex, s, phi):
    """(m, 4) albedo and wetness at (s, phi) (m,) from albedo_wet_block, in blocks of 100."""
    out = np.empty((s.size, 4))
    w = np.empty((15, 100))  # rows: s, phi, nine of scratch, the four results
    texv = unmanaged_texture(tex)
    for b0 in range(0, s.size, 100):
        n = min(100, s.size - b0)
        w[0, :n], w[1, :n] = s[b0:b0 + n], phi[b0:b0 + n]
        albedo_wet_block(texv, w, n, 0, 1, 2, 11)
        out[b0:b0 + n] = w[11:15, :n].T
    return out


@nb.njit
def _atan2_many(y, x):
    out = np.empty(y.size)
    for k in range(y.size):
        out[k] = atan2(y[k], x[k])
    return out


def _points(scene, n=4000, seed=0):
    """Points in and around the lumen (rho up to 1.3 r) where folds and polyps are."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(20.0, scene.s_max - 20.0, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    rho = scene.radius_at(s, phi) * rng.uniform(0.3, 1.3, n)
    c, _, nn, bb = scene.centreline(s)
    return c + rho[:, None] * (np.cos(phi)[:, None] * nn + np.sin(phi)[:, None] * bb), s


def test_f_and_tube_coordinates_are_scene_s(scene):
    pts, s_true = _points(scene)
    got = _evaluate_many(scene_tables(scene), pts, s_true + 0.7)
    s, phi, _ = scene.tube_coordinates(pts, s_guess=s_true)
    np.testing.assert_allclose(got[:, 0], scene.surface_residual(pts, s_guess=s_true), atol=1e-9)
    np.testing.assert_allclose(got[:, 1], s, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[:, 2] - phi))), 0.0, atol=1e-9)


def test_gradient_is_scene_s_central_differences(scene):
    pts, s_true = _points(scene)
    got = _evaluate_many(scene_tables(scene), pts, s_true)[:, 3:]
    px, py, pz = (np.ascontiguousarray(pts[:, k]) for k in range(3))
    s = scene._newton_s(px, py, pz, s_true.copy(), 12)
    ref = scene._surface_gradient(s, scene._frame_coords(px, py, pz, s))
    # Central differences (h = 1e-3 mm, 1e-4 rad) against the analytic derivatives, except
    # where s +- h straddles a table sample: the tables are piecewise linear in s, and there
    # the difference averages two segments' slopes.
    off = np.abs((s / scene.ds_mm + 0.5) % 1.0 - 0.5) * scene.ds_mm
    away = off > 2e-3
    assert away.mean() > 0.99
    np.testing.assert_allclose(got[away], ref[away], atol=2e-5 * np.abs(ref).max())


def test_albedo_and_wetness_are_the_texture_s(scene):
    rng = np.random.default_rng(1)
    s = rng.uniform(0.0, scene.s_max, 5000)
    phi = rng.uniform(-np.pi, np.pi, 5000)
    # The lattice's ends in s and the seam in phi (phi = -pi, 0, pi and a hair around them).
    s[:6] = [0.0, scene.s_max, 0.0, scene.s_max, 1e-9, scene.s_max - 1e-9]
    phi[:12] = [-np.pi, np.pi, 0.0, -1e-17, 1e-17, np.pi - 1e-15, -np.pi + 1e-15, 2.0, -2.0, 1e-300, -5e-324, 3.0]
    got = _albedo_many(texture_tables(scene), s, phi)
    np.testing.assert_allclose(got[:, :3], scene.texture.albedo(s, phi), atol=1e-12)
    np.testing.assert_allclose(got[:, 3], scene.texture.wetness(s, phi), atol=1e-12)


def test_atan2_is_math_s():
    rng = np.random.default_rng(4)
    phi = rng.uniform(-np.pi, np.pi, 20000)
    phi[:16] = np.arange(-8, 8) * (np.pi / 8)  # the axes and diagonals (where |y| and |x| swap)
    switch = np.arctan(0.66) + np.array([-1e-12, 0.0, 1e-12])  # where the reduction switches
    phi[22:34] = np.concatenate([switch, np.pi / 2 - switch, np.pi - switch, -switch])
    scale = rng.uniform(1e-3, 1e3, phi.size)
    y, x = scale * np.sin(phi), scale * np.cos(phi)
    y[16:22] = [0.0, 0.0, 1.0, -1.0, 1e-300, 0.0]
    x[16:22] = [1.0, -1.0, 0.0, 0.0, 1.0, 0.0]
    ref = np.arctan2(y, x)
    # A few ulps of pi: the texture's steepest slope (a vessel line, ~1e3 per rad) turns
    # 1e-15 rad into < 1e-12 of albedo, the texture test's bound.
    np.testing.assert_allclose(_atan2_many(y, x), ref, rtol=0, atol=1e-15)


def test_fold_edges_are_edges_py_s_labels():
    rng = np.random.default_rng(2)
    h, w = 40, 50
    t = rng.uniform(5.0, 30.0, (h, w))
    t[10:20, 10:30] += 8.0  # occluding contours
    valid = rng.random((h, w)) > 0.05
    in_field = np.ones((h, w), dtype=bool)
    in_field[:, :3] = False
    rays = rng.normal(size=(h, w, 3))
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rays[~in_field] = np.nan
    fid = rng.integers(1, 3, (h, w))
    x = rng.uniform(-1.0, 1.0, (h, w))
    height = rng.uniform(0.0, 3.0, (h, w))
    lift = rng.uniform(0.0, 1.0, (h, w))
    ref = fold_edge_map(t, valid, in_field, rays, fid, x, height, lift)
    got = np.zeros((h, w), dtype=np.uint8)
    fold_edges(t, valid, in_field, rays, fid, x, height, lift, got)
    assert ref.sum() > 100
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("options", [RenderOptions(), RenderOptions.clean(), RenderOptions(gamma=1.8, exposure=1.3)])
def test_encoding_is_render_s(options):
    rng = np.random.default_rng(3)
    h, w = 48, 64
    linear = rng.uniform(0.0, 1.2, (h, w, 3)) ** 3  # many dark values, some over 1
    field = rng.random((h, w)) > 0.2
    ref = _encode(linear, field, options, seed=7)
    got = np.zeros((h, w, 3), dtype=np.uint8)
    noise = np.random.default_rng(7).standard_normal((h, w, 3)) if options.noise else np.zeros((0, 0, 0))
    encode(linear, field, float(options.vignetting), float(options.exposure), gamma_table(options.gamma), noise,
           float(options.read_noise), float(options.shot_noise), got)
    diff = np.abs(got.astype(int) - ref)
    # The gamma table is exact to < 3e-4 of a level: a value may round the other way only
    # when it lies that close to a half level.
    assert diff.max() <= 1
    assert (diff > 0).mean() < 1e-3


def _normals(seed, n):
    out = np.empty(n)
    standard_normals(np.uint64(seed), out)
    return out


def test_noise_draws_are_standard_normal():
    n = 1_000_000
    x = _normals(frame_seed(5, 3), n)
    # Each moment within 5 standard errors of N(0, 1)'s.
    assert abs(x.mean()) < 5 / np.sqrt(n)
    assert abs(x.std() - 1.0) < 5 / np.sqrt(2 * n)
    assert abs(stats.skew(x)) < 5 * np.sqrt(6 / n)
    assert abs(stats.kurtosis(x)) < 5 * np.sqrt(24 / n)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    # 200 bins of equal probability: the ziggurat's layers and wedges (KS sees the CDF only).
    counts = np.bincount(np.minimum((stats.norm.cdf(x) * 200).astype(int), 199), minlength=200)
    assert stats.chisquare(counts).pvalue > 1e-3
    # The tail beyond the base layer's edge r = 3.654 (drawn by its own method).
    tail = 2 * stats.norm.sf(3.6541528853610088) * n
    assert abs((np.abs(x) > 3.6541528853610088).sum() - tail) < 5 * np.sqrt(tail)
    assert abs((x > 4.5).sum() - stats.norm.sf(4.5) * n) < 5 * np.sqrt(stats.norm.sf(4.5) * n) + 1


def test_noise_draws_are_deterministic_and_seeds_independent():
    n = 200_000
    a = _normals(frame_seed(9, 1), n)
    np.testing.assert_array_equal(a, _normals(frame_seed(9, 1), n))
    np.testing.assert_array_equal(a[:1000], _normals(frame_seed(9, 1), 1000))  # a prefix of the same stream
    bound = 5 / np.sqrt(n)  # |correlation| of independent draws
    for other in (frame_seed(9, 2), frame_seed(10, 1), 0, 1):
        b = _normals(other, n)
        assert not np.array_equal(a[:10], b[:10])
        assert abs(np.corrcoef(a, b)[0, 1]) < bound
    c = _normals(1, n)  # adjacent seeds are unrelated streams, not shifted copies
    assert abs(np.corrcoef(_normals(0, n), c)[0, 1]) < bound
    for lag in (1, 2, 3, 360 * 3):  # within a frame: channels, neighbours, rows
        assert abs(np.corrcoef(a[:-lag], a[lag:])[0, 1]) < bound


def test_noise_tail_is_the_normal_s():
    # Beyond r the ziggurat draws by Marsaglia's tail method: its ~2600 draws in 1e7 against
    # the normal truncated at r (a wrong acceptance test gives an exponential tail).
    r = 3.6541528853610088
    tail = np.concatenate([np.abs(x[np.abs(x) > r]) for x in (_normals(frame_seed(7, i), 1_000_000)
                                                              for i in range(10))])
    assert abs(tail.size - 2 * stats.norm.sf(r) * 1e7) < 5 * np.sqrt(2 * stats.norm.sf(r) * 1e7)
    truncated = stats.truncnorm(r, np.inf)
    assert stats.kstest(tail, truncated.cdf).pvalue > 1e-3
    assert abs(tail.mean() - truncated.mean()) < 4 * truncated.std() / np.sqrt(tail.size)  # KS is weak here


def _triangles(rng, n, width, height):
    """n random triangles of 2-40 px^2 (some off the grid, a few with a NaN vertex) as
    uv (3n, 2), dist (3n,), tris (n, 3)."""
    centre = rng.uniform([-3.0, -3.0], [width + 2.0, height + 2.0], (n, 1, 2))
    uv = (centre + rng.normal(0.0, 2.0, (n, 3, 2))).reshape(-1, 2)
    uv[rng.random(3 * n) < 0.01] = np.nan
    return uv, rng.uniform(5.0, 50.0, 3 * n), np.arange(3 * n).reshape(n, 3)


def _nearest(uv, dist, tris, draw, width, height):
    """Brute force: (zbuf, win, bary, unclear) of `raster` by the barycentric weights of every
    triangle at every pixel centre; unclear: centres within 1e-6 (in weight) of some edge of
    a drawn triangle, where 1e-7 px of slack and rounding may decide."""
    py, px = np.mgrid[0:height, 0:width]
    p = np.stack([px.ravel(), py.ravel()], axis=-1).astype(float)
    zbuf, win = np.full(p.shape[0], np.inf), np.full(p.shape[0], -1)
    bary, unclear = np.zeros((p.shape[0], 2)), np.zeros(p.shape[0], dtype=bool)
    for k in np.nonzero(draw)[0]:
        a, b, c = uv[tris[k]]
        m = np.array([b - a, c - a]).T
        if not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-9:
            continue
        w = np.linalg.solve(m, (p - a).T).T
        lam = np.column_stack([1.0 - w.sum(axis=1), w])
        d = lam @ dist[tris[k]]
        unclear |= (np.abs(lam) < 1e-6).any(axis=1) & (lam > -1e-6).all(axis=1)
        take = (lam >= 0.0).all(axis=1) & (d > 0.0) & (d < zbuf)
        zbuf[take], win[take], bary[take] = d[take], k, w[take]
    return zbuf, win, bary, unclear


def test_raster_is_the_nearest_triangle_at_each_centre():
    rng = np.random.default_rng(4)
    width, height = 48, 36
    uv, dist, tris = _triangles(rng, 1200, width, height)
    use = rng.random(len(tris)) > 0.1
    front = rng.random(len(uv)) > 0.3  # a triangle with no vertex in front is not drawn
    draw = use & front[tris].any(axis=1)
    ref_z, ref_win, ref_bary, unclear = _nearest(uv, dist, tris, draw, width, height)
    zbuf, win, bary = np.full(width * height, np.inf), np.full(width * height, -1), np.zeros((width * height, 2))
    raster(uv, dist, front, tris, use, width, height, zbuf, win, bary)
    clear = ~unclear
    assert clear.mean() > 0.9 and (ref_win[clear] >= 0).mean() > 0.5
    np.testing.assert_array_equal(win[clear], ref_win[clear])
    np.testing.assert_allclose(zbuf[clear], ref_z[clear], rtol=1e-9)
    np.testing.assert_allclose(bary[clear], ref_bary[clear], atol=1e-9)
    # The depth-only raster (the occlusion's: another loop) keeps the same distances.
    depth = np.full(width * height, np.inf)
    raster(uv, dist, front, tris, use, width, height, depth, np.zeros(0, np.int64), np.zeros((0, 2)))
    np.testing.assert_allclose(depth[clear], ref_z[clear], rtol=1e-9)
    hit = np.isfinite(zbuf)
    np.testing.assert_array_equal(np.isfinite(depth), hit)
    np.testing.assert_allclose(depth[hit], zbuf[hit], rtol=1e-9)


def test_a_raster_window_keeps_the_grid_s_distances():
    """The depth-only raster of a window (the occlusion's, jit_pixels.occlusion_targets) is the
    whole grid's raster cut to that window, windows at the edges included: the same pixels
    drawn, the same distances to rounding (within 1e-14: fastmath lets the compiler step a
    row's distances by increments, from where the row starts, which the window moves)."""
    rng = np.random.default_rng(6)
    width, height = 48, 36
    uv, dist, tris = _triangles(rng, 1200, width, height)
    use = rng.random(len(tris)) > 0.1
    front = rng.random(len(uv)) > 0.3
    no_win, no_bary = np.zeros(0, np.int64), np.zeros((0, 2))
    whole = np.full(width * height, np.inf)
    raster(uv, dist, front, tris, use, width, height, whole, no_win, no_bary)
    whole = whole.reshape(height, width)
    for x, y, w, h in ((0, 0, width, height), (5, 7, 20, 11), (0, 30, 48, 6), (40, 0, 8, 1), (17, 13, 1, 1)):
        part = np.full(w * h, np.inf)
        raster(uv, dist, front, tris, use, w, h, part, no_win, no_bary, (x, y))
        part, want = part.reshape(h, w), whole[y:y + h, x:x + w]
        np.testing.assert_array_equal(np.isinf(part), np.isinf(want), err_msg=str((x, y, w, h)))
        np.testing.assert_allclose(part, want, rtol=1e-14, atol=0, err_msg=str((x, y, w, h)))
    assert np.isfinite(whole).mean() > 0.5


@nb.njit
def _corners_both(zbuf, part, width, height, x, y, w, q, out):
    for k in range(q.shape[0]):
        out[k, :6] = corners(zbuf, width, height, q[k, 0], q[k, 1])
        out[k, 6:] = corners_in(part, width, height, x, y, w, q[k, 0], q[k, 1])


def test_corners_in_a_window_are_the_grid_s():
    """corners_in on a window of the grid (one holding every point's four cells) reads what
    corners reads on the whole grid, inf outside the grid included."""
    rng = np.random.default_rng(8)
    width, height = 23, 17
    zbuf = rng.uniform(1.0, 50.0, (height, width))
    q = np.column_stack([rng.uniform(6.0, 15.0, 2000), rng.uniform(3.0, height - 1, 2000)])
    q[:20] = [[width + 1.0, 5.0]] * 20  # outside the grid: inf wherever the window is
    q[20:40, 1] = height - 1  # the last row: its cell is clamped one back
    x, y, w = 6, 3, 10  # columns 6..15, rows 3..16: every inside point's four cells
    part = np.ascontiguousarray(zbuf[y:, x:x + w]).ravel()
    out = np.zeros((len(q), 12))
    _corners_both(zbuf.ravel(), part, width, height, x, y, w, q, out)
    np.testing.assert_array_equal(out[:, 6:], out[:, :6])
    assert np.isinf(out[:20, :4]).all() and np.isfinite(out[20:, :4]).all()


def test_project_points_is_the_camera_s():
    from tests.datasets.test_synthetic_render import CAMERAS

    rng = np.random.default_rng(5)
    for name, cam in CAMERAS.items():
        lut, scale, sig_max, _ = _lens(cam, "circle").kernel_tables
        pts = rng.normal(0.0, 10.0, (3000, 3)) + [1.0, -2.0, 3.0]
        grads = rng.normal(size=(3000, 3))
        centre = np.array([1.0, -2.0, 3.0])
        angle = 0.3
        rot = np.array([[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]])
        uv, dist, front = np.zeros((3000, 2)), np.zeros(3000), np.zeros(3000, dtype=bool)
        project_points(lut, scale, sig_max, pts, grads, centre, rot, np.array([3.0, -1.0]), 1.5, uv, dist, front)
        cam_pts = (pts - centre) @ rot  # world -> camera frame (rot is camera-to-world)
        want = (cam.project(cam_pts) + 0.5) * 1.5 - 0.5 + [3.0, -1.0]
        seen = np.isfinite(uv[:, 0])
        assert seen.mean() > 0.2, name
        # In the image the table is within 1e-2 px of the camera model (its cells are ~1 px).
        inside = seen & (want[:, 0] > 0) & (want[:, 0] < 1.5 * cam.width) & (want[:, 1] > 0) & \
            (want[:, 1] < 1.5 * cam.height)
        assert inside.sum() > 200, name
        assert np.abs(uv[inside] - want[inside]).max() < 1e-2, name
        np.testing.assert_allclose(dist, np.linalg.norm(pts - centre, axis=1), rtol=1e-12)
        np.testing.assert_array_equal(front, np.einsum("ij,ij->i", grads, pts - centre) < 0)


@nb.njit
def _around_many(zbuf, width, height, q, out):
    for k in range(q.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = around(zbuf, width, height, q[k, 0], q[k, 1])
        z00, z01, z10, z11, _, _ = corners(zbuf, width, height, q[k, 0], q[k, 1])
        out[k, 3] = nearest(z00, z01, z10, z11)


def test_around_is_the_four_centres_and_their_blend():
    """around's (nearest, farthest, bilinear) against numpy's, on a grid with empty (inf) cells;
    and the bound occluded's early out rests on: the blend is at least the nearest (1 - 1e-12)."""
    rng = np.random.default_rng(3)
    width, height = 23, 17
    zbuf = rng.uniform(1.0, 50.0, width * height)
    zbuf[rng.random(zbuf.size) < 0.1] = np.inf
    q = np.column_stack([rng.uniform(-1.0, width, 5000), rng.uniform(-1.0, height, 5000)])
    q[:50] = np.column_stack([rng.integers(0, width, 50), rng.integers(0, height, 50)])  # on centres, edges
    out = np.zeros((len(q), 4))
    _around_many(zbuf, width, height, q, out)
    grid = zbuf.reshape(height, width)
    for (qx, qy), (near, far, bil, near_c) in zip(q, out):
        assert near == near_c
        if not (0.0 <= qx <= width - 1 and 0.0 <= qy <= height - 1):
            assert near == far == bil == np.inf
            continue
        x0, y0 = min(int(np.floor(qx)), width - 2), min(int(np.floor(qy)), height - 2)
        cell = grid[y0:y0 + 2, x0:x0 + 2]
        assert near == cell.min() and far == cell.max()
        if np.isfinite(cell).all():
            fx, fy = qx - x0, qy - y0
            w = np.array([[(1 - fx) * (1 - fy), fx * (1 - fy)], [(1 - fx) * fy, fx * fy]])
            assert bil == pytest.approx((w * cell).sum(), rel=1e-12)
            assert bil >= near * (1.0 - 1e-12)
        else:
            assert not bil < near  # inf or NaN (0 x inf): never below the nearest


def test_the_march_passes_its_iteration_counts_unliteral():
    """Every call of jit_march._at passes its iteration count as np.int64(k): numba types a
    bare integer constant as a literal and compiled _at (and the evaluate inlined in it) once
    per value, ~2 CPU-s each on a machine's first use (settle: 8.6 -> 3.1 s to compile)."""
    import ast
    import inspect

    from prism.datasets.synthetic import jit_march

    calls = [node for node in ast.walk(ast.parse(inspect.getsource(jit_march)))
             if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "_at"]
    assert len(calls) >= 5
    for call in calls:
        last = call.args[-1]
        assert isinstance(last, ast.Call) and ast.unparse(last.func) == "np.int64", ast.unparse(call)
