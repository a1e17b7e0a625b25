import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import puba_env  # noqa: F401  (registers the envs)
from puba_env.envs.sb3_vec import PubaSB3VecEnv
from puba_env.skeleton import L_WRIST, R_WRIST

IDS = ("Puba-Reach-v0", "Puba-Track-v0")
TERMS = ("reward_task", "reward_upright", "reward_ctrl", "reward_alive")


@pytest.fixture(params=["learned", "mujoco"])
def backend_kwargs(request, tiny_model):
    if request.param == "learned":
        return {"dynamics": "learned", "model_path": str(tiny_model)}
    return {"dynamics": "mujoco"}


def rollout(env, seed, steps=50, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for _ in range(steps):
        a = rng.uniform(-1, 1, 14).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs, 0.0, False, False, info))
    return out


@pytest.mark.parametrize("env_id", IDS)
def test_registration_and_spaces(env_id, tiny_model):
    env = gym.make(env_id, model_path=str(tiny_model))
    assert env.spec.max_episode_steps == 50
    env2 = gym.make(f"puba_env:{env_id}", model_path=str(tiny_model))
    obs, info = env2.reset(seed=0)
    assert env.action_space.shape == (14,)
    dim = 56 if "Reach" in env_id else 76
    assert env.observation_space.shape == (dim,) and obs.dtype == np.float32
    s = env.unwrapped.observation_structure
    assert s["keypoints"] == slice(0, 26) and s["goal"] == slice(52, 56)
    assert set(info) >= {"keypoints", "targets", "task_error_px", "is_success", *TERMS}
    assert info["keypoints"].shape == (13, 2) and info["targets"].shape == (2, 2)


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers(env_id, backend_kwargs):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check
    env = gym.make(env_id, **backend_kwargs).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
        sb3_check(gym.make(env_id, **backend_kwargs).unwrapped, warn=True)
    assert [str(w.message) for w in caught] == []  # finite bounds: not even a bounds warning


def test_checkers_silent_on_the_goal_variant(tiny_model):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("Puba-Reach-v0", model_path=str(tiny_model), goal_obs=True).unwrapped)
        sb3_check(gym.make("Puba-Reach-v0", model_path=str(tiny_model), goal_obs=True).unwrapped,
                  warn=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", IDS)
def test_reward_terms_sum_and_info(env_id, backend_kwargs):
    env = gym.make(env_id, **backend_kwargs)
    for obs, r, term, trunc, info in rollout(env, seed=3, steps=60)[1:]:
        assert r == pytest.approx(sum(info[k] for k in TERMS), abs=1e-9)
        assert np.isfinite(obs).all()
        wr = info["keypoints"][[R_WRIST, L_WRIST]]
        err = np.linalg.norm(wr - info["targets"], axis=1).mean()
        assert info["task_error_px"] == pytest.approx(err, abs=1e-3)
        assert info["is_success"] == (info["task_error_px"] < 10.0)
        assert info["reward_alive"] in (0.0, 1.0)
        if term:
            assert info["reward_alive"] == 0.0


@pytest.mark.parametrize("env_id", IDS)
def test_determinism_single_env(env_id, backend_kwargs):
    a = rollout(gym.make(env_id, **backend_kwargs), seed=11)
    b = rollout(gym.make(env_id, **backend_kwargs), seed=11)
    assert len(a) == len(b)
    for (o1, r1, *_ , i1), (o2, r2, *_, i2) in zip(a, b):
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
        for k in i1:
            np.testing.assert_array_equal(i1[k], i2[k])
    c = rollout(gym.make(env_id, **backend_kwargs), seed=12)
    assert not np.array_equal(a[0][0], c[0][0])


def test_both_backends_start_alike(tiny_model):
    e1 = gym.make("Puba-Reach-v0", model_path=str(tiny_model))
    e2 = gym.make("Puba-Reach-v0", dynamics="mujoco")
    o1, i1 = e1.reset(seed=5)
    o2, i2 = e2.reset(seed=5)
    np.testing.assert_allclose(i1["keypoints"], i2["keypoints"], atol=1e-3)
    np.testing.assert_array_equal(i1["targets"], i2["targets"])


@pytest.mark.parametrize("env_id", IDS)
def test_vector_env_equals_single_envs(env_id, tiny_model):
    n, steps = 4, 120
    kw = {"model_path": str(tiny_model)}
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    singles = [gym.make(env_id, **kw) for _ in range(n)]
    listed, _ = venv.reset(seed=[100 + i for i in range(n)])
    vo, _ = venv.reset(seed=100)
    np.testing.assert_array_equal(listed, vo)
    so = [e.reset(seed=100 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_allclose(vo, np.stack(so), atol=1e-5)
    rng = np.random.default_rng(0)
    done = np.zeros(n, bool)
    for t in range(steps):
        acts = rng.uniform(-1, 1, (n, 14)).astype(np.float32)
        vo, vr, vt, vtr, vinfo = venv.step(acts)
        for i, e in enumerate(singles):
            if done[i]:  # NEXT_STEP: this step resets env i
                o, _ = e.reset()
                r, term, trunc = 0.0, False, False
            else:
                o, r, term, trunc, _ = e.step(acts[i])
            np.testing.assert_allclose(vo[i], o, atol=1e-4)
            assert vr[i] == pytest.approx(r, abs=1e-4)
            assert (vt[i], vtr[i]) == (term, trunc)
            done[i] = term or trunc
    assert done.any() or t == steps - 1


def test_sb3_vec_adapter(tiny_model):
    venv = PubaSB3VecEnv("Puba-Reach-v0", num_envs=3, seed=1, model_path=str(tiny_model))
    obs = venv.reset()
    assert obs.shape == (3, 56)
    ended = 0
    for _ in range(60):
        obs, r, dones, infos = venv.step(np.zeros((3, 14), np.float32))
        for d, info in zip(dones, infos):
            if d:
                ended += 1
                assert "terminal_observation" in info and "TimeLimit.truncated" in info
    assert ended >= 3  # every env finished at least its 50-step episode


def test_pickle_round_trip(tiny_model):
    env = gym.make("Puba-Track-v0", model_path=str(tiny_model)).unwrapped
    env.reset(seed=4)
    for _ in range(5):
        env.step(np.full(14, 0.1, np.float32))
    clone = pickle.loads(pickle.dumps(env))
    assert clone._info()["task_error_px"] == env._info()["task_error_px"] > 0
    a = np.linspace(-1, 1, 14).astype(np.float32)
    o1, r1, *_ = env.step(a)
    o2, r2, *_ = clone.step(a)
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2
    for k in ("targets", "keypoints"):
        np.testing.assert_array_equal(clone._info()[k], env._info()[k])
    state = env.__getstate__()
    state["backend"]["h"] = np.zeros((1, 7), np.float32)  # as from another model
    with pytest.raises(ValueError, match="another model"):
        pickle.loads(pickle.dumps(env)).__setstate__(state)


def test_bad_inputs(tiny_model):
    env = gym.make("Puba-Reach-v0", model_path=str(tiny_model))
    env.reset(seed=0)
    bad = np.zeros(14, np.float32)
    bad[3] = np.nan
    with pytest.raises(ValueError, match="neck_flex"):
        env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(13, np.float32))
    with pytest.raises(ValueError, match="keypoints"):
        env.reset(options={"keypoints": np.zeros((12, 2))})
    with pytest.raises(ValueError, match="outside"):
        env.reset(options={"keypoints": np.full((13, 2), 400.0)})
    with pytest.raises(ValueError, match="targets"):
        env.reset(options={"targets": [[1, 2, 3]]})
    with pytest.raises(ValueError, match="NaN"):
        env.reset(options={"targets": np.full((2, 2), np.nan)})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"target": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="unknown joint"):
        gym.make("Puba-Reach-v0", model_path=str(tiny_model), pushes=[
            {"joint": "tail", "torque": 1.0, "start": 0, "end": 2}])
    with pytest.raises(ValueError, match="dynamics"):
        gym.make("Puba-Reach-v0", dynamics="magic")
    track = gym.make("Puba-Track-v0", model_path=str(tiny_model))
    with pytest.raises(ValueError, match="Track"):
        track.reset(options={"targets": np.zeros((7, 2, 2))})


def test_user_start_pose_and_targets(tiny_model, agent):
    env = gym.make("Puba-Track-v0", model_path=str(tiny_model))
    kp = agent.keypoints(agent.rest_qpos())
    traj = kp[[R_WRIST, L_WRIST]][None] + np.linspace(0, 20, 50)[:, None, None] * [1, -1]
    obs, info = env.reset(options={"keypoints": kp, "targets": traj})
    np.testing.assert_allclose(info["keypoints"], kp, atol=1e-4)
    np.testing.assert_allclose(info["targets"], kp[[R_WRIST, L_WRIST]], atol=1e-4)
    obs, *_, info = env.step(np.zeros(14, np.float32))
    np.testing.assert_allclose(info["targets"], traj[0], atol=1e-4)


def test_push_moves_the_person_on_physics():
    kw = dict(dynamics="mujoco")
    calm = gym.make("Puba-Reach-v0", **kw)
    pushed = gym.make("Puba-Reach-v0", pushes=[
        {"joint": "waist_lateral", "torque": 150.0, "start": 5, "end": 15}], **kw)
    xs = []
    for env in (calm, pushed):
        env.reset(seed=2)
        for _ in range(15):
            _, _, _, _, info = env.step(np.zeros(14, np.float32))
        xs.append(info["keypoints"])
        assert info["push_torque"][1] == (150.0 if env is pushed else 0.0)
    thorax_shift = xs[1][4, 0] - xs[0][4, 0]
    assert thorax_shift > 5.0  # bent to the person's left: image right


def test_render(tiny_model):
    env = gym.make("Puba-Track-v0", model_path=str(tiny_model), render_mode="rgb_array",
                   pushes=[{"joint": "waist_twist", "torque": 60, "start": 0, "end": 3}])
    env.reset(seed=0)
    env.step(np.zeros(14, np.float32))
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    assert frame.std() > 5
    assert env.metadata["render_fps"] == 50


@settings(max_examples=30, deadline=None)
@given(arrays(np.float64, (5, 14), elements=st.floats(-1e12, 1e12, allow_nan=False)))
def test_any_finite_action_gives_finite_observations(actions):
    env = _HYP_ENV["env"]
    env.reset(seed=0)
    for a in actions:
        obs, r, term, trunc, info = env.step(a.astype(np.float32))
        assert np.isfinite(obs).all() and np.isfinite(r)
        if term:
            break


_HYP_ENV: dict = {}


@pytest.fixture(autouse=True, scope="module")
def _hyp_env(tiny_model):
    _HYP_ENV["env"] = gym.make("Puba-Reach-v0", model_path=str(tiny_model))
    yield
    _HYP_ENV.clear()


def test_goal_env_with_her(tiny_model, tmp_path):
    from stable_baselines3 import SAC, HerReplayBuffer
    env = gym.make("Puba-Reach-v0", model_path=str(tiny_model), goal_obs=True)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (52,)  # the goal is only in desired_goal
    np.testing.assert_allclose(obs["achieved_goal"] * 128 + 128,
                               info["keypoints"][[R_WRIST, L_WRIST]].reshape(4), atol=1e-3)
    with pytest.raises(ValueError, match="Reach"):
        gym.make("Puba-Track-v0", model_path=str(tiny_model), goal_obs=True)
    _, r, _, _, info = env.step(np.zeros(14, np.float32))
    obs = env.unwrapped._obs()
    again = env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert again == r  # exactly: HER's relabelled rewards are the env's own
    assert r == pytest.approx(sum(info[k] for k in TERMS), abs=1e-12)
    batch = env.unwrapped.compute_reward(np.stack([obs["achieved_goal"]] * 3),
                                         np.stack([obs["desired_goal"]] * 3), [info] * 3)
    np.testing.assert_array_equal(batch, r)
    assert pickle.loads(pickle.dumps(env.unwrapped)).goal_obs
    with pytest.raises(ValueError, match="copy_info_dict"):
        env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future",
                                      "copy_info_dict": True},
                learning_starts=100, batch_size=32, policy_kwargs={"net_arch": [32, 32]},
                seed=0, verbose=0)
    model.learn(300)
    assert model.replay_buffer.size() > 0


def test_joint_angle_estimate_on_the_learned_model(tiny_model, agent):
    """Fed the keypoints of a physically simulated motion, the 2D-IK estimate fits them."""
    from puba_env.simulation import Simulator
    env = gym.make("Puba-Reach-v0", model_path=str(tiny_model))
    env.reset(seed=1)
    core = env.unwrapped.core
    np.testing.assert_allclose(agent.keypoints(core.joint_angles(0)), core.x[0], atol=0.05)
    q0 = core.q_estimate[0].copy()
    torques = np.tile(0.1 * agent.torque_limit, (10, 1))
    qs, _ = Simulator(agent).simulate(q0, np.zeros(14), torques)
    for q in qs[1:]:
        core.x[0] = agent.keypoints(q)
        fit = agent.keypoints(core.joint_angles(0))
        assert np.abs(fit - core.x[0]).max() < 1.0
