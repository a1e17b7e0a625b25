"""Compiled GRU arithmetic: the whole step for small batches, the gate pass for large ones;
and the float32 tanh and exp in arithmetic that vectorises, which the joint-space MLP's SiLU
uses too.

A single env steps the model once per 20 ms of simulated time. In numpy that is some twenty
ufunc and matmul calls on arrays of a few hundred numbers, each costing far more in dispatch
than in arithmetic; `gru_step` does the whole step (torque saturation, FC_a, the GRU cell,
FC_dx) as one numba-compiled loop over the batch with the same gate equations as
`torch.nn.GRU`. Large batches leave the products to BLAS and run the element-wise rest in
`gru_gates` and `tanh_scale` (FC_a's and FC_dx's outputs), one pass each, biases included (numpy's own
tanh and bias additions cost as much as the products there; see `inference.py`).

Weights come in torch's (out, in) layout, so every output is a contiguous dot product that
LLVM vectorises (sums may be reordered: results agree with torch to float rounding, not
bit for bit). In float32, tanh is a rational approximation (`fast_tanh`, absolute error below
4e-7, a few float32 steps near ±1), which unlike libm's tanh vectorises; float64 keeps libm's.
The choice is made at compile time from the argument types (`tanh_of`), so the loops carry no
branch, and the constants are float32 so that float32 arithmetic stays eight lanes wide.
exp (`fast_exp`) is the textbook range reduction (x = n ln2 + r, ln2 split in two so that r
keeps float32's precision) and a degree-7 Taylor polynomial on |r| <= ln2 / 2, 2^n made from
its bits: SiLU through it is within 3.1e-7 relative on [-80, 80] (2-3 float32 steps; torch's
own float32 SiLU 1.6e-7). libm's expf is a call that keeps a loop scalar, and SiLU through
tanh(x / 2) loses relative accuracy where x is very negative.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic, overload

from puba_env.jit import njit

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


@numba.njit(inline="always", fastmath=_FLAGS, error_model="numpy")
def fast_tanh(x):
    """tanh to float32 accuracy, in arithmetic that vectorises."""
    x = min(max(x, -_CLAMP), _CLAMP)
    s = x * x
    p = _P0 + s * (_P1 + s * (_P2 + s * (_P3 + s * _P4)))
    q = _f(1.0) + s * (_Q1 + s * (_Q2 + s * (_Q3 + s * _Q4)))
    return x * p / q


_HALF, _ONE = _f(0.5), _f(1.0)

_LOG2E, _LN2_HI, _LN2_LO = _f(1.4426950408889634), _f(0.693359375), _f(-2.12194440e-4)
_E = tuple(_f(1.0 / math.factorial(k)) for k in range(8))
_E0, _E1, _E2, _E3, _E4, _E5, _E6, _E7 = _E
# e^x rounds to 0 or overflows float32 beyond these; clamped, 2^n stays a normal number.
_EXP_LO, _EXP_HI = _f(-87.0), _f(88.0)
# Loops through `fast_exp` are compiled without "reassoc": it would let the compiler merge
# the two halves of ln2 in the range reduction (about 2e-6 relative near |x| = 88), and
# they vectorise without it (no reduction to reorder).
_EXP_FLAGS = {"contract", "nsz", "arcp"}


@intrinsic
def _float32_from_bits(typingctx, bits):
    """The float32 whose bit pattern is the int32 `bits` (a no-op that vectorises)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())
    return types.float32(types.int32), codegen


@numba.njit(inline="always", fastmath=_EXP_FLAGS, error_model="numpy")
def fast_exp(x):
    """float32 e^x to 2 float32 steps, in arithmetic that vectorises (NaN stays NaN; below
    -87 it is e^-87, not 0)."""
    x = min(max(x, _EXP_LO), _EXP_HI)
    n = np.floor(x * _LOG2E + _HALF)
    r = x - n * _LN2_HI - n * _LN2_LO
    p = _E0 + r * (_E1 + r * (_E2 + r * (_E3 + r * (_E4 + r * (_E5 + r * (_E6 + r * _E7))))))
    return p * _float32_from_bits((np.int32(n) + np.int32(127)) << np.int32(23))


@numba.njit(inline="always", fastmath=_EXP_FLAGS, error_model="numpy")
def fast_silu(x):
    """float32 SiLU x / (1 + e^-x) (torch's SiLU) through `fast_exp`; inlined code takes
    its caller's flags, so call it from loops compiled with `_EXP_FLAGS` (`silu_row`)."""
    return x / (_ONE + fast_exp(-x))


@njit(fastmath=_EXP_FLAGS, error_model="numpy")
def silu_row(a, b):
    """a[b] = SiLU(a[b]) in place (a (B, n) float32), for kernels compiled with other flags."""
    for k in range(a.shape[1]):
        a[b, k] = fast_silu(a[b, k])


@njit(fastmath=_EXP_FLAGS, error_model="numpy")
def bias_silu(a, bias):
    """a = SiLU(a + bias) in place, row by row (a (B, n) float32, bias (n,)): a dense
    layer's output from its BLAS product in one pass."""
    B, n = a.shape
    for b in range(B):
        for k in range(n):
            a[b, k] = fast_silu(a[b, k] + bias[k])


def tanh_of(x):
    """tanh: `fast_tanh` for float32 arguments, libm's for float64 (inside compiled code)."""
    return math.tanh(x)


@overload(tanh_of, inline="always")  # inlined code takes its caller's fastmath flags
def _tanh_of(x):
    if isinstance(x, types.Float) and x.bitwidth == 32:
        return lambda x: fast_tanh(x)
    return lambda x: math.tanh(x)


@njit(fastmath=_FLAGS, error_model="numpy")
def fast_tanh_array(x, out):
    """`fast_tanh` over an array of either precision (for tests and comparisons)."""
    for i in range(x.size):
        out.flat[i] = fast_tanh(x.flat[i])


@numba.njit(inline="always", error_model="numpy")
def _saturated(v, lim):
    """v clipped to [-lim, lim]; NaN stays NaN (both comparisons are false)."""
    if v > lim:
        return lim
    if v < -lim:
        return -lim
    return v


@njit(fastmath=_FLAGS, error_model="numpy")
def gru_step(h, torque, limit, Wa, ba, Wih, bih, Whh, bhh, Wdx, bdx, dx_scale, dx_out):
    """One step of B envs in place: h (B, H) is overwritten, dx (B, 2K) px written to dx_out.

    torque (B, D) N·m saturates at ±limit (NaN stays NaN); h's dtype sets the precision.
    Weights are (out, in): Wa (E, D) with the torque normalisation folded in, Wih (3H, E),
    Whh (3H, H), Wdx (2K, H); the output is tanh(Wdx h + bdx) * dx_scale, as in
    `DynamicsModel`. A `hold_input` model's state is (B, H + E): its last E entries, the
    start's holding-torque term of the embedding, are added to it and left as they are.
    """
    B = h.shape[0]
    H = Whh.shape[1]
    E, D = Wa.shape
    hold = h.shape[1] == H + E
    G = 3 * H
    K2 = Wdx.shape[0]
    a = np.empty(D, dtype=h.dtype)
    e = np.empty(E, dtype=h.dtype)
    gi = np.empty(G, dtype=h.dtype)
    gh = np.empty(G, dtype=h.dtype)
    hn = np.empty(H, dtype=h.dtype)
    for b in range(B):
        for d in range(D):
            a[d] = _saturated(torque[b, d], limit[d])
        for j in range(E):
            s = ba[j] + h[b, H + j] if hold else ba[j]
            for d in range(D):
                s += a[d] * Wa[j, d]
            e[j] = tanh_of(s)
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
            r = _HALF * (_ONE + tanh_of(_HALF * (gi[j] + gh[j])))
            z = _HALF * (_ONE + tanh_of(_HALF * (gi[H + j] + gh[H + j])))
            n = tanh_of(gi[2 * H + j] + r * gh[2 * H + j])
            hn[j] = n + z * (h[b, j] - n)
        for j in range(H):
            h[b, j] = hn[j]
        for k in range(K2):
            s = bdx[k]
            for i in range(H):
                s += hn[i] * Wdx[k, i]
            dx_out[b, k] = tanh_of(s) * dx_scale[k]


@njit(fastmath=_FLAGS, error_model="numpy")
def gru_gates(gi, bih, gh, bhh, h):
    """The element-wise half of a GRU step, for batches whose products BLAS computes.

    gi = W_ih e and gh = W_hh h, both (B, 3H) in torch's (r, z, n) order, their biases
    b_ih and b_hh (3H,) added here; h (B, H) is overwritten with h' = n + z (h - n). One
    pass instead of numpy's dozen. A strided h (a `hold_input` state's first H columns)
    works but runs about 4x slower than a contiguous copy of it.
    """
    B, H = h.shape
    for b in range(B):
        for j in range(H):
            r = _HALF * (_ONE + tanh_of(_HALF * (gi[b, j] + bih[j] + gh[b, j] + bhh[j])))
            z = _HALF * (_ONE + tanh_of(_HALF * (gi[b, H + j] + bih[H + j] + gh[b, H + j]
                                                 + bhh[H + j])))
            n = tanh_of(gi[b, 2 * H + j] + bih[2 * H + j]
                        + r * (gh[b, 2 * H + j] + bhh[2 * H + j]))
            h[b, j] = n + z * (h[b, j] - n)


@njit(error_model="numpy")
def saturate(torque, limit, out):
    """out = torque clipped to ±limit, in out's precision (NaN stays NaN)."""
    B, D = torque.shape
    for b in range(B):
        for d in range(D):
            out[b, d] = _saturated(torque[b, d], limit[d])


@njit(fastmath=_FLAGS, error_model="numpy")
def tanh_scale(v, bias, scale, out):
    """out = tanh(v + bias) * scale, row by row (v, out (B, n); bias, scale (n,)). out may be
    v, but then the loop does not vectorise (about 3x slower)."""
    B, n = v.shape
    for b in range(B):
        for k in range(n):
            out[b, k] = tanh_of(v[b, k] + bias[k]) * scale[k]


__all__ = ["gru_step", "gru_gates", "saturate", "tanh_scale", "fast_tanh",
           "fast_tanh_array", "fast_exp", "fast_silu", "silu_row", "bias_silu"]
