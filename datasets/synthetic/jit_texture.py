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
    """The texture's layers and colours for `albedo_wet`, built once per scene.

    Returns (large, mottle_mid, mottle_fine, vessels_big, vessels_small, wet, cells, colours,
    params): six (n_s, n_phi) value-noise lattices; cells (6, 2) per layer 1 / its cell size
    (1/mm) and n_phi / 2 pi (1/rad); colours (4, 3) base, pale, deep, vessel; params (4,) vessel width,
    strength, and the inverses of the two vessel layers' line widths.
    """
    cached = scene.__dict__.get("_jit_texture")
    if cached is not None:
        return cached
    tx = scene.texture
    layers = (tx.large, tx.mottle_mid, tx.mottle_fine, tx.vessels_big, tx.vessels_small, tx.wet)
    out = (*(np.ascontiguousarray(layer.values) for layer in layers),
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
def _noise(values, scales, s, phi):
    """Value noise of one layer at (s, phi) (texture.NoiseLayer.__call__); scales (2,) the
    layer's 1 / cell size and n_phi / 2 pi."""
    n_s, n_p = values.shape
    a = min(max(s * scales[0], 0.0), n_s - 1.000001)
    b = phi * scales[1]
    b = b - n_p * math.floor(b * (1.0 / n_p))
    i = int(a)
    j = min(int(b), n_p - 1)
    fa = a - i
    fb = b - j
    fa = fa * fa * (3.0 - 2.0 * fa)
    fb = fb * fb * (3.0 - 2.0 * fb)
    j1 = j + 1
    if j1 == n_p:
        j1 = 0
    v00, v01 = values[i, j], values[i, j1]
    v10, v11 = values[i + 1, j], values[i + 1, j1]
    top = v00 + fb * (v01 - v00)
    bot = v10 + fb * (v11 - v10)
    return top + fa * (bot - top)


@nb.njit(**INLINE)
def _line(noise, inv_width):
    a = min(max(1.0 - abs(noise - 0.5) * inv_width, 0.0), 1.0)
    return a * a * (3.0 - 2.0 * a)


@nb.njit(**INLINE)
def _albedo_channel(col, k, pale, deep, mottle, vessel):
    v = (col[0, k] + pale * (col[1, k] - col[0, k]) + deep * (col[2, k] - col[0, k])) * mottle
    return min(max(v + vessel * (col[3, k] - v), 0.0), 1.0)


@nb.njit(**INLINE)
def albedo_wet(large, mid, fine, big, small, wet, cells, col, par, s, phi):
    """Albedo (linear RGB) and wetness at (s, phi) (texture.SurfaceTexture): (r, g, b, wet).

    The six layers as texture_tables gives them, cells (6,), colours (4, 3), params (2,).
    """
    mix = _noise(large, cells[0], s, phi) * 2.0 - 1.0
    pale = min(max(mix, 0.0), 1.0)
    deep = min(max(-mix, 0.0), 1.0)
    mottle = 1.0 + 0.12 * (_noise(mid, cells[1], s, phi) - 0.5) + 0.08 * (_noise(fine, cells[2], s, phi) - 0.5)
    line_big = _line(_noise(big, cells[3], s, phi), par[2])
    line_small = _line(_noise(small, cells[4], s, phi), par[3])
    vessel = par[1] * max(line_big, 0.6 * line_small)
    return (_albedo_channel(col, 0, pale, deep, mottle, vessel), _albedo_channel(col, 1, pale, deep, mottle, vessel),
            _albedo_channel(col, 2, pale, deep, mottle, vessel), 0.3 + _noise(wet, cells[5], s, phi))
