"""The fast renderer's mesh kernels (jit_mesh) against independent numpy statements of what
they compute: the wall's points and gradient (scene.py's f), the probe's view (directions,
turns, what the lens sees) and the band triangulation, and the mesh fast_mesh builds from them."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest

from prism.datasets.synthetic import make_path, make_scene
from prism.datasets.synthetic.fast import _camera
from prism.datasets.synthetic.fast_mesh import _lens, _mesh, _plan
from prism.datasets.synthetic.jit_mesh import _arc, _columns, mesh_bands, plan_density, probe_view, wall_grid
from prism.datasets.synthetic.jit_scene import evaluate, gradient, scene_tables, unmanaged_scene
from prism.datasets.synthetic.writers.c3vd import camera as c3vd_camera


@pytest.fixture(scope="module")
def scene():
    return make_scene(3, length_mm=600.0)


def _unit(a):
    return a / np.sqrt((a * a).sum(axis=-1, keepdims=True))


@nb.njit
def _gradient_at(tabs, pts, s0):
    """grad f (m, 3) at points pts (m, 3) from jit_scene.evaluate (8 Newton steps on s from s0)
    and jit_scene.gradient: the kernels' gradient where the point itself is found on f."""
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    out = np.empty((pts.shape[0], 3))
    for k in range(pts.shape[0]):
        e = evaluate(cl, folds, fold_next, polyps, polyp_near, geo, pts[k, 0], pts[k, 1], pts[k, 2], s0[k], 8)
        out[k, 0], out[k, 1], out[k, 2] = gradient(cl, geo, e)
    return out


def test_wall_grid_lies_on_the_wall_with_the_gradient_there(scene):
    s_rows = np.linspace(10.0, 300.0, 37)
    phi = np.linspace(0.0, 2 * np.pi, 50)
    pts, grads = np.empty((37 * 50, 3)), np.empty((37 * 50, 3))
    wall_grid(scene_tables(scene), s_rows, phi, pts, grads)
    s_guess = np.repeat(s_rows, 50)
    # The interpolated frame (N, B) is orthogonal to T only to ~1e-5, so a vertex's own closest
    # centreline point is a hair off its row: it lies within 1e-3 mm of the wall, not exactly.
    assert np.abs(scene.surface_residual(pts, s_guess=s_guess)).max() < 1e-3
    # The gradient against central differences of scene.py's f (h = 1e-4 mm). |grad f| ~ 1;
    # the kernels' analytic gradient differs from these by up to 2.6e-3 on this scene (it
    # takes the centreline frame's interpolation as fixed within a table step), and the mesh
    # uses it only to drop triangles facing away from the camera.
    h = 1e-4
    fd = np.stack([(scene.surface_residual(pts + h * e, s_guess=s_guess)
                    - scene.surface_residual(pts - h * e, s_guess=s_guess)) / (2 * h) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(grads, fd, atol=5e-3)
    # And the same gradient as the kernels compute at the point found on f (wall_grid's, PRECISE
    # without fastmath: with it, one vertex moved 1.3e-3 from this).
    np.testing.assert_allclose(grads, _gradient_at(scene_tables(scene), pts, s_guess), atol=1e-3)
    # The angle of each point about the centreline is its column's.
    _, phi_at, _ = scene.tube_coordinates(pts, s_guess=s_guess)
    np.testing.assert_allclose(np.angle(np.exp(1j * (phi_at - np.tile(phi, 37)))), 0.0, atol=1e-4)
    # Without a gradient (grads of no rows): the same points.
    alone = np.empty_like(pts)
    wall_grid(scene_tables(scene), s_rows, phi, alone, np.empty((0, 3)))
    np.testing.assert_array_equal(alone, pts)


def _probe_numpy(pts, origin, rot, also, theta):
    """What probe_view computes, in array statements."""
    cam = (pts - origin) @ rot
    dist = np.linalg.norm(cam, axis=-1)
    dirs = cam / dist[..., None]
    turn_s = np.linalg.norm(dirs[1:] - dirs[:-1], axis=-1)
    turn_p = np.linalg.norm(dirs[:, 1:] - dirs[:, :-1], axis=-1)
    ts = np.maximum(np.vstack([turn_s, turn_s[-1:]]), np.vstack([turn_s[:1], turn_s]))
    tp = np.maximum(np.hstack([turn_p, turn_p[:, :1]]), np.hstack([turn_p[:, -1:], turn_p]))
    seen = np.arccos(np.clip(dirs[..., 2], -1, 1)) <= theta + ts + tp + 0.02
    other = _unit((pts - also) @ rot)
    seen_other = np.arccos(np.clip(other[..., 2], -1, 1)) <= theta + ts + tp + 0.1
    return dist, turn_s, turn_p, seen, seen_other


def test_probe_view_is_its_array_statement(scene):
    path = make_path(scene, 12, 0.5, 3)
    pose, nxt = path.poses[4], path.poses[5]
    rot, origin, also = pose[:3, :3].copy(), pose[:3, 3].copy(), nxt[:3, 3].copy()
    s = np.linspace(max(_camera(scene, origin)[0] - 20.0, 0.0), _camera(scene, origin)[0] + 80.0, 101)
    pts = np.empty((101 * 65, 3))
    wall_grid(scene_tables(scene), s, np.linspace(0.0, 2 * math.pi, 65), pts, np.empty((0, 3)))
    pts = pts.reshape(101, 65, 3)
    theta = 0.9
    out = (np.empty((101, 65)), np.empty((100, 65)), np.empty((101, 64)), np.empty((101, 65), bool),
           np.empty((101, 65), bool))
    probe_view(pts, origin, rot, also, theta, *out)
    want = _probe_numpy(pts, origin, rot, also, theta)
    for got, ref in zip(out[:3], want[:3]):
        np.testing.assert_allclose(got, ref, rtol=1e-12)
    # Seen or not away from the margin's edge, where a rounding difference could flip it.
    for got, ref in zip(out[3:], want[3:]):
        assert 0 < ref.sum() < ref.size  # the test means something: some probes seen, some not
        assert (got != ref).sum() <= 2
    probe_view(pts, origin, rot, np.empty(0), theta, *out)
    assert not out[4].any()  # no other centre: nothing seen from it


def _density_numpy(seen, seen_other, dist, turn_s, turn_p, probe_s, kappa, alpha, step, sag, max_row):
    """What plan_density computes, in array statements."""
    def dilate(m):
        m = m | np.roll(m, 1, axis=1) | np.roll(m, -1, axis=1)
        return m | np.vstack([m[:1], m[:-1]]) | np.vstack([m[1:], m[-1:]])
    seen_p = dilate(seen[:, 1:] | seen[:, :-1])
    other_p = dilate(seen_other[:, 1:] | seen_other[:, :-1])
    seen_s = seen[1:] | seen[:-1]
    d = np.where(seen, dist, np.inf).min(axis=1)
    d = np.minimum(d, np.minimum(np.r_[d[:1], d[:-1]], np.r_[d[1:], d[-1:]]))
    dens = np.sqrt(kappa / (8.0 * sag * alpha * np.where(np.isfinite(d), d, 1e3)))
    rate = np.where(seen_s, turn_s, 0.0).max(axis=1) / np.diff(probe_s)
    seg = np.maximum(np.maximum(dens[1:], dens[:-1]), rate / (step * alpha))
    seg = np.where(seen_s.any(axis=1), np.maximum(seg, 1.0 / max_row), 1.0 / max_row)
    n_j = turn_p.shape[1]
    cols = np.where(seen_p, turn_p * (n_j / (2 * np.pi)) / (step * alpha), 0.0)
    return seg, np.where(other_p & ~seen_p, n_j / (2 * np.pi), cols)


def test_plan_density_is_its_array_statement(scene):
    rng = np.random.default_rng(4)
    n_p, n_j = 60, 64
    # Seen patches (not noise: dilation then has edges to grow), distances, turns, curvatures.
    seen = np.zeros((n_p, n_j + 1), bool)
    seen[10:30, 5:25] = True
    seen[40:42, 60:] = True  # wraps around in phi
    seen_other = np.zeros_like(seen)
    seen_other[25:50, 20:40] = True
    dist = rng.uniform(2.0, 80.0, seen.shape)
    turn_s, turn_p = rng.uniform(0.0, 0.05, (n_p - 1, n_j + 1)), rng.uniform(0.0, 0.05, (n_p, n_j))
    probe_s = np.cumsum(rng.uniform(0.8, 1.2, n_p))
    kappa = np.where(rng.random(n_p) < 0.3, rng.uniform(0.1, 2.0, n_p), 0.0)
    args = (seen, seen_other, dist, turn_s, turn_p, probe_s, kappa, 0.004, 6.0, 0.25, 2.0)
    seg, cols = np.empty(n_p - 1), np.empty((n_p, n_j))
    plan_density(*args, seg, cols)
    want_seg, want_cols = _density_numpy(*args)
    np.testing.assert_allclose(seg, want_seg, rtol=1e-14)
    np.testing.assert_allclose(cols, want_cols, rtol=1e-14)
    assert (seg > 0.5).any() and (cols == 0).any() and (cols == n_j / (2 * np.pi)).any()


def _columns_numpy(density):
    """What jit_mesh._columns computes, in array statements (None: nothing seen)."""
    mask, n = density > 0, density.size
    if not mask.any():
        return None
    first, count = 0, n
    if not mask.all():
        edges = np.flatnonzero(np.diff(np.concatenate([[1], np.tile(mask, 2).astype(np.int8), [1]])))
        starts, ends = edges[0::2], edges[1::2]  # the runs of unseen intervals, twice over
        longest = np.argmax(ends - starts)
        first, count = int(ends[longest]), int(n - (ends[longest] - starts[longest]))
    need = np.maximum(density[(first + np.arange(count)) % n] * (2 * np.pi / n), 1.0)
    cum = np.concatenate([[0.0], np.cumsum(need)])
    at = np.interp(np.linspace(0.0, cum[-1], int(np.ceil(cum[-1])) + 1), cum, np.arange(count + 1.0))
    return (first + at) * (2 * np.pi / n)


@pytest.mark.parametrize("seen", ["all", "none", "middle", "across phi = 0", "two tied gaps"])
def test_band_columns_span_the_shortest_arc_holding_what_is_seen(seen):
    rng = np.random.default_rng(5)
    density = rng.uniform(0.5, 40.0, 64)
    off = {"all": [], "none": range(64), "middle": [*range(0, 20), *range(50, 64)],
           "across phi = 0": range(10, 40), "two tied gaps": [*range(0, 10), *range(30, 40)]}[seen]
    density[list(off)] = 0.0
    first, count = _arc(density)
    n = _columns(density, first, count, np.empty(0))
    got, want = np.empty(n), _columns_numpy(density)
    assert _columns(density, first, count, got) == n
    if want is None:
        assert count == n == 0
        return
    np.testing.assert_allclose(got, want, rtol=1e-14)
    # Every seen interval's middle lies within the arc, and the columns are at least one an interval.
    seen_mid = (np.flatnonzero(density > 0) + 0.5) * 2 * np.pi / 64
    rel = (seen_mid - got[0]) % (2 * np.pi)
    assert (rel <= got[-1] - got[0] + 1e-12).all()
    assert len(got) - 1 >= (density > 0).sum()


def test_mesh_bands_lays_two_triangles_a_cell_band_by_band(scene):
    s_rows = np.linspace(50.0, 80.0, 9)
    bands = np.array([[0, 5], [4, 9]], dtype=np.int64)
    phis = [np.linspace(0.0, 2 * math.pi, 7), np.linspace(0.5, 2.0, 4)]
    phi_at = np.array([0, 7, 11], dtype=np.int64)
    n_v, n_t = 5 * 7 + 5 * 4, 2 * (4 * 6 + 4 * 3)
    verts, grads, svals = np.empty((n_v, 3)), np.empty((n_v, 3)), np.empty(n_v)
    tris = np.empty((n_t, 3), dtype=np.int64)
    mesh_bands(scene_tables(scene), s_rows, bands, np.concatenate(phis), phi_at, verts, grads, svals, tris)
    base, want_tris, want_s = 0, [], []
    for (a0, b0), phi in zip(bands, phis):
        pts, g = np.empty(((b0 - a0) * len(phi), 3)), np.empty(((b0 - a0) * len(phi), 3))
        wall_grid(scene_tables(scene), s_rows[a0:b0], phi, pts, g)
        np.testing.assert_array_equal(verts[base:base + len(pts)], pts)
        np.testing.assert_array_equal(grads[base:base + len(pts)], g)
        idx = base + np.arange(len(pts)).reshape(b0 - a0, len(phi))
        q00, q01, q10, q11 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
        want_tris += [np.stack([q00, q10, q01], -1).reshape(-1, 3), np.stack([q10, q11, q01], -1).reshape(-1, 3)]
        want_s.append(np.repeat(s_rows[a0:b0], len(phi)))
        base += len(pts)
    np.testing.assert_array_equal(tris, np.concatenate(want_tris))
    np.testing.assert_array_equal(svals, np.concatenate(want_s))


@pytest.mark.parametrize("also", [False, True])
def test_the_frame_s_mesh_is_closed_and_covers_what_the_lens_sees(scene, also):
    cam = c3vd_camera((90, 72))
    lens = _lens(cam, "circle")
    path = make_path(scene, 12, 0.5, 3)
    pose = path.poses[3]
    rot, origin = pose[:3, :3].copy(), pose[:3, 3].copy()
    s_cam = _camera(scene, origin)[0]
    nxt = path.poses[4][:3, 3] if also else None
    verts, grads, svals, tris, is_cap = _mesh(scene, *_plan(scene, lens, origin, rot, s_cam, nxt))
    assert tris.min() >= 0 and tris.max() == len(verts) - 1
    # The cap: a fan from one centre vertex (no gradient) around the far ring.
    centre = tris[is_cap, 0]
    assert is_cap.sum() > 0 and (centre == len(verts) - 1).all() and not grads[-1].any()
    assert svals[-1] == svals[tris[is_cap, 1]].max()
    # Every wall vertex lies on the wall, at its own arc length's row.
    wall = np.unique(tris[~is_cap])
    assert np.abs(scene.surface_residual(verts[wall], s_guess=svals[wall])).max() < 1e-3
    # The camera's axis meets a triangle: the mesh covers what the lens looks at.
    d = rot[:, 2]
    a, b, c = (verts[tris[~is_cap, k]] for k in range(3))
    e1, e2, pv = b - a, c - a, np.cross(d, c - a)
    det = (e1 * pv).sum(-1)
    tv = origin - a
    u = (tv * pv).sum(-1) / det
    v = (np.cross(tv, e1) * d).sum(-1) / det
    assert ((u >= 0) & (v >= 0) & (u + v <= 1)).any()


def test_the_camera_s_arc_length_and_wall_function_are_scene_s(scene):
    path = make_path(scene, 30, 0.5, 3)
    for pose in path.poses[::7]:
        origin = pose[:3, 3].copy()
        s, f = _camera(scene, origin)
        s_ref, _, _ = scene.tube_coordinates(origin[None])
        assert s == pytest.approx(float(s_ref[0]), abs=1e-9)
        assert f == pytest.approx(float(scene.surface_residual(origin[None])[0]), abs=1e-9)
        assert f > 0  # the path keeps the camera inside
    outside = path.poses[0][:3, 3] + 100.0
    assert _camera(scene, outside)[1] < 0
