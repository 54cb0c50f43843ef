"""The procedural colon's texture (texture.py) as compiled per-point kernels (numba), for the
fast renderer's shading (jit_shade.py).

`texture_tables` packs the scene's texture once (cached on the scene object);
`albedo_wet_block` is texture.SurfaceTexture's albedo and wetness at a block of points
(s, phi), the rows of a scratch array: six value-noise layers (`noise_block`, the formulas
of texture.NoiseLayer), one layer at a time over the block.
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
    params): six value-noise lattices, each flat (n_s * (n_phi + 1),): the layer's (n_s,
    n_phi) with its first column again at the end, row by row (the lattice is periodic in
    phi: a cell's four values are then two pairs of neighbours in memory); cells (6, 4) per
    layer 1 / its cell size (1/mm), n_phi / 2 pi (1/rad), n_s and n_phi + 1; colours (4, 3)
    base, pale, deep, vessel; params (4,) vessel width, strength, and the inverses of the two
    vessel layers' line widths.
    """
    cached = scene.__dict__.get("_jit_texture")
    if cached is not None:
        return cached
    tx = scene.texture
    layers = (tx.large, tx.mottle_mid, tx.mottle_fine, tx.vessels_big, tx.vessels_small, tx.wet)
    out = (*(np.concatenate([layer.values, layer.values[:, :1]], axis=1).ravel() for layer in layers),
           np.array([[1.0 / layer.cell_mm, layer.values.shape[1] / (2 * math.pi), layer.values.shape[0],
                      layer.values.shape[1] + 1] for layer in layers], dtype=np.float64),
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
def noise_block(flat, cell, w, s_row, phi_row, n, tmp, out):
    """Value noise of one layer (texture.NoiseLayer.__call__) at n points: w[out, p] for
    s = w[s_row, p] mm, phi = w[phi_row, p] rad, p < n. flat: the layer's padded lattice
    and cell (4,) its row of cells (`texture_tables`); rows tmp .. tmp + 2 of w scratch.
    (Rows of one array, not slices of it: a slice a call costs reference counts.)

    One layer over a block of points, in two loops: the lattice cells and weights (float64
    arithmetic and selects only, so SIMD code: floor, not int(), whose float-to-int64
    conversion AVX2 lacks), then the lookups and the interpolation (unsigned indices: no
    negative-index wraparound to test). texture.py's value but for rounding: it interpolates
    along phi first, this along s (the two neighbours in phi are adjacent in memory).
    """
    scale_s, scale_p, n_s, n_pad = cell[0], cell[1], cell[2], cell[3]
    n_p = n_pad - 1.0
    a_max = n_s - 1.000001
    inv_np = 1.0 / n_p
    last = n_p - 1.0
    for p in range(n):
        a = min(max(w[s_row, p] * scale_s, 0.0), a_max)
        b = w[phi_row, p] * scale_p
        b = b - n_p * np.floor(b * inv_np)
        i = np.floor(a)
        j = min(max(np.floor(b), 0.0), last)  # int(b) for b in (-1, n_p]: b may be a hair below 0 or n_p
        fa = a - i
        fb = b - j
        w[tmp, p] = i * n_pad + j
        w[tmp + 1, p] = fa * fa * (3.0 - 2.0 * fa)
        w[tmp + 2, p] = fb * fb * (3.0 - 2.0 * fb)
    one, row = np.uint64(1), np.uint64(int(n_pad))
    for p in range(n):
        k = np.uint64(int(w[tmp, p]))
        fa = w[tmp + 1, p]
        left = flat[k] + fa * (flat[k + row] - flat[k])
        right = flat[k + one] + fa * (flat[k + row + one] - flat[k + one])
        w[out, p] = left + w[tmp + 2, p] * (right - left)


@nb.njit(**INLINE)
def _line(noise, inv_width):
    a = min(max(1.0 - abs(noise - 0.5) * inv_width, 0.0), 1.0)
    return a * a * (3.0 - 2.0 * a)


@nb.njit(**INLINE)
def _albedo_channel(col, k, pale, deep, mottle, vessel):
    v = (col[0, k] + pale * (col[1, k] - col[0, k]) + deep * (col[2, k] - col[0, k])) * mottle
    return min(max(v + vessel * (col[3, k] - v), 0.0), 1.0)


@nb.njit(**INLINE)
def albedo_wet_block(tex, w, n, s_row, phi_row, layers, out):
    """Albedo (linear RGB) and wetness (texture.SurfaceTexture) at n points: rows out .. out
    + 3 of w (r, g, b, wet) for s = w[s_row, p] mm, phi = w[phi_row, p] rad, p < n. tex:
    `texture_tables`' arrays (unmanaged_texture); rows layers .. layers + 8 of w scratch (the
    six noise values, then the cells').
    """
    large, mid, fine, big, small, wet, cells, col, par = tex
    for k, flat in enumerate((large, mid, fine, big, small, wet)):
        noise_block(flat, cells[k], w, s_row, phi_row, n, layers + 6, layers + k)
    inv_big, inv_small, strength = par[2], par[3], par[1]
    for p in range(n):
        mix = w[layers, p] * 2.0 - 1.0
        pale = min(max(mix, 0.0), 1.0)
        deep = min(max(-mix, 0.0), 1.0)
        mottle = 1.0 + 0.12 * (w[layers + 1, p] - 0.5) + 0.08 * (w[layers + 2, p] - 0.5)
        vessel = strength * max(_line(w[layers + 3, p], inv_big), 0.6 * _line(w[layers + 4, p], inv_small))
        for c in range(3):
            w[out + c, p] = _albedo_channel(col, c, pale, deep, mottle, vessel)
        w[out + 3, p] = 0.3 + w[layers + 5, p]
