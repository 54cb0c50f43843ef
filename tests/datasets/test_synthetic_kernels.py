"""The fast renderer's compiled kernels (jit_scene, jit_texture, jit_shade, jit_image) against
the numpy code they re-state: scene.py's wall and gradient, texture.py's albedo, math's
atan2, edges.py's fold edges and render.py's encoding, point by point."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from prism.datasets.synthetic import RenderOptions, make_scene
from prism.datasets.synthetic.edges import fold_edge_map
from prism.datasets.synthetic.jit_image import encode, fold_edges, gamma_table
from prism.datasets.synthetic.jit_scene import evaluate, gradient, scene_tables, unmanaged_scene, wall_grid
from prism.datasets.synthetic.jit_shade import atan2
from prism.datasets.synthetic.jit_texture import albedo_wet_block, texture_tables, unmanaged_texture
from prism.datasets.synthetic.render import _encode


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


def test_wall_grid_lies_on_the_wall_with_the_gradient_there(scene):
    s_rows = np.linspace(10.0, 300.0, 37)
    phi = np.linspace(0.0, 2 * np.pi, 50)
    pts = np.empty((37, 50, 3))
    grads = np.empty((37, 50, 3))
    wall_grid(scene_tables(scene), s_rows, phi, pts, grads)
    flat = pts.reshape(-1, 3)
    s_guess = np.repeat(s_rows, 50)
    # The interpolated frame (N, B) is orthogonal to T only to ~1e-5, so a vertex's own closest
    # centreline point is a hair off its row: it lies within 1e-3 mm of the wall, not exactly.
    f = scene.surface_residual(flat, s_guess=s_guess)
    assert np.abs(f).max() < 1e-3
    got = _evaluate_many(scene_tables(scene), flat, s_guess)[:, 3:]
    np.testing.assert_allclose(grads.reshape(-1, 3), got, atol=1e-3)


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
