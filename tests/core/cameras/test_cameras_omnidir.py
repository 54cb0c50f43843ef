"""Omnidirectional (Scaramuzza / C3VD): C3VD's renderer's formulas (render/Intrinsics.h,
render/Render.cu) written out independently, on the official constants and on the real
calibration file; numerical projection, round trips over the field, the field's edge,
scaling and cropping, and the row-major order of C3VD's Python example."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from prism.core.cameras import Omnidirectional, camera_from_dict, load_c3vd_calibration
from prism.datasets.c3vd import C3VD_CAMERA
from prism.core.errors import InputError

CAM = C3VD_CAMERA

# C3VD's official constants (python/exampleDataLoader.py; 0-based centre).
W, H = 1350, 1080
CX, CY = 678.544839263292, 542.975887548343
A0, A2, A3, A4 = 769.243600037458, -8.12770624150226e-4, 6.25674244578925e-7, -1.19662182144280e-9
C, D, E = 0.999986882249990, 0.00288273829525059, -0.00296316513429569


def _glm_mat2(c, d, e):
    """glm::mat2(c, d, e, 1.0): glm's constructor takes the values column by column."""
    return np.column_stack([(c, d), (e, 1.0)])


def _renderer_pixel2ray(px, cx=CX, cy=CY, poly=(A0, A2, A3, A4), cde=(C, D, E)):
    """Render.cu pixel2Ray: uvpp = inverse(stretchMat) * (px - center), rho = |uvpp|,
    ray = normalize(uvpp.x, uvpp.y, a0 + 0 rho + a2 rho^2 + a3 rho^3 + a4 rho^4)."""
    a0, a2, a3, a4 = poly
    uvp = np.asarray(px, dtype=np.float64) - [cx, cy]
    uvpp = uvp @ np.linalg.inv(_glm_mat2(*cde)).T
    rho = np.sqrt(uvpp[:, 0] ** 2 + uvpp[:, 1] ** 2)
    z = a0 + 0 * rho + a2 * rho**2 + a3 * rho**3 + a4 * rho**4
    ray = np.stack([uvpp[:, 0], uvpp[:, 1], z], axis=-1)
    return ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def _renderer_forward_project(v, cx=CX, cy=CY, poly=(A0, A2, A3, A4), cde=(C, D, E)):
    """Render.cu forwardProjectVertex: m = z / |xy|, rho = the least positive real root of
    a4 rho^4 + a3 rho^3 + a2 rho^2 - m rho + a0 (Quartic.cuh), raw_uv = xy / |xy| * rho,
    pixel = stretchMat * raw_uv + center."""
    a0, a2, a3, a4 = poly
    out = []
    for x, y, z in np.asarray(v, dtype=np.float64):
        r = math.sqrt(x * x + y * y) + 1e-20
        roots = np.roots([a4, a3, a2, -z / r, a0])
        real = roots[(np.abs(roots.imag) < 1e-9) & (roots.real > 0)].real
        rho = real.min() if real.size else 0.0
        raw_uv = np.array([x / r * rho, y / r * rho])
        out.append(_glm_mat2(*cde) @ raw_uv + [cx, cy])
    return np.array(out)


def _example_loader_ray(px):
    """C3VD's python/exampleDataLoader.py: inv([[c, d], [e, 1]]) on (px - centre), row-major."""
    uv = (np.asarray(px, dtype=np.float64) - [CX, CY]) @ np.linalg.inv(np.array([[C, D], [E, 1.0]])).T
    rho = np.linalg.norm(uv, axis=-1)
    ray = np.stack([uv[:, 0], uv[:, 1], A0 + A2 * rho**2 + A3 * rho**3 + A4 * rho**4], axis=-1)
    return ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def _real(relative: str) -> Path:
    env = os.environ.get("PRISM_SHARED_DATA")
    path = (Path(env) if env else Path(__file__).parents[3] / ".." / "shared" / "data") / relative
    if not path.is_file():
        pytest.skip(f"real sample {relative} not available (set PRISM_SHARED_DATA)")
    return path


def _real_camera_and_mask_pixels(step: int):
    """The real calibration file's camera, its 1-based centre and c, d, e as the renderer takes
    them (the file's columns e f g), and every `step`-th pixel inside the real mask."""
    path = _real("c3vd/calibration/cfhq190l_omnidirectional_values.txt")
    mask = cv2.imread(str(_real("c3vd/calibration/mask.png")), cv2.IMREAD_GRAYSCALE)
    values = [float(t) for t in path.read_text().split()]
    _, _, cx1, cy1, a0, a2, a3, a4, fe, ff, fg = values
    renderer = dict(cx=cx1 - 1, cy=cy1 - 1, poly=(a0, a2, a3, a4), cde=(fe, ff, fg))
    v, u = np.nonzero(mask > 0)
    px = np.stack([u, v], axis=-1)[::step].astype(np.float64)
    return load_c3vd_calibration(path), renderer, px


def _field_pixels(n=81):
    u, v = np.meshgrid(np.linspace(0, CAM.width - 1, n), np.linspace(0, CAM.height - 1, n))
    return np.stack([u, v], -1).reshape(-1, 2)


def test_c3vd_constants_are_the_official_ones_in_the_renderers_order():
    assert (CAM.width, CAM.height) == (W, H)
    assert (CAM.cx, CAM.cy) == (CX, CY)
    assert CAM.poly == (A0, 0.0, A2, A3, A4)
    assert (CAM.c, CAM.d, CAM.e) == (C, D, E)
    assert CAM.stretch_order == "column-major"
    np.testing.assert_array_equal(CAM.stretch, [[C, E], [D, 1.0]])


def test_unproject_matches_the_renderers_pixel2ray():
    px = _field_pixels(41)
    rays = CAM.unproject(px)
    ref = _renderer_pixel2ray(px)
    valid = ~np.isnan(rays[:, 0])
    assert valid.mean() > 0.9
    np.testing.assert_allclose(rays[valid], ref[valid], atol=1e-14)
    # point = depth * ray / ray_z gives the z-depth the C3VD depth maps store
    depth = 37.5
    pts = depth * rays[valid] / rays[valid, 2:]
    np.testing.assert_allclose(pts[:, 2], depth)
    np.testing.assert_allclose(pts, depth * ref[valid] / ref[valid, 2:], rtol=1e-12)


def test_project_matches_the_renderers_forward_projection():
    rng = np.random.default_rng(3)
    theta = rng.uniform(0, 1.45, 300)  # up to 83 degrees, past the mask's edge (~75 degrees)
    phi = rng.uniform(0, 2 * np.pi, 300)
    pts = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    pts *= rng.uniform(1, 100, (300, 1))
    np.testing.assert_allclose(CAM.project(pts), _renderer_forward_project(pts), atol=1e-6)


def test_real_calibration_matches_the_renderers_formulas_inside_the_mask():
    cam, renderer, px = _real_camera_and_mask_pixels(step=97)
    assert len(px) > 10000
    rays = cam.unproject(px)
    np.testing.assert_allclose(rays, _renderer_pixel2ray(px, **renderer), atol=1e-13)
    pts = rays * np.random.default_rng(4).uniform(5, 100, (len(px), 1))
    sample = pts[::20]
    np.testing.assert_allclose(cam.project(sample), _renderer_forward_project(sample, **renderer), atol=1e-6)
    # the round trip project(unproject(x)) == x over the whole mask
    np.testing.assert_allclose(cam.project(pts), px, atol=1e-9)


def test_the_example_loaders_row_major_order_differs_by_pixels_inside_the_mask():
    # Why the order matters: C3VD's depth at a pixel lies on the renderer's ray; the example
    # loader's ray through the same pixel points elsewhere, by over 4 source pixels at the rim.
    cam, _, px = _real_camera_and_mask_pixels(step=7)
    row_major = dataclasses.replace(cam, stretch_order="row-major")
    moved = np.linalg.norm(row_major.project(cam.unproject(px) * 50.0) - px, axis=-1)
    assert moved.max() > 4.0 and moved.max() < 4.5
    assert (moved > 1.0).mean() > 0.5
    # and the row-major camera is exactly the example loader
    np.testing.assert_allclose(row_major.unproject(px), _example_loader_ray(px), atol=1e-13)


def test_unproject_then_project_round_trips_over_the_valid_field():
    px = _field_pixels()
    rays = CAM.unproject(px)
    valid = ~np.isnan(rays[:, 0])
    back = CAM.project(rays[valid] * 50.0)
    err = np.linalg.norm(back - px[valid], axis=-1)
    assert err.max() < 1e-6
    assert err.max() < 1e-9  # the numerical projection is solved to ~1e-12 px


def test_project_then_unproject_round_trips_for_points_in_the_field():
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, 0.99 * CAM.max_theta, 500)
    phi = rng.uniform(0, 2 * np.pi, 500)
    dirs = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    pts = dirs * rng.uniform(1, 100, (500, 1))
    np.testing.assert_allclose(CAM.unproject(CAM.project(pts)), dirs, atol=1e-12)


def test_projection_satisfies_the_polynomial_independently():
    # The projected pixel's reference ray must be parallel to the point.
    pts = np.array([[3.0, -2.0, 10.0], [-40.0, 5.0, 12.0], [0.5, 0.5, 50.0]])
    px = CAM.project(pts)
    ref = _renderer_pixel2ray(px)
    cross = np.cross(ref / np.linalg.norm(ref, axis=1, keepdims=True), pts / np.linalg.norm(pts, axis=1, keepdims=True))
    assert np.abs(cross).max() < 1e-13


def test_field_ends_at_90_degrees_for_c3vd_and_is_nan_beyond():
    f = np.polynomial.polynomial.polyval(CAM.max_rho, CAM.poly)
    assert abs(f) < 1e-3 and 800 < CAM.max_rho < 860
    assert CAM.max_theta == pytest.approx(math.pi / 2, abs=1e-6)
    out = CAM.project(np.array([[1.0, 0.0, -0.1], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]))
    assert np.isnan(out).all()
    corner = CAM.unproject(np.array([[0.0, 0.0], [CAM.cx, CAM.cy]]))
    assert np.isnan(corner[0]).all()  # the image corner is ~870 px out: beyond 90 degrees
    np.testing.assert_allclose(corner[1], [0, 0, 1], atol=1e-15)


def test_field_ends_where_the_angle_stops_increasing():
    # f = 100 + 0.01 rho^2: f - rho f' = 100 - 0.01 rho^2 = 0 at rho = 100, before 90 degrees.
    cam = Omnidirectional(400, 400, 199.5, 199.5, (100.0, 0.0, 0.01))
    assert cam.max_rho == pytest.approx(100.0, rel=1e-12)
    assert cam.max_theta == pytest.approx(math.atan2(100, 200), rel=1e-12)
    assert np.isnan(cam.unproject(np.array([[199.5 + 101, 199.5]]))).all()
    ok = cam.unproject(np.array([[199.5 + 99, 199.5]]))
    np.testing.assert_allclose(cam.project(ok), [[199.5 + 99, 199.5]], atol=1e-9)


# A camera with a strong shear, so that the two orders differ by far more than the tolerances.
SHEARED = dict(width=W, height=H, cx=CX, cy=CY, poly=CAM.poly, c=0.97, d=0.04, e=-0.03)
BOTH_ORDERS = pytest.mark.parametrize("order", ["row-major", "column-major"])


@BOTH_ORDERS
@pytest.mark.parametrize("sx, sy", [(0.4, 0.5), (0.2, 0.2), (2.0, 1.0)])
def test_scaled_camera_projects_to_scaled_pixels_even_anisotropically(sx, sy, order):
    cam = Omnidirectional(**SHEARED, stretch_order=order)
    rng = np.random.default_rng(1)
    pts = rng.uniform([-30, -30, 5], [30, 30, 60], (200, 3))
    small = cam.scaled(sx, sy)
    assert (small.width, small.height) == (round(1350 * sx), round(1080 * sy))
    assert small.stretch_order == order
    expected = (cam.project(pts) + 0.5) * np.array([sx, sy]) - 0.5
    np.testing.assert_allclose(small.project(pts), expected, atol=1e-9)
    np.testing.assert_allclose(small.unproject(expected), cam.unproject(cam.project(pts)), atol=1e-12)


@BOTH_ORDERS
def test_cropped_camera_projects_to_shifted_pixels(order):
    cam = Omnidirectional(**SHEARED, stretch_order=order)
    pts = np.random.default_rng(2).uniform([-30, -30, 5], [30, 30, 60], (200, 3))
    crop = cam.cropped(135, 0, 1080, 1080)
    assert crop.stretch_order == order
    np.testing.assert_allclose(crop.project(pts), cam.project(pts) - [135, 0], atol=1e-12)


@BOTH_ORDERS
def test_each_order_applies_its_matrix_and_round_trips(order):
    cam = Omnidirectional(**SHEARED, stretch_order=order)
    S = [[0.97, 0.04], [-0.03, 1.0]] if order == "row-major" else [[0.97, -0.03], [0.04, 1.0]]
    np.testing.assert_array_equal(cam.stretch, S)
    # a point on the x axis lands at centre + rho * (first column of S)
    px = cam.project(np.array([[1.0, 0.0, 1.0]]))[0]
    rho = np.hypot(*(np.linalg.inv(S) @ (px - [CX, CY])))
    np.testing.assert_allclose(px, [CX, CY] + rho * np.array(S)[:, 0], atol=1e-9)
    grid = _field_pixels(21)
    rays = cam.unproject(grid)
    ok = ~np.isnan(rays[:, 0])
    np.testing.assert_allclose(cam.project(rays[ok] * 20.0), grid[ok], atol=1e-9)


def test_row_major_is_the_default_and_the_order_survives_to_dict():
    assert Omnidirectional(**SHEARED).stretch_order == "row-major"
    d = CAM.to_dict()
    assert d["stretch_order"] == "column-major"
    assert camera_from_dict(d) == CAM
    legacy = {k: v for k, v in d.items() if k != "stretch_order"}  # stores and YAMLs from before
    assert camera_from_dict(legacy).stretch_order == "row-major"


def test_an_unknown_stretch_order_is_refused():
    with pytest.raises(InputError, match=r"stretch_order must be one of \('row-major', 'column-major'\), "
                                         r"got 'transposed'"):
        Omnidirectional(**SHEARED, stretch_order="transposed")
    with pytest.raises(InputError, match=r"cam.yaml: field 'stretch_order' must be a word, got 1"):
        camera_from_dict({**CAM.to_dict(), "stretch_order": 1}, source="cam.yaml")
    with pytest.raises(InputError, match=r"cam.yaml: .*stretch_order must be one of"):
        camera_from_dict({**CAM.to_dict(), "stretch_order": "rows"}, source="cam.yaml")


def test_bad_parameters_are_rejected():
    with pytest.raises(InputError, match="a0"):
        Omnidirectional(100, 100, 50.0, 50.0, (-769.0, 0.0, 1e-3))
    with pytest.raises(InputError, match="singular"):
        Omnidirectional(100, 100, 50.0, 50.0, (100.0, 0.0, -1e-3), c=1.0, d=1.0, e=1.0)
    with pytest.raises(InputError, match="poly"):
        Omnidirectional(100, 100, 50.0, 50.0, ())
