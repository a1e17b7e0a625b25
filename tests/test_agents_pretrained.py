"""The shipped policies (the paper's PPO and our distilled students): they load by env id and
method without unpickling anything, take raw observations, and control the person far better
than no control, PPO on the 2D GRU it was trained against, the students in the other worlds."""

import subprocess
import sys

import numpy as np
import pytest

import puba_agents
from puba_agents.shipped import METHODS, file_names, pretrained_dir

IDS = ("Puba-Reach-v0", "Puba-Track-v0")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("env_id", IDS)
def test_shipped_files_are_small_and_pickle_free(env_id, method):
    for name in file_names(env_id):
        f = pretrained_dir(method) / name
        assert f.exists(), f
        # (four 256-unit students side by side, `puba_agents.distill.Members`, are 4.9 MB;
        # the torch-free mirror is compressed)
        assert f.stat().st_size < 6_000_000
    assert not list(pretrained_dir().rglob("*.pkl")) and not list(pretrained_dir().rglob("*.zip"))
    assert (pretrained_dir(method) / "info.json").exists()  # how it was made, what it scored


def test_methods_by_name_and_the_default_is_the_papers():
    from puba_agents.evaluate import load_policy
    ppo, distilled = (puba_agents.pretrained("Puba-Reach-v0", method=m) for m in METHODS)
    default = puba_agents.pretrained("Puba-Reach-v0")
    obs = np.random.default_rng(0).normal(scale=0.3, size=(3, 56)).astype(np.float32)
    act = {name: p.predict(obs)[0] for name, p in
           (("ppo", ppo), ("distilled", distilled), ("default", default),
            ("spec", load_policy("pretrained:distilled", "Puba-Reach-v0")),
            ("plain", load_policy("pretrained", "Puba-Reach-v0")))}
    np.testing.assert_array_equal(act["default"], act["ppo"])
    np.testing.assert_array_equal(act["plain"], act["ppo"])
    np.testing.assert_array_equal(act["spec"], act["distilled"])
    assert not np.allclose(act["ppo"], act["distilled"])
    with pytest.raises(ValueError, match="method must be one of 'ppo', 'distilled'"):
        puba_agents.pretrained("Puba-Reach-v0", method="sac")


def test_shipped_policies_load_without_unpickling_code():
    """An audit hook sees every global a pickle resolves; loading the shipped policies must
    resolve none (torch's weights-only reader and numpy without pickles resolve no globals)."""
    code = (
        "import sys\n"
        "import puba_agents, stable_baselines3, numpy\n"
        "seen = []\n"
        "sys.addaudithook(lambda ev, args: seen.append(args) if ev == 'pickle.find_class' "
        "else None)\n"
        "for e in ('Puba-Reach-v0', 'Puba-Track-v0'):\n"
        "    for m in ('ppo', 'distilled'):\n"
        "        puba_agents.pretrained(e, method=m)\n"
        "print(len(seen), seen[:3])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[0] == "0", out


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("env_id", IDS)
def test_raw_obs_equals_manual_normalisation(env_id, method):
    pol = puba_agents.pretrained(env_id, method=method)
    with np.load(pretrained_dir(method) / file_names(env_id)[1], allow_pickle=False) as z:
        mean, var, clip, eps = z["mean"], z["var"], float(z["clip_obs"]), float(z["epsilon"])
    dim = 56 if "Reach" in env_id else 76
    obs = np.random.default_rng(1).normal(scale=0.3, size=(4, dim)).astype(np.float32)
    norm = np.clip((obs - mean) / np.sqrt(var + eps), -clip, clip).astype(np.float32)
    want, _ = pol.policy.predict(norm, deterministic=True)
    got, _ = pol.predict(obs, deterministic=True)
    assert np.allclose(got, want, atol=1e-6)
    one, _ = pol.predict(obs[2], deterministic=True)
    assert one.shape == (14,) and np.allclose(one, want[2], atol=1e-6)


@pytest.mark.parametrize("method,world", [("ppo", "learned"), ("distilled", "joint"),
                                          ("distilled", "mujoco")])
@pytest.mark.parametrize("env_id", IDS)
def test_pretrained_beats_zero_torque(env_id, method, world):
    from puba_agents.baselines import PolicyController, ZeroTorque
    from puba_agents.evaluate import episode_metrics, run_controller
    from puba_env.envs.core import PAPER_PUSH
    pushes = (PAPER_PUSH,) if "Track" in env_id else ()
    ctrl = PolicyController(puba_agents.pretrained(env_id, method=method))
    pol, _ = run_controller(env_id, ctrl, 10, seed=100, dynamics=world, pushes=pushes)
    zero, _ = run_controller(env_id, ZeroTorque(), 10, seed=100, dynamics=world, pushes=pushes)
    m_pol, m_zero = episode_metrics(pol, 10.0), episode_metrics(zero, 10.0)
    if "Reach" in env_id:
        # Judged where the episode ends; zero torque reaches none of these targets.
        assert m_pol["success"].mean() >= 0.4
        e_pol, e_zero = m_pol["l2_final"].mean(), m_zero["l2_final"].mean()
        assert e_pol < 0.5 * e_zero, (e_pol, e_zero)
    else:
        # Tracking under the paper's push keeps well under zero torque's error.
        e_pol, e_zero = m_pol["l2"].mean(), m_zero["l2"].mean()
        assert e_pol < 0.6 * e_zero, (e_pol, e_zero)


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


def test_crafted_pickle_beside_a_policy_is_not_run(tmp_path):
    """A VecNormalize pickle that would run code when unpickled: neither puba-eval nor
    NormalizedPolicy.load touches it unless told to trust it."""
    import pickle

    from puba_agents.evaluate import load_policy
    from puba_agents.policy import UntrustedFileError
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    from puba_render.animate import load_policy as animate_policy
    (tmp_path / "model.zip").write_bytes(b"PK")
    (tmp_path / "vecnormalize.pkl").write_bytes(pickle.dumps(Evil()))
    (tmp_path / "reach_ppo.zip").write_bytes(b"PK")  # the old shipped names
    (tmp_path / "reach_vecnormalize.pkl").write_bytes(pickle.dumps(Evil()))
    for spec in (tmp_path, tmp_path / "model.zip"):
        with pytest.raises(UntrustedFileError, match="--trust-pickle"):
            load_policy(str(spec), "Puba-Reach-v0")  # puba-eval --policy
        with pytest.raises(UntrustedFileError, match="--trust-pickle"):
            animate_policy("reach", spec)  # puba-animate --policy
    with pytest.raises(FileNotFoundError, match="reach_policy.pt"):
        puba_agents.pretrained("Puba-Reach-v0", directory=tmp_path)
    assert not marker.exists()
