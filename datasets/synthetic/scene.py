"""The procedural colon: a tube along a smooth random 3D centreline, with folds and polyps.

Geometry (all lengths in millimetres, world frame):

- The centreline c(s) is sampled every `ds_mm` of arc length s together with a
  parallel-transport frame (T, N, B); between samples every table is interpolated
  linearly (the chord error at the curvatures used is < 1e-3 mm).
- Tube coordinates of a point p: s(p) solves (p - c(s)) . T(s) = 0 (the closest point of
  the centreline, found by Newton's method), q = p - c(s), rho = |q| and
  phi = atan2(q . B, q . N).
- The wall is rho = r(s, phi) with

      r = R(s) (1 + a3(s) . (cos 3 phi, sin 3 phi))       slowly varying, slightly triangular
          - sum_k h_k A_k(phi) P((s - s_k - tilt_k sin(phi - phase_k)) / w_k)   haustral folds
          - sum_j H_j (1 - d_j^2 / a_j^2)^2                  polyp-like bumps (d_j < a_j)

  where P(x) = (1 - x^2/9)^3 on |x| < 3 is the fold's cross-section (crest at x = 0) and
  A_k(phi) in [0, 1] restricts fold k to part of the circumference.
- f(p) = r(s(p), phi(p)) - rho(p) is > 0 inside the lumen, 0 on the wall, < 0 beyond it;
  `ColonScene.surface_residual` evaluates it and is the definition of the surface: the
  renderer finds the zeros of exactly this function.

The scene also stores bounds used by the ray marcher to take safe steps: a lower bound of
r over windows of s (`rmin_windows`) and local bounds of |dr/ds| and |dr/dphi|.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from prism.datasets.synthetic.texture import SurfaceTexture, make_texture
from prism.core.errors import InputError, check_last_dim

logger = logging.getLogger(__name__)

DS_MM = 0.5  # centreline sampling step
FOLD_SUPPORT = 3.0  # P(x) = (1 - x^2 / 9)^3 vanishes at |x| = 3
_P_SLOPE_MAX = 0.5725  # max |P'(x)|, at x^2 = 1.8
_POLYP_SLOPE_MAX = 1.54  # max |d/dd (1 - d^2/a^2)^2| * a = 8 / (3 sqrt 3)
RMIN_WINDOWS_MM = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
LOCAL_WINDOW_MM = 6.0
MAX_CURVATURE = 1.0 / 80.0  # 1/mm; keeps the tube coordinates unique (rho * kappa < 0.4)


@dataclass(frozen=True, eq=False)
class ColonScene:
    """A procedural colon, deterministic from its seed (build it with `make_scene`).

    Arrays (n = number of centreline samples, every `ds_mm` of arc length from s = 0):
        centre, tangent, normal, binormal: (n, 3) float64, mm / unit vectors, world frame.
        radius: (n,) base radius R(s), mm.  tri: (n, 2) the triangular modulation a3(s).
        folds: (k, 9) rows (s_k, h_k, w_k, cos phi_k, sin phi_k, c_lo, inv_c_range,
            tilt_k cos phase_k, tilt_k sin phase_k), padded with one zero-height fold at each
            end. A_k = smoothstep((cos(phi - phi_k) - c_lo) * inv_c_range).
        fold_next: (n,) index into `folds` of the first fold whose centre is >= s_i.
        polyps: (m, 6) rows (s_j, cos phi_j, sin phi_j, a_j^2, H_j, R_j), row 0 a dummy.
        polyp_near: (n,) index into `polyps` of the polyp whose support can reach sample i.
        rmin_windows: (len(RMIN_WINDOWS_MM), n) lower bound of r over s within +- window.
        slope_s, slope_phi: (n,) bounds of |dr/ds| and |dr/dphi| within +- LOCAL_WINDOW_MM.
    """

    seed: int
    length_mm: float
    ds_mm: float
    centre: np.ndarray = field(repr=False)
    tangent: np.ndarray = field(repr=False)
    normal: np.ndarray = field(repr=False)
    binormal: np.ndarray = field(repr=False)
    radius: np.ndarray = field(repr=False)
    tri: np.ndarray = field(repr=False)
    folds: np.ndarray = field(repr=False)
    fold_next: np.ndarray = field(repr=False)
    polyps: np.ndarray = field(repr=False)
    polyp_near: np.ndarray = field(repr=False)
    rmin_windows: np.ndarray = field(repr=False)
    slope_s: np.ndarray = field(repr=False)
    slope_phi: np.ndarray = field(repr=False)
    texture: SurfaceTexture = field(repr=False)
    gamma: float = 0.6  # lower bound of 1 - kappa * rho inside the tube (s moves <= l / gamma)

    def __post_init__(self):
        # Structure-of-arrays copies: gathering from 1-D tables is what the ray marcher
        # does most, and contiguous 1-D gathers are several times faster than row gathers.
        tabs = {}
        for name, arr in (("c", self.centre), ("t", self.tangent), ("n", self.normal), ("b", self.binormal)):
            d = np.diff(arr, axis=0, append=arr[-1:])
            for k, axis in enumerate("xyz"):
                tabs[f"{name}{axis}"] = np.ascontiguousarray(arr[:, k])
                tabs[f"d{name}{axis}"] = np.ascontiguousarray(d[:, k])
        for name, arr in (("r", self.radius), ("a3c", self.tri[:, 0]), ("a3s", self.tri[:, 1])):
            tabs[name] = np.ascontiguousarray(arr)
            tabs["d" + name] = np.ascontiguousarray(np.diff(arr, append=arr[-1:]))
        tabs["fold_cols"] = [np.ascontiguousarray(self.folds[:, j]) for j in range(self.folds.shape[1])]
        tabs["polyp_cols"] = [np.ascontiguousarray(self.polyps[:, j]) for j in range(self.polyps.shape[1])]
        tabs["rmin"] = [np.ascontiguousarray(row) for row in self.rmin_windows]
        tabs["slope_s"] = np.ascontiguousarray(self.slope_s)
        tabs["slope_phi"] = np.ascontiguousarray(self.slope_phi)
        # float32 copies for the ray marcher's coarse search (3x faster arithmetic; the
        # refinement of every hit is done in float64).
        tabs32 = {k: ([a.astype(np.float32) for a in v] if isinstance(v, list) else v.astype(np.float32))
                  for k, v in tabs.items()}
        object.__setattr__(self, "_tab", tabs)
        object.__setattr__(self, "_tab32", tabs32)

    # ------------------------------------------------------------------ basic queries
    @property
    def n_samples(self) -> int:
        return int(self.centre.shape[0])

    @property
    def s_max(self) -> float:
        """Arc length of the last centreline sample, mm."""
        return (self.n_samples - 1) * self.ds_mm

    def centreline(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centreline point and frame at arc lengths s (any shape, mm; clipped to [0, s_max]).

        Returns:
            c, T, N, B: each (*s.shape, 3), world frame (mm; T, N, B ~unit).
        """
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.s_max)
        i, u = self._index(s)
        out = []
        for name in "ctnb":
            out.append(np.stack([self._lerp(f"{name}{a}", i, u) for a in "xyz"], axis=-1))
        return tuple(out)

    def radius_at(self, s, phi) -> np.ndarray:
        """Wall radius r(s, phi), mm (s in mm of arc length, phi in radians)."""
        s = np.asarray(s, dtype=np.float64)
        phi = np.asarray(phi, dtype=np.float64)
        s, phi = np.broadcast_arrays(s, phi)
        flat_s = np.clip(s.ravel(), 0.0, self.s_max)
        r = self._radius(flat_s, np.cos(phi.ravel()), np.sin(phi.ravel()))
        return r.reshape(s.shape)

    def tube_coordinates(self, points_world, s_guess=None, iterations: int = 12):
        """(s, phi, rho) of world points: arc length (mm), angle (rad), distance to the centreline (mm).

        Args:
            points_world: (..., 3) mm, world frame.
            s_guess: optional (...) starting arc lengths; by default the nearest of a coarse
                set of centreline samples (fine for points inside or near the tube).
            iterations: Newton steps on (p - c(s)) . T(s) = 0 (quadratic convergence).
        """
        p = np.asarray(points_world, dtype=np.float64)
        check_last_dim("points_world", p, 3)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 3)
        px, py, pz = (np.ascontiguousarray(flat[:, k]) for k in range(3))
        if s_guess is None:
            s0 = self._coarse_s(flat)
        else:
            s0 = np.broadcast_to(np.asarray(s_guess, dtype=np.float64), shape).ravel().copy()
        s = self._newton_s(px, py, pz, s0, iterations)
        geo = self._frame_coords(px, py, pz, s)
        phi = np.arctan2(geo["sin"], geo["cos"])
        return s.reshape(shape), phi.reshape(shape), geo["rho"].reshape(shape)

    def surface_residual(self, points_world, s_guess=None) -> np.ndarray:
        """f(p) = r(s, phi) - rho in mm: > 0 inside the lumen, 0 on the wall, < 0 beyond it.

        Args:
            points_world: (..., 3) mm, world frame.
            s_guess: optional (...) starting arc lengths for the closest-point search.

        Returns:
            (...) float64, mm. Near the wall |f| is the distance to the wall to within the
            wall's slope factor (|grad f| is between 1 and ~4).
        """
        p = np.asarray(points_world, dtype=np.float64)
        check_last_dim("points_world", p, 3)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 3)
        px, py, pz = (np.ascontiguousarray(flat[:, k]) for k in range(3))
        s0 = self._coarse_s(flat) if s_guess is None else (
            np.broadcast_to(np.asarray(s_guess, dtype=np.float64), shape).ravel().copy())
        s = self._newton_s(px, py, pz, s0, 12)
        geo = self._frame_coords(px, py, pz, s)
        f = self._radius(s, geo["cos"], geo["sin"], geo["i"], geo["u"]) - geo["rho"]
        return f.reshape(shape)

    def fold_coordinate(self, s, phi):
        """Which fold dominates the wall at (s, phi), and where on it the point lies.

        Returns:
            fold_id: (...) int64 index into `folds` (0 and the last row are dummies).
            x: (...) signed distance from the fold's crest in units of its width (crest at 0).
            height: (...) the fold's height at this angle, h_k A_k(phi), mm.
            lift: (...) the fold's displacement of the wall here, h_k A_k(phi) P(x), mm.
        """
        s = np.asarray(s, dtype=np.float64)
        phi = np.asarray(phi, dtype=np.float64)
        s, phi = np.broadcast_arrays(s, phi)
        shape = s.shape
        flat_s = np.clip(s.ravel(), 0.0, self.s_max)
        i, _ = self._index(flat_s)
        out = self._fold_info(flat_s, np.cos(phi.ravel()), np.sin(phi.ravel()), i)
        return tuple(a.reshape(shape) for a in out)

    # ------------------------------------------------------------------ fast internals
    def _index(self, s: np.ndarray):
        f = np.clip(s * (1.0 / self.ds_mm), 0.0, self.n_samples - 2)
        fl = np.floor(f)
        # u = f - floor(f) keeps the dtype of s (float32 in the marcher); s at the very end of
        # the table gives i = n - 2, u = 1.
        return fl.astype(np.intp), f - fl

    def _tables(self, like: np.ndarray) -> dict:
        """The float32 tables for float32 queries (ray marching), float64 ones otherwise."""
        return self._tab32 if like.dtype == np.float32 else self._tab

    def _lerp(self, name: str, i, u):
        tab = self._tables(u)
        return tab[name][i] + u * tab["d" + name][i]

    def _coarse_s(self, flat_points: np.ndarray) -> np.ndarray:
        """Arc length of the nearest centreline sample on a 4 mm grid (start for Newton)."""
        step = max(1, int(round(4.0 / self.ds_mm)))
        nodes = self.centre[::step]
        node_sq = (nodes * nodes).sum(axis=1)
        best = np.empty(flat_points.shape[0])
        chunk = 8192
        for a in range(0, flat_points.shape[0], chunk):
            pts = flat_points[a:a + chunk]
            # |p - c|^2 up to the constant |p|^2, as one matrix product
            d2 = node_sq[None, :] - 2.0 * (pts @ nodes.T)
            best[a:a + chunk] = np.argmin(d2, axis=1) * step * self.ds_mm
        return best

    def _newton_s(self, px, py, pz, s, iterations: int) -> np.ndarray:
        """Newton's method on g(s) = (p - c(s)) . T(s) = 0, s clipped to [0, s_max]."""
        tab = self._tables(px)
        inv_ds = 1.0 / self.ds_mm
        s_max = self.s_max
        for _ in range(iterations):
            i, u = self._index(s)
            dcx, dcy, dcz = tab["dcx"][i], tab["dcy"][i], tab["dcz"][i]
            dtx, dty, dtz = tab["dtx"][i], tab["dty"][i], tab["dtz"][i]
            qx = px - (tab["cx"][i] + u * dcx)
            qy = py - (tab["cy"][i] + u * dcy)
            qz = pz - (tab["cz"][i] + u * dcz)
            tx = tab["tx"][i] + u * dtx
            ty = tab["ty"][i] + u * dty
            tz = tab["tz"][i] + u * dtz
            g = qx * tx + qy * ty + qz * tz
            dg = (qx * dtx + qy * dty + qz * dtz - (dcx * tx + dcy * ty + dcz * tz)) * inv_ds
            # dg ~ -(1 - kappa rho) < 0 inside the tube; the clip keeps a wild first step sane.
            step = np.clip(g / np.minimum(dg, -0.2), -20.0, 20.0)
            s = np.clip(s - step, 0.0, s_max)
        return s

    def _frame_coords(self, px, py, pz, s):
        """Local coordinates of p in the centreline frame at s (s from `_newton_s`)."""
        tab = self._tables(px)
        i, u = self._index(s)
        qx = px - (tab["cx"][i] + u * tab["dcx"][i])
        qy = py - (tab["cy"][i] + u * tab["dcy"][i])
        qz = pz - (tab["cz"][i] + u * tab["dcz"][i])
        xn = qx * (tab["nx"][i] + u * tab["dnx"][i]) + qy * (tab["ny"][i] + u * tab["dny"][i]) + \
            qz * (tab["nz"][i] + u * tab["dnz"][i])
        yb = qx * (tab["bx"][i] + u * tab["dbx"][i]) + qy * (tab["by"][i] + u * tab["dby"][i]) + \
            qz * (tab["bz"][i] + u * tab["dbz"][i])
        rho = np.hypot(xn, yb)
        with np.errstate(invalid="ignore", divide="ignore"):
            inv = np.where(rho > 0, 1.0 / rho, 0.0)
        cos = np.where(rho > 0, xn * inv, 1.0)
        sin = yb * inv
        return {"i": i, "u": u, "qx": qx, "qy": qy, "qz": qz, "rho": rho, "cos": cos, "sin": sin}

    def _radius(self, s, cos, sin, i=None, u=None) -> np.ndarray:
        """r(s, phi) from cos(phi), sin(phi) (flat arrays)."""
        if i is None:
            i, u = self._index(s)
        tab = self._tables(s)
        c3 = cos * (4.0 * cos * cos - 3.0)
        s3 = sin * (3.0 - 4.0 * sin * sin)
        base = self._lerp("r", i, u) * (1.0 + self._lerp("a3c", i, u) * c3 + self._lerp("a3s", i, u) * s3)
        j = self.fold_next[i]
        cols = tab["fold_cols"]
        lift = self._fold_lift(s, cos, sin, j - 1, cols)
        lift += self._fold_lift(s, cos, sin, j, cols)
        k = self.polyp_near[i]
        return base - lift - self._polyp_lift(s, cos, sin, k)

    def _fold_lift(self, s, cos, sin, j, cols):
        sk, h, w, cph, sph, clo, inv_rng, tilt_c, tilt_s = (col[j] for col in cols)
        cdelta = cos * cph + sin * sph
        a = np.clip((cdelta - clo) * inv_rng, 0.0, 1.0)
        env = a * a * (3.0 - 2.0 * a)
        # tilt_c, tilt_s = tilt * (cos, sin) of the tilt phase: tilt * sin(phi - phase).
        x = (s - sk - (sin * tilt_c - cos * tilt_s)) / w
        y = np.maximum(1.0 - x * x * (1.0 / 9.0), 0.0)
        return h * env * (y * y * y)

    def _fold_info(self, s, cos, sin, i):
        cols = self._tab["fold_cols"]
        j = self.fold_next[i]
        best = None
        for cand in (j - 1, j):
            sk, h, w, cph, sph, clo, inv_rng, tilt_c, tilt_s = (col[cand] for col in cols)
            cdelta = cos * cph + sin * sph
            a = np.clip((cdelta - clo) * inv_rng, 0.0, 1.0)
            height = h * a * a * (3.0 - 2.0 * a)
            x = (s - sk - (sin * tilt_c - cos * tilt_s)) / w
            y = np.maximum(1.0 - x * x * (1.0 / 9.0), 0.0)
            lift = height * y * y * y
            if best is None:
                best = [cand.astype(np.int64), x, height, lift]
            else:
                take = lift > best[3]
                for slot, val in enumerate((cand.astype(np.int64), x, height, lift)):
                    best[slot] = np.where(take, val, best[slot])
        return tuple(best)

    def _polyp_lift(self, s, cos, sin, k):
        cols = self._tables(s)["polyp_cols"]
        sp, cph, sph, a2, hgt, rp = (col[k] for col in cols)
        ds = s - sp
        d2 = ds * ds + 2.0 * rp * rp * (1.0 - (cos * cph + sin * sph))
        y = np.maximum(1.0 - d2 / a2, 0.0)
        return hgt * y * y

    def _surface_gradient(self, s, geo) -> np.ndarray:
        """grad f at points with tube coordinates (s, geo), (m, 3), world frame.

        grad f = r_s T / (1 - q . T') + r_phi e_phi / rho - e_rho, with r_s and r_phi by
        central differences of r (the closed form of grad s and grad phi, see module doc).
        """
        tab = self._tab
        i, u = geo["i"], geo["u"]
        cos, sin, rho = geo["cos"], geo["sin"], geo["rho"]
        hs, hp = 1e-3, 1e-4
        r_s = (self._radius(s + hs, cos, sin) - self._radius(s - hs, cos, sin)) / (2 * hs)
        ch, sh = math.cos(hp), math.sin(hp)
        r_p = (self._radius(s, cos * ch - sin * sh, sin * ch + cos * sh, i, u)
               - self._radius(s, cos * ch + sin * sh, sin * ch - cos * sh, i, u)) / (2 * hp)
        t = np.stack([self._lerp(f"t{a}", i, u) for a in "xyz"], axis=-1)
        n = np.stack([self._lerp(f"n{a}", i, u) for a in "xyz"], axis=-1)
        b = np.stack([self._lerp(f"b{a}", i, u) for a in "xyz"], axis=-1)
        dt = np.stack([tab[f"dt{a}"][i] for a in "xyz"], axis=-1) / self.ds_mm
        q = np.stack([geo["qx"], geo["qy"], geo["qz"]], axis=-1)
        metric = 1.0 - np.einsum("ij,ij->i", q, dt)
        e_rho = cos[:, None] * n + sin[:, None] * b
        e_phi = -sin[:, None] * n + cos[:, None] * b
        return (r_s / metric)[:, None] * t + (r_p / np.maximum(rho, 1e-9))[:, None] * e_phi - e_rho


# ---------------------------------------------------------------------- construction
def _smooth_series(rng: np.random.Generator, n_terms: int, wl_lo: float, wl_hi: float):
    """Random (amplitude, angular frequency, phase) of a sum of sinusoids, amplitudes summing to 1."""
    amp = rng.uniform(0.3, 1.0, n_terms)
    amp /= amp.sum()
    omega = 2 * np.pi / rng.uniform(wl_lo, wl_hi, n_terms)
    phase = rng.uniform(0, 2 * np.pi, n_terms)
    return amp, omega, phase


def _series(coef, x, deriv: int = 0):
    amp, omega, phase = coef
    arg = np.multiply.outer(x, omega) + phase
    if deriv == 0:
        return (amp * np.sin(arg)).sum(axis=-1)
    if deriv == 1:
        return (amp * omega * np.cos(arg)).sum(axis=-1)
    return (-amp * omega**2 * np.sin(arg)).sum(axis=-1)


def _window_min(values: np.ndarray, half: int) -> np.ndarray:
    out = values.copy()
    for k in range(1, half + 1):
        np.minimum(out[k:], values[:-k], out=out[k:])
        np.minimum(out[:-k], values[k:], out=out[:-k])
    return out


def _window_max(values: np.ndarray, half: int) -> np.ndarray:
    return -_window_min(-values, half)


@dataclass(frozen=True)
class _Bend:
    """A smooth turn of the centreline's graph over z: its slope grows from 0 to tan(angle)
    along `direction` as the smoothstep 3x^2 - 2x^3 of x = (z - z0) / length."""

    angle: float  # rad
    z0: float  # mm
    length: float  # mm
    direction: tuple[float, float]

    def offset(self, z: np.ndarray, deriv: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) displacement of the centreline at heights z (mm), or its derivative in z."""
        x = np.clip((np.asarray(z, dtype=np.float64) - self.z0) / self.length, 0.0, None)
        inside = np.minimum(x, 1.0)
        if deriv == 0:  # the integral of the smoothstep, times the length
            v = self.length * (inside**3 - inside**4 / 2.0 + np.maximum(x - 1.0, 0.0))
        else:
            v = 3.0 * inside**2 - 2.0 * inside**3
        v = math.tan(self.angle) * v
        return self.direction[0] * v, self.direction[1] * v


def _bend_peak(g: float) -> float:
    """Peak curvature of a smoothstep bend of slope g = tan(angle) and unit length."""
    x = np.linspace(0.0, 1.0, 2001)
    s = 3.0 * x**2 - 2.0 * x**3
    return float((g * 6.0 * x * (1.0 - x) / (1.0 + (g * s) ** 2) ** 1.5).max())


def _bend(seed: int, bend_deg: float) -> _Bend:
    """The bend of `make_scene(seed, bend_deg=...)`: its own generator, so that the scene's other
    draws are those of a scene without one. Its length makes its peak curvature MAX_CURVATURE,
    and the sways of a bent colon are capped at half of it: curvature stays below
    1.5 MAX_CURVATURE (rho kappa < 0.6, tube coordinates still unique; `gamma` follows it)."""
    angle = math.radians(bend_deg)
    if angle <= 0:
        return _Bend(0.0, 0.0, 1.0, (0.0, 0.0))
    rng = np.random.default_rng([seed, 0xBE4D])
    length = _bend_peak(math.tan(angle)) / MAX_CURVATURE
    az = rng.uniform(0, 2 * np.pi)
    return _Bend(angle, rng.uniform(150.0, 450.0 - length), length, (math.cos(az), math.sin(az)))


def make_scene(seed: int, length_mm: float = 1500.0, *, bend_deg: float = 0.0) -> ColonScene:
    """Build the procedural colon for `seed` (deterministic: same seed, same scene).

    Args:
        seed: any non-negative integer.
        length_mm: centreline length, mm; a camera path needs its own length plus ~150 mm
            of view ahead and 40 mm behind (`make_path` checks).
        bend_deg: one smooth bend of this many degrees (0 to 80) somewhere in the first
            150-450 mm, like the sigmoid's or a flexure's (`_bend`); 0 (the default) gives
            exactly the scene of earlier versions.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("seed", f"expected a non-negative integer, got {seed!r}")
    if not (isinstance(length_mm, (int, float)) and math.isfinite(length_mm) and length_mm >= 200):
        raise InputError("length_mm", f"expected a length of at least 200 mm, got {length_mm!r}")
    if not (isinstance(bend_deg, (int, float)) and 0.0 <= bend_deg <= 80.0):
        raise InputError("bend_deg", f"expected a bend of 0 to 80 degrees, got {bend_deg!r}")
    bend = _bend(int(seed), float(bend_deg))
    rng = np.random.default_rng([int(seed), 0x5C0])
    ds = DS_MM

    # Centreline: z plus smooth lateral sways, scaled so the curvature stays below MAX_CURVATURE.
    cx_coef = _smooth_series(rng, 4, 90.0, 400.0)
    cy_coef = _smooth_series(rng, 4, 90.0, 400.0)
    sway = rng.uniform(15.0, 45.0)
    curv = sway * np.hypot((cx_coef[0] * cx_coef[1] ** 2).sum(), (cy_coef[0] * cy_coef[1] ** 2).sum())
    # A bent colon's sways are gentler (`_bend`): their bound and the bend's peak add.
    sway *= min(1.0, (MAX_CURVATURE if bend.angle == 0 else 0.5 * MAX_CURVATURE) / curv)
    zmax = length_mm + 10.0
    uu = np.arange(0.0, zmax, 0.25)
    dx = sway * _series(cx_coef, uu, 1) + bend.offset(uu, 1)[0]
    dy = sway * _series(cy_coef, uu, 1) + bend.offset(uu, 1)[1]
    speed = np.sqrt(1.0 + dx * dx + dy * dy)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * 0.25)])
    s_grid = np.arange(0.0, min(length_mm, arc[-1]) + 1e-9, ds)
    u_at = np.interp(s_grid, arc, uu)
    bx, by = bend.offset(u_at)
    bdx, bdy = bend.offset(u_at, 1)
    centre = np.stack([sway * _series(cx_coef, u_at) + bx, sway * _series(cy_coef, u_at) + by, u_at], axis=-1)
    tangent = np.stack([sway * _series(cx_coef, u_at, 1) + bdx, sway * _series(cy_coef, u_at, 1) + bdy,
                        np.ones_like(u_at)], axis=-1)
    tangent /= np.linalg.norm(tangent, axis=-1, keepdims=True)
    n = len(s_grid)
    normal = np.empty_like(tangent)
    start = np.cross(tangent[0], [0.0, 1.0, 0.0])
    normal[0] = start / np.linalg.norm(start)
    for k in range(1, n):  # parallel transport: project the previous normal, renormalise
        v = normal[k - 1] - np.dot(normal[k - 1], tangent[k]) * tangent[k]
        normal[k] = v / np.linalg.norm(v)
    binormal = np.cross(tangent, normal)
    kappa = np.linalg.norm(np.diff(tangent, axis=0), axis=-1) / ds
    kappa_max = float(kappa.max()) if kappa.size else 0.0

    # Base radius and its slight triangular cross-section.
    r_mid = rng.uniform(14.0, 19.0)
    r_amp = rng.uniform(0.5, 1.0) * min(r_mid - 10.0, 25.0 - r_mid)
    radius = r_mid + r_amp * _series(_smooth_series(rng, 3, 150.0, 500.0), s_grid)
    m3 = 0.04 + 0.035 * _series(_smooth_series(rng, 2, 100.0, 300.0), s_grid)
    th3 = rng.uniform(0, 2 * np.pi) + 1.5 * _series(_smooth_series(rng, 2, 150.0, 400.0), s_grid)
    tri = np.stack([m3 * np.cos(th3), m3 * np.sin(th3)], axis=-1)

    # Haustral folds: partial rings every 15-30 mm.
    fold_rows = [[-1e6, 0, 1, 1, 0, 2, 1, 0, 0]]
    pos = rng.uniform(8.0, 25.0)
    while pos < s_grid[-1] - 8.0:
        r_here = float(np.interp(pos, s_grid, radius))
        h = rng.uniform(0.1, 0.33) * r_here
        sharp = rng.uniform(0.0, 1.0)  # 1: a sharp crest (narrow fold), 0: a broad gentle one
        w = max(h / 3.0, 1.2 + 2.6 * (1.0 - sharp))
        coverage = 1.0 if rng.random() < 0.25 else rng.uniform(0.4, 0.9)
        phi0 = rng.uniform(0, 2 * np.pi)
        c_range = rng.uniform(0.8, 1.4)
        c_lo = (-3.0 if coverage >= 1.0 else math.cos(coverage * math.pi) - 0.5 * c_range)
        tilt = rng.uniform(0.0, 3.0)
        tphase = rng.uniform(0, 2 * np.pi)
        fold_rows.append([pos, h, w, math.cos(phi0), math.sin(phi0), c_lo, 1.0 / c_range,
                          tilt * math.cos(tphase), tilt * math.sin(tphase)])
        pos += rng.uniform(15.0, 30.0)
    fold_rows.append([1e6, 0, 1, 1, 0, 2, 1, 0, 0])
    folds = np.array(fold_rows, dtype=np.float64)
    # Supports (3 w + tilt <= 13.5 mm) of folds >= 15 mm apart overlap at most pairwise, so the
    # two folds either side of s are the only ones that can reach it.
    fold_next = np.searchsorted(folds[:, 0], s_grid, side="left").astype(np.intp)

    # Polyps: about one per 150 mm, far enough apart that one candidate per sample suffices.
    polyp_rows = [[-1e6, 1.0, 0.0, 1.0, 0.0, 1.0]]
    pos = rng.uniform(30.0, 150.0)
    while pos < s_grid[-1] - 10.0:
        r_here = float(np.interp(pos, s_grid, radius))
        a = rng.uniform(2.5, 6.0)
        hgt = min(rng.uniform(0.4, 0.9) * a, 0.3 * r_here)
        phi0 = rng.uniform(0, 2 * np.pi)
        polyp_rows.append([pos, math.cos(phi0), math.sin(phi0), a * a, hgt, r_here])
        pos += rng.uniform(60.0, 240.0)
    polyps = np.array(polyp_rows, dtype=np.float64)
    polyp_near = np.zeros(n, dtype=np.intp)
    for j in range(1, len(polyps)):
        reach = math.sqrt(polyps[j, 3]) + 2 * ds
        polyp_near[np.abs(s_grid - polyps[j, 0]) <= reach] = j

    # Bounds for the ray marcher, per segment [s_i, s_i+1] then over windows.
    seg_r = np.minimum(radius, np.roll(radius, -1))
    seg_m3 = np.maximum(m3, np.roll(m3, -1))
    r_lb = seg_r * (1.0 - seg_m3)
    # Tables are interpolated linearly, so their slopes are the segment differences; take the
    # larger of the two segments meeting at each sample.
    r_slope = np.abs(np.diff(radius, append=radius[-1])) / ds
    r_slope = np.maximum(r_slope, np.roll(r_slope, 1))
    tri_slope = np.linalg.norm(np.diff(tri, axis=0, append=tri[-1:]), axis=-1) / ds
    tri_slope = np.maximum(tri_slope, np.roll(tri_slope, 1))
    slope_s = r_slope * (1 + seg_m3) + (radius + ds * r_slope) * tri_slope + 0.01
    slope_phi = 3.0 * radius * seg_m3 * (1.0 + 0.1)
    for row in folds[1:-1]:
        sk, h, w = row[0], row[1], row[2]
        tilt = math.hypot(row[7], row[8])
        reach = FOLD_SUPPORT * w + tilt + 2 * ds
        sel = np.abs(s_grid - sk) <= reach
        dist = np.maximum(np.abs(s_grid[sel] - sk) - tilt - ds, 0.0) / w
        y = np.maximum(1.0 - dist * dist / 9.0, 0.0)
        r_lb[sel] -= h * y**3
        slope_s[sel] += _P_SLOPE_MAX * h / w
        slope_phi[sel] += h * (1.5 * row[6] + _P_SLOPE_MAX * tilt / w)
    for row in polyps[1:]:
        a = math.sqrt(row[3])
        sel = np.abs(s_grid - row[0]) <= a + 2 * ds
        r_lb[sel] -= row[4]
        slope_s[sel] += _POLYP_SLOPE_MAX * row[4] / a
        slope_phi[sel] += _POLYP_SLOPE_MAX * row[4] / a * row[5]
    rmin_windows = np.stack([_window_min(r_lb, int(math.ceil(wm / ds)) + 1) for wm in RMIN_WINDOWS_MM])
    half = int(math.ceil(LOCAL_WINDOW_MM / ds)) + 1
    slope_s = _window_max(slope_s, half)
    slope_phi = _window_max(slope_phi, half)

    rho_lim = float((radius * (1 + m3)).max())
    gamma = max(0.3, 1.0 - kappa_max * rho_lim) * 0.9  # 0.9: margin for the interpolated frame
    texture = make_texture(rng, s_grid[-1])
    logger.debug("scene %d: %d folds, %d polyps, kappa_max %.4f/mm, gamma %.2f", seed,
                 len(folds) - 2, len(polyps) - 1, kappa_max, gamma)
    return ColonScene(
        seed=int(seed), length_mm=float(s_grid[-1]), ds_mm=ds, centre=centre, tangent=tangent,
        normal=normal, binormal=binormal, radius=radius, tri=tri, folds=folds, fold_next=fold_next,
        polyps=polyps, polyp_near=polyp_near, rmin_windows=rmin_windows, slope_s=slope_s,
        slope_phi=slope_phi, texture=texture, gamma=gamma,
    )
