"""Camera geometry for view synthesis: poses, intrinsics, back-projection, projection, warping.

Pure torch, batched, differentiable. Conventions used everywhere in the project:

- Pixel coordinates: (u, v) = (column, row); pixel (0, 0) is the *centre* of the top-left pixel,
  so an image of width W spans u in [-0.5, W - 0.5] and its pixel centres are 0 .. W - 1.
- Sampling: ``grid_sample(..., align_corners=ALIGN_CORNERS)`` with ``ALIGN_CORNERS = False``,
  the same choice as every ``F.interpolate`` in the project. With that choice the normalised
  coordinate of pixel u is ``(2u + 1) / W - 1`` (-1 is the left *edge* of pixel 0), which is
  what :func:`pixels_to_grid` computes. Pyramid levels scale K with the matching pixel-centre
  rule (:func:`scale_intrinsics`).
- Intrinsics K: (B, 3, 3) pinhole, upper triangular (fx, skew, cx / fy, cy / 0, 0, 1), in pixels
  of the image they describe, one K per sample.
- Relative pose: ``T_target_to_source`` (B, 4, 4) maps a point in the *target* camera frame to the
  *source* camera frame, X_s = R X_t + t. From camera-to-world poses P it is
  ``P_source^-1 @ P_target`` (:func:`relative_pose`).
- Depth: z along the optical axis (not range along the ray), in whatever unit the translation
  uses (millimetres for ground truth; Monodepth2's arbitrary units for self-supervised depth).
- Precision: coordinates are computed in float32 (float64 stays float64) inside an autocast-free
  region, so bf16 autocast in the caller never rounds pixel positions (at 288 px a bf16 coordinate
  is off by up to one pixel).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
import torch.nn.functional as F
from torch import Tensor

from prism.core.errors import ShapeError, check_last_dim

__all__ = [
    "ALIGN_CORNERS",
    "autocast_disabled",
    "at_least_float32",
    "axis_angle_to_matrix",
    "pose_vec_to_matrix",
    "invert_rigid",
    "relative_pose",
    "scale_intrinsics",
    "invert_intrinsics",
    "pixel_grid",
    "backproject",
    "transform_points",
    "project",
    "pixels_to_grid",
    "warp_grid",
    "warp",
    "disp_to_depth",
]

#: The one grid_sample / interpolate convention of the project (see the module docstring).
ALIGN_CORNERS = False

# Below this squared angle (rad^2) Rodrigues' coefficients come from their Taylor series:
# the error of the truncated series is ~theta^6 / 5040, far below float32 resolution.
_SMALL_ANGLE_SQ = 1e-6


@contextlib.contextmanager
def autocast_disabled(device: torch.device | str) -> Iterator[None]:
    """A region where autocast (bf16/fp16) is off for `device`'s type; ops run in their inputs' dtype."""
    device_type = torch.device(device).type
    with torch.autocast(device_type=device_type, enabled=False):
        yield


def at_least_float32(x: Tensor) -> Tensor:
    """`x` as float32 when it is a lower-precision float (or an integer); float64 stays float64."""
    if x.dtype == torch.float64:
        return x
    return x.float()


def _check_shape(name: str, x: Tensor, expected: tuple[int | None, ...], text: str) -> None:
    """Raise ShapeError unless `x.shape` matches `expected` (None = any size)."""
    shape = tuple(x.shape)
    if len(shape) != len(expected) or any(e is not None and e != s for e, s in zip(expected, shape)):
        raise ShapeError(name, text, shape)


def _skew(v: Tensor) -> Tensor:
    """Cross-product matrices [v]_x, (..., 3) -> (..., 3, 3)."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [
            torch.stack([zero, -z, y], -1),
            torch.stack([z, zero, -x], -1),
            torch.stack([-y, x, zero], -1),
        ],
        -2,
    )


def axis_angle_to_matrix(axis_angle: Tensor) -> Tensor:
    """Rotation matrices from axis-angle vectors (Rodrigues' formula).

    Args:
        axis_angle: (..., 3), direction = axis, norm = angle in radians.

    Returns:
        (..., 3, 3) rotation matrices, R = I + a [w]_x + b [w]_x^2 with a = sin(t)/t and
        b = (1 - cos(t))/t^2 written as 0.5 * sinc(t/2)^2 (no cancellation for small t).
        Exact and differentiable at t = 0 (Taylor series below t^2 = 1e-6).
    """
    check_last_dim("axis_angle", axis_angle, 3)
    theta_sq = (axis_angle * axis_angle).sum(-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    # The unused branch of torch.where still gets gradients: keep it finite with a safe angle.
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta_sq), theta_sq))
    half = 0.5 * theta
    a_exact = torch.sin(theta) / theta
    b_exact = 0.5 * (torch.sin(half) / half) ** 2
    a_taylor = 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0
    b_taylor = 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0
    a = torch.where(small, a_taylor, a_exact)[..., None, None]
    b = torch.where(small, b_taylor, b_exact)[..., None, None]
    k = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a * k + b * (k @ k)


def invert_rigid(T: Tensor) -> Tensor:
    """Inverse of rigid transforms (..., 4, 4): [R | t]^-1 = [R^T | -R^T t] (exact, no solve)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    top = torch.cat([Rt, -Rt @ t], dim=-1)
    bottom = torch.zeros_like(T[..., 3:, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def pose_vec_to_matrix(axis_angle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """4x4 rigid transforms from PoseNet's (axis-angle, translation) output.

    PoseNet sees the two frames in temporal order, [earlier, later], and its output
    M = [R(axis_angle) | translation] is read as T_{earlier -> later} (Monodepth2's convention).
    The loss needs T_{target -> source} (points of the target camera frame expressed in the
    source camera frame), so:

    - positive frame offset (source after target): input [target, source], ``invert=False``;
    - negative frame offset (source before target): input [source, target], ``invert=True``.

    Args:
        axis_angle: (B, 3) radians.
        translation: (B, 3), in the depth unit (the caller applies PoseNet's 0.01 scaling).
        invert: return M^-1 instead of M.

    Returns:
        (B, 4, 4) T_{target -> source} when `invert` is chosen as above.
    """
    _check_shape("axis_angle", axis_angle, (None, 3), "(B, 3)")
    _check_shape("translation", translation, (axis_angle.shape[0], 3), f"({axis_angle.shape[0]}, 3)")
    R = axis_angle_to_matrix(axis_angle)
    top = torch.cat([R, translation[..., None].to(R.dtype)], dim=-1)
    bottom = R.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(R.shape[0], 1, 4)
    M = torch.cat([top, bottom], dim=-2)
    return invert_rigid(M) if invert else M


def relative_pose(cam_to_world_target: Tensor, cam_to_world_source: Tensor) -> Tensor:
    """T_{target -> source} = P_source^-1 P_target from camera-to-world poses (..., 4, 4)."""
    return invert_rigid(cam_to_world_source) @ cam_to_world_target


def scale_intrinsics(K: Tensor, sx: float | Tensor, sy: float | Tensor) -> Tensor:
    """Intrinsics of the image resized by (sx, sy) = (W_new / W, H_new / H).

    Pixel-centre aware, matching ``F.interpolate(..., align_corners=False)`` / area pooling: a
    continuous coordinate u maps to (u + 0.5) * s - 0.5, so fx' = sx fx, skew' = sx skew,
    cx' = (cx + 0.5) sx - 0.5, and likewise for y. (Monodepth2 scales cx by s alone, which shifts
    the principal point by (1 - s) / 2 pixels at the coarse levels.)

    Args:
        K: (B, 3, 3) pixels of the original image.
        sx, sy: floats, or (B,) tensors for per-sample factors.

    Returns:
        (B, 3, 3) pixels of the resized image.
    """
    _check_shape("K", K, (None, 3, 3), "(B, 3, 3)")
    sx_t = torch.as_tensor(sx, dtype=K.dtype, device=K.device).expand(K.shape[0])
    sy_t = torch.as_tensor(sy, dtype=K.dtype, device=K.device).expand(K.shape[0])
    S = torch.zeros_like(K)
    S[:, 0, 0] = sx_t
    S[:, 0, 2] = 0.5 * sx_t - 0.5
    S[:, 1, 1] = sy_t
    S[:, 1, 2] = 0.5 * sy_t - 0.5
    S[:, 2, 2] = 1.0
    return S @ K


def invert_intrinsics(K: Tensor) -> Tensor:
    """Closed-form inverse of upper-triangular pinhole intrinsics (B, 3, 3) (no batched solve)."""
    _check_shape("K", K, (None, 3, 3), "(B, 3, 3)")
    fx, s, cx = K[:, 0, 0], K[:, 0, 1], K[:, 0, 2]
    fy, cy = K[:, 1, 1], K[:, 1, 2]
    zero = torch.zeros_like(fx)
    one = torch.ones_like(fx)
    rows = [
        torch.stack([1.0 / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy)], -1),
        torch.stack([zero, 1.0 / fy, -cy / fy], -1),
        torch.stack([zero, zero, one], -1),
    ]
    return torch.stack(rows, -2)


def pixel_grid(height: int, width: int, *, dtype: torch.dtype = torch.float32,
               device: torch.device | str | None = None) -> Tensor:
    """Homogeneous pixel-centre coordinates (3, H*W): rows u (column), v (row), 1; row-major order."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)


def backproject(depth: Tensor, K_inv: Tensor) -> Tensor:
    """3D points in the camera frame of every pixel: X = depth * K^-1 [u, v, 1]^T.

    Args:
        depth: (B, 1, H, W) z-depth.
        K_inv: (B, 3, 3) inverse intrinsics (:func:`invert_intrinsics`).

    Returns:
        (B, 3, H*W) points, pixels in row-major order, float32 (or float64).
    """
    _check_shape("depth", depth, (None, 1, None, None), "(B, 1, H, W)")
    _check_shape("K_inv", K_inv, (depth.shape[0], 3, 3), f"({depth.shape[0]}, 3, 3)")
    with autocast_disabled(depth.device):
        depth = at_least_float32(depth)
        K_inv = K_inv.to(depth.dtype)
        _, _, h, w = depth.shape
        rays = K_inv @ pixel_grid(h, w, dtype=depth.dtype, device=depth.device)
        return rays * depth.reshape(depth.shape[0], 1, h * w)


def transform_points(T: Tensor, points: Tensor) -> Tensor:
    """Apply rigid transforms (B, 4, 4) to points (B, 3, N): R X + t."""
    _check_shape("T", T, (points.shape[0], 4, 4), f"({points.shape[0]}, 4, 4)")
    return T[:, :3, :3] @ points + T[:, :3, 3:]


def project(points: Tensor, K: Tensor, T: Tensor | None = None, eps: float = 1e-7) -> Tensor:
    """Pixel coordinates of 3D points: K (T X), divided by z.

    Args:
        points: (B, 3, N) in the frame T maps from (or the camera frame when T is None).
        K: (B, 3, 3) intrinsics of the camera projected into.
        T: optional (B, 4, 4) applied before projecting.
        eps: z is clamped to at least `eps` before the division, so points on or behind the
            camera give finite (meaningless) coordinates; :func:`warp_grid` masks them out.

    Returns:
        (B, 2, N) pixel coordinates (u, v), pixel-centre convention.
    """
    _check_shape("points", points, (None, 3, None), "(B, 3, N)")
    _check_shape("K", K, (points.shape[0], 3, 3), f"({points.shape[0]}, 3, 3)")
    with autocast_disabled(points.device):
        points = at_least_float32(points)
        if T is not None:
            points = transform_points(T.to(points.dtype), points)
        cam = K.to(points.dtype) @ points
        return cam[:, :2] / cam[:, 2:3].clamp(min=eps)


def pixels_to_grid(pixels: Tensor, height: int, width: int) -> Tensor:
    """Pixel coordinates (B, 2, H, W) -> grid_sample grid (B, H, W, 2) for an image of (height, width).

    Uses the align_corners=False normalisation, (2u + 1) / W - 1, so that pixel centres are
    sampled exactly (see the module docstring).
    """
    u = (2.0 * pixels[:, 0] + 1.0) / width - 1.0
    v = (2.0 * pixels[:, 1] + 1.0) / height - 1.0
    return torch.stack([u, v], dim=-1)


def warp_grid(depth: Tensor, K: Tensor, T_target_to_source: Tensor, *, eps: float = 1e-7,
              bounds_tolerance: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Sampling grid that pulls a source image onto the target view.

    Each target pixel is back-projected with its depth and the target K, moved into the source
    camera frame with T_target_to_source, and projected with the source K (the same K: both
    frames come from one camera, but K differs between samples).

    Args:
        depth: (B, 1, H, W) target z-depth.
        K: (B, 3, 3) intrinsics for images of size (H, W), per sample.
        T_target_to_source: (B, 4, 4).
        eps: minimum z in the source frame for a point to count as in front of the camera.
        bounds_tolerance: pixels of slack on the in-bounds test (float rounding at the border).

    Returns:
        grid: (B, H, W, 2) float32 (float64 for float64 inputs), for :func:`warp`.
        in_bounds: (B, 1, H, W) bool, True where the point lies in front of the source camera and
            projects inside the source image's pixel centres, u in [0, W - 1], v in [0, H - 1]
            (all four bilinear neighbours exist), up to `bounds_tolerance`.
    """
    _check_shape("depth", depth, (None, 1, None, None), "(B, 1, H, W)")
    b, _, h, w = depth.shape
    _check_shape("K", K, (b, 3, 3), f"({b}, 3, 3)")
    _check_shape("T_target_to_source", T_target_to_source, (b, 4, 4), f"({b}, 4, 4)")
    with autocast_disabled(depth.device):
        depth = at_least_float32(depth)
        K = K.to(depth.dtype)
        points = transform_points(T_target_to_source.to(depth.dtype), backproject(depth, invert_intrinsics(K)))
        pixels = project(points, K, eps=eps).reshape(b, 2, h, w)
        z = points[:, 2].reshape(b, 1, h, w)
        u, v = pixels[:, :1], pixels[:, 1:]
        tol = bounds_tolerance
        in_bounds = (
            (z > eps)
            & (u >= -tol) & (u <= w - 1 + tol)
            & (v >= -tol) & (v <= h - 1 + tol)
        )
        # Non-finite or huge coordinates (a NaN pose or K, a point at z ~ 0) overflow
        # grid_sample's index arithmetic and can crash it: park them just outside the image,
        # where they are already excluded by `in_bounds` (NaN fails every comparison above).
        grid = torch.nan_to_num(pixels_to_grid(pixels, h, w), nan=-2.0, posinf=2.0, neginf=-2.0).clamp(-2.0, 2.0)
        return grid, in_bounds


def warp(image: Tensor, grid: Tensor, padding_mode: str = "border") -> Tensor:
    """Bilinearly sample `image` (B, C, H, W) at `grid` (B, H', W', 2) from :func:`warp_grid`.

    Runs in float32 (float64 for float64 inputs) whatever the autocast state, and returns that
    dtype: the losses that follow (SSIM's small constants) need it. Out-of-image samples repeat
    the border (``padding_mode="border"``); the in-bounds mask says where not to trust them.
    """
    _check_shape("image", image, (None, None, None, None), "(B, C, H, W)")
    _check_shape("grid", grid, (image.shape[0], None, None, 2), f"({image.shape[0]}, H, W, 2)")
    with autocast_disabled(image.device):
        dtype = torch.promote_types(at_least_float32(image).dtype, at_least_float32(grid).dtype)
        return F.grid_sample(image.to(dtype), grid.to(dtype), mode="bilinear",
                             padding_mode=padding_mode, align_corners=ALIGN_CORNERS)


def disp_to_depth(disp: Tensor, min_depth: float = 0.1, max_depth: float = 100.0) -> Tensor:
    """Depth from a sigmoid disparity in [0, 1]: 1 / (1/max + (1/min - 1/max) disp).

    Monodepth2's mapping; depth lies in [min_depth, max_depth] (defaults 0.1 and 100, in the
    network's arbitrary unit; median scaling at evaluation fixes the scale).
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"disp_to_depth: need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    disp = at_least_float32(disp)
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (lo + (hi - lo) * disp)
