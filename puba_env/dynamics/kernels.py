"""Compiled GRU step for small batches, where numpy's per-call overhead would dominate.

A single env steps the model once per 20 ms of simulated time. In numpy that is some twenty
ufunc and matmul calls on arrays of a few hundred numbers, each costing far more in dispatch
than in arithmetic; here the whole step (torque saturation, FC_a, the GRU cell, FC_dx) is one
numba-compiled loop over the batch with the same gate equations as `torch.nn.GRU`. Large
batches go through BLAS instead (see `inference.py`).

Weights come in torch's (out, in) layout, so every output is a contiguous dot product that
LLVM vectorises (sums may be reordered: results agree with torch to float rounding, not
bit for bit). The float32 path evaluates tanh by a rational approximation (`fast_tanh`,
absolute error below 4e-7, a few float32 steps near ±1), which unlike libm's tanh vectorises;
the float64 path (`exact=True`) keeps libm's.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_FLAGS = {"contract", "reassoc", "nsz", "arcp"}

_f = np.float32
# tanh(x) ~ x P(x^2) / Q(x^2) on |x| <= 9 (beyond, |tanh| rounds to 1 in float32): a (4, 4)
# rational fitted by weighted least squares on Chebyshev nodes of [0, 9]; max abs error
# 4e-8 in float64 arithmetic, 3e-7 in float32 (tests/test_dynamics_model.py checks it).
_CLAMP = _f(9.0)
_P = (_f(9.99999938e-01), _f(1.33766549e-01), _f(3.49054966e-03), _f(2.05318365e-05),
      _f(1.32577932e-08))
_Q = (_f(4.67099600e-01), _f(2.58574275e-02), _f(3.27764351e-04), _f(7.73478184e-07))
_P0, _P1, _P2, _P3, _P4 = _P
_Q1, _Q2, _Q3, _Q4 = _Q


@numba.njit(inline="always", fastmath=_FLAGS)
def fast_tanh(x):
    """tanh to float32 accuracy, in arithmetic that vectorises."""
    x = min(max(x, -_CLAMP), _CLAMP)
    s = x * x
    p = _P0 + s * (_P1 + s * (_P2 + s * (_P3 + s * _P4)))
    q = _f(1.0) + s * (_Q1 + s * (_Q2 + s * (_Q3 + s * _Q4)))
    return x * p / q


@numba.njit(inline="always", fastmath=_FLAGS)
def _act(x, exact):
    return math.tanh(x) if exact else fast_tanh(x)


@numba.njit(cache=True, fastmath=_FLAGS)
def fast_tanh_array(x, out):
    """`fast_tanh` over an array (for tests and comparisons)."""
    for i in range(x.size):
        out.flat[i] = fast_tanh(x.flat[i])


@numba.njit(cache=True, fastmath=_FLAGS)
def gru_step(h, torque, limit, Wa, ba, Wih, bih, Whh, bhh, Wdx, bdx, dx_scale, dx_out, exact):
    """One step of B envs in place: h (B, H) is overwritten, dx (B, 2K) px written to dx_out.

    torque (B, D) N·m saturates at ±limit (NaN stays NaN). Weights are (out, in): Wa (E, D)
    with the torque normalisation folded in, Wih (3H, E), Whh (3H, H), Wdx (2K, H); the
    output is tanh(Wdx h + bdx) * dx_scale, as in `DynamicsModel`.
    """
    B, H = h.shape
    E, D = Wa.shape
    G = 3 * H
    K2 = Wdx.shape[0]
    a = np.empty(D, dtype=h.dtype)
    e = np.empty(E, dtype=h.dtype)
    gi = np.empty(G, dtype=h.dtype)
    gh = np.empty(G, dtype=h.dtype)
    hn = np.empty(H, dtype=h.dtype)
    for b in range(B):
        for d in range(D):
            v = torque[b, d]
            if v > limit[d]:
                v = limit[d]
            elif v < -limit[d]:
                v = -limit[d]
            a[d] = v
        for j in range(E):
            s = ba[j]
            for d in range(D):
                s += a[d] * Wa[j, d]
            e[j] = _act(s, exact)
        for j in range(G):
            s = bih[j]
            for i in range(E):
                s += e[i] * Wih[j, i]
            gi[j] = s
            s = bhh[j]
            for i in range(H):
                s += h[b, i] * Whh[j, i]
            gh[j] = s
        for j in range(H):
            r = 0.5 * (1.0 + _act(0.5 * (gi[j] + gh[j]), exact))
            z = 0.5 * (1.0 + _act(0.5 * (gi[H + j] + gh[H + j]), exact))
            n = _act(gi[2 * H + j] + r * gh[2 * H + j], exact)
            hn[j] = n + z * (h[b, j] - n)
        for j in range(H):
            h[b, j] = hn[j]
        for k in range(K2):
            s = bdx[k]
            for i in range(H):
                s += hn[i] * Wdx[k, i]
            dx_out[b, k] = _act(s, exact) * dx_scale[k]


__all__ = ["gru_step", "fast_tanh", "fast_tanh_array"]
