"""model_path as a list: an ensemble of learned models, each episode on one of them."""

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
import yaml

import puba_env  # noqa: F401
from puba_env.dynamics.inference import default_weights_path


@pytest.fixture(scope="module")
def two_models(tiny_model):
    """The shipped model and the tests' tiny one: different sizes, different motion."""
    return [str(default_weights_path()), str(tiny_model)]


def _vec(model_path, n=8):
    return gym.make_vec("Puba-Reach-v0", num_envs=n, vectorization_mode="vector_entry_point",
                        model_path=model_path)


def test_each_env_moves_as_its_own_model_would(two_models):
    """Env b of the ensemble, on model k, gives every step what a one-model env of model k
    gives from the same seed and actions: the gather and scatter of the hidden states lose
    nothing, and the models' hidden sizes may differ. (Equal to float32 rounding: a batch of
    another size may take another route through the model's step.)"""
    ens, singles = _vec(two_models), [_vec(p) for p in two_models]
    obs = ens.reset(seed=11)[0]
    single_obs = [v.reset(seed=11)[0] for v in singles]
    member = ens.unwrapped.core.backend.member.copy()
    assert set(member.tolist()) == {0, 1}, member  # seed 11 puts envs on both models
    rng = np.random.default_rng(0)
    for t in range(30):
        for b, k in enumerate(member):
            np.testing.assert_allclose(obs[b], single_obs[k][b], atol=1e-5,
                                       err_msg=f"step {t} env {b}")
        a = rng.uniform(-1, 1, (8, 14)).astype(np.float32)
        obs = ens.step(a)[0]
        single_obs = [v.step(a)[0] for v in singles]
    # The two models part: the ensemble really runs both.
    assert np.abs(single_obs[0] - single_obs[1]).max() > 0.05


def test_seeds_give_the_same_episodes_as_one_model_and_draw_every_member(two_models):
    one = gym.make("Puba-Reach-v0")
    ens = gym.make("Puba-Reach-v0", model_path=two_models)
    members = []
    for seed in range(30):
        o1, i1 = one.reset(seed=seed)
        o2, i2 = ens.reset(seed=seed)
        np.testing.assert_array_equal(o1, o2)  # start pose and targets: the seed's own
        np.testing.assert_array_equal(i1["targets"], i2["targets"])
        members.append(int(ens.unwrapped.core.backend.member[0]))
    assert set(members) == {0, 1}
    again = [int((ens.reset(seed=s), ens.unwrapped.core.backend.member[0])[1])
             for s in range(30)]
    assert again == members  # the draw is the seed's


def test_continue_keeps_the_model_of_the_motion(two_models):
    env = gym.make("Puba-Reach-v0", model_path=two_models).unwrapped
    drawn = set()
    env.reset(seed=0)
    for _ in range(20):
        k = int(env.core.backend.member[0])
        env.step(env.action_space.sample())
        env.reset(options={"continue": True})
        assert int(env.core.backend.member[0]) == k
        env.reset()
        drawn.add(int(env.core.backend.member[0]))
    assert drawn == {0, 1}


def test_pickled_ensemble_env_goes_on_alike(two_models):
    env = gym.make("Puba-Reach-v0", model_path=two_models).unwrapped
    env.reset(seed=4)
    a = np.full(14, 0.4, np.float32)
    for _ in range(7):
        env.step(a)
    copy = pickle.loads(pickle.dumps(env))
    assert copy.core.backend.member[0] == env.core.backend.member[0]
    for _ in range(5):
        np.testing.assert_array_equal(env.step(a)[0], copy.step(a)[0])
    # The next episode's draw is carried too.
    env.reset()
    copy.reset()
    assert copy.core.backend.member[0] == env.core.backend.member[0]


def test_bone_projection_and_counts_cover_every_member(two_models):
    from puba_env.bones import bone_lengths, load_bone_limits
    venv = _vec(two_models, n=16)
    venv.reset(seed=1)
    limits = load_bone_limits()
    for _ in range(50):
        venv.step(np.sign(np.random.default_rng(2).uniform(-1, 1, (16, 14))).astype(np.float32))
        x = venv.unwrapped.core.x
        assert (bone_lengths(x) <= limits * (1 + 1e-9) + 1e-9).all()
    assert venv.unwrapped.core.backend.bone_counts[-1] > 0


@pytest.mark.parametrize("bad, err", [
    ([], "empty list"),
    ([None, None], "must hold file paths"),
    (["a.pt", 3], "model_path\\[1\\] must be a file path"),
])
def test_bad_model_lists_are_refused(bad, err):
    with pytest.raises((TypeError, ValueError), match=err):
        gym.make("Puba-Reach-v0", model_path=bad)


def test_one_file_in_a_list_is_that_model(tiny_model):
    env = gym.make("Puba-Reach-v0", model_path=[str(tiny_model)]).unwrapped
    assert type(env.core.backend).__name__ == "LearnedBackend"


def test_a_missing_member_file_is_named(two_models, tmp_path):
    from puba_env.dynamics.integrity import CheckpointError
    with pytest.raises(CheckpointError, match="nope.pt does not exist"):
        gym.make("Puba-Reach-v0", model_path=[two_models[0], str(tmp_path / "nope.pt")])


def test_mujoco_refuses_an_ensemble(two_models):
    with pytest.raises(ValueError, match="model_path is for the learned dynamics"):
        gym.make("Puba-Reach-v0", dynamics="mujoco", model_path=two_models)


def test_puba_train_on_an_ensemble_records_every_member(two_models, tmp_path):
    from puba_agents.train import main
    from tests.test_agents_train_eval import TINY
    cfg = tmp_path / "tiny.yml"
    cfg.write_text(yaml.safe_dump({"Puba-Reach-v0": {**TINY, "n_timesteps": 512}}))
    out = tmp_path / "run"
    assert main(["--env", "Puba-Reach-v0", "--config", str(cfg), "--out", str(out),
                 "--model-path", *two_models, "--eval-freq", "512", "--eval-episodes", "4",
                 "--no-progress"]) == 0
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["env_kwargs"]["model_path"] == two_models
    digests = summary["dynamics_sha256_16"]
    assert len(digests) == 2 and all(len(d) == 16 for d in digests) and digests[0] != digests[1]
    assert yaml.safe_load((out / "config.yml").read_text())["Puba-Reach-v0"]["env_kwargs"][
        "model_path"] == two_models


def test_evaluation_episodes_run_on_the_member_their_seed_draws(two_models):
    """model_gap and puba-eval run seeded episodes through the core: on an ensemble each
    episode is the one-model episode of the member its seed drew."""
    from puba_agents.gap import BangBang, run
    ens = run("Puba-Track-v0", BangBang(3), 12, seed=40, model_path=two_models)
    singles = [run("Puba-Track-v0", BangBang(3), 12, seed=40, model_path=p) for p in two_models]
    env = gym.make("Puba-Track-v0", model_path=two_models)
    members = [int((env.reset(seed=40 + i), env.unwrapped.core.backend.member[0])[1])
               for i in range(12)]
    assert set(members) == {0, 1}
    for i, k in enumerate(members):
        np.testing.assert_allclose(ens.keypoints[i], singles[k].keypoints[i], atol=1e-3)


def test_puba_eval_takes_several_model_files(two_models, tmp_path):
    from puba_agents.evaluate import main
    assert main(["--env", "Puba-Reach-v0", "--policy", "pretrained", "--model-path",
                 *two_models, "--methods", "zero", "--episodes", "4", "--out",
                 str(tmp_path)]) == 0
    data = json.loads((tmp_path / "eval_Puba-Reach-v0_learned.json").read_text())
    assert np.isfinite(data["results"]["zero"]["none"]["l2"])


def test_a_single_env_steps_exactly_as_its_member(two_models):
    """One env is always all on one model: it advances that model in place, bit for bit."""
    ens = gym.make("Puba-Reach-v0", model_path=two_models)
    for seed in range(6):
        ens.reset(seed=seed)
        k = int(ens.unwrapped.core.backend.member[0])
        one = gym.make("Puba-Reach-v0", model_path=two_models[k])
        one.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(10):
            a = rng.uniform(-1, 1, 14).astype(np.float32)
            np.testing.assert_array_equal(ens.step(a)[0], one.step(a)[0])
