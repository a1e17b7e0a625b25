"""Envs of one process share their read-only start-pose pool and model weights."""

import os
import shutil
import tracemalloc

import gymnasium as gym
import numpy as np
import pytest

import puba_env  # noqa: F401  (registers the envs)
from puba_env.dynamics.joint_inference import default_path
from puba_env.pool import default_pool_path, load_pool
from puba_env.shared import read_only, shared


def _arrays(env):
    core = env.unwrapped.core
    return core.part.keypoints, core.backend.model.layers[0][0]


def test_envs_share_one_read_only_pool_and_weights():
    a, b = gym.make("Puba-Reach-v0", dynamics="joint"), gym.make("Puba-Track-v0", dynamics="joint")
    for x, y in zip(_arrays(a), _arrays(b)):
        assert x is y and not x.flags.writeable
    assert a.unwrapped.core.backend.agent is a.unwrapped.core.agent
    with pytest.raises(ValueError, match="read-only"):
        a.unwrapped.core.part.keypoints[0, 0, 0] = 1.0
    # Each env keeps its own state.
    a.reset(seed=0)
    b.reset(seed=1)
    assert not np.shares_memory(a.unwrapped.core.x, b.unwrapped.core.x)


def test_2d_models_share_their_weights_but_not_their_buffers(tiny_model):
    a, b = (gym.make("Puba-Reach-v0", model_path=str(tiny_model)) for _ in range(2))
    ma, mb = a.unwrapped.core.backend.model, b.unwrapped.core.backend.model
    assert ma is not mb and ma._Wih[0] is mb._Wih[0] and not ma._Wih[0].flags.writeable
    for env, seed in ((a, 0), (b, 1)):
        env.reset(seed=seed)
        env.step(np.zeros(14, np.float32))
    assert ma._scratch is not mb._scratch and ma._hold_cache is not mb._hold_cache
    # Seed for seed the same as a model of its own.
    from puba_env.dynamics.inference import DynamicsModel
    own = DynamicsModel.load(tiny_model)
    h = np.zeros((3,) + own.hidden_shape, np.float32)
    tau = np.full((3, 14), 0.3, np.float32)
    np.testing.assert_array_equal(own.step(h, tau)[1], ma.step(h, tau)[1])


def test_more_envs_allocate_only_their_own_state():
    gym.make("Puba-Reach-v0").reset(seed=0)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        envs = [gym.make("Puba-Reach-v0") for _ in range(10)]
        per_env = (tracemalloc.get_traced_memory()[0] - before) / len(envs)
    finally:
        tracemalloc.stop()
    # Copies of the pool (2.7 MB) and of the weights (0.6 MB) would be counted here.
    assert per_env < 400_000, per_env


def test_a_file_written_again_is_read_again(tmp_path):
    path = tmp_path / "pool.npz"
    shutil.copy(default_pool_path(), path)
    first = load_pool(path)
    assert load_pool(path) is first
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["keypoint_min"] = arrays["keypoint_min"] - 1.0
    np.savez(tmp_path / "new.npz", **arrays)
    os.replace(tmp_path / "new.npz", path)
    again = load_pool(path)
    assert again is not first
    np.testing.assert_array_equal(again.keypoint_min, first.keypoint_min - 1.0)
    # The same file under another name is the same file.
    link = tmp_path / "link.npz"
    link.symlink_to(path)
    assert load_pool(link) is again


def test_missing_files_raise_their_loaders_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="start-pose pool"):
        load_pool(tmp_path / "none.npz")
    with pytest.raises(FileNotFoundError, match="joint-space model"):
        gym.make("Puba-Reach-v0", dynamics="joint",
                 model_path=str(tmp_path / "none.joint.npz"))
    assert shared(lambda p: p.name, default_path()) == default_path().name


def test_read_only_reaches_nested_arrays():
    nested = {"a": np.zeros(2), "b": [np.zeros(1), (np.zeros(3),)]}
    read_only(nested)
    assert not any(x.flags.writeable for x in (nested["a"], nested["b"][0],
                                               nested["b"][1][0]))
