"""Safe policy files act in numpy exactly as SB3's policy built from the same weights."""

import sys

import numpy as np
import pytest
import torch
from gymnasium import spaces

from puba_agents.policy import NormalizedPolicy


def sb3_policy(activation: str, net_arch, dim: int = 9, acts: int = 3):
    from stable_baselines3.common.policies import ActorCriticPolicy
    torch.manual_seed(1)
    return ActorCriticPolicy(spaces.Box(-np.inf, np.inf, (dim,), np.float32),
                             spaces.Box(-1.0, 1.0, (acts,), np.float32), lambda _: 1e-3,
                             net_arch=net_arch, activation_fn=getattr(torch.nn, activation))


@pytest.mark.parametrize("activation,net_arch", [
    ("Tanh", {"pi": [32, 16], "vf": [8]}), ("ReLU", [24, 24]), ("ELU", [16]),
    ("LeakyReLU", [16, 8]), ("SiLU", [16]), ("Sigmoid", [16]), ("GELU", [16])])
def test_numpy_actions_equal_sb3s(tmp_path, activation, net_arch):
    pol = sb3_policy(activation, net_arch)
    with torch.no_grad():  # large weights drive some actions past the bounds, where both clip
        pol.action_net.weight.mul_(100.0)
    mean, var = np.linspace(-1, 1, 9), np.linspace(0.5, 2, 9)
    NormalizedPolicy(pol, mean, var, clip_obs=5.0).save(tmp_path, "p")
    safe = NormalizedPolicy.load(tmp_path / "p_policy.pt")
    obs = np.random.default_rng(2).normal(scale=3.0, size=(50, 9))
    want = pol.predict(safe.normalize(obs), deterministic=True)[0]
    assert 0.0 < np.mean(np.abs(want) == 1.0) < 1.0
    got = safe.predict(obs)[0]
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(safe.predict(obs[3])[0], want[3], atol=1e-5)
    # GELU has no numpy form here: such a file acts through SB3's policy, built at load.
    assert (safe._policy is None) == (activation != "GELU")


def test_acting_needs_neither_sb3_nor_torch(tmp_path):
    import subprocess
    NormalizedPolicy(sb3_policy("Tanh", [16]), None, None).save(tmp_path, "p")
    code = ("import sys, numpy as np; from puba_agents.policy import NormalizedPolicy; "
            f"p = NormalizedPolicy.load(r'{tmp_path / 'p_policy.pt'}'); "
            "a = p.predict(np.zeros(9))[0]; assert a.shape == (3,); "
            "assert p.observation_space.shape == (9,) and p.action_space.shape == (3,); "
            "assert 'stable_baselines3' not in sys.modules, 'SB3 imported'; "
            "assert 'torch' not in sys.modules, 'torch imported'; "  # save wrote the mirror
            "p.policy; assert 'stable_baselines3' in sys.modules")
    assert (tmp_path / "p_policy.npz").is_file()
    subprocess.run([sys.executable, "-c", code], check=True)


def test_weights_that_do_not_fit_are_refused_at_load(tmp_path):
    NormalizedPolicy(sb3_policy("Tanh", [16]), None, None).save(tmp_path, "p")
    path = tmp_path / "p_policy.pt"
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["action_net.weight"] = torch.zeros(5, 16)
    torch.save(payload, path)
    with pytest.raises(ValueError, match="do not fit"):
        NormalizedPolicy.load(path)
