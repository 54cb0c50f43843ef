"""KannalaBrandt: agreement with cv2.fisheye.projectPoints, theta solve, round trips, valid field."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from prism.core.cameras import KannalaBrandt

# EndoMapper Endoscope_03 at full resolution (datasets.md / its ORB-SLAM3 YAML).
ENDO03 = KannalaBrandt(1440, 1080, 726.7941, 727.7907, 742.7416, 542.1428,
                       -0.1289632, -0.006051189, 0.001660961, -7.847858e-05)
# A lens whose theta_d folds before 90 degrees: 1 + 3 k1 t^2 = 0 at t = 1 / sqrt(0.9).
FOLDING = KannalaBrandt(400, 300, 150.0, 150.0, 199.5, 149.5, -0.3, 0.0, 0.0, 0.0)


def _points_at_angles(rng, n, max_theta):
    theta = rng.uniform(0, max_theta, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    dist = rng.uniform(3, 60, n)
    return dist[:, None] * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def test_project_matches_cv2_fisheye_projectPoints():
    pts = _points_at_angles(np.random.default_rng(0), 500, math.radians(85))
    ours = ENDO03.project(pts)
    theirs, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), ENDO03.K, ENDO03.D)
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), rtol=0, atol=1e-9)


def test_unproject_matches_cv2_fisheye_undistortPoints():
    u, v = np.meshgrid(np.linspace(300, 1100, 9), np.linspace(150, 900, 9))
    px = np.stack([u, v], -1).reshape(-1, 2)
    rays = ENDO03.unproject(px)
    norm = cv2.fisheye.undistortPoints(px.reshape(-1, 1, 2), ENDO03.K, ENDO03.D,
                                       criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], norm.reshape(-1, 2), atol=1e-8)


def test_unproject_then_project_round_trips_over_the_valid_field():
    u, v = np.meshgrid(np.linspace(0, ENDO03.width - 1, 73), np.linspace(0, ENDO03.height - 1, 55))
    px = np.stack([u, v], -1)
    rays = ENDO03.unproject(px)
    valid = ~np.isnan(rays[..., 0])
    # The field (theta < 90 deg) covers the image except the far left/right corners.
    assert 0.8 < valid.mean() < 1.0
    m = np.hypot((px[..., 0] - ENDO03.cx) / ENDO03.fx, (px[..., 1] - ENDO03.cy) / ENDO03.fy)
    limit = ENDO03._theta_d(ENDO03.max_theta)
    np.testing.assert_array_equal(valid, m <= limit)
    err = np.linalg.norm(ENDO03.project(rays[valid] * 17.0) - px[valid], axis=-1)
    assert err.max() < 1e-6
    assert err.max() < 1e-9  # the Newton solve is far more accurate than the tolerance asked for


def test_unprojected_rays_satisfy_the_kb_polynomial():
    px = np.array([[100.0, 540.0], [742.7416, 542.1428], [1000.0, 900.0]])
    rays = ENDO03.unproject(px)
    theta = np.arccos(rays[:, 2])
    theta_d = np.hypot((px[:, 0] - ENDO03.cx) / ENDO03.fx, (px[:, 1] - ENDO03.cy) / ENDO03.fy)
    k1, k2, k3, k4 = ENDO03.D
    independent = theta + k1 * theta**3 + k2 * theta**5 + k3 * theta**7 + k4 * theta**9
    np.testing.assert_allclose(independent, theta_d, atol=1e-13)
    np.testing.assert_allclose(rays[1], [0.0, 0.0, 1.0], atol=1e-15)


def test_folding_lens_field_ends_where_theta_d_stops_increasing():
    assert FOLDING.max_theta == pytest.approx(1 / math.sqrt(0.9), rel=1e-12)
    inside = _points_at_angles(np.random.default_rng(1), 200, 0.999 * FOLDING.max_theta)
    rays = FOLDING.unproject(FOLDING.project(inside))
    np.testing.assert_allclose(rays, inside / np.linalg.norm(inside, axis=-1, keepdims=True), atol=1e-7)
    t = 1.01 * FOLDING.max_theta
    assert np.isnan(FOLDING.project(np.array([math.sin(t), 0.0, math.cos(t)]))).all()


def test_points_behind_the_camera_and_the_origin_project_to_nan():
    out = ENDO03.project(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -0.01], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))
    assert np.isnan(out[:3]).all()
    np.testing.assert_allclose(out[3], [ENDO03.cx, ENDO03.cy])


def test_scaled_and_cropped_cameras_agree_with_the_original():
    pts = _points_at_angles(np.random.default_rng(2), 100, math.radians(80))
    half = ENDO03.scaled(0.5, 0.5)
    assert (half.width, half.height) == (720, 540)
    np.testing.assert_allclose(half.project(pts), (ENDO03.project(pts) + 0.5) * 0.5 - 0.5, atol=1e-10)
    crop = ENDO03.cropped(180, 0, 1080, 1080)
    np.testing.assert_allclose(crop.project(pts), ENDO03.project(pts) - [180, 0], atol=1e-10)
