"""The registered env ids: `Puba-Reach-v0` and `Puba-Track-v0`, and no other version."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import parse_env_id

import puba_env


def test_the_table_names_v0_only():
    assert puba_env.ENV_TASKS == {"Puba-Reach-v0": "reach", "Puba-Track-v0": "track"}
    assert puba_env.ENV_IDS == {"reach": "Puba-Reach-v0", "track": "Puba-Track-v0"}


@pytest.mark.parametrize("env_id", ["Puba-Reach-v0", "Puba-Track-v0"])
def test_v0_makes_with_its_defaults(env_id):
    env = gym.make(env_id)
    try:
        assert env.spec.id == env_id and env.spec.max_episode_steps == 50
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def test_v0_makes_by_module_prefix():
    env = gym.make("puba_env:Puba-Reach-v0")
    assert env.spec.id == "Puba-Reach-v0"
    env.close()


def test_no_other_version_is_registered():
    versions = {}
    for env_id in gym.registry:
        ns, name, version = parse_env_id(env_id)
        if ns is None and name in ("Puba-Reach", "Puba-Track"):
            versions.setdefault(name, set()).add(version)
    assert versions == {"Puba-Reach": {0}, "Puba-Track": {0}}
    assert not [i for i in gym.registry if "Puba" in i and i not in puba_env.ENV_TASKS]


@pytest.mark.parametrize("version", range(1, 7))
def test_retired_ids_are_not_found_and_name_v0(version):
    with pytest.raises(gym.error.VersionNotFound, match="v0"):
        gym.make(f"Puba-Reach-v{version}")


@pytest.mark.parametrize("env_id", ["Puba-Reach-v0", "Puba-Track-v0"])
def test_the_default_dynamics_is_the_papers_2d_gru(env_id):
    from puba_env.dynamics import default_weights_path
    from puba_env.envs.backends import LearnedBackend
    core = gym.make(env_id).unwrapped.core
    assert core.config.dynamics == "learned" and type(core.backend) is LearnedBackend
    model = core.backend.model
    assert model.config.arch == "gru"
    assert {model.path.resolve()} & {default_weights_path().resolve(),
                                     default_weights_path().with_suffix(".npz").resolve()}


def test_joint_is_the_joint_space_world_on_the_same_spaces():
    from puba_env.dynamics.joint_inference import default_path
    from puba_env.envs.joint_backend import JointSpaceBackend
    learned, joint = gym.make("Puba-Reach-v0"), gym.make("Puba-Reach-v0", dynamics="joint")
    assert type(joint.unwrapped.core.backend) is JointSpaceBackend
    assert joint.unwrapped.core.backend.name == "joint"
    assert str(default_path()).endswith(".joint.npz")
    assert joint.observation_space == learned.observation_space
    assert joint.action_space == learned.action_space
    a = np.full(14, 0.3, np.float32)
    (o1, _), (o2, _) = learned.reset(seed=3), joint.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)  # the same start from the pool
    assert not np.allclose(learned.step(a)[0], joint.step(a)[0])  # two different models
    with pytest.raises(ValueError, match="dynamics must be one of 'learned', 'joint', 'mujoco'"):
        gym.make("Puba-Reach-v0", dynamics="gru")
