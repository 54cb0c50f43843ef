"""Tests for prism.train.losses: SSIM, photometric error, minimum reprojection with automasking,
smoothness, edge losses, supervised L1 and the multi-scale composition."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from prism.core.errors import ShapeError
from prism.train import geometry as geo
from prism.train import losses as L


def _rand(gen: torch.Generator, *shape: int, dtype=torch.float64) -> torch.Tensor:
    return torch.rand(*shape, generator=gen, dtype=dtype)


def _ssim_reference(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(1 - SSIM) / 2 by explicit 3x3 windows over numpy's reflect padding, one channel (H, W)."""
    xp, yp = np.pad(x, 1, mode="reflect"), np.pad(y, 1, mode="reflect")
    out = np.zeros_like(x)
    c1, c2 = 0.01**2, 0.03**2
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            wx = xp[i:i + 3, j:j + 3].ravel()
            wy = yp[i:i + 3, j:j + 3].ravel()
            mx, my = wx.mean(), wy.mean()
            vx, vy = ((wx - mx) ** 2).mean(), ((wy - my) ** 2).mean()
            cxy = ((wx - mx) * (wy - my)).mean()
            ssim = (2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
            out[i, j] = min(max((1 - ssim) / 2, 0.0), 1.0)
    return out


# --- SSIM and photometric error -------------------------------------------------------------------

def test_ssim_dissimilarity_matches_an_explicit_window_formula():
    gen = torch.Generator().manual_seed(0)
    x = _rand(gen, 2, 2, 6, 7)
    y = (0.6 * x + 0.4 * _rand(gen, 2, 2, 6, 7))  # correlated, so SSIM is far from both 0 and 1
    got = L.ssim_dissimilarity(x, y)
    assert got.shape == x.shape
    for b in range(2):
        for c in range(2):
            expected = _ssim_reference(x[b, c].numpy(), y[b, c].numpy())
            np.testing.assert_allclose(got[b, c].numpy(), expected, atol=1e-6, rtol=0)
    assert 0.01 < got.mean() < 0.4


def test_ssim_dissimilarity_is_zero_for_identical_images_and_bounded():
    gen = torch.Generator().manual_seed(1)
    x = _rand(gen, 1, 3, 8, 8)
    assert L.ssim_dissimilarity(x, x).abs().max() < 1e-12
    opposite = L.ssim_dissimilarity(x, 1 - x)
    assert bool(((opposite >= 0) & (opposite <= 1)).all()) and opposite.mean() > 0.3


def test_photometric_error_weights_ssim_and_l1_averaged_over_channels():
    gen = torch.Generator().manual_seed(2)
    a, b = _rand(gen, 2, 3, 5, 6), _rand(gen, 2, 3, 5, 6)
    for alpha in (0.85, 0.0, 1.0, 0.3):
        got = L.photometric_error(a, b, alpha)
        expected = alpha * L.ssim_dissimilarity(a, b).mean(1, keepdim=True) \
            + (1 - alpha) * (a - b).abs().mean(1, keepdim=True)
        assert got.shape == (2, 1, 5, 6)
        torch.testing.assert_close(got, expected, atol=1e-14, rtol=0)
    l1_only = L.photometric_error(a, b, 0.0)
    torch.testing.assert_close(l1_only[0, 0, 2, 3], (a[0, :, 2, 3] - b[0, :, 2, 3]).abs().mean())


def test_ssim_and_photometric_gradcheck_in_float64():
    gen = torch.Generator().manual_seed(3)
    x = _rand(gen, 1, 2, 4, 5).requires_grad_()
    y = _rand(gen, 1, 2, 4, 5).requires_grad_()
    assert torch.autograd.gradcheck(L.ssim_dissimilarity, (x, y))
    assert torch.autograd.gradcheck(L.photometric_error, (x, y))


def test_losses_return_float32_under_bf16_autocast():
    gen = torch.Generator().manual_seed(4)
    a, b = torch.rand(1, 3, 8, 8, generator=gen), torch.rand(1, 3, 8, 8, generator=gen)
    reference = L.photometric_error(a, b)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = L.photometric_error(a.bfloat16(), b.bfloat16())
        smooth = L.edge_aware_smoothness(a[:, :1].bfloat16(), b.bfloat16())
    assert got.dtype == torch.float32 and smooth.dtype == torch.float32
    torch.testing.assert_close(got, reference, atol=0.02, rtol=0)


def test_photometric_error_rejects_mismatched_shapes():
    with pytest.raises(ShapeError, match="target"):
        L.photometric_error(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 5))


# --- minimum reprojection, automasking, masks -----------------------------------------------------

def _maps(*values: list[list[float]]) -> list[torch.Tensor]:
    return [torch.tensor(v, dtype=torch.float64)[None, None] for v in values]


def test_min_reprojection_takes_the_per_pixel_minimum_over_sources():
    e0, e1 = _maps([[0.1, 0.5], [0.3, 0.9]], [[0.2, 0.4], [0.6, 0.1]])
    result = L.min_reprojection_loss([e0, e1])
    torch.testing.assert_close(result.per_pixel, _maps([[0.1, 0.4], [0.3, 0.1]])[0])
    assert result.loss.item() == pytest.approx((0.1 + 0.4 + 0.3 + 0.1) / 4)
    assert result.identity_selected is None and bool(result.counted.all())


def test_automasking_picks_the_identity_where_it_is_lower():
    reproj = _maps([[0.1, 0.5], [0.3, 0.9]], [[0.2, 0.4], [0.6, 0.2]])
    identity = _maps([[0.05, 0.6], [0.7, 0.8]], [[0.5, 0.5], [0.25, 0.15]])
    result = L.min_reprojection_loss(reproj, identity, generator=torch.Generator().manual_seed(0))
    assert result.identity_selected[0, 0].tolist() == [[True, False], [True, True]]
    expected = (0.05 + 0.4 + 0.25 + 0.15) / 4
    assert result.loss.item() == pytest.approx(expected, abs=1e-4)  # noise of std 1e-5
    # Identity pixels carry a constant: gradients only reach the reprojection error that won.
    e0, e1 = (e.clone().requires_grad_() for e in reproj)
    L.min_reprojection_loss([e0, e1], identity).loss.backward()
    assert e0.grad[0, 0].tolist() == [[0.0, 0.0], [0.0, 0.0]]
    assert e1.grad[0, 0].tolist() == [[0.0, 0.25], [0.0, 0.0]]


def test_automask_noise_comes_from_the_generator_and_breaks_ties():
    reproj = [torch.full((1, 1, 16, 16), 0.5)]
    identity = [torch.full((1, 1, 16, 16), 0.5)]
    without_noise = L.min_reprojection_loss(reproj, identity)
    assert bool(without_noise.identity_selected.all())  # exact ties go to the identity
    first = L.min_reprojection_loss(reproj, identity, generator=torch.Generator().manual_seed(5))
    again = L.min_reprojection_loss(reproj, identity, generator=torch.Generator().manual_seed(5))
    other = L.min_reprojection_loss(reproj, identity, generator=torch.Generator().manual_seed(6))
    assert torch.equal(first.identity_selected, again.identity_selected)
    assert not torch.equal(first.identity_selected, other.identity_selected)
    assert 0.3 < first.identity_selected.float().mean() < 0.7


def test_out_of_bounds_sources_are_excluded_and_pixels_without_a_source_carry_no_loss():
    e0, e1 = _maps([[0.0, 0.0], [0.0, 0.7]], [[0.2, 0.4], [0.6, 0.9]])
    in0 = torch.tensor([[False, True], [False, False]])[None, None]
    in1 = torch.tensor([[True, True], [True, False]])[None, None]
    identity = _maps([[0.0, 0.0], [0.0, 0.0]])  # would win everywhere, but cannot count a pixel
    result = L.min_reprojection_loss([e0, e1], None, None, [in0, in1])
    assert result.counted[0, 0].tolist() == [[True, True], [True, False]]
    # The zero error of source 0 at (0, 0) and (1, 0) is ignored: it warped outside there.
    assert result.loss.item() == pytest.approx((0.2 + 0.0 + 0.6) / 3)
    assert math.isinf(result.per_pixel[0, 0, 1, 1].item())
    masked = L.min_reprojection_loss([e0, e1], identity, None, [in0, in1])
    assert masked.counted[0, 0].tolist() == [[True, True], [True, False]]
    assert masked.identity_selected[0, 0, 1, 1].item() is False


def test_valid_mask_removes_pixels_from_the_mean_and_no_pixel_gives_zero():
    e0 = _maps([[0.1, 0.2], [0.3, 0.4]])[0].requires_grad_()
    valid = torch.tensor([[1.0, 0.0], [1.0, 0.0]])[None, None]
    result = L.min_reprojection_loss([e0], valid_mask=valid)
    assert result.loss.item() == pytest.approx((0.1 + 0.3) / 2)
    result.loss.backward()
    assert e0.grad[0, 0].tolist() == [[0.5, 0.0], [0.5, 0.0]]
    nothing = L.min_reprojection_loss([e0], valid_mask=torch.zeros_like(valid))
    assert nothing.loss.item() == 0.0 and nothing.loss.requires_grad


def test_min_reprojection_rejects_inconsistent_inputs():
    e = torch.zeros(1, 1, 4, 4)
    with pytest.raises(ValueError, match="empty"):
        L.min_reprojection_loss([])
    with pytest.raises(ValueError, match="in_bounds"):
        L.min_reprojection_loss([e, e], in_bounds=[e > 0])
    with pytest.raises(ShapeError, match="valid_mask"):
        L.min_reprojection_loss([e], valid_mask=torch.ones(1, 1, 4, 5))


def test_joint_min_with_edges_joins_weighted_edge_errors_into_the_minimum():
    photo = _maps([[0.4, 0.1]])
    edge = _maps([[0.2, 0.6]])
    inside = [torch.tensor([[True, True]])[None, None]]
    result = L.joint_min_reprojection_with_edges(photo, edge, in_bounds=inside, edge_weight=0.5)
    torch.testing.assert_close(result.per_pixel, _maps([[0.1, 0.1]])[0])
    excluded = L.joint_min_reprojection_with_edges(photo, edge, in_bounds=[~inside[0]])
    assert not bool(excluded.counted.any())


# --- smoothness, edge, supervised -----------------------------------------------------------------

def _smoothness_reference(disp: np.ndarray, image: np.ndarray) -> float:
    """Loop version on one sample: disp (h, w), image (C, h, w)."""
    d = disp / (disp.mean() + 1e-7)
    h, w = d.shape
    sx = [abs(d[i, j + 1] - d[i, j]) * math.exp(-np.abs(image[:, i, j + 1] - image[:, i, j]).mean())
          for i in range(h) for j in range(w - 1)]
    sy = [abs(d[i + 1, j] - d[i, j]) * math.exp(-np.abs(image[:, i + 1, j] - image[:, i, j]).mean())
          for i in range(h - 1) for j in range(w)]
    return float(np.mean(sx) + np.mean(sy))


def test_edge_aware_smoothness_matches_a_loop_formula():
    gen = torch.Generator().manual_seed(7)
    disp, image = _rand(gen, 1, 1, 5, 6), _rand(gen, 1, 3, 5, 6)
    got = L.edge_aware_smoothness(disp, image)
    assert got.item() == pytest.approx(_smoothness_reference(disp[0, 0].numpy(), image[0].numpy()), abs=1e-12)


def test_edge_aware_smoothness_is_scale_invariant_and_zero_for_constant_disparity():
    gen = torch.Generator().manual_seed(8)
    disp, image = 0.1 + _rand(gen, 2, 1, 6, 6), _rand(gen, 2, 3, 6, 6)
    base = L.edge_aware_smoothness(disp, image)
    scaled = L.edge_aware_smoothness(disp * torch.tensor([3.0, 0.2], dtype=torch.float64)[:, None, None, None], image)
    assert scaled.item() == pytest.approx(base.item(), rel=1e-6)
    assert L.edge_aware_smoothness(torch.full_like(disp, 0.4), image).item() == pytest.approx(0.0, abs=1e-12)
    # A disparity step across an image edge costs less than the same step on a flat image.
    step = torch.ones(1, 1, 4, 6, dtype=torch.float64)
    step[..., 3:] = 2.0
    edge_image = step.expand(1, 3, 4, 6) - 1.0
    assert L.edge_aware_smoothness(step, edge_image) < L.edge_aware_smoothness(step, torch.zeros_like(edge_image))


def test_edge_guided_loss_is_half_the_mean_over_sources_of_masked_photometric_error():
    gen = torch.Generator().manual_seed(9)
    target = _rand(gen, 2, 1, 6, 7)
    sources = [_rand(gen, 2, 1, 6, 7), target.clone()]
    valid = torch.ones(2, 1, 6, 7, dtype=torch.bool)
    valid[:, :, :2] = False
    inside = [torch.rand(2, 1, 6, 7, generator=gen) > 0.3, torch.ones(2, 1, 6, 7, dtype=torch.bool)]
    got = L.edge_guided_loss(sources, target, valid, inside, weight=0.5)
    mask0 = valid & inside[0]
    expected0 = L.photometric_error(sources[0], target)[mask0].mean()
    assert got.item() == pytest.approx(0.5 * (expected0.item() + 0.0) / 2, abs=1e-12)  # mean, not min
    assert L.edge_guided_loss([target], target, valid).item() == pytest.approx(0.0, abs=1e-12)


def test_smoothness_and_edge_losses_gradcheck_in_float64():
    gen = torch.Generator().manual_seed(10)
    disp = (0.1 + _rand(gen, 2, 1, 4, 5)).requires_grad_()
    image = _rand(gen, 2, 3, 4, 5).requires_grad_()
    assert torch.autograd.gradcheck(L.edge_aware_smoothness, (disp, image))
    edge0, edge1 = _rand(gen, 1, 1, 4, 5).requires_grad_(), _rand(gen, 1, 1, 4, 5).requires_grad_()
    target = _rand(gen, 1, 1, 4, 5)
    valid = _rand(gen, 1, 1, 4, 5) > 0.2
    assert torch.autograd.gradcheck(lambda a, b: L.edge_guided_loss([a, b], target, valid), (edge0, edge1))


def test_supervised_l1_ignores_pixels_without_ground_truth():
    pred = torch.tensor([[[[10.0, 20.0], [30.0, 40.0]]]], requires_grad=True)
    gt = torch.tensor([[[[12.0, 0.0], [25.0, float("nan")]]]])
    loss = L.supervised_l1(pred, gt)
    assert loss.item() == pytest.approx((2.0 + 5.0) / 2)
    loss.backward()
    assert pred.grad[0, 0].tolist() == [[-0.5, 0.0], [0.5, 0.0]]
    valid = torch.tensor([[[[False, True], [True, True]]]])
    assert L.supervised_l1(pred, gt, valid).item() == pytest.approx(5.0)
    assert L.supervised_l1(pred, torch.zeros_like(gt)).item() == 0.0


# --- multi-scale composition ----------------------------------------------------------------------

def _shifted_pair(height: int, width: int, shift: int, gen: torch.Generator):
    """Target and source of a sideways camera move: source pixel u + shift shows target pixel u."""
    base = torch.rand(1, 3, height, width + shift, generator=gen)
    return base[..., shift:shift + width], base[..., :width]


def _plane_batch(depth_value: float):
    """A textured plane at depth 4 seen by two cameras 2 px apart; K, pose, images."""
    height, width, shift, z = 16, 24, 2, 4.0
    gen = torch.Generator().manual_seed(11)
    target, source = _shifted_pair(height, width, shift, gen)
    K = torch.tensor([[[40.0, 0.0, 11.5], [0.0, 40.0, 7.5], [0.0, 0.0, 1.0]]])
    T = torch.eye(4)[None].clone()
    T[0, 0, 3] = shift * z / 40.0
    # The disparity that disp_to_depth turns into `depth_value`, at every scale.
    lo, hi = 1 / 100.0, 1 / 0.1
    disp_value = (1 / depth_value - lo) / (hi - lo)
    disparities = [torch.full((1, 1, height // 2**s, width // 2**s), disp_value) for s in range(4)]
    return disparities, target, source, T, K


def test_multiscale_loss_is_near_zero_for_the_true_depth_and_larger_for_a_wrong_one():
    disparities, target, source, T, K = _plane_batch(4.0)
    right = L.multiscale_view_synthesis_loss(disparities, target, [source], [T], K, automask=False)
    wrong = L.multiscale_view_synthesis_loss(_plane_batch(2.0)[0], target, [source], [T], K, automask=False)
    assert right.photometric.item() < 1e-4
    assert wrong.photometric.item() > 100 * right.photometric.item() + 0.01
    assert [d.shape for d in right.depths] == [(1, 1, 16, 24)] * 4
    torch.testing.assert_close(right.depths[3], torch.full((1, 1, 16, 24), 4.0), atol=1e-4, rtol=0)


def test_multiscale_loss_total_combines_terms_averaged_over_scales():
    gen = torch.Generator().manual_seed(12)
    height, width = 16, 24
    disparities = [torch.rand(2, 1, height // 2**s, width // 2**s, generator=gen).requires_grad_() for s in range(4)]
    target = torch.rand(2, 3, height, width, generator=gen)
    sources = [torch.rand(2, 3, height, width, generator=gen) for _ in range(2)]
    aa = (0.01 * torch.randn(2, 3, generator=gen)).requires_grad_()
    t = (0.05 * torch.randn(2, 3, generator=gen)).requires_grad_()
    poses = [geo.pose_vec_to_matrix(aa, t, invert=True), geo.pose_vec_to_matrix(-aa, -t)]
    K = torch.tensor([[[20.0, 0.0, 11.5], [0.0, 20.0, 7.5], [0.0, 0.0, 1.0]],
                      [[30.0, 0.0, 12.0], [0.0, 28.0, 8.0], [0.0, 0.0, 1.0]]])
    edges = L.EdgeMaps(torch.rand(2, 1, height, width, generator=gen),
                       [torch.rand(2, 1, height, width, generator=gen) for _ in range(2)])
    weights = L.LossWeights(smoothness=0.1, edge=2.0)
    valid = torch.ones(2, 1, height, width, dtype=torch.bool)
    valid[:, :, :, :3] = False
    result = L.multiscale_view_synthesis_loss(disparities, target, sources, poses, K, valid_mask=valid,
                                              weights=weights, generator=torch.Generator().manual_seed(0),
                                              edges=edges)
    expected = result.photometric + 0.1 * result.smoothness + 2.0 * result.edge
    torch.testing.assert_close(result.total, expected)
    smooth = [L.edge_aware_smoothness(d, F.interpolate(target, size=d.shape[-2:], mode="area")) / 2**s
              for s, d in enumerate(disparities)]
    torch.testing.assert_close(result.smoothness, torch.stack(smooth).mean())
    assert 0.0 < result.identity_fraction.item() < 1.0
    assert set(result.scalars()) == {"loss", "photometric", "smoothness", "identity_fraction", "edge"}
    result.total.backward()
    assert all(d.grad is not None and d.grad.abs().sum() > 0 for d in disparities)
    assert aa.grad.abs().sum() > 0 and t.grad.abs().sum() > 0

    joint = L.multiscale_view_synthesis_loss(disparities, target, sources, poses, K, valid_mask=valid,
                                             weights=weights, edges=L.EdgeMaps(edges.target, edges.sources,
                                                                               form="in_minimum"))
    assert joint.edge is None
    assert joint.photometric < result.photometric  # more candidates in the minimum can only lower it


def test_multiscale_loss_excludes_source_samples_outside_the_valid_mask():
    # Source pixels outside the scope (black) would give a large error; with the mask the pixels
    # that sample them are not counted, so a perfect reconstruction elsewhere scores ~0.
    disparities, target, source, T, K = _plane_batch(4.0)
    valid = torch.ones(1, 1, 16, 24, dtype=torch.bool)
    valid[..., 16:] = False
    blacked = torch.where(valid, source, torch.zeros_like(source))
    masked = L.multiscale_view_synthesis_loss(disparities, target, [blacked], [T], K, valid_mask=valid, automask=False)
    unmasked = L.multiscale_view_synthesis_loss(disparities, target, [blacked], [T], K, automask=False)
    assert masked.photometric.item() < 1e-4
    assert unmasked.photometric.item() > 0.01


def test_multiscale_loss_under_bf16_autocast_matches_float32():
    disparities, target, source, T, K = _plane_batch(3.0)
    reference = L.multiscale_view_synthesis_loss(disparities, target, [source], [T], K, automask=False)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = L.multiscale_view_synthesis_loss([d.bfloat16() for d in disparities], target, [source], [T], K,
                                               automask=False)
    assert got.total.dtype == torch.float32 and got.depths[0].dtype == torch.float32
    # Only the bf16 rounding of the disparity input differs; the geometry stays float32.
    assert abs(got.photometric.item() - reference.photometric.item()) < 0.02 * reference.photometric.item()


def test_multiscale_loss_rejects_a_pose_count_that_differs_from_the_sources():
    disparities, target, source, T, K = _plane_batch(4.0)
    with pytest.raises(ValueError, match="poses"):
        L.multiscale_view_synthesis_loss(disparities, target, [source, source], [T], K)
