"""Hyper-Kvasir's camera facts: the PRISM authors' lens on the centre square and their target pinhole."""

from __future__ import annotations

import numpy as np
import pytest

from prism.datasets.hyperkvasir import hyperkvasir_default_camera, paper_target_pinhole


def test_hyperkvasir_default_camera_has_the_papers_constants_and_scales_with_side():
    cam = hyperkvasir_default_camera(288)
    assert (cam.width, cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2) == (
        288, 213.95, 213.84, 142.21, 146.06, -0.42234, 0.10654)
    big = hyperkvasir_default_camera(576)
    assert big.width == big.height == 576
    assert big.fx == pytest.approx(2 * 213.95)
    assert big.cx == pytest.approx((142.21 + 0.5) * 2 - 0.5)
    back = big.scaled(0.5, 0.5)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(back, name) == pytest.approx(getattr(cam, name), abs=1e-12)
    assert big.k1 == cam.k1 and big.k2 == cam.k2


def test_paper_target_is_the_authors_K_at_288_and_scales_with_size():
    cam = paper_target_pinhole(288)
    assert cam.is_distortion_free and (cam.width, cam.height) == (288, 288)
    np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy], [184.99, 184.36, 138.94, 152.59], atol=0.01)
    big = paper_target_pinhole(576)
    # a normalised K times the size: doubling the size doubles fx, fy, cx and cy
    np.testing.assert_allclose(big.K, np.diag([2.0, 2.0, 1.0]) @ cam.K, rtol=1e-12)
    rect = paper_target_pinhole(320, 256)
    assert (rect.width, rect.height) == (320, 256) and rect.fy == pytest.approx(0.64013 * 256)
