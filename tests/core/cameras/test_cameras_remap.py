"""Undistortion tables: straight lines stay straight, identity, end-to-end cv2.remap, targets."""

from __future__ import annotations

import numpy as np
import pytest

from prism.core.cameras import (
    INVALID_COORDINATE,
    KannalaBrandt,
    PinholeRadTan,
    build_remap,
    convert_maps_fixed_point,
    remap_image,
    source_pinhole,
)
from prism.datasets.c3vd import C3VD_CAMERA
from prism.datasets.hyperkvasir import hyperkvasir_default_camera, paper_target_pinhole
from prism.core.errors import InputError

ENDO03 = KannalaBrandt(1440, 1080, 726.7941, 727.7907, 742.7416, 542.1428,
                       -0.1289632, -0.006051189, 0.001660961, -7.847858e-05)


def _bilinear(grid: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Sample a (H, W) array at float pixel coordinates (exact bilinear, float64)."""
    g = grid.astype(np.float64)
    u0 = np.floor(u).astype(int)
    v0 = np.floor(v).astype(int)
    a, b = u - u0, v - v0
    return ((1 - a) * (1 - b) * g[v0, u0] + a * (1 - b) * g[v0, u0 + 1]
            + (1 - a) * b * g[v0 + 1, u0] + a * b * g[v0 + 1, u0 + 1])


SOURCES = {
    "hyperkvasir-radtan": (hyperkvasir_default_camera(288), paper_target_pinhole(288)),
    "c3vd-omnidirectional": (C3VD_CAMERA, paper_target_pinhole(288)),
    "endomapper-kannala-brandt": (ENDO03, source_pinhole(ENDO03, 360, 270)),
}


@pytest.mark.parametrize("name", list(SOURCES))
def test_straight_3d_lines_map_back_to_their_source_projections(name):
    source, target = SOURCES[name]
    map_x, map_y = build_remap(source, target)
    assert map_x.dtype == np.float32 and map_x.shape == (target.height, target.width)
    w, h = target.width, target.height
    # Three 3-D segments whose pinhole images cross the target: a diagonal, a row, a column,
    # with depth varying along each (so the 3-D line is not a ray-plane artefact).
    ends = [((10, 12), (w - 12, h - 10)), ((5, h * 0.3), (w - 6, h * 0.3)), ((w * 0.8, 4), (w * 0.8, h - 5))]
    for (a, b) in ends:
        pa = target.unproject(np.array(a, dtype=float)) * 20.0
        pb = target.unproject(np.array(b, dtype=float)) * 45.0
        s = np.linspace(0, 1, 60)[:, None]
        line = pa + s * (pb - pa)
        t_px = target.project(line)
        # The pinhole image of a 3-D line is straight: collinear with its end points.
        d = np.array(b, dtype=float) - np.array(a, dtype=float)
        rel = t_px - np.array(a, dtype=float)
        off = np.abs(d[0] * rel[:, 1] - d[1] * rel[:, 0]) / np.linalg.norm(d)
        assert off.max() < 1e-9
        sampled = np.stack([_bilinear(map_x, t_px[:, 0], t_px[:, 1]), _bilinear(map_y, t_px[:, 0], t_px[:, 1])], -1)
        expected = source.project(line)
        err = np.linalg.norm(sampled - expected, axis=-1)
        assert err.max() < 0.1, f"{name}: line deviates by {err.max():.3f} px"


def test_a_pinhole_remapped_to_itself_is_the_identity():
    cam = PinholeRadTan(64, 48, 50.0, 52.0, 31.5, 23.5)
    map_x, map_y = build_remap(cam, cam)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    np.testing.assert_allclose(map_x, u, atol=1e-4)
    np.testing.assert_allclose(map_y, v, atol=1e-4)


def test_remapped_image_shows_each_ray_where_the_target_camera_sees_it():
    # A source image whose intensity is a smooth function of the ray direction; after
    # undistortion each target pixel must show the value of its own ray.
    source = hyperkvasir_default_camera(288)
    target = paper_target_pinhole(288)

    def shade(rays):
        return 128 + 60 * rays[..., 0] / rays[..., 2] - 40 * rays[..., 1] / rays[..., 2]

    u, v = np.meshgrid(np.arange(288.0), np.arange(288.0))
    image = shade(source.unproject(np.stack([u, v], -1))).astype(np.float32)
    maps = build_remap(source, target)
    expected = shade(target.unproject(np.stack([u, v], -1)))
    inside = (maps[0] >= 1) & (maps[0] <= 286) & (maps[1] >= 1) & (maps[1] <= 286)
    assert inside.mean() > 0.7
    out = remap_image(image, maps)
    assert np.abs(out[inside] - expected[inside]).max() < 0.05
    fixed = convert_maps_fixed_point(*maps)
    assert fixed[0].dtype == np.int16 and fixed[0].shape == (288, 288, 2)
    out_fixed = remap_image(image, fixed)
    assert np.abs(out_fixed[inside] - expected[inside]).max() < 0.1


def test_pixels_outside_the_source_field_are_marked_invalid_and_come_out_black():
    # This fisheye folds at theta = 1 / sqrt(0.9) rad (46.5 deg); the wide target's corners
    # look 82 degrees off axis, where the source has no pixel.
    source = KannalaBrandt(200, 150, 150.0, 150.0, 99.5, 74.5, -0.3, 0.0, 0.0, 0.0)
    target = PinholeRadTan(100, 100, 10.0, 10.0, 49.5, 49.5)
    map_x, map_y = build_remap(source, target)
    assert map_x[0, 0] == INVALID_COORDINATE and map_y[0, 0] == INVALID_COORDINATE
    assert np.isfinite(map_x).all()
    assert abs(map_x[50, 50] - source.cx) < 20 and abs(map_y[50, 50] - source.cy) < 20
    out = remap_image(np.full((source.height, source.width), 200, np.uint8), (map_x, map_y))
    assert out[0, 0] == 0 and out[50, 50] == 200


def test_source_pinhole_keeps_the_source_focal_length_rescaled():
    t = source_pinhole(ENDO03, 720, 540)
    half = ENDO03.scaled(0.5, 0.5)
    np.testing.assert_allclose([t.fx, t.fy, t.cx, t.cy], [half.fx, half.fy, half.cx, half.cy], rtol=1e-12)


def test_a_distorted_target_is_rejected():
    with pytest.raises(InputError, match="distortion-free"):
        build_remap(C3VD_CAMERA, hyperkvasir_default_camera(288))
