"""Kannala-Brandt fisheye camera (OpenCV's cv2.fisheye model; EndoMapper's calibrations).

Model (identical to cv2.fisheye.projectPoints with zero skew): a point (X, Y, Z) in the camera
frame makes the angle theta = atan2(sqrt(X^2 + Y^2), Z) with the optical axis; it is mapped to
the distorted angle

    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)

and lands on pixel (fx theta_d X / r + cx, fy theta_d Y / r + cy), r = sqrt(X^2 + Y^2).

Valid field: theta in [0, max_theta], where max_theta is the first angle at which theta_d stops
increasing, capped just below pi/2 so every ray of the field is in front of the camera and has
a z-depth. Outside it `project` and `unproject` return NaN.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import ClassVar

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

logger = logging.getLogger(__name__)

# The field stops just short of 90 degrees: a ray at exactly 90 degrees has no z-depth.
_THETA_CAP = math.pi / 2 - 1e-9
_NEWTON_MAX_ITER = 100
_NEWTON_STEP_TOL = 1e-14  # radians, ~1e-11 px; rounding noise is ~1e-14


@dataclass(frozen=True)
class KannalaBrandt:
    """OpenCV fisheye / Kannala-Brandt camera (model name "kannala_brandt").

    Args:
        width, height: size of the image the intrinsics refer to, pixels.
        fx, fy: focal lengths, pixels per radian of distorted angle (> 0).
        cx, cy: principal point, pixels (0-based, pixel centres at integers).
        k1, k2, k3, k4: coefficients of theta^3 ... theta^9 in theta_d (OpenCV's D).
    """

    MODEL: ClassVar[str] = "kannala_brandt"

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float
    k2: float
    k3: float
    k4: float
    _max_theta: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        owner = type(self).__name__
        check_size(owner, self.width, self.height)
        check_positive(owner, fx=self.fx, fy=self.fy)
        check_finite(owner, cx=self.cx, cy=self.cy, k1=self.k1, k2=self.k2, k3=self.k3, k4=self.k4)
        # d theta_d / d theta = 1 + 3 k1 t^2 + 5 k2 t^4 + 7 k3 t^6 + 9 k4 t^8
        deriv = [1.0, 0.0, 3 * self.k1, 0.0, 5 * self.k2, 0.0, 7 * self.k3, 0.0, 9 * self.k4]
        object.__setattr__(self, "_max_theta", first_positive_root(deriv, _THETA_CAP))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:
        """Distortion (k1, k2, k3, k4) as cv2.fisheye expects it, shape (4,)."""
        return np.array([self.k1, self.k2, self.k3, self.k4])

    @property
    def max_theta(self) -> float:
        """Largest angle from the optical axis inside the valid field, radians."""
        return self._max_theta

    def _theta_d(self, t: np.ndarray) -> np.ndarray:
        t2 = t * t
        return t * (1 + t2 * (self.k1 + t2 * (self.k2 + t2 * (self.k3 + t2 * self.k4))))

    @nan_outside
    def project(self, points_cam) -> np.ndarray:
        """Project camera-frame points to pixels.

        Args:
            points_cam: (..., 3) points, camera frame (x right, y down, z forward), any unit.

        Returns:
            (..., 2) pixels (u, v); NaN for points outside the valid field (see module doc).
        """
        p = as_points("points_cam", points_cam, 3)
        r = np.hypot(p[..., 0], p[..., 1])
        theta = np.arctan2(r, p[..., 2])
        theta_d = self._theta_d(theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            # On the axis theta_d / r -> 1 / z; use it to keep the centre finite.
            scale = np.where(r > 0, theta_d / r, 1.0 / p[..., 2])
            u = self.fx * p[..., 0] * scale + self.cx
            v = self.fy * p[..., 1] * scale + self.cy
        out = np.stack([u, v], axis=-1)
        bad = ~(theta <= self._max_theta) | ~(np.linalg.norm(p, axis=-1) > 0)
        out[bad] = np.nan
        return out

    @nan_outside
    def unproject(self, pixels) -> np.ndarray:
        """Unit rays through pixels; theta is found from theta_d by safeguarded Newton (~1e-15 rad).

        Args:
            pixels: (..., 2) pixel coordinates (u, v).

        Returns:
            (..., 3) unit-norm rays in the camera frame; NaN outside the valid field.
        """
        px = as_points("pixels", pixels, 2)
        mx = (px[..., 0] - self.cx) / self.fx
        my = (px[..., 1] - self.cy) / self.fy
        theta_d = np.hypot(mx, my)
        t_max = self._max_theta
        outside = ~(theta_d <= float(self._theta_d(np.float64(t_max))))
        target = np.where(outside, 0.0, theta_d)
        theta = self._solve_theta(target, t_max)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(theta_d > 0, np.sin(theta) / theta_d, 0.0)
        rays = np.stack([mx * s, my * s, np.cos(theta)], axis=-1)
        rays[outside] = np.nan
        return rays

    def _solve_theta(self, target: np.ndarray, t_max: float) -> np.ndarray:
        """theta in [0, t_max] with theta_d(theta) = target (theta_d is increasing there)."""
        k1, k2, k3, k4 = self.k1, self.k2, self.k3, self.k4

        def dtheta_d(t, _target):
            t2 = t * t
            return 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))

        return bracketed_newton(lambda t, tgt: self._theta_d(t) - tgt, dtheta_d, 0.0, t_max, target,
                                tol=_NEWTON_STEP_TOL, args=(target,), max_iter=_NEWTON_MAX_ITER)

    def scaled(self, sx: float, sy: float) -> "KannalaBrandt":
        """The same camera for the image resized by (sx, sy) (new pixel = (old + 0.5) * s - 0.5)."""
        w, h = scaled_size(type(self).__name__, self.width, self.height, sx, sy)
        return KannalaBrandt(w, h, self.fx * sx, self.fy * sy, scale_coordinate(self.cx, sx),
                             scale_coordinate(self.cy, sy), self.k1, self.k2, self.k3, self.k4)

    def cropped(self, x0: int, y0: int, w: int, h: int) -> "KannalaBrandt":
        """The same camera for the crop [x0, x0 + w) x [y0, y0 + h) of its image (pixels)."""
        check_crop(type(self).__name__, self.width, self.height, x0, y0, w, h)
        return KannalaBrandt(w, h, self.fx, self.fy, self.cx - x0, self.cy - y0,
                             self.k1, self.k2, self.k3, self.k4)

    def to_dict(self) -> dict:
        """{"model": "kannala_brandt", "width", "height", "fx", "fy", "cx", "cy", "k1", ..., "k4"}."""
        return {
            "model": self.MODEL, "width": int(self.width), "height": int(self.height),
            "fx": float(self.fx), "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
            "k1": float(self.k1), "k2": float(self.k2), "k3": float(self.k3), "k4": float(self.k4),
        }
