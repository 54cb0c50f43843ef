"""The shading pass of the fast renderer (fast.py), numba: each hit pixel's image formation
(render._light), texture (jit_texture.albedo_wet), z-depth, camera-frame normal and fold
coordinates (scene._fold_info), from the hit that jit_pixels.trace_pixels (or
jit_march.settle) found.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_scene import INLINE, JIT, fold_info, unmanaged, unmanaged_scene
from prism.datasets.synthetic.jit_texture import albedo_wet, unmanaged_texture


@nb.njit(**INLINE)
def _power(x, n):
    """x ** n, by repeated squaring when n is a whole number up to 1024 (the shininess)."""
    if n == math.floor(n) and 0.0 <= n <= 1024.0:
        k = int(n)
        out = 1.0
        while k:
            if k & 1:
                out *= x
            x *= x
            k >>= 1
        return out
    return x ** n


@nb.njit(**INLINE)
def _shade_at(folds, fold_next, tex, rot, d, rz, t, s, c, sn, i, nx, ny, nz, q, light, out32, out64, vec32, linear,
              fold_id):
    """Shade pixel q seen along d (3,) at distance t, where the wall has tube coordinates s,
    phi (as c, sn; table index i) and unit normal (nx, ny, nz) (world)."""
    large, mid, fine, big, small, wet_layer, cells, col, par = tex
    cos = min(max(-(nx * d[0] + ny * d[1] + nz * d[2]), 0.0), 1.0)
    falloff = (light[0] / t) ** 2
    shading = min(max(cos * falloff, 0.0), 1.0)
    ar, ag, ab, wet = albedo_wet(large, mid, fine, big, small, wet_layer, cells, col, par, s, math.atan2(sn, c))
    spec = min(max(light[4] * wet * _power(cos, light[5]) * falloff, 0.0), 1.0)
    out32[0, q] = t * rz
    out32[1, q] = shading
    out32[2, q] = spec
    vec32[0, q, 0], vec32[0, q, 1], vec32[0, q, 2] = ar, ag, ab
    for j in range(3):
        vec32[1, q, j] = nx * rot[0, j] + ny * rot[1, j] + nz * rot[2, j]
    linear[q, 0] = ar * light[1] * shading + spec
    linear[q, 1] = ag * light[2] * shading + spec
    linear[q, 2] = ab * light[3] * shading + spec
    fid, fx, fh, fl = fold_info(folds, fold_next, s, c, sn, i)
    fold_id[q] = fid
    out64[0, q], out64[1, q], out64[2, q], out64[3, q] = t, fx, fh, fl


@nb.njit(**JIT)
def shade_pixels(tabs, tex, rot, rays, pix, status, t, s, state, light, out32, out64, vec32, linear, fold_id):
    """Shade the hits (status 1) of `trace_pixels` (and of jit_march.settle) from their t, s
    and state (see trace_pixels; the same arguments). tex: jit_texture.texture_tables; light
    (6,): light_mm, light RGB (3), specular k_s, shininess. Writes the flat images at pix:
    out32 (3, H*W) float32 z-depth, shading, specular; out64 (4, H*W) float64 t, fold x, fold
    height, fold lift; vec32 (2, H*W, 3) float32 albedo and camera-frame normal; linear
    (H*W, 3) float64 linear RGB; fold_id (H*W,) int64.

    A pass of its own, after Newton's method for every pixel: shorter loop bodies let the
    processor overlap neighbouring pixels a little (~5% faster than one fused loop, measured).
    """
    cl, folds, fold_next, polyps, polyp_near, geo = unmanaged_scene(tabs)
    texv = unmanaged_texture(tex)
    r, rv, st = unmanaged(rot), unmanaged(rays), unmanaged(state)
    lt, o32, o64, v32, lin, fid = unmanaged(light), unmanaged(out32), unmanaged(out64), unmanaged(vec32), \
        unmanaged(linear), unmanaged(fold_id)
    d = np.empty(3)
    for k in range(rv.shape[0]):
        if status[k] != 1:
            continue
        for j in range(3):
            d[j] = r[j, 0] * rv[k, 0] + r[j, 1] * rv[k, 1] + r[j, 2] * rv[k, 2]
        _shade_at(folds, fold_next, texv, r, d, rv[k, 2], t[k], s[k], st[k, 0], st[k, 1], int(st[k, 2]),
                  st[k, 3], st[k, 4], st[k, 5], pix[k], lt, o32, o64, v32, lin, fid)
