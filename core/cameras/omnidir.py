"""Scaramuzza omnidirectional camera (OCamCalib), the model of C3VD's calibration.

Model (in OpenCV's pixel convention, u right, v down, 0-based): a pixel (u, v) is first
un-stretched,

    (x', y') = inv(S) @ (u - cx, v - cy),   rho = |(x', y')|,

and its ray is (x', y', f(rho)) with f(rho) = a0 + a1 rho + a2 rho^2 + ... (a1 is 0 in
OCamCalib calibrations but is kept general). Camera frame x right, y down, z forward; this
is C3VD's sign convention (positive a0); OCamCalib's own files store -f.

Projection has no closed form: for a point at angle theta from the axis, rho is the root of
sin(theta) f(rho) - cos(theta) rho = 0, found by bracketed Newton (bisection where Newton
leaves the bracket) to ~1e-12 px.

Valid field: rho in [0, max_rho], where max_rho is the first radius at which the ray angle
atan2(rho, f(rho)) stops increasing (f - rho f' = 0) or reaches just below 90 degrees (every
ray in the field has z > 0, so a z-depth). Outside it `project` and `unproject` return NaN.
For C3VD the field ends at 90 degrees (f(rho) = 0), rho ~ 830 px, outside the image's
circular mask.

The stretch matrix S and C3VD
-----------------------------
S is built from the three numbers c, d, e in one of two orders (`stretch_order`):

- "row-major" (the default): S = [[c, d], [e, 1]], i.e. u - cx = c x' + d y',
  v - cy = e x' + y'. This is the literal [c d; e 1] of OCamCalib and MATLAB, and what
  C3VD's Python example loader (`python/exampleDataLoader.py`) builds.
- "column-major": S = [[c, e], [d, 1]], i.e. u - cx = c x' + e y', v - cy = d x' + y'.
  This is what C3VD's own renderer does: `render/Intrinsics.h` builds
  `glm::mat2(c, d, e, 1.0)`, and glm's constructor fills columns, so its columns are (c, d)
  and (e, 1); `render/Render.cu` applies it as `stretchMat * raw_uv + center` when
  projecting (`forwardProjectVertex`) and as `inverse(stretchMat) * (px - center)` when
  casting each pixel's ray (`pixel2Ray`), with px = (column, row) of the pixel.

C3VD's ground truth (depth, normals, flow, occlusion) was made by that renderer: the depth
stored at pixel (u, v) is the z-depth along the renderer's ray through (u, v). Unprojecting
it (and undistorting it into a pinhole) with any other ray puts the point elsewhere, by up to
4.3 source pixels inside the image's mask for C3VD's calibration (|d - e| rho ~ 0.0058 x 740).
So C3VD's constants (`prism.datasets.c3vd.C3VD_CAMERA`) and `load_c3vd_calibration` use "column-major". The calibration file's
columns `e f g` are C3VD's c, d, e in that order (the example loader's names), the renderer's
`Intrinsics(..., c, d, e)` arguments; the centre stays the file's 1-based value minus one,
as in the example loader (the renderer's config file, which would settle both, is not
published). Which order the calibration tool itself meant cannot be told from the release.
OCamCalib works in (row, column) order: its [[c, d], [e, 1]] on (row - xc, column - yc),
rewritten in (u, v) order, is [[1, e], [d, c]], which has the renderer's off-diagonal (and
differs from it on the diagonal only by |1 - c| rho < 0.01 px), so the x/y swap does not make
the example loader's order the same as the renderer's; it makes OCamCalib agree with the
renderer. A file written from MATLAB's StretchMatrix row by row would instead agree with the
example loader. Whichever it was, the renderer's order is the one C3VD's depth maps were made
with, and no local data (only poses and one frame, no depth) can tell the two apart.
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
    check_size,
    first_positive_root,
    nan_outside,
    scale_coordinate,
    scaled_size,
)
from prism.core.errors import InputError

logger = logging.getLogger(__name__)

_THETA_CAP = math.pi / 2 - 1e-9
_MAX_ITER = 100
_STEP_TOL = 1e-12  # pixels of rho

#: The two ways of building the stretch matrix from (c, d, e); see the module doc.
STRETCH_ORDERS = ("row-major", "column-major")


@dataclass(frozen=True)
class Omnidirectional:
    """Scaramuzza/OCamCalib omnidirectional camera (model name "omnidirectional").

    Args:
        width, height: size of the image the calibration refers to, pixels.
        cx, cy: distortion centre, pixels (0-based, OpenCV convention: cx horizontal).
        poly: (a0, a1, a2, ...) coefficients of f(rho), rho in pixels; a0 > 0.
        c, d, e: the stretch (affine) matrix's entries, applied to (x', y').
        stretch_order: "row-major" for [[c, d], [e, 1]] (OCamCalib's literal, the default),
            "column-major" for [[c, e], [d, 1]] (C3VD's renderer, glm::mat2(c, d, e, 1)).
    """

    MODEL: ClassVar[str] = "omnidirectional"

    width: int
    height: int
    cx: float
    cy: float
    poly: Sequence[float]
    c: float = 1.0
    d: float = 0.0
    e: float = 0.0
    stretch_order: str = "row-major"
    _max_rho: float = field(init=False, repr=False, compare=False)
    _max_theta: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        owner = type(self).__name__
        check_size(owner, self.width, self.height)
        check_finite(owner, cx=self.cx, cy=self.cy, c=self.c, d=self.d, e=self.e)
        try:
            poly = tuple(float(a) for a in self.poly)
        except (TypeError, ValueError):
            raise InputError(owner, f"poly must be a sequence of numbers (a0, a1, ...), got {self.poly!r}")
        if not poly:
            raise InputError(owner, "poly must have at least one coefficient (a0)")
        check_finite(owner, **{f"poly[{i}]": a for i, a in enumerate(poly)})
        if poly[0] <= 0:
            raise InputError(owner, f"poly[0] (a0) must be > 0 in this z-forward convention, got {poly[0]}; "
                                    "OCamCalib's own files store -f: negate their polynomial")
        if self.stretch_order not in STRETCH_ORDERS:
            raise InputError(owner, f"stretch_order must be one of {STRETCH_ORDERS}, got {self.stretch_order!r}")
        if abs(self.c - self.d * self.e) < 1e-12:  # the determinant, in either order
            raise InputError(owner, f"stretch matrix {self._stretch_text()} is singular "
                                    f"(c={self.c}, d={self.d}, e={self.e})")
        object.__setattr__(self, "poly", poly)
        # The field ends where the angle reaches the cap (f(rho) - rho cot(cap) = 0) or
        # stops increasing (f - rho f' = sum a_k (1 - k) rho^k = 0), whichever comes first.
        cap_poly = list(poly) + [0.0] * max(0, 2 - len(poly))
        cap_poly[1] -= 1.0 / math.tan(_THETA_CAP)
        rho_cap = first_positive_root(cap_poly, math.inf)
        rho_mono = first_positive_root([a * (1 - k) for k, a in enumerate(poly)], math.inf)
        max_rho = min(rho_cap, rho_mono)
        if not math.isfinite(max_rho):
            # f grows faster than rho forever: the angle approaches, never reaches, the cap.
            raise InputError(owner, f"poly {poly} never reaches 90 degrees; not an omnidirectional lens")
        object.__setattr__(self, "_max_rho", max_rho)
        object.__setattr__(self, "_max_theta", math.atan2(max_rho, self._f(max_rho)))

    @property
    def max_rho(self) -> float:
        """Largest un-stretched radius rho inside the valid field, pixels."""
        return self._max_rho

    @property
    def max_theta(self) -> float:
        """Largest angle from the optical axis inside the valid field, radians."""
        return self._max_theta

    @property
    def stretch(self) -> np.ndarray:
        """The 2x2 stretch matrix S, (u - cx, v - cy) = S @ (x', y'), in `stretch_order`."""
        return np.array([[self.c, self._s01], [self._s10, 1.0]])

    @property
    def _s01(self) -> float:
        return self.d if self.stretch_order == "row-major" else self.e

    @property
    def _s10(self) -> float:
        return self.e if self.stretch_order == "row-major" else self.d

    def _stretch_text(self) -> str:
        return "[[c, d], [e, 1]]" if self.stretch_order == "row-major" else "[[c, e], [d, 1]]"

    def _f(self, rho):
        out = 0.0 * rho + self.poly[-1]
        for a in self.poly[-2::-1]:
            out = out * rho + a
        return out

    def _df(self, rho):
        n = len(self.poly)
        if n == 1:
            return 0.0 * rho
        out = 0.0 * rho + (n - 1) * self.poly[-1]
        for k in range(n - 2, 0, -1):
            out = out * rho + k * self.poly[k]
        return out

    @nan_outside
    def project(self, points_cam) -> np.ndarray:
        """Project camera-frame points to pixels (numerical inversion of the polynomial).

        Args:
            points_cam: (..., 3) points, camera frame (x right, y down, z forward), any unit.

        Returns:
            (..., 2) pixels (u, v); NaN for points outside the valid field (see module doc).
        """
        p = as_points("points_cam", points_cam, 3)
        r_xy = np.hypot(p[..., 0], p[..., 1])
        norm = np.hypot(r_xy, p[..., 2])
        theta = np.arctan2(r_xy, p[..., 2])
        bad = ~(theta <= self._max_theta) | ~(norm > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            sin_t = np.where(bad, 0.0, r_xy / norm)
            cos_t = np.where(bad, 1.0, p[..., 2] / norm)
        rho = self._solve_rho(sin_t, cos_t)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(r_xy > 0, rho / r_xy, 0.0)
        xp = p[..., 0] * s
        yp = p[..., 1] * s
        out = np.stack([self.c * xp + self._s01 * yp + self.cx, self._s10 * xp + yp + self.cy], axis=-1)
        out[bad] = np.nan
        return out

    def _solve_rho(self, sin_t: np.ndarray, cos_t: np.ndarray) -> np.ndarray:
        """rho in [0, max_rho] with sin_t f(rho) - cos_t rho = 0.

        The root is unique there because the ray angle increases with rho; the negated function
        cos_t rho - sin_t f(rho) is <= 0 at 0 and >= 0 at max_rho for angles in the field.
        """
        rho_max = self._max_rho
        with np.errstate(divide="ignore", invalid="ignore"):
            guess = self.poly[0] * sin_t / cos_t  # the pinhole with focal length a0
        guess = np.where(np.isfinite(guess), guess, rho_max)
        return bracketed_newton(
            lambda rho, s, c: c * rho - s * self._f(rho),
            lambda rho, s, c: c - s * self._df(rho),
            0.0, rho_max, guess, tol=_STEP_TOL, args=(sin_t, cos_t), max_iter=_MAX_ITER,
        )

    @nan_outside
    def unproject(self, pixels) -> np.ndarray:
        """Unit rays through pixels (closed form).

        Args:
            pixels: (..., 2) pixel coordinates (u, v).

        Returns:
            (..., 3) unit-norm rays in the camera frame; NaN outside the valid field.
        """
        px = as_points("pixels", pixels, 2)
        du = px[..., 0] - self.cx
        dv = px[..., 1] - self.cy
        s01, s10 = self._s01, self._s10
        inv_det = 1.0 / (self.c - s01 * s10)
        xp = inv_det * (du - s01 * dv)
        yp = inv_det * (-s10 * du + self.c * dv)
        rho = np.hypot(xp, yp)
        rays = np.stack([xp, yp, self._f(rho)], axis=-1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        rays[~(rho <= self._max_rho)] = np.nan
        return rays

    def scaled(self, sx: float, sy: float) -> "Omnidirectional":
        """The same camera for the image resized by (sx, sy) (new pixel = (old + 0.5) * s - 0.5).

        Exact for any (sx, sy): the vertical factor rescales rho (a_k -> a_k sy^(1 - k)) and the
        ratio sx / sy goes into the first row of the stretch matrix ((c, d) row-major, (c, e)
        column-major).
        """
        w, h = scaled_size(type(self).__name__, self.width, self.height, sx, sy)
        r = sx / sy
        poly = tuple(a * sy ** (1 - k) for k, a in enumerate(self.poly))
        d, e = (self.d * r, self.e) if self.stretch_order == "row-major" else (self.d, self.e * r)
        return Omnidirectional(w, h, scale_coordinate(self.cx, sx), scale_coordinate(self.cy, sy), poly,
                               c=self.c * r, d=d, e=e, stretch_order=self.stretch_order)

    def cropped(self, x0: int, y0: int, w: int, h: int) -> "Omnidirectional":
        """The same camera for the crop [x0, x0 + w) x [y0, y0 + h) of its image (pixels)."""
        check_crop(type(self).__name__, self.width, self.height, x0, y0, w, h)
        return Omnidirectional(w, h, self.cx - x0, self.cy - y0, self.poly, c=self.c, d=self.d, e=self.e,
                               stretch_order=self.stretch_order)

    def to_dict(self) -> dict:
        """{"model": "omnidirectional", "width", "height", "cx", "cy", "poly": [a0, ...], "c", "d", "e",
        "stretch_order"}."""
        return {
            "model": self.MODEL, "width": int(self.width), "height": int(self.height),
            "cx": float(self.cx), "cy": float(self.cy), "poly": [float(a) for a in self.poly],
            "c": float(self.c), "d": float(self.d), "e": float(self.e), "stretch_order": self.stretch_order,
        }

