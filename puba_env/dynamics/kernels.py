"""Compiled GRU step for small batches, where numpy's per-call overhead would dominate.

A single env steps the model once per 20 ms of simulated time. In numpy that is some twenty
ufunc and matmul calls on arrays of a few hundred numbers, each costing far more in dispatch
than in arithmetic; here the whole step (torque saturation, FC_a, the GRU cell, FC_dx) is one
numba-compiled loop over the batch with the same gate equations and weight layout as
`torch.nn.GRU`. Large batches go through BLAS instead (see `inference.py`).

Weights are passed transposed (inputs along the first axis), so every inner loop is a
contiguous multiply-add over outputs, which LLVM vectorises without reordering sums.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# Fused multiply-add only: no reassociation and no NaN assumptions, so results stay within
# float rounding of torch and a NaN input still comes out as NaN.
_FLAGS = {"contract"}


@numba.njit(cache=True, fastmath=_FLAGS)
def gru_step(h, torque, limit, Wa, ba, Wih, bih, Whh, bhh, Wdx, bdx, dx_scale, dx_out):
    """One step of B envs in place: h (B, H) is overwritten, dx (B, 2K) px written to dx_out.

    torque (B, D) N·m saturates at ±limit; Wa/ba already fold in the torque normalisation and
    the output is tanh(FC_dx h) * dx_scale, as in `DynamicsModel`.
    """
    B, H = h.shape
    D, E = Wa.shape
    G = 3 * H
    K2 = Wdx.shape[1]
    e = np.empty(E, dtype=h.dtype)
    gi = np.empty(G, dtype=h.dtype)
    gh = np.empty(G, dtype=h.dtype)
    out = np.empty(K2, dtype=h.dtype)
    for b in range(B):
        for j in range(E):
            e[j] = ba[j]
        for d in range(D):
            a = torque[b, d]
            if a > limit[d]:
                a = limit[d]
            elif a < -limit[d]:
                a = -limit[d]
            for j in range(E):
                e[j] += a * Wa[d, j]
        for j in range(E):
            e[j] = math.tanh(e[j])
        for j in range(G):
            gi[j] = bih[j]
            gh[j] = bhh[j]
        for i in range(E):
            v = e[i]
            for j in range(G):
                gi[j] += v * Wih[i, j]
        for i in range(H):
            v = h[b, i]
            for j in range(G):
                gh[j] += v * Whh[i, j]
        for j in range(H):
            r = 0.5 * (1.0 + math.tanh(0.5 * (gi[j] + gh[j])))
            z = 0.5 * (1.0 + math.tanh(0.5 * (gi[H + j] + gh[H + j])))
            n = math.tanh(gi[2 * H + j] + r * gh[2 * H + j])
            h[b, j] = n + z * (h[b, j] - n)
        for k in range(K2):
            out[k] = bdx[k]
        for i in range(H):
            v = h[b, i]
            for k in range(K2):
                out[k] += v * Wdx[i, k]
        for k in range(K2):
            dx_out[b, k] = math.tanh(out[k]) * dx_scale[k]


__all__ = ["gru_step"]
