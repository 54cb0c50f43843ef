"""Standard normal draws for the fast renderer's sensor noise (fast.py), numba.

`np.random.default_rng(seed).standard_normal` cost 8.5 ms a 360x288 frame (311k draws, 27 ns
each, measured on the 2-core Zen 1 VM), as much as the display encoding. Here the same
distribution comes from the ziggurat method (Marsaglia & Tsang 2000, with numpy's layout: 256
layers, 52-bit mantissas; exact N(0, 1), 99.3% of draws cost one 64-bit word, a multiply and a
compare) on SplitMix64 (Steele, Lea & Flood 2014: one 64-bit word of state, passes BigCrush)
seeded through its own mixing function, so any 64-bit seed starts a well-spread state: 1.3 ms
a frame (4 ns a draw; the sign applied by a select, not a branch on a coin flip: 15 ns). The
draws are not numpy's bits (the fast renderer is compared with the reference on clean renders),
only the same distribution: tests/datasets/test_synthetic_kernels.py tests their moments, a
Kolmogorov-Smirnov test against scipy.stats.norm, the tail and the independence of seeds.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from prism.datasets.synthetic.jit_scene import INLINE, JIT

_LAYERS = 256
_R = 3.6541528853610088  # the base layer's edge for 256 layers (numpy's ziggurat_nor_r)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)  # SplitMix64's increment
_MIX1, _MIX2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_S8, _S9, _S11 = np.uint64(8), np.uint64(9), np.uint64(11)
_LOW8, _ONE = np.uint64(0xFF), np.uint64(1)
_MANT52 = np.uint64((1 << 52) - 1)


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ki (256,) int64, wi (256,) float64, fi (256,) float64) of the ziggurat for
    f(x) = exp(-x^2 / 2): layer i > 0 is [0, x_i) x [f(x_i), f(x_{i-1})) (x_0 = 0), all of area
    v; layer 0 is the base [0, v / f(r)) x [0, f(r)) (its part beyond r stands for the tail).
    A draw of layer i is x = rabs * wi[i] (rabs uniform 52-bit), accepted at once when
    rabs < ki[i] (x under the layer above), else by the wedge test on fi."""
    f = lambda x: math.exp(-0.5 * x * x)  # noqa: E731
    v = _R * f(_R) + math.sqrt(math.pi / 2.0) * math.erfc(_R / math.sqrt(2.0))  # base + tail area
    m1 = float(1 << 52)
    ki = np.zeros(_LAYERS, dtype=np.int64)
    wi, fi = np.zeros(_LAYERS), np.zeros(_LAYERS)
    q = v / f(_R)
    ki[0], wi[0], fi[0] = int(_R / q * m1), q / m1, 1.0
    wi[-1], fi[-1] = _R / m1, f(_R)
    x_out = _R
    for i in range(_LAYERS - 2, 0, -1):
        x_in = math.sqrt(-2.0 * math.log(v / x_out + f(x_out)))  # the layer above's edge
        ki[i + 1] = int(x_in / x_out * m1)
        wi[i], fi[i] = x_in / m1, f(x_in)
        x_out = x_in
    return ki, wi, fi


KI, WI, FI = _ziggurat_tables()


@nb.njit(**INLINE)
def _mix(z):
    """SplitMix64's output function of the uint64 z (a bijection that spreads every bit)."""
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@nb.njit(**INLINE)
def seed_state(seed):
    """The generator's state (uint64) for a uint64 seed."""
    return _mix(seed + _GOLDEN)


@nb.njit(**INLINE)
def _next(state):
    """(next state, its uint64 output) of SplitMix64."""
    state = state + _GOLDEN
    return state, _mix(state)


@nb.njit(**INLINE)
def _uniform(state):
    """(next state, a double uniform on [0, 1)) from the top 53 bits."""
    state, z = _next(state)
    return state, float(z >> _S11) * (1.0 / 9007199254740992.0)


@nb.njit(**INLINE)
def _layer(wi, z):
    """(layer, rabs, sign, x) of the ziggurat draw of the 64-bit word z: layer (low 8 bits),
    sign (bit 8: +1 or -1), the 52-bit rabs above it and x = sign rabs wi[layer]."""
    idx = np.int64(z & _LOW8)
    sign = 1.0 - 2.0 * np.float64(np.int64((z >> _S8) & _ONE))  # a select: the bit is a coin flip
    rabs = np.int64((z >> _S9) & _MANT52)  # < 2^52: converts to float exactly (no uint64 path)
    return idx, rabs, sign, sign * (float(rabs) * wi[idx])


@nb.njit(**INLINE)
def normal(ki, wi, fi, state):
    """(next state, one N(0, 1) draw): numpy's ziggurat (`_ziggurat_tables`) on SplitMix64.
    ki (int64 here), wi, fi: KI, WI, FI. The 0.7% of draws outside a layer's rectangle go to
    `_wedge_or_tail` (a call: the loop of the 99.3% stays short)."""
    state, z = _next(state)
    idx, rabs, sign, x = _layer(wi, z)
    if rabs >= ki[idx]:
        state, x = _wedge_or_tail(ki, wi, fi, state, idx, rabs, sign, x)
    return state, x


@nb.njit(**JIT)
def _wedge_or_tail(ki, wi, fi, state, idx, rabs, sign, x):
    """`normal` for a draw (idx, rabs, sign, x of `_layer`) outside its layer's rectangle:
    the wedge's test under f, or the tail beyond r (Marsaglia 1964; 1 - u so that log never
    sees 0), else a new draw, as numpy's random_standard_normal."""
    while True:
        if rabs < ki[idx]:
            return state, x
        if idx == 0:
            while True:
                state, u1 = _uniform(state)
                state, u2 = _uniform(state)
                xx = -math.log1p(-u1) / _R
                yy = -math.log1p(-u2)
                if yy + yy > xx * xx:
                    return state, sign * (_R + xx)
        state, u = _uniform(state)
        if fi[idx] + u * (fi[idx - 1] - fi[idx]) < math.exp(-0.5 * x * x):
            return state, x
        state, z = _next(state)
        idx, rabs, sign, x = _layer(wi, z)


@nb.njit(**JIT)
def standard_normals(seed, out):
    """Fill out (any shape, C order, float64) with N(0, 1) draws of the generator seeded with
    `seed` (uint64): the same seed, the same draws."""
    ki, wi, fi = KI, WI, FI  # globals: constants of the compiled code
    flat = out.reshape(out.size)
    state = seed_state(seed)
    for k in range(flat.size):
        state, flat[k] = normal(ki, wi, fi, state)
