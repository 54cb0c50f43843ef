"""Helpers shared by the camera models: input checks and the pixel conventions.

Pixel convention (OpenCV's): u right, v down, 0-based, pixel centres at integer
coordinates, so pixel (0, 0) covers [-0.5, 0.5]^2. Resizing an image by (sx, sy) maps an
old coordinate u to (u + 0.5) * sx - 0.5; cropping at (x0, y0) maps u to u - x0.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from prism.core.errors import InputError, check_last_dim


def as_points(name: str, array, size: int) -> np.ndarray:
    """Return `array` as a float64 ndarray after checking that its last axis has `size` entries."""
    out = np.asarray(array, dtype=np.float64)
    check_last_dim(name, out, size)
    return out


def check_size(owner: str, width, height) -> None:
    """Raise InputError unless width and height are positive integers (pixels)."""
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
            raise InputError(owner, f"{name} must be a positive integer number of pixels, got {value!r}")


def check_finite(owner: str, **values: float) -> None:
    """Raise InputError naming the first parameter that is not a finite real number."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise InputError(owner, f"{name} must be a real number, got {value!r}")
        if not math.isfinite(float(value)):
            raise InputError(owner, f"{name} must be finite, got {value!r}")


def check_positive(owner: str, **values: float) -> None:
    """Raise InputError naming the first parameter that is not finite and > 0."""
    check_finite(owner, **values)
    for name, value in values.items():
        if value <= 0:
            raise InputError(owner, f"{name} must be > 0, got {value!r}")


def scale_coordinate(c: float, s: float) -> float:
    """A pixel coordinate after resizing the image by factor s (pixel-centre convention)."""
    return (c + 0.5) * s - 0.5


def scaled_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """3x3 intrinsics (pixels) of the image resized by (sx, sy) = (W_new / W, H_new / H).

    fx and the skew scale by sx, fy by sy, and the principal point by `scale_coordinate`
    (pixel-centre convention, as `cv2.resize` and area pooling): the rule every camera model's
    `scaled` follows, for a bare matrix (a stored clip's K). `train.geometry.scale_intrinsics`
    is the same rule for batches of tensors.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError("K", f"expected a 3x3 matrix, got shape {K.shape}")
    out = K.copy()
    out[0, 0] *= sx
    out[0, 1] *= sx
    out[1, 1] *= sy
    out[0, 2] = scale_coordinate(K[0, 2], sx)
    out[1, 2] = scale_coordinate(K[1, 2], sy)
    return out


def scaled_size(owner: str, width: int, height: int, sx: float, sy: float) -> tuple[int, int]:
    """The image size after resizing by (sx, sy); raises unless it is a whole number of pixels.

    A factor that does not give a whole number of pixels means the caller resized with a
    different factor than it tells us, and every intrinsic would be off by a fraction of a pixel.
    """
    check_positive(owner, sx=sx, sy=sy)
    new_w, new_h = width * sx, height * sy
    rw, rh = round(new_w), round(new_h)
    if abs(new_w - rw) > 1e-6 * max(1.0, new_w) or abs(new_h - rh) > 1e-6 * max(1.0, new_h):
        raise InputError(
            owner,
            f"scale ({sx}, {sy}) turns {width}x{height} into {new_w}x{new_h}, not a whole "
            "number of pixels; pass sx = new_width / width and sy = new_height / height",
        )
    return int(rw), int(rh)


def check_crop(owner: str, width: int, height: int, x0, y0, w, h) -> None:
    """Raise InputError unless (x0, y0, w, h) is an integer crop inside the image."""
    for name, value in (("x0", x0), ("y0", y0), ("w", w), ("h", h)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise InputError(owner, f"crop {name} must be an integer number of pixels, got {value!r}")
    if x0 < 0 or y0 < 0 or w <= 0 or h <= 0 or x0 + w > width or y0 + h > height:
        raise InputError(
            owner, f"crop (x0={x0}, y0={y0}, w={w}, h={h}) is not inside the {width}x{height} image"
        )


def first_positive_root(coeffs_low_to_high, upper: float) -> float:
    """The smallest real root of a polynomial in (0, upper], or `upper` if there is none.

    Args:
        coeffs_low_to_high: polynomial coefficients c0, c1, ... (c0 + c1 x + ...).
        upper: the end of the search interval.
    """
    coeffs = np.trim_zeros(np.asarray(coeffs_low_to_high, dtype=np.float64), "b")
    if coeffs.size <= 1:
        return upper
    roots = np.roots(coeffs[::-1])
    # np.roots returns roots to ~1e-12 relative; keep those with a negligible imaginary part.
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))].real
    real = real[(real > 0) & (real <= upper)]
    return float(real.min()) if real.size else upper


def bracketed_newton(g, dg, lo, hi, x0, tol: float, args: tuple = (), max_iter: int = 100) -> np.ndarray:
    """Vectorised root of increasing functions g(x, *args) on [lo, hi], elementwise.

    Newton's method, falling back to bisection wherever a Newton step leaves the current
    bracket (near a fold g' -> 0, or from a poor start), so every element converges. An
    element stops once its update is below `tol`; only unfinished elements are iterated,
    so a few slow ones near the edge of a field do not cost a pass over the whole image.

    Args:
        g, dg: callables g(x, *args) and g'(x, *args), elementwise; g(lo) <= 0 <= g(hi).
        lo, hi: bracket ends; x0: starting point (clipped into the bracket).
        tol: absolute tolerance on x; pick it above the rounding noise of g / g'
            (~1e-14 for angles and normalised radii, ~1e-12 for radii in pixels).
        args: per-element parameters of g (broadcast with x0).

    Returns:
        The roots, with the broadcast shape of x0, lo, hi and args.
    """
    arrays = np.broadcast_arrays(np.asarray(x0, dtype=np.float64), np.asarray(lo, dtype=np.float64),
                                 np.asarray(hi, dtype=np.float64), *[np.asarray(a, dtype=np.float64) for a in args])
    shape = arrays[0].shape
    x, lo_, hi_, *params = [a.ravel().copy() for a in arrays]
    x = np.clip(x, lo_, hi_)
    active = np.flatnonzero(np.isfinite(x))
    for _ in range(max_iter):
        if active.size == 0:
            break
        xa, la, ha = x[active], lo_[active], hi_[active]
        pa = [q[active] for q in params]
        gx = g(xa, *pa)
        la = np.where(gx < 0, xa, la)
        ha = np.where(gx > 0, xa, ha)
        new = xa - gx / dg(xa, *pa)
        new = np.where((new >= la) & (new <= ha) & np.isfinite(new), new, 0.5 * (la + ha))
        new = np.where(gx == 0, xa, new)
        x[active], lo_[active], hi_[active] = new, la, ha
        active = active[(np.abs(new - xa) > tol) & (ha - la > tol)]
    return x.reshape(shape)


def nan_outside(method):
    """Run a project/unproject method with numpy's floating-point warnings off.

    The methods mark every point outside the model's field (z <= 0, inf, NaN) as NaN
    explicitly; the intermediate inf/NaN arithmetic for those points is expected and
    would otherwise flood the log with RuntimeWarnings.
    """

    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return method(*args, **kwargs)

    return wrapper
