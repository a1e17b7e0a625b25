"""Stochastic policy actions drawn from a seeded stream of their own.

SB3 samples a stochastic action (`predict(obs, deterministic=False)`) from torch's global
generator. Data collected that way then depends on whatever seeded or drew from that
generator earlier in the process (a training run, another caller), not on the collector's
own seed. `SeededSampler` makes each draw on a torch generator state it keeps itself and
leaves the global generator as it found it, so the same seed gives the same actions.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np


class SeededSampler:
    """`sample(policy, obs)`: `policy.predict(obs, deterministic=False)[0]` drawn from this
    sampler's own torch generator, seeded by `seed` (an int or a sequence of ints, as numpy's
    `default_rng` takes: `(seed, k)` gives a stream apart from `seed`'s)."""

    def __init__(self, seed: int | Sequence[int]) -> None:
        import torch
        self._torch = torch
        state = np.random.SeedSequence(seed).generate_state(1, np.uint64)[0]
        self._state = torch.Generator().manual_seed(int(state)).get_state()

    def sample(self, policy: Any, obs: np.ndarray) -> np.ndarray:
        torch = self._torch
        with torch.random.fork_rng(devices=[]):
            # A policy built on first use (`NormalizedPolicy.policy`) draws its initial
            # weights here, from neither this stream nor the global one.
            getattr(policy, "policy", None)
        # fork_rng restores the global CPU generator on exit; devices=[] leaves CUDA alone
        # (policies act on the CPU here).
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self._state)
            actions = policy.predict(obs, deterministic=False)[0]
            self._state = torch.get_rng_state()
        return np.asarray(actions)
