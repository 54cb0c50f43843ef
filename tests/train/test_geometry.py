"""Tests for prism.train.geometry: rotations, poses, intrinsics, projection and warping."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from prism.core.errors import ShapeError
from prism.train import geometry as geo
from prism.train.losses import photometric_error


def _intrinsics(*rows: tuple[float, float, float, float, float], dtype=torch.float32) -> torch.Tensor:
    """K per sample from (fx, fy, cx, cy, skew) tuples."""
    ks = [[[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]] for fx, fy, cx, cy, s in rows]
    return torch.tensor(ks, dtype=dtype)


def _texture(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """A smooth 3-channel texture in [0.2, 0.8], evaluated at continuous pixel coordinates (..)."""
    channels = []
    for c, (angle, period, phase) in enumerate([(0.3, 15.0, 0.0), (1.2, 18.0, 1.0), (2.2, 13.0, 2.0)]):
        a = 2 * math.pi * (u * math.cos(angle) + v * math.sin(angle)) / period + phase
        b = 2 * math.pi * (u * math.sin(angle + c) - v * math.cos(angle)) / (period * 1.7)
        channels.append(0.5 + 0.2 * torch.sin(a) + 0.1 * torch.cos(b))
    return torch.stack(channels, dim=-3)


def _render(pixel_map, height: int, width: int) -> torch.Tensor:
    """Image (3, H, W) whose pixel (u, v) shows the texture at pixel_map(u, v) (continuous)."""
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                          indexing="ij")
    uu, vv = pixel_map(u, v)
    return _texture(uu, vv).float()


def _random_pose(gen: torch.Generator, batch: int, rot: float, trans: float, dtype=torch.float32) -> torch.Tensor:
    aa = rot * torch.randn(batch, 3, generator=gen, dtype=dtype)
    t = trans * torch.randn(batch, 3, generator=gen, dtype=dtype)
    return geo.pose_vec_to_matrix(aa, t)


# --- rotations and poses -------------------------------------------------------------------------

def test_axis_angle_matches_matrix_exponential_of_skew_matrix():
    gen = torch.Generator().manual_seed(0)
    aa = torch.cat([
        torch.randn(20, 3, generator=gen, dtype=torch.float64) * 2.0,  # large angles, up to ~pi and beyond
        torch.randn(5, 3, generator=gen, dtype=torch.float64) * 1e-4,  # inside the Taylor branch
        torch.zeros(1, 3, dtype=torch.float64),
    ])
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1),
                        torch.stack([-y, x, zero], -1)], -2)
    expected = torch.linalg.matrix_exp(skew)
    R = geo.axis_angle_to_matrix(aa)
    torch.testing.assert_close(R, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(26, 3, 3),
                               atol=1e-12, rtol=0)


def test_axis_angle_small_angles_are_accurate_in_float32():
    aa = torch.tensor([[3e-4, -2e-4, 1e-4], [1e-3, 0.0, 0.0], [2e-3, 1e-3, -1e-3]], dtype=torch.float64)
    expected = geo.axis_angle_to_matrix(aa)
    torch.testing.assert_close(geo.axis_angle_to_matrix(aa.float()).double(), expected, atol=2e-7, rtol=0)


def test_axis_angle_gradcheck_including_zero_angle():
    gen = torch.Generator().manual_seed(1)
    for scale in (1.0, 1e-4):
        aa = (scale * torch.randn(3, 3, generator=gen, dtype=torch.float64)).requires_grad_()
        assert torch.autograd.gradcheck(geo.axis_angle_to_matrix, (aa,))
    zero = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(geo.axis_angle_to_matrix, (zero,))
    # The derivative at zero is the skew generator: d R / d w_x applied to e_y gives e_z.
    (grad,) = torch.autograd.grad(geo.axis_angle_to_matrix(zero)[0, 2, 1], zero)
    assert grad.tolist() == [[1.0, 0.0, 0.0]]


def test_pose_vec_without_invert_rotates_then_translates():
    aa = torch.tensor([[0.0, 0.0, math.pi / 2]])
    t = torch.tensor([[1.0, 2.0, 3.0]])
    T = geo.pose_vec_to_matrix(aa, t, invert=False)
    point = torch.tensor([[[1.0], [0.0], [0.0]]])
    moved = geo.transform_points(T, point)
    torch.testing.assert_close(moved[0, :, 0], torch.tensor([1.0, 3.0, 3.0]), atol=1e-6, rtol=0)


def test_pose_vec_invert_gives_the_exact_inverse():
    gen = torch.Generator().manual_seed(2)
    aa = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    t = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    M = geo.pose_vec_to_matrix(aa, t, invert=False)
    M_inv = geo.pose_vec_to_matrix(aa, t, invert=True)
    torch.testing.assert_close(M_inv, torch.linalg.inv(M), atol=1e-12, rtol=0)
    torch.testing.assert_close(M_inv @ M, torch.eye(4, dtype=torch.float64).expand(4, 4, 4), atol=1e-12, rtol=0)


def test_relative_pose_maps_target_camera_points_to_source_camera_points():
    gen = torch.Generator().manual_seed(3)
    cam_to_world_t = _random_pose(gen, 2, 0.5, 10.0, torch.float64)
    cam_to_world_s = _random_pose(gen, 2, 0.5, 10.0, torch.float64)
    world = torch.randn(2, 3, 5, generator=gen, dtype=torch.float64)
    in_target = geo.transform_points(geo.invert_rigid(cam_to_world_t), world)
    in_source = geo.transform_points(geo.invert_rigid(cam_to_world_s), world)
    T = geo.relative_pose(cam_to_world_t, cam_to_world_s)
    torch.testing.assert_close(geo.transform_points(T, in_target), in_source, atol=1e-10, rtol=0)


def test_pose_vec_rejects_wrong_shapes():
    with pytest.raises(ShapeError, match="axis_angle"):
        geo.pose_vec_to_matrix(torch.zeros(2, 4), torch.zeros(2, 3))
    with pytest.raises(ShapeError, match="translation"):
        geo.pose_vec_to_matrix(torch.zeros(2, 3), torch.zeros(3, 3))


# --- intrinsics -----------------------------------------------------------------------------------

def test_invert_intrinsics_matches_linalg_inverse_with_skew():
    K = _intrinsics((200.0, 180.0, 143.5, 150.2, 0.0), (90.0, 95.0, 40.0, 35.0, 1.5), dtype=torch.float64)
    torch.testing.assert_close(geo.invert_intrinsics(K), torch.linalg.inv(K), atol=1e-14, rtol=0)


def test_scale_intrinsics_agrees_with_area_downsampling_of_the_image():
    # A linear ramp is sampled exactly by bilinear interpolation, so projecting a 3D point with the
    # full-size K into the full image, and with the scaled K into the 2x2-averaged image, must read
    # the same value. Scaling cx by s alone (Monodepth2) is off by a quarter pixel at this level.
    height, width = 16, 24
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                          indexing="ij")
    ramp = (0.03 * u + 0.05 * v + 0.1)[None, None].expand(2, 1, height, width)
    half = F.avg_pool2d(ramp, 2)
    K = _intrinsics((20.0, 22.0, 11.2, 7.4, 0.0), (30.0, 25.0, 12.0, 8.3, 0.7), dtype=torch.float64)
    K_half = geo.scale_intrinsics(K, 0.5, 0.5)
    points = torch.tensor([[[0.3, -0.2, 0.1], [0.1, 0.2, -0.25], [1.0, 1.0, 1.0]]], dtype=torch.float64).expand(2, 3, 3)

    def read(image, pixels):
        h, w = image.shape[-2:]
        grid = geo.pixels_to_grid(pixels[..., None], h, w)  # (B, 3, 1, 2)
        return geo.warp(image, grid)[:, 0, :, 0]

    full = read(ramp, geo.project(points, K))
    coarse = read(half, geo.project(points, K_half))
    torch.testing.assert_close(coarse, full, atol=1e-12, rtol=0)
    assert K_half[:, 0, 0].tolist() == [10.0, 15.0]
    naive = K.clone()
    naive[:, :2] *= 0.5
    assert (read(half, geo.project(points, naive)) - full).abs().min() > 0.005


def test_scale_intrinsics_accepts_per_sample_factors():
    K = _intrinsics((20.0, 22.0, 11.5, 7.5, 0.0), (30.0, 25.0, 12.0, 8.0, 0.0))
    scaled = geo.scale_intrinsics(K, torch.tensor([0.5, 2.0]), torch.tensor([0.25, 1.0]))
    assert scaled[:, 0, 0].tolist() == [10.0, 60.0]
    assert scaled[:, 1, 1].tolist() == [5.5, 25.0]
    assert scaled[:, 0, 2].tolist() == [(11.5 + 0.5) * 0.5 - 0.5, (12.0 + 0.5) * 2.0 - 0.5]


# --- back-projection, projection, warping ---------------------------------------------------------

def test_project_of_backproject_returns_the_pixel_grid_and_the_depth():
    gen = torch.Generator().manual_seed(4)
    K = _intrinsics((40.0, 38.0, 15.5, 11.5, 0.0), (25.0, 27.0, 14.0, 12.5, 0.8))
    depth = 1.0 + 5.0 * torch.rand(2, 1, 24, 32, generator=gen)
    points = geo.backproject(depth, geo.invert_intrinsics(K))
    assert points.shape == (2, 3, 24 * 32)
    torch.testing.assert_close(points[:, 2:], depth.reshape(2, 1, -1), atol=1e-6, rtol=1e-6)
    pixels = geo.project(points, K)
    torch.testing.assert_close(pixels, geo.pixel_grid(24, 32)[:2].expand(2, 2, -1), atol=1e-4, rtol=0)


def test_identity_pose_warps_an_image_onto_itself_for_any_intrinsics():
    gen = torch.Generator().manual_seed(5)
    image = torch.rand(3, 3, 20, 28, generator=gen)
    depth = 0.5 + 10.0 * torch.rand(3, 1, 20, 28, generator=gen)
    K = _intrinsics((30.0, 29.0, 13.5, 9.5, 0.0), (300.0, 250.0, 2.0, 17.0, 3.0), (11.0, 13.0, 20.0, 4.0, -0.4))
    grid, in_bounds = geo.warp_grid(depth, K, torch.eye(4).expand(3, 4, 4))
    assert grid.shape == (3, 20, 28, 2) and in_bounds.shape == (3, 1, 20, 28)
    assert in_bounds.dtype == torch.bool and bool(in_bounds.all())
    torch.testing.assert_close(geo.warp(image, grid), image, atol=2e-5, rtol=0)


def test_sideways_translation_shifts_by_fx_t_over_z_with_a_different_K_per_sample():
    # A fronto-parallel plane at depth z, camera moved by t along x: a target pixel u lands at
    # u + fx t / z in the source. Integer shifts make bilinear sampling exact. Sample 1 has
    # another fx; using sample 0's K for it would shift by 3.125 px instead of 5.
    height, width, z = 12, 20, 4.0
    K = _intrinsics((100.0, 90.0, 9.5, 5.5, 0.0), (160.0, 150.0, 10.0, 6.0, 0.0))
    shifts = [3, 5]
    T = torch.eye(4).repeat(2, 1, 1)
    for b, (d, fx) in enumerate(zip(shifts, K[:, 0, 0].tolist())):
        T[b, 0, 3] = d * z / fx
    gen = torch.Generator().manual_seed(6)
    target = torch.rand(2, 3, height, width, generator=gen)
    source = torch.zeros_like(target)
    for b, d in enumerate(shifts):
        source[b, :, :, d:] = target[b, :, :, : width - d]
    grid, in_bounds = geo.warp_grid(torch.full((2, 1, height, width), z), K, T)
    warped = geo.warp(source, grid)
    for b, d in enumerate(shifts):
        # Exactly the last d columns fall outside the source image.
        assert bool(in_bounds[b, :, :, : width - d].all()) and not bool(in_bounds[b, :, :, width - d:].any())
        torch.testing.assert_close(warped[b, :, :, : width - d], target[b, :, :, : width - d], atol=1e-4, rtol=0)


def test_tilted_plane_with_general_motion_follows_the_plane_homography():
    # Plane n.X = dist in the target frame: target pixel p maps to H p in the source, with
    # H = K (R + t n^T / dist) K^-1. The source is rendered analytically from the texture, so the
    # warped source must match the target (up to bilinear interpolation of a smooth texture).
    height, width = 32, 40
    K = _intrinsics((36.0, 34.0, 19.5, 15.5, 0.0), (50.0, 48.0, 21.0, 16.0, 0.5), dtype=torch.float64)
    normal = torch.tensor([[0.2, -0.1, 1.0], [-0.3, 0.25, 1.0]], dtype=torch.float64)
    normal = normal / normal.norm(dim=1, keepdim=True)
    dist = torch.tensor([5.0, 8.0], dtype=torch.float64)
    aa = torch.tensor([[0.02, -0.03, 0.05], [-0.04, 0.02, -0.03]], dtype=torch.float64)
    t = torch.tensor([[0.15, -0.1, 0.2], [-0.2, 0.15, -0.3]], dtype=torch.float64)
    T = geo.pose_vec_to_matrix(aa, t)
    rays = geo.invert_intrinsics(K) @ geo.pixel_grid(height, width, dtype=torch.float64)
    depth = (dist[:, None] / (normal[:, None, :] @ rays)[:, 0]).reshape(2, 1, height, width)
    H = K @ (T[:, :3, :3] + t[:, :, None] @ normal[:, None, :] / dist[:, None, None]) @ geo.invert_intrinsics(K)

    grid, in_bounds = geo.warp_grid(depth, K, T)
    expected = H @ geo.pixel_grid(height, width, dtype=torch.float64)
    expected = (expected[:, :2] / expected[:, 2:]).reshape(2, 2, height, width)
    torch.testing.assert_close(grid, geo.pixels_to_grid(expected, height, width), atol=1e-10, rtol=0)

    targets, sources = [], []
    for b in range(2):
        H_inv = torch.linalg.inv(H[b])

        def from_source(u, v, H_inv=H_inv):
            p = H_inv @ torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(u.numel(), dtype=u.dtype)])
            return (p[0] / p[2]).reshape(u.shape), (p[1] / p[2]).reshape(u.shape)

        targets.append(_render(lambda u, v: (u, v), height, width))
        sources.append(_render(from_source, height, width))
    target, source = torch.stack(targets), torch.stack(sources)
    assert 0.5 < in_bounds.float().mean() < 1.0  # the motion moves part of the view out of the image

    error = photometric_error(geo.warp(source, grid.float()), target)
    good = error[in_bounds].mean()
    wrong_grid, _ = geo.warp_grid(depth, K, geo.pose_vec_to_matrix(aa, t + 0.05))
    wrong = photometric_error(geo.warp(source, wrong_grid.float()), target)[in_bounds].mean()
    assert good < 0.01
    assert wrong > 5 * good


def test_points_behind_the_source_camera_are_out_of_bounds():
    K = _intrinsics((20.0, 20.0, 7.5, 7.5, 0.0))
    T = torch.eye(4)[None].clone()
    T[0, 2, 3] = -3.0  # z_source = z_target - 3: the source camera has moved past the plane at depth 2
    _, in_bounds = geo.warp_grid(torch.full((1, 1, 16, 16), 2.0), K, T)
    assert not bool(in_bounds.any())


def test_warp_grid_rejects_mismatched_batches():
    K = _intrinsics((20.0, 20.0, 7.5, 7.5, 0.0))
    with pytest.raises(ShapeError, match="K"):
        geo.warp_grid(torch.ones(2, 1, 8, 8), K, torch.eye(4).expand(2, 4, 4))
    with pytest.raises(ShapeError, match="depth"):
        geo.warp_grid(torch.ones(1, 8, 8), K, torch.eye(4)[None])


def test_warp_and_warp_grid_gradcheck_in_float64():
    gen = torch.Generator().manual_seed(7)
    image = torch.rand(2, 2, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    grid = (1.8 * torch.rand(2, 4, 3, 2, generator=gen, dtype=torch.float64) - 0.9).requires_grad_()
    assert torch.autograd.gradcheck(geo.warp, (image, grid))

    K = _intrinsics((6.0, 5.0, 2.5, 2.0, 0.0), (7.0, 6.5, 2.4, 1.8, 0.2), dtype=torch.float64)
    depth = (2.0 + torch.rand(2, 1, 5, 6, generator=gen, dtype=torch.float64)).requires_grad_()
    aa = (0.05 * torch.randn(2, 3, generator=gen, dtype=torch.float64)).requires_grad_()
    t = (0.1 * torch.randn(2, 3, generator=gen, dtype=torch.float64)).requires_grad_()

    def warped(depth, aa, t, image):
        grid, _ = geo.warp_grid(depth, K, geo.pose_vec_to_matrix(aa, t, invert=True))
        return geo.warp(image, grid)

    assert torch.autograd.gradcheck(warped, (depth, aa, t, image))


def test_bf16_autocast_keeps_grid_coordinates_in_float32():
    gen = torch.Generator().manual_seed(8)
    K = _intrinsics((300.0, 290.0, 143.5, 143.5, 0.0), (200.0, 210.0, 140.0, 150.0, 0.0))
    depth = 1.0 + 50.0 * torch.rand(2, 1, 64, 288, generator=gen)
    T = _random_pose(gen, 2, 0.02, 0.5)
    image = torch.rand(2, 3, 64, 288, generator=gen)
    reference_grid, reference_mask = geo.warp_grid(depth, K, T)
    reference_warp = geo.warp(image, reference_grid)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        grid, mask = geo.warp_grid(depth, K, T)
        grid_from_bf16_inputs, _ = geo.warp_grid(depth, K.bfloat16(), T.bfloat16())
        warped = geo.warp(image.bfloat16(), grid)
    assert grid.dtype == torch.float32 and grid_from_bf16_inputs.dtype == torch.float32
    assert warped.dtype == torch.float32
    torch.testing.assert_close(grid, reference_grid, atol=0, rtol=0)
    assert torch.equal(mask, reference_mask)
    torch.testing.assert_close(warped, reference_warp, atol=5e-3, rtol=0)  # only the bf16 image rounding


def test_disp_to_depth_spans_the_depth_range():
    depth = geo.disp_to_depth(torch.tensor([0.0, 1.0, 0.5]), 0.1, 100.0)
    torch.testing.assert_close(depth[:2], torch.tensor([100.0, 0.1]))
    assert abs(depth[2].item() - 1.0 / (0.01 + 0.5 * 9.99)) < 1e-6
    with pytest.raises(ValueError, match="min_depth"):
        geo.disp_to_depth(torch.zeros(1), 10.0, 1.0)
