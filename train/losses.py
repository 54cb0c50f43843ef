"""Training losses: photometric (SSIM + L1), minimum reprojection with automasking, edge-aware
smoothness, the stage-3 edge-guided loss, supervised L1, and the multi-scale composition.

Each loss is a small function with its weights as arguments. Images and edge maps are in [0, 1]
(SSIM's constants C1 = 0.01^2, C2 = 0.03^2 assume that range). Every loss runs in float32
(float64 stays float64) whatever the caller's autocast state. Masks may be bool or {0, 1} floats.

The multi-scale composition (:func:`multiscale_view_synthesis_loss`) takes the networks'
*outputs* (disparities, poses) and the batch tensors, so the trainer's task object stays in
charge of running the networks, freezing them and choosing what to optimise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from prism.core.errors import ShapeError
from prism.train.config import LossWeights  # the weights' one definition, beside LossConfig
from prism.train.geometry import (
    ALIGN_CORNERS,
    at_least_float32,
    autocast_disabled,
    disp_to_depth,
    warp,
    warp_grid,
)

__all__ = [
    "SSIM_C1",
    "SSIM_C2",
    "ssim_dissimilarity",
    "photometric_error",
    "ReprojectionLoss",
    "min_reprojection_loss",
    "joint_min_reprojection_with_edges",
    "edge_aware_smoothness",
    "edge_guided_loss",
    "supervised_l1",
    "LossWeights",
    "EdgeMaps",
    "ViewSynthesisLoss",
    "multiscale_view_synthesis_loss",
]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2

# A source whose warp left the image at a pixel gets this error there, so it never wins the
# minimum; a pixel where every candidate is excluded is not counted at all.
_EXCLUDED = math.inf


def _check_image(name: str, x: Tensor, channels: int | None = None) -> None:
    if x.ndim != 4 or (channels is not None and x.shape[1] != channels):
        raise ShapeError(name, f"(B, {channels if channels is not None else 'C'}, H, W)", tuple(x.shape))


def _check_same_shape(name: str, x: Tensor, reference: Tensor) -> None:
    if x.shape != reference.shape:
        raise ShapeError(name, str(tuple(reference.shape)), tuple(x.shape))


def _as_bool_mask(name: str, mask: Tensor | None, like: Tensor) -> Tensor | None:
    """Bool (B, 1, H, W) from a bool or {0, 1} mask matching `like`'s batch and size."""
    if mask is None:
        return None
    expected = (like.shape[0], 1) + tuple(like.shape[2:])
    if tuple(mask.shape) != expected:
        raise ShapeError(name, str(expected), tuple(mask.shape))
    return mask if mask.dtype == torch.bool else mask > 0.5


def _masked_mean(values: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of `values` over `mask` (all pixels when None); 0 (still in the graph) when empty."""
    if mask is None:
        return values.mean()
    total = torch.where(mask, values, torch.zeros_like(values)).sum()
    return total / mask.sum().clamp(min=1).to(values.dtype)


def _erode_3x3(mask: Tensor) -> Tensor:
    """Pixels whose whole 3x3 neighbourhood is in `mask` (B, 1, H, W) bool; the image border
    counts as inside (SSIM reflects there). A pixel's SSIM reads its 3x3 window of the warped
    image, so one sample from outside the image or the scope spoils it."""
    padded = F.pad(mask.to(torch.float32), (1, 1, 1, 1), mode="replicate")
    return -F.max_pool2d(-padded, 3, 1) > 0.5


def ssim_dissimilarity(x: Tensor, y: Tensor) -> Tensor:
    """Monodepth2's "SSIM loss": (1 - SSIM(x, y)) / 2 per pixel and channel, clamped to [0, 1].

    SSIM over 3x3 windows (reflection padding of 1, average pooling), means and (biased)
    variances from the window, C1 = 0.01^2, C2 = 0.03^2.

    Args:
        x, y: (B, C, H, W) in [0, 1], H and W at least 2 (reflection padding).

    Returns:
        (B, C, H, W); 0 where the windows are identical, up to 1.
    """
    _check_image("x", x)
    _check_same_shape("y", y, x)
    with autocast_disabled(x.device):
        x, y = at_least_float32(x), at_least_float32(y)
        dtype = torch.promote_types(x.dtype, y.dtype)
        x, y = F.pad(x.to(dtype), (1, 1, 1, 1), mode="reflect"), F.pad(y.to(dtype), (1, 1, 1, 1), mode="reflect")
        mu_x = F.avg_pool2d(x, 3, 1)
        mu_y = F.avg_pool2d(y, 3, 1)
        var_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
        var_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
        cov_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
        numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov_xy + SSIM_C2)
        denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (var_x + var_y + SSIM_C2)
        return torch.clamp((1 - numerator / denominator) / 2, 0, 1)


def photometric_error(pred: Tensor, target: Tensor, alpha: float = 0.85) -> Tensor:
    """Per-pixel photometric error alpha * (1 - SSIM) / 2 + (1 - alpha) * |pred - target|.

    Both terms are averaged over channels (works for RGB and for 1-channel edge maps).

    Args:
        pred, target: (B, C, H, W) in [0, 1].
        alpha: weight of the SSIM term (0.85 in Monodepth2 and PRISM).

    Returns:
        (B, 1, H, W).
    """
    _check_image("pred", pred)
    _check_same_shape("target", target, pred)
    with autocast_disabled(pred.device):
        pred, target = at_least_float32(pred), at_least_float32(target)
        l1 = (pred - target).abs().mean(1, keepdim=True)
        ssim = ssim_dissimilarity(pred, target).mean(1, keepdim=True)
        return alpha * ssim + (1 - alpha) * l1


@dataclass(frozen=True)
class ReprojectionLoss:
    """Result of :func:`min_reprojection_loss`.

    Attributes:
        loss: scalar, mean of `per_pixel` over the counted pixels of the whole batch.
        per_pixel: (B, 1, H, W) the minimum error (inf where every source was excluded).
        counted: (B, 1, H, W) bool, the pixels that contribute to `loss`.
        identity_selected: (B, 1, H, W) bool, counted pixels where an unwarped source won the
            minimum (the automask, for logging); None without identity errors.
    """

    loss: Tensor
    per_pixel: Tensor
    counted: Tensor
    identity_selected: Tensor | None


def min_reprojection_loss(
    reproj_errors: Sequence[Tensor],
    identity_errors: Sequence[Tensor] | None = None,
    valid_mask: Tensor | None = None,
    in_bounds: Sequence[Tensor] | None = None,
    generator: torch.Generator | None = None,
    noise_std: float = 1e-5,
) -> ReprojectionLoss:
    """Per-pixel minimum over sources with automasking (Monodepth2).

    Candidates at each pixel: every source's reprojection error where that source's warp stayed
    inside the image (``in_bounds``; elsewhere the source is excluded from the minimum), and,
    when given, every identity error (the *unwarped* source against the target), plus Gaussian
    noise of std `noise_std` drawn from `generator` to break exact ties. Where an identity error
    wins, the pixel is static or uninformative: it keeps its (constant) value in the mean, so it
    adds no gradient, as in Monodepth2. Without a generator no noise is added and exact ties go
    to the identity (Monodepth2's candidate order); the trainer passes a seeded generator, on the
    errors' device to avoid a host copy.

    A pixel is counted when it is inside `valid_mask` and at least one source warped inside the
    image there; other pixels carry no loss (an identity error alone does not count a pixel).

    Args:
        reproj_errors: S tensors (B, 1, H, W), e.g. :func:`photometric_error` of warped sources.
        identity_errors: S' tensors (B, 1, H, W) or None (no automasking).
        valid_mask: (B, 1, H, W) scene pixels of the target, or None for all.
        in_bounds: S masks (B, 1, H, W) from :func:`~prism.train.geometry.warp_grid`, or None.
        generator: torch.Generator for the tie-breaking noise.
        noise_std: std of that noise.

    Returns:
        :class:`ReprojectionLoss`; `loss` is the mean over all counted pixels of the batch.
    """
    if len(reproj_errors) == 0:
        raise ValueError("min_reprojection_loss: reproj_errors is empty; need one error map per source")
    first = reproj_errors[0]
    _check_image("reproj_errors[0]", first, 1)
    for i, e in enumerate(reproj_errors):
        _check_same_shape(f"reproj_errors[{i}]", e, first)
    if in_bounds is not None and len(in_bounds) != len(reproj_errors):
        raise ValueError(f"min_reprojection_loss: {len(in_bounds)} in_bounds masks for {len(reproj_errors)} sources")
    with autocast_disabled(first.device):
        reproj = torch.cat([at_least_float32(e) for e in reproj_errors], dim=1)
        if in_bounds is not None:
            inside = torch.cat([_as_bool_mask(f"in_bounds[{i}]", m, first) for i, m in enumerate(in_bounds)], 1)
            reproj = torch.where(inside, reproj, torch.full_like(reproj, _EXCLUDED))
            counted = inside.any(dim=1, keepdim=True)
        else:
            counted = torch.ones_like(first, dtype=torch.bool)
        valid = _as_bool_mask("valid_mask", valid_mask, first)
        if valid is not None:
            counted = counted & valid
        per_pixel = reproj.min(dim=1, keepdim=True).values

        identity_selected = None
        if identity_errors:
            for i, e in enumerate(identity_errors):
                _check_same_shape(f"identity_errors[{i}]", e, first)
            identity = torch.cat([at_least_float32(e) for e in identity_errors], dim=1)
            if generator is not None and noise_std > 0:
                noise = torch.randn(identity.shape, generator=generator, device=generator.device,
                                    dtype=identity.dtype)
                identity = identity + noise_std * noise.to(identity.device)
            best_identity = identity.min(dim=1, keepdim=True).values
            identity_selected = (best_identity <= per_pixel) & counted
            per_pixel = torch.where(identity_selected, best_identity, per_pixel)

        return ReprojectionLoss(_masked_mean(per_pixel, counted), per_pixel, counted, identity_selected)


def joint_min_reprojection_with_edges(
    reproj_errors: Sequence[Tensor],
    edge_errors: Sequence[Tensor],
    identity_errors: Sequence[Tensor] | None = None,
    valid_mask: Tensor | None = None,
    in_bounds: Sequence[Tensor] | None = None,
    generator: torch.Generator | None = None,
    edge_weight: float = 0.5,
) -> ReprojectionLoss:
    """The reference joint trainer's edge loss: edge errors join the photometric minimum.

    Each source contributes two candidates, its photometric error and `edge_weight` times its
    edge error (:func:`photometric_error` of the warped source edge map against the target edge
    map), both excluded where that source warped out of the image; identity errors as in
    :func:`min_reprojection_loss`. This is *not* the paper's stage-wise L_edge
    (:func:`edge_guided_loss`, a separate term): because edge maps are near zero away from folds,
    edge candidates tend to win the minimum there.

    Args:
        reproj_errors: S photometric error maps (B, 1, H, W).
        edge_errors: S edge error maps (B, 1, H, W), same source order.
        edge_weight: multiplier of the edge errors (the reference's 0.5 times lambda_edge).
        identity_errors, valid_mask, in_bounds, generator: as in :func:`min_reprojection_loss`
            (`in_bounds` has one mask per source and is applied to both of its candidates).
    """
    if len(edge_errors) != len(reproj_errors):
        raise ValueError(f"joint_min_reprojection_with_edges: {len(edge_errors)} edge errors for "
                         f"{len(reproj_errors)} sources")
    candidates = list(reproj_errors) + [edge_weight * at_least_float32(e) for e in edge_errors]
    masks = None if in_bounds is None else list(in_bounds) + list(in_bounds)
    return min_reprojection_loss(candidates, identity_errors, valid_mask, masks, generator)


def edge_aware_smoothness(disp: Tensor, image: Tensor) -> Tensor:
    """First-order edge-aware smoothness of mean-normalised disparity (Monodepth2).

    disp is divided by its per-sample mean (so the term does not push the scale down), and its
    absolute x and y differences are weighted by exp(-|image difference|) averaged over
    channels. The caller multiplies by lambda / 2^scale.

    Args:
        disp: (B, 1, h, w) disparity at its own scale.
        image: (B, C, h, w) the target image at the same size.

    Returns:
        scalar, mean weighted |d/dx| + mean weighted |d/dy|.
    """
    _check_image("disp", disp, 1)
    _check_image("image", image)
    if image.shape[0] != disp.shape[0] or image.shape[2:] != disp.shape[2:]:
        raise ShapeError("image", f"({disp.shape[0]}, C, {disp.shape[2]}, {disp.shape[3]})", tuple(image.shape))
    with autocast_disabled(disp.device):
        disp, image = at_least_float32(disp), at_least_float32(image)
        disp = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
        grad_disp_x = (disp[..., :, 1:] - disp[..., :, :-1]).abs()
        grad_disp_y = (disp[..., 1:, :] - disp[..., :-1, :]).abs()
        weight_x = torch.exp(-(image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True))
        weight_y = torch.exp(-(image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True))
        return (grad_disp_x * weight_x).mean() + (grad_disp_y * weight_y).mean()


def edge_guided_loss(
    warped_source_edges: Sequence[Tensor],
    target_edge: Tensor,
    valid_mask: Tensor | None = None,
    in_bounds: Sequence[Tensor] | None = None,
    weight: float = 0.5,
    alpha: float = 0.85,
) -> Tensor:
    """The paper's stage-wise edge-consistency loss L_edge (one scale).

    Each source's edge map, warped with the same grid as its image, is compared with the target
    edge map by :func:`photometric_error` (alpha SSIM + (1 - alpha) L1 on the 1-channel map),
    averaged over that source's counted pixels (inside `valid_mask` and its `in_bounds`), then
    **averaged (mean, not min) over sources**, times `weight` (the reference's 0.5). Mean, because
    occlusion is already handled by the photometric minimum and every source's edges should
    agree with the target's. lambda_edge is applied by the caller.

    Args:
        warped_source_edges: S tensors (B, 1, H, W) in [0, 1].
        target_edge: (B, 1, H, W) in [0, 1].
        valid_mask: (B, 1, H, W) or None.
        in_bounds: S masks (B, 1, H, W) or None.

    Returns:
        scalar.
    """
    if len(warped_source_edges) == 0:
        raise ValueError("edge_guided_loss: warped_source_edges is empty")
    _check_image("target_edge", target_edge, 1)
    if in_bounds is not None and len(in_bounds) != len(warped_source_edges):
        raise ValueError(f"edge_guided_loss: {len(in_bounds)} in_bounds masks for "
                         f"{len(warped_source_edges)} sources")
    valid = _as_bool_mask("valid_mask", valid_mask, target_edge)
    per_source = []
    for i, edge in enumerate(warped_source_edges):
        _check_same_shape(f"warped_source_edges[{i}]", edge, target_edge)
        mask = valid
        if in_bounds is not None:
            inside = _as_bool_mask(f"in_bounds[{i}]", in_bounds[i], target_edge)
            mask = inside if mask is None else mask & inside
        per_source.append(_masked_mean(photometric_error(edge, target_edge, alpha), mask))
    return weight * torch.stack(per_source).mean()


def supervised_l1(pred_depth: Tensor, gt_depth: Tensor, valid: Tensor | None = None) -> Tensor:
    """Mean |pred - gt| over pixels with gt > 0 (and inside `valid`), for the supervised variant.

    No scaling of any kind: `pred_depth` must already be in the ground truth's unit. For C3VD
    that is millimetres (0-100 mm), which the default depth range (0.1 to 100) of
    :func:`~prism.train.geometry.disp_to_depth` covers; median scaling, if wanted, is the
    caller's choice. The paper's supervised variant is L_photo + 0.1 L_smooth + 0.5 L_sup.

    Args:
        pred_depth, gt_depth: (B, 1, H, W); gt 0 (or NaN) = unknown.
        valid: optional (B, 1, H, W) mask of pixels to use.

    Returns:
        scalar in the depth unit; 0 when no pixel has ground truth.
    """
    _check_image("pred_depth", pred_depth, 1)
    _check_same_shape("gt_depth", gt_depth, pred_depth)
    with autocast_disabled(pred_depth.device):
        pred, gt = at_least_float32(pred_depth), at_least_float32(gt_depth)
        has_gt = gt > 0
        mask = _as_bool_mask("valid", valid, pred)
        mask = has_gt if mask is None else has_gt & mask
        return _masked_mean((pred - torch.where(has_gt, gt, pred)).abs(), mask)


@dataclass(frozen=True)
class EdgeMaps:
    """Edge maps for the stage-3 edge loss and how the loss uses them.

    Attributes:
        target: (B, 1, H, W) target edge map in [0, 1].
        sources: S tensors (B, 1, H, W), in the same order as the source images.
        form: "separate" = the paper's stage-wise term (:func:`edge_guided_loss`, added with
            lambda_edge); "in_minimum" = the reference joint trainer
            (:func:`joint_min_reprojection_with_edges`).
    """

    target: Tensor
    sources: Sequence[Tensor]
    form: Literal["separate", "in_minimum"] = "separate"


@dataclass(frozen=True)
class ViewSynthesisLoss:
    """Result of :func:`multiscale_view_synthesis_loss`; every term is a mean over scales.

    Attributes:
        total: scalar to optimise, photometric + smoothness_weight * smoothness
            + edge_weight * edge.
        photometric: min-reprojection loss (with the edge candidates in the "in_minimum" form).
        smoothness: edge-aware smoothness of scale s divided by 2^s, before lambda_smooth.
        edge: :func:`edge_guided_loss` (with the 0.5 error scale) before lambda_edge, or None.
        identity_fraction: share of counted pixels the automask gave to the identity, scale 0.
        depths: full-resolution depth (B, 1, H, W) of each scale, finest first (for a
            supervised term or for logging).
    """

    total: Tensor
    photometric: Tensor
    smoothness: Tensor
    edge: Tensor | None
    identity_fraction: Tensor
    depths: tuple[Tensor, ...]

    def scalars(self) -> dict[str, Tensor]:
        """Detached scalar terms for logging (no device sync here)."""
        out = {"loss": self.total, "photometric": self.photometric, "smoothness": self.smoothness,
               "identity_fraction": self.identity_fraction}
        if self.edge is not None:
            out["edge"] = self.edge
        return {k: v.detach() for k, v in out.items()}


def multiscale_view_synthesis_loss(
    disparities: Sequence[Tensor],
    target: Tensor,
    sources: Sequence[Tensor],
    poses: Sequence[Tensor],
    K: Tensor,
    *,
    valid_mask: Tensor | None = None,
    weights: LossWeights = LossWeights(),
    depth_range: tuple[float, float] = (0.1, 100.0),
    automask: bool = True,
    generator: torch.Generator | None = None,
    edges: EdgeMaps | None = None,
) -> ViewSynthesisLoss:
    """The self-supervised objective over the decoder's scales (Monodepth2, PRISM stages 2 and 3).

    For each scale s: the disparity is upsampled to the full resolution (bilinear,
    align_corners=False) and turned into depth; every source is warped onto the target with it;
    the per-pixel minimum reprojection loss (automasked) is taken at full resolution; the
    smoothness term uses the disparity at its own size against the target resized (area) to it,
    divided by 2^s; with `edges`, the edge term uses the same grids. Each term is averaged over
    scales.

    Exclusion: a source counts at a target pixel only when the SSIM window (3x3) around it was
    sampled entirely inside the source image, in front of the camera and (with `valid_mask`)
    from scene pixels of the source, and a target pixel counts only when its window is all
    scene pixels of the target; a pixel no source counts at carries no loss. The 3x3
    erosion is stricter than Monodepth2 (which masks nothing): without it the pixels next to
    the image border or the scope's edge get a spurious SSIM error from border-padded samples.

    Args:
        disparities: the decoder's sigmoid outputs (B, 1, H / 2^s, W / 2^s), finest first.
        target: (B, 3, H, W) in [0, 1].
        sources: S images (B, 3, H, W) in [0, 1].
        poses: S transforms T_target_to_source (B, 4, 4), same order as `sources`.
        K: (B, 3, 3) intrinsics of the (H, W) images, per sample.
        valid_mask: (B, 1, H, W) scene pixels (the clip's mask; it applies to the sources too).
        weights: see :class:`LossWeights`.
        depth_range: (min_depth, max_depth) of :func:`~prism.train.geometry.disp_to_depth`.
        automask: join the identity errors of the unwarped sources into the minimum.
        generator: for the automask's tie-breaking noise.
        edges: stage-3 edge maps, or None for stage 2.
    """
    if len(disparities) == 0 or len(sources) == 0 or len(sources) != len(poses):
        raise ValueError(f"multiscale_view_synthesis_loss: need >= 1 disparity and as many poses as sources, "
                         f"got {len(disparities)} disparities, {len(sources)} sources, {len(poses)} poses")
    if edges is not None and len(edges.sources) != len(sources):
        raise ValueError(f"multiscale_view_synthesis_loss: {len(edges.sources)} source edge maps "
                         f"for {len(sources)} sources")
    _check_image("target", target)
    height, width = target.shape[-2:]
    alpha = weights.ssim_alpha
    valid = _as_bool_mask("valid_mask", valid_mask, target)
    # Target pixels count only when their SSIM window is all scene pixels of the target too.
    counted_valid = None if valid is None else _erode_3x3(valid)
    identity = [photometric_error(s, target, alpha) for s in sources] if automask else None

    photometric, smoothness, edge_terms, depths = [], [], [], []
    identity_fraction = None
    with autocast_disabled(target.device):
        for scale, disp in enumerate(disparities):
            _check_image(f"disparities[{scale}]", disp, 1)
            disp = at_least_float32(disp)
            disp_full = disp if disp.shape[-2:] == (height, width) else F.interpolate(
                disp, size=(height, width), mode="bilinear", align_corners=ALIGN_CORNERS)
            depth = disp_to_depth(disp_full, *depth_range)
            depths.append(depth)

            grids, inside = [], []
            for T in poses:
                grid, in_bounds = warp_grid(depth, K, T)
                if valid is not None:
                    # All four bilinear neighbours of the sample must be scene pixels.
                    in_bounds = in_bounds & (warp(valid.to(grid.dtype), grid) > 1 - 1e-3)
                grids.append(grid)
                inside.append(_erode_3x3(in_bounds))
            errors = [photometric_error(warp(src, g), target, alpha) for src, g in zip(sources, grids)]

            if edges is not None and edges.form == "in_minimum":
                edge_errors = [photometric_error(warp(e, g), edges.target, alpha)
                               for e, g in zip(edges.sources, grids)]
                result = joint_min_reprojection_with_edges(
                    errors, edge_errors, identity, counted_valid, inside, generator,
                    edge_weight=weights.edge * weights.edge_error_scale)
            else:
                result = min_reprojection_loss(errors, identity, counted_valid, inside, generator)
                if edges is not None:
                    warped_edges = [warp(e, g) for e, g in zip(edges.sources, grids)]
                    edge_terms.append(edge_guided_loss(warped_edges, edges.target, counted_valid, inside,
                                                       weight=weights.edge_error_scale, alpha=alpha))
            photometric.append(result.loss)
            if identity_fraction is None:
                counted = result.counted.sum().clamp(min=1)
                chosen = result.identity_selected.sum() if result.identity_selected is not None else counted * 0
                identity_fraction = chosen.to(result.loss.dtype) / counted.to(result.loss.dtype)

            image = target if disp.shape[-2:] == (height, width) else F.interpolate(
                at_least_float32(target), size=disp.shape[-2:], mode="area")
            smoothness.append(edge_aware_smoothness(disp, image) / 2**scale)

    photo = torch.stack(photometric).mean()
    smooth = torch.stack(smoothness).mean()
    edge = torch.stack(edge_terms).mean() if edge_terms else None
    total = photo + weights.smoothness * smooth
    if edge is not None:
        total = total + weights.edge * edge
    return ViewSynthesisLoss(total, photo, smooth, edge, identity_fraction, tuple(depths))
