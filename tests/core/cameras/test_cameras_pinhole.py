"""PinholeRadTan: agreement with cv2.projectPoints, undistortion round trips, the valid field,
scaling/cropping, and the Hyper-Kvasir default camera."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from prism.core.cameras import PinholeRadTan, pinhole_from_K, scaled_K
from prism.datasets.hyperkvasir import hyperkvasir_default_camera
from prism.core.errors import InputError, ShapeError

# A lens with every OpenCV term non-zero; k1 < 0 with small k2, k3 makes the radial map fold
# at a finite radius, so its valid field is bounded.
FULL = PinholeRadTan(640, 480, 520.0, 515.0, 322.5, 241.0, k1=-0.28, k2=0.07, p1=1.2e-3, p2=-8e-4, k3=-0.004)


def _front_points(rng, n, max_tan):
    """n points in front of the camera with |(x/z, y/z)| < max_tan, depths 5-80 mm."""
    r = max_tan * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(5, 80, n)
    return np.stack([r * np.cos(phi) * z, r * np.sin(phi) * z, z], axis=-1)


def _pixel_grid(cam, n=61):
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, n), np.linspace(0, cam.height - 1, n))
    return np.stack([u, v], axis=-1)


@pytest.mark.parametrize("cam", [hyperkvasir_default_camera(288), FULL], ids=["hyperkvasir", "full"])
def test_project_matches_cv2_projectPoints(cam):
    rng = np.random.default_rng(0)
    limit = min(cam.max_radius, 1.5) * 0.99
    pts = _front_points(rng, 500, limit)
    ours = cam.project(pts)
    theirs, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), rtol=0, atol=1e-9)


def test_hyperkvasir_distortion_is_monotonic_everywhere():
    # 1 + 3 k1 r^2 + 5 k2 r^4 has no real root for k1 = -0.42234, k2 = 0.10654 (9 k1^2 < 20 k2),
    # so the whole image is inside the valid field and the round trip may cover all of it.
    cam = hyperkvasir_default_camera(288)
    assert 9 * cam.k1**2 < 20 * cam.k2
    assert math.isinf(cam.max_radius)


def test_unproject_then_project_round_trips_over_the_whole_hyperkvasir_image():
    cam = hyperkvasir_default_camera(288)
    px = _pixel_grid(cam)
    rays = cam.unproject(px)
    assert not np.isnan(rays).any()
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
    back = cam.project(rays * 42.0)
    assert np.max(np.linalg.norm(back - px, axis=-1)) < 1e-9


def test_unproject_round_trips_inside_the_monotonic_region_of_a_folding_lens():
    cam = FULL
    assert math.isfinite(cam.max_radius)
    px = _pixel_grid(cam, 81)
    # Stay strictly inside the disc where the radial distortion is monotonic (97 % of its radius,
    # in distorted normalised coordinates); outside it a pixel has no unique ray.
    m = np.hypot((px[..., 0] - cam.cx) / cam.fx, (px[..., 1] - cam.cy) / cam.fy)
    inside = m < 0.97 * cam.max_distorted_radius
    assert inside.mean() > 0.5
    rays = cam.unproject(px[inside])
    assert not np.isnan(rays).any()
    err = np.linalg.norm(cam.project(rays) - px[inside], axis=-1)
    assert err.max() < 1e-6


def test_project_then_unproject_gives_the_same_direction():
    cam = FULL
    pts = _front_points(np.random.default_rng(1), 300, 0.95 * cam.max_radius)
    rays = cam.unproject(cam.project(pts))
    expected = pts / np.linalg.norm(pts, axis=-1, keepdims=True)
    np.testing.assert_allclose(rays, expected, atol=1e-11)


def test_max_radius_is_where_the_radial_map_folds():
    cam = PinholeRadTan(100, 100, 50.0, 50.0, 49.5, 49.5, k1=-0.3)
    # r (1 + k1 r^2) has derivative 1 + 3 k1 r^2, zero at r = sqrt(-1 / (3 k1)).
    assert cam.max_radius == pytest.approx(math.sqrt(1 / 0.9), rel=1e-12)
    inside = np.array([[0.99 * cam.max_radius, 0.0, 1.0]])
    outside = np.array([[1.01 * cam.max_radius, 0.0, 1.0]])
    assert np.isfinite(cam.project(inside)).all()
    assert np.isnan(cam.project(outside)).all()
    far_pixel = cam.project(inside) + np.array([[5.0, 0.0]])
    assert np.isnan(cam.unproject(far_pixel)).all()


def test_points_behind_the_camera_project_to_nan():
    cam = hyperkvasir_default_camera(288)
    out = cam.project(np.array([[0.0, 0.0, -1.0], [1.0, 1.0, 0.0], [0.1, 0.0, 1.0]]))
    assert np.isnan(out[:2]).all() and np.isfinite(out[2]).all()


def test_distortion_free_pinhole_is_K_times_normalised_point():
    cam = pinhole_from_K([[200.0, 0, 100.5], [0, 190.0, 80.25], [0, 0, 1]], 200, 160)
    assert cam.is_distortion_free
    pts = np.array([[1.0, -2.0, 10.0], [0.0, 0.0, 3.0]])
    expected = (cam.K @ (pts / pts[:, 2:]).T).T[:, :2]
    np.testing.assert_allclose(cam.project(pts), expected, atol=1e-12)
    rays = cam.unproject(expected)
    np.testing.assert_allclose(rays, pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-14)


def test_scaled_camera_projects_to_scaled_pixels():
    cam = FULL
    pts = _front_points(np.random.default_rng(2), 100, 0.9 * cam.max_radius)
    half = cam.scaled(0.5, 0.25)
    assert (half.width, half.height) == (320, 120)
    expected = (cam.project(pts) + 0.5) * np.array([0.5, 0.25]) - 0.5
    np.testing.assert_allclose(half.project(pts), expected, atol=1e-10)


def test_scaled_K_of_a_bare_matrix_is_the_cameras_scaled_K_and_maps_pixel_centres():
    cam = FULL
    np.testing.assert_allclose(scaled_K(cam.K, 0.5, 0.25), cam.scaled(0.5, 0.25).K, atol=1e-12)
    K = np.array([[300.0, 2.0, 160.0], [0.0, 310.0, 120.5], [0.0, 0.0, 1.0]])  # with skew
    out = scaled_K(K, 0.3, 0.6)
    # A point's pixel (u, v) = K x; after resizing, the same point lands at (u + 0.5) s - 0.5.
    x = np.array([0.2, -0.1, 1.0])
    u = K @ x
    np.testing.assert_allclose(out @ x, [(u[0] + 0.5) * 0.3 - 0.5, (u[1] + 0.5) * 0.6 - 0.5, 1.0], atol=1e-12)
    with pytest.raises(InputError, match="3x3"):
        scaled_K(np.eye(4), 0.5, 0.5)


def test_cropped_camera_projects_to_shifted_pixels():
    cam = FULL
    pts = _front_points(np.random.default_rng(3), 100, 0.9 * cam.max_radius)
    crop = cam.cropped(80, 0, 480, 480)
    assert (crop.width, crop.height) == (480, 480)
    np.testing.assert_allclose(crop.project(pts), cam.project(pts) - np.array([80, 0]), atol=1e-10)


def test_scale_by_a_factor_that_is_not_a_whole_pixel_count_is_rejected():
    with pytest.raises(InputError, match="whole"):
        FULL.scaled(0.33, 0.33)
    with pytest.raises(InputError, match="crop"):
        FULL.cropped(600, 0, 100, 100)


def test_bad_parameters_and_shapes_are_rejected():
    with pytest.raises(InputError, match="fx"):
        PinholeRadTan(10, 10, -1.0, 1.0, 5.0, 5.0)
    with pytest.raises(InputError, match="width"):
        PinholeRadTan(0, 10, 1.0, 1.0, 5.0, 5.0)
    with pytest.raises(InputError, match="k1"):
        PinholeRadTan(10, 10, 1.0, 1.0, 5.0, 5.0, k1=float("nan"))
    with pytest.raises(ShapeError):
        FULL.project(np.zeros((4, 2)))
    with pytest.raises(ShapeError):
        FULL.unproject(np.zeros((4, 3)))
    with pytest.raises(InputError, match="3x3"):
        pinhole_from_K(np.eye(2), 10, 10)


def test_camera_is_frozen_and_hashable_by_value():
    a = hyperkvasir_default_camera(288)
    b = PinholeRadTan(288, 288, 213.95, 213.84, 142.21, 146.06, k1=-0.42234, k2=0.10654)
    assert a == b
    with pytest.raises(Exception):
        a.fx = 1.0  # type: ignore[misc]
