"""The procedural colon's texture (texture.py) as compiled per-point kernels (numba), for the
fast renderer's shading (jit_shade.py).

`texture_tables` packs the scene's texture once (cached on the scene object); `albedo_wet`
is texture.SurfaceTexture's albedo and wetness at one point (s, phi): six value-noise
layers, the same formulas as texture.NoiseLayer.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_scene import INLINE, JIT, unmanaged
from prism.datasets.synthetic.scene import ColonScene


def texture_tables(scene: ColonScene) -> tuple:
    """The texture's layers and colours for `albedo_wet_block`, built once per scene.

    Returns (large, mottle_mid, mottle_fine, vessels_big, vessels_small, wet, cells, colours,
    params): six value-noise lattices, each (n_s, n_phi + 1): the layer's (n_s, n_phi) with
    its first column again at the end (the lattice is periodic in phi: a cell's four values
    are then two pairs of neighbours in memory); cells (6, 2) per layer 1 / its cell size
    (1/mm) and n_phi / 2 pi (1/rad); colours (4, 3) base, pale, deep, vessel; params (4,) vessel width,
    strength, and the inverses of the two vessel layers' line widths.
    """
    cached = scene.__dict__.get("_jit_texture")
    if cached is not None:
        return cached
    tx = scene.texture
    layers = (tx.large, tx.mottle_mid, tx.mottle_fine, tx.vessels_big, tx.vessels_small, tx.wet)
    out = (*(np.concatenate([layer.values, layer.values[:, :1]], axis=1) for layer in layers),
           np.array([[1.0 / layer.cell_mm, layer.values.shape[1] / (2 * math.pi)] for layer in layers]),
           np.stack([tx.base_rgb, tx.pale_rgb, tx.deep_rgb, tx.vessel_rgb]).astype(np.float64),
           np.array([tx.vessel_width, tx.vessel_strength, 1.0 / tx.vessel_width, 1.0 / (0.7 * tx.vessel_width)]))
    object.__setattr__(scene, "_jit_texture", out)
    return out


@nb.njit(**JIT)
def unmanaged_texture(tex):
    """`texture_tables`' arrays as unmanaged views (see `unmanaged`)."""
    large, mid, fine, big, small, wet, cells, col, par = tex
    return (unmanaged(large), unmanaged(mid), unmanaged(fine), unmanaged(big), unmanaged(small), unmanaged(wet),
            unmanaged(cells), unmanaged(col), unmanaged(par))


@nb.njit(**INLINE)
def noise_block(values, scales, s, phi, n, cell, out):
    """Value noise of one layer (texture.NoiseLayer.__call__) at n points: out[p] for (s[p],
    phi[p]), p < n (mm, rad). values (n_s, n_phi + 1) the padded lattice (`texture_tables`);
    scales (2,) the layer's 1 / cell size and n_phi / 2 pi; cell (>= 3, >= n) scratch.

    One layer over a block of points, in two loops: the lattice cells and weights (float64
    arithmetic and selects only, so SIMD code: floor, not int(), whose float-to-int64
    conversion AVX2 lacks), then the lookups and the interpolation (unsigned indices: no
    negative-index wraparound to test). texture.py's value but for rounding: it interpolates
    along phi first, this along s (the two neighbours in phi are adjacent in memory).
    """
    n_s, n_pad = values.shape
    n_p = n_pad - 1
    a_max = n_s - 1.000001
    inv_np = 1.0 / n_p
    last = n_p - 1.0
    scale_s, scale_p = scales[0], scales[1]
    for p in range(n):
        a = min(max(s[p] * scale_s, 0.0), a_max)
        b = phi[p] * scale_p
        b = b - n_p * np.floor(b * inv_np)
        i = np.floor(a)
        j = min(max(np.floor(b), 0.0), last)  # int(b) for b in (-1, n_p]: b may be a hair below 0 or n_p
        fa = a - i
        fb = b - j
        cell[0, p] = i * n_pad + j
        cell[1, p] = fa * fa * (3.0 - 2.0 * fa)
        cell[2, p] = fb * fb * (3.0 - 2.0 * fb)
    flat = values.reshape(n_s * n_pad)
    one, row = np.uint64(1), np.uint64(n_pad)
    for p in range(n):
        k = np.uint64(int(cell[0, p]))
        fa = cell[1, p]
        left = flat[k] + fa * (flat[k + row] - flat[k])
        right = flat[k + one] + fa * (flat[k + row + one] - flat[k + one])
        out[p] = left + cell[2, p] * (right - left)


@nb.njit(**INLINE)
def _line(noise, inv_width):
    a = min(max(1.0 - abs(noise - 0.5) * inv_width, 0.0), 1.0)
    return a * a * (3.0 - 2.0 * a)


@nb.njit(**INLINE)
def _albedo_channel(col, k, pale, deep, mottle, vessel):
    v = (col[0, k] + pale * (col[1, k] - col[0, k]) + deep * (col[2, k] - col[0, k])) * mottle
    return min(max(v + vessel * (col[3, k] - v), 0.0), 1.0)


@nb.njit(**INLINE)
def albedo_wet_block(tex, s, phi, n, layers, out):
    """Albedo (linear RGB) and wetness (texture.SurfaceTexture) at n points (s[p], phi[p]),
    p < n (mm, rad): out (>= 4, >= n) rows r, g, b, wet. tex: `texture_tables`' arrays
    (unmanaged_texture); layers (>= 9, >= n) scratch: the six noise values, then the cells'.
    """
    large, mid, fine, big, small, wet, cells, col, par = tex
    for k, values in enumerate((large, mid, fine, big, small, wet)):
        noise_block(values, cells[k], s, phi, n, layers[6:9], layers[k])
    inv_big, inv_small, strength = par[2], par[3], par[1]
    for p in range(n):
        mix = layers[0, p] * 2.0 - 1.0
        pale = min(max(mix, 0.0), 1.0)
        deep = min(max(-mix, 0.0), 1.0)
        mottle = 1.0 + 0.12 * (layers[1, p] - 0.5) + 0.08 * (layers[2, p] - 0.5)
        vessel = strength * max(_line(layers[3, p], inv_big), 0.6 * _line(layers[4, p], inv_small))
        for c in range(3):
            out[c, p] = _albedo_channel(col, c, pale, deep, mottle, vessel)
        out[3, p] = 0.3 + layers[5, p]
