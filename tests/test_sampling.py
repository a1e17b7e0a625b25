"""Stochastic policy actions depend on their own seed only, never on torch's global RNG."""

import numpy as np
import torch

import puba_agents
from puba_agents.baselines import PolicyController
from puba_agents.gap import NoisyPolicy
from puba_agents.sampling import SeededSampler


def _obs(n=4):
    return np.random.default_rng(0).normal(0, 0.3, (n, 56)).astype(np.float32)


def test_seeded_draws_ignore_and_keep_the_global_generator():
    policy = puba_agents.pretrained("Puba-Reach-v0")
    draws = []
    for global_seed in (0, 123):
        torch.manual_seed(global_seed)
        before = torch.get_rng_state()
        s = SeededSampler(5)
        draws.append([s.sample(policy, _obs()) for _ in range(3)])
        assert torch.equal(torch.get_rng_state(), before)
    np.testing.assert_array_equal(np.array(draws[0]), np.array(draws[1]))
    # Stochastic: successive draws differ, and so do other seeds' streams.
    assert not np.array_equal(draws[0][0], draws[0][1])
    assert not np.array_equal(SeededSampler(6).sample(policy, _obs()), draws[0][0])
    assert not np.array_equal(SeededSampler((5, 1)).sample(policy, _obs()), draws[0][0])


def test_controllers_sample_from_their_seed():
    policy = puba_agents.pretrained("Puba-Reach-v0")
    acts = []
    for global_seed in (1, 2):
        torch.manual_seed(global_seed)
        acts.append((PolicyController(policy, deterministic=False, seed=3).act(_obs()),
                     NoisyPolicy(policy, 0.1, seed=3).act(_obs())))
    for a, b in zip(*acts):
        np.testing.assert_array_equal(a, b)
    # Deterministic actions need no sampler and stay the policy's own.
    np.testing.assert_array_equal(PolicyController(policy).act(_obs()),
                                  policy.predict(_obs(), deterministic=True)[0])
