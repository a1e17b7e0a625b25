"""The shipped PPO policies: they load by env id, take raw observations, and control the
person on the shipped dynamics model far better than no control."""

import pickle

import numpy as np
import pytest

import puba_agents
from puba_agents.shipped import file_names, pretrained_dir

IDS = ("Puba-Reach-v0", "Puba-Track-v0")


@pytest.mark.parametrize("env_id", IDS)
def test_shipped_files_are_small(env_id):
    for name in file_names(env_id):
        f = pretrained_dir() / name
        assert f.exists(), f
        assert f.stat().st_size < 1_000_000


@pytest.mark.parametrize("env_id", IDS)
def test_raw_obs_equals_manual_normalisation(env_id):
    pol = puba_agents.pretrained(env_id)
    with open(pretrained_dir() / file_names(env_id)[1], "rb") as fh:
        vn = pickle.load(fh)
    dim = 56 if "Reach" in env_id else 76
    obs = np.random.default_rng(1).normal(scale=0.3, size=(4, dim)).astype(np.float32)
    norm = np.clip((obs - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon),
                   -vn.clip_obs, vn.clip_obs).astype(np.float32)
    want, _ = pol.policy.predict(norm, deterministic=True)
    got, _ = pol.predict(obs, deterministic=True)
    assert np.allclose(got, want, atol=1e-6)
    one, _ = pol.predict(obs[2], deterministic=True)
    assert one.shape == (14,) and np.allclose(one, want[2], atol=1e-6)


@pytest.mark.parametrize("env_id", IDS)
def test_pretrained_beats_zero_torque(env_id):
    from puba_agents.baselines import PolicyController, ZeroTorque
    from puba_agents.evaluate import episode_metrics, run_controller
    from puba_env.envs.core import PAPER_PUSH
    pushes = (PAPER_PUSH,) if "Track" in env_id else ()
    ctrl = PolicyController(puba_agents.pretrained(env_id))
    ppo, _ = run_controller(env_id, ctrl, 10, seed=100, pushes=pushes)
    zero, _ = run_controller(env_id, ZeroTorque(), 10, seed=100, pushes=pushes)
    e_ppo = episode_metrics(ppo, 10.0)["l2"].mean()
    e_zero = episode_metrics(zero, 10.0)["l2"].mean()
    assert e_ppo < 0.4 * e_zero, (e_ppo, e_zero)


def test_gym_env_with_pretrained_policy():
    import gymnasium as gym

    import puba_env  # noqa: F401
    env = gym.make("Puba-Reach-v0", pool_split="test")
    pol = puba_agents.pretrained("Puba-Reach-v0")
    obs, info = env.reset(seed=7)
    first = info["task_error_px"]
    for _ in range(50):
        obs, r, term, trunc, info = env.step(pol.predict(obs)[0])
        if term or trunc:
            break
    assert trunc and info["task_error_px"] < min(first, 15.0)


def test_unknown_env_id():
    with pytest.raises(ValueError, match="no shipped policy"):
        puba_agents.pretrained("CartPole-v1")
