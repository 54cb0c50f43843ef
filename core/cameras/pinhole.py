"""Pinhole camera with OpenCV's radial-tangential ("plumb bob") distortion.

Model (identical to cv2.projectPoints with distCoeffs = (k1, k2, p1, p2, k3)): a point
(X, Y, Z) in the camera frame (x right, y down, z forward) has normalised coordinates
x = X / Z, y = Y / Z, r^2 = x^2 + y^2, and is distorted to

    x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y' = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y

and lands on pixel (fx x' + cx, fy y' + cy). With zero distortion this is the plain pinhole
that every undistorted image in the project uses.

Valid field: the radial distortion r -> r (1 + k1 r^2 + k2 r^4 + k3 r^6) must be increasing,
or the image folds over itself and a pixel has two rays. Beyond the first radius where its
derivative vanishes (`max_radius`, normalised units; infinite for many real lenses) `project`
returns NaN, and pixels outside the image of that disc unproject to NaN (a pixel is valid
when its undistorted point is inside the disc; with tangential terms its image is not round).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import ClassVar, Sequence

import numpy as np

from prism.core.cameras._common import (
    as_points,
    bracketed_newton,
    check_crop,
    check_finite,
    check_positive,
    check_size,
    first_positive_root,
    nan_outside,
    scale_coordinate,
    scaled_size,
)
from prism.core.errors import InputError

logger = logging.getLogger(__name__)

# Newton stops when an update is below this (normalised units: ~1e-11 px at f = 1000; the
# rounding noise of the update is ~1e-15).
_NEWTON_STEP_TOL = 1e-14
_NEWTON_MAX_ITER = 100
_POLISH_MAX_ITER = 20
# A pixel whose undistortion still misses by more than this (pixels) is reported as NaN
# rather than as a wrong ray; converged pixels miss by ~1e-12 px.
_RESIDUAL_TOL_PX = 1e-7


@dataclass(frozen=True)
class PinholeRadTan:
    """OpenCV pinhole camera with radial-tangential distortion (model name "pinhole").

    Args:
        width, height: size of the image the intrinsics refer to, pixels.
        fx, fy: focal lengths, pixels (> 0).
        cx, cy: principal point, pixels (0-based, pixel centres at integers).
        k1, k2, k3: radial distortion coefficients (OpenCV's; unitless, normalised coordinates).
        p1, p2: tangential distortion coefficients (OpenCV's).
    """

    MODEL: ClassVar[str] = "pinhole"

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    _max_radius: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        owner = type(self).__name__
        check_size(owner, self.width, self.height)
        check_positive(owner, fx=self.fx, fy=self.fy)
        check_finite(owner, cx=self.cx, cy=self.cy, k1=self.k1, k2=self.k2, p1=self.p1, p2=self.p2,
                     k3=self.k3)
        # d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6
        r_max = first_positive_root([1.0, 0.0, 3 * self.k1, 0.0, 5 * self.k2, 0.0, 7 * self.k3], math.inf)
        object.__setattr__(self, "_max_radius", r_max)

    # ------------------------------------------------------------------ properties
    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion in OpenCV's order (k1, k2, p1, p2, k3), shape (5,)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    @property
    def is_distortion_free(self) -> bool:
        """True for a plain pinhole (all distortion coefficients zero)."""
        return not any((self.k1, self.k2, self.p1, self.p2, self.k3))

    @property
    def max_radius(self) -> float:
        """Largest undistorted normalised radius r = |(X/Z, Y/Z)| inside the valid field (may be inf)."""
        return self._max_radius

    @property
    def max_distorted_radius(self) -> float:
        """The distorted normalised radius at `max_radius` (inf when the field is unbounded)."""
        r = self._max_radius
        if not math.isfinite(r):
            return math.inf
        r2 = r * r
        return r * (1 + self.k1 * r2 + self.k2 * r2 * r2 + self.k3 * r2 * r2 * r2)

    # ------------------------------------------------------------------ model
    def _distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Same operation order as OpenCV's projectPoints so the results agree to the last bits.
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        radial = 1 + self.k1 * r2 + self.k2 * r4 + self.k3 * r6
        xd = x * radial + self.p1 * (2 * x * y) + self.p2 * (r2 + 2 * x * x)
        yd = y * radial + self.p1 * (r2 + 2 * y * y) + self.p2 * (2 * x * y)
        return xd, yd

    @nan_outside
    def project(self, points_cam) -> np.ndarray:
        """Project camera-frame points to pixels.

        Args:
            points_cam: (..., 3) points, camera frame (x right, y down, z forward), any unit.

        Returns:
            (..., 2) pixels (u, v); NaN for points with z <= 0 or outside the valid field.
        """
        p = as_points("points_cam", points_cam, 3)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            x = p[..., 0] / z
            y = p[..., 1] / z
            bad = ~(z > 0) | ~(x * x + y * y <= self._max_radius**2)
            xd, yd = self._distort(x, y)
        out = np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=-1)
        out[bad] = np.nan
        return out

    @nan_outside
    def unproject(self, pixels) -> np.ndarray:
        """Unit rays through pixels, undistorting by Newton's method (to ~1e-12 px).

        Args:
            pixels: (..., 2) pixel coordinates (u, v).

        Returns:
            (..., 3) unit-norm rays in the camera frame (z > 0); NaN outside the valid field.
        """
        px = as_points("pixels", pixels, 2)
        xd = (px[..., 0] - self.cx) / self.fx
        yd = (px[..., 1] - self.cy) / self.fy
        if self.is_distortion_free:
            x, y = xd, yd
            bad = ~np.isfinite(xd) | ~np.isfinite(yd)
        else:
            x, y, bad = self._undistort(xd, yd)
        rays = np.stack([x, y, np.ones_like(x)], axis=-1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        rays[bad] = np.nan
        return rays

    def _radial(self, r2):
        return 1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))

    def _undistort(self, xd: np.ndarray, yd: np.ndarray):
        """Solve distort(x, y) = (xd, yd); returns x, y and a mask of pixels outside the field.

        First the radial part alone (1-D, increasing on [0, max_radius]: bracketed Newton),
        then 2-D Newton on the full model from there; the tangential terms are a small
        correction, so the polish starts next to the root and converges in a few steps.
        """
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        r_max = self._max_radius
        # Cheap pre-rejection of pixels far outside the field. The tangential terms move a point
        # by at most 4 (|p1| + |p2|) r^2, so only pixels beyond that margin are rejected here;
        # the residual check below settles the ones in the margin.
        margin = 4 * (abs(p1) + abs(p2)) * r_max**2 if math.isfinite(r_max) else 0.0
        rho_d = np.hypot(xd, yd)
        outside = ~(rho_d <= self.max_distorted_radius + margin)
        tx = np.where(outside, 0.0, xd)
        ty = np.where(outside, 0.0, yd)
        target = np.minimum(np.where(outside, 0.0, rho_d), self.max_distorted_radius)

        if math.isfinite(r_max):
            hi = np.full_like(target, r_max)
        else:
            # r (1 + ...) is increasing and unbounded here: double until it passes the target.
            hi = np.maximum(target, 1.0)
            for _ in range(64):
                short = hi * self._radial(hi * hi) < target
                if not short.any():
                    break
                hi = np.where(short, 2 * hi, hi)
        r = bracketed_newton(
            lambda r, t: r * self._radial(r * r) - t,
            lambda r, t: 1 + r * r * (3 * k1 + r * r * (5 * k2 + r * r * 7 * k3)),
            0.0, hi, target, tol=_NEWTON_STEP_TOL, args=(target,), max_iter=_NEWTON_MAX_ITER,
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(target > 0, r / np.where(target > 0, rho_d, 1.0), 1.0)
        x = tx * s
        y = ty * s

        if p1 or p2:
            for _ in range(_POLISH_MAX_ITER):
                r2 = x * x + y * y
                radial = self._radial(r2)
                dradial = k1 + 2 * k2 * r2 + 3 * k3 * r2 * r2  # d radial / d r2
                fx_ = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - tx
                fy_ = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - ty
                jxx = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
                jyy = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
                jxy = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
                det = jxx * jyy - jxy * jxy
                with np.errstate(divide="ignore", invalid="ignore"):
                    dx = (jyy * fx_ - jxy * fy_) / det
                    dy = (jxx * fy_ - jxy * fx_) / det
                dx = np.where(np.isfinite(dx), dx, 0.0)
                dy = np.where(np.isfinite(dy), dy, 0.0)
                x = x - dx
                y = y - dy
                if np.all(np.abs(dx) <= _NEWTON_STEP_TOL) and np.all(np.abs(dy) <= _NEWTON_STEP_TOL):
                    break
        ex, ey = self._distort(x, y)
        residual_px = np.hypot((ex - tx) * self.fx, (ey - ty) * self.fy)
        failed = (~(residual_px <= _RESIDUAL_TOL_PX) | ~(x * x + y * y <= r_max**2)) & ~outside
        if np.any(failed):
            logger.debug("undistortion: %d pixels have no ray in the valid field", int(failed.sum()))
        return x, y, outside | failed

    # ------------------------------------------------------------------ image operations
    def scaled(self, sx: float, sy: float) -> "PinholeRadTan":
        """The same camera for the image resized by (sx, sy) (new pixel = (old + 0.5) * s - 0.5)."""
        w, h = scaled_size(type(self).__name__, self.width, self.height, sx, sy)
        return PinholeRadTan(w, h, self.fx * sx, self.fy * sy, scale_coordinate(self.cx, sx),
                             scale_coordinate(self.cy, sy), self.k1, self.k2, self.p1, self.p2, self.k3)

    def cropped(self, x0: int, y0: int, w: int, h: int) -> "PinholeRadTan":
        """The same camera for the crop [x0, x0 + w) x [y0, y0 + h) of its image (pixels)."""
        check_crop(type(self).__name__, self.width, self.height, x0, y0, w, h)
        return PinholeRadTan(w, h, self.fx, self.fy, self.cx - x0, self.cy - y0,
                             self.k1, self.k2, self.p1, self.p2, self.k3)

    def without_distortion(self) -> "PinholeRadTan":
        """The same K with all distortion coefficients zero."""
        return PinholeRadTan(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    def to_dict(self) -> dict:
        """{"model": "pinhole", "width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}."""
        return {
            "model": self.MODEL, "width": int(self.width), "height": int(self.height),
            "fx": float(self.fx), "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
            "k1": float(self.k1), "k2": float(self.k2), "p1": float(self.p1), "p2": float(self.p2),
            "k3": float(self.k3),
        }


def pinhole_from_K(K, width: int, height: int, dist: Sequence[float] = ()) -> PinholeRadTan:
    """Build a PinholeRadTan from a 3x3 K (pixels) and optional OpenCV distortion (k1, k2, p1, p2, k3).

    Raises:
        InputError: K is not 3x3 with zero skew and last row (0, 0, 1), or `dist` has more than 5 entries.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError("K", f"expected a 3x3 matrix, got shape {K.shape}")
    if K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise InputError("K", f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    d = [float(v) for v in dist]
    if len(d) > 5:
        raise InputError("dist", f"expected at most 5 coefficients (k1, k2, p1, p2, k3), got {len(d)}")
    d += [0.0] * (5 - len(d))
    return PinholeRadTan(width, height, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                         k1=d[0], k2=d[1], p1=d[2], p2=d[3], k3=d[4])

