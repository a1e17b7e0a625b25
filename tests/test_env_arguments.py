"""Bad arguments fail where they are given, naming themselves; one horizon everywhere; the
observation bounds hold; the vector front-ends refuse what they cannot mean."""

import gymnasium as gym
import numpy as np
import pytest

import puba_env  # noqa: F401  (registers the envs)
from puba_env.envs.sb3_vec import PubaSB3VecEnv

BAD = (ValueError, TypeError)


@pytest.fixture
def kw(tiny_model):
    return {"model_path": str(tiny_model)}


@pytest.mark.parametrize("arg, value", [
    ("w_ctrl", float("nan")), ("w_task", float("inf")), ("w_upright", -0.01),
    ("w_alive", -1.0), ("w_task", "0.1"), ("fall_threshold_px", float("nan")),
    ("fall_threshold_px", -100.0), ("fall_threshold_px", 0.0),
    ("success_threshold_px", -1.0), ("horizon", -5), ("horizon", 0), ("horizon", 1.7),
    ("passive", "yes"), ("goal_obs", 1), ("pool_split", "val"), ("dynamics", "physics"),
    ("model_path", 5), ("num_threads", 0),
])
def test_constructor_argument_is_checked(arg, value, kw):
    with pytest.raises(BAD, match=arg):
        gym.make("Puba-Reach-v0", **kw, **{arg: value})


@pytest.mark.parametrize("spec, match", [
    ({"start": (30, 10)}, "random_push start"), ({"joints": []}, "joints"),
    ({"prob": 1.5}, "random_push prob"), ({"magnitude": (100, 50)}, "magnitude"),
    ({"duration": (0, 5)}, "duration"), ({"duration": (2.5, 5)}, "duration"),
    ({"joints": ["elbow"]}, "unknown joint 'elbow'"), ({"strength": 3}, "unknown"),
])
def test_random_push_is_checked(spec, match, kw):
    with pytest.raises(BAD, match=match):
        gym.make("Puba-Track-v0", **kw, random_push=spec)


@pytest.mark.parametrize("pushes, match", [
    (5, "pushes must be a list"), ({"joint": "waist_flex"}, "pushes must be a list"),
    ([{"joint": "waist_flex", "start": 1, "end": 3}], "no 'torque'"),
    ([{"joint": "waist_flex", "torque": 10, "start": 1.7, "end": 3}], "push start"),
    ([{"joint": "waist_flex", "torque": 10, "start": 5, "end": 5}], "push end"),
    ([{"joint": "waist_flex", "torque": float("nan"), "start": 1, "end": 3}], "torque"),
    ([{"joint": "hip", "torque": 10, "start": 1, "end": 3}], "unknown joint"),
    ([{"joints": {}, "start": 1, "end": 3}], "joints"),
    ([{"joint": "waist_flex", "torque": 10, "end": 3}], "'start'"),
    (["waist_flex"], "a push must be a dict"),
])
def test_pushes_are_checked(pushes, match, kw):
    with pytest.raises(BAD, match=match):
        gym.make("Puba-Reach-v0", **kw, pushes=pushes)


def test_reset_options_are_checked(kw):
    env = gym.make("Puba-Reach-v0", **kw)
    _, info = env.reset(seed=0)
    kp = info["keypoints"].astype(np.float64)
    cases = [
        ({"targets": [[1e6, 100.0], [100.0, 100.0]]}, "outside"),
        ({"targets": [[np.nan, 100.0], [100.0, 100.0]]}, "NaN"),
        ({"targets": [[100.0, 100.0]]}, "shape"),
        ({"keypoints": np.full((13, 2), 128.0)}, "not a body pose"),
        ({"keypoints": kp[:12]}, "shape"),
        ({"keypoints": kp + 300}, "outside"),
        ({"pushes": [{"joint": "waist_flex", "start": 1, "end": 3}]}, "torque"),
        ({"pushes": 3}, "pushes"),
        ({"push": []}, "unknown reset options"),
        ({"offsets": np.zeros((13, 2))}, "needs 'keypoints'"),
        ({"keypoints": kp, "offsets": np.zeros((12, 2))}, "shape"),
        ({"keypoints": kp, "offsets": np.full((13, 2), np.nan)}, "finite"),
        ({"keypoints": kp, "offsets": np.full((13, 2), 100.0)}, "in one step"),
        ({"qpos": np.zeros(13)}, "14 finite joint angles"),
        ({"qpos": np.full(14, np.nan)}, "14 finite joint angles"),
        ({"qpos": np.full(14, 5.0)}, "outside its range"),
        ({"qvel": np.zeros(14)}, "needs 'qpos'"),
        ({"qpos": np.zeros(14), "qvel": np.full(14, 80.0)}, "at most"),
        ({"keypoints": kp, "offsets": np.zeros((13, 2)), "qpos": np.zeros(14)}, "need 'qvel'"),
        ({"continue": 1}, "True or False"),
        ({"continue": True, "keypoints": kp}, "cannot be given with keypoints"),
        ({"continue": True, "qpos": np.zeros(14), "qvel": np.zeros(14)}, "with qpos, qvel"),
    ]
    for options, match in cases:
        with pytest.raises(BAD, match=match):
            env.reset(options=options)
    with pytest.raises(BAD, match="options must be a dict"):
        env.unwrapped.reset(options=[("targets", None)])
    # A refused reset changes nothing: the env goes on from where it was.
    before = env.unwrapped.core.x.copy()
    with pytest.raises(BAD):
        env.reset(options={"keypoints": kp, "targets": [[1e6, 0.0], [0.0, 0.0]]})
    np.testing.assert_array_equal(env.unwrapped.core.x, before)
    with pytest.raises(BAD, match="has not been reset yet"):
        gym.make("Puba-Reach-v0", **kw).reset(options={"continue": True})


def test_track_targets_are_checked(kw):
    env = gym.make("Puba-Track-v0", **kw)
    _, info = env.reset(seed=0)
    path = np.repeat(info["targets"][None].astype(np.float64), 51, axis=0)
    env.reset(options={"targets": path})
    path[30, 1] = [-5.0, 10.0]
    with pytest.raises(ValueError, match="outside"):
        env.reset(options={"targets": path})
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"targets": path[:20]})


def test_vector_reset_mask_and_seeds_are_checked(kw):
    venv = gym.make_vec("Puba-Reach-v0", num_envs=6, vectorization_mode="vector_entry_point",
                        **kw)
    venv.reset(seed=0)
    with pytest.raises(TypeError, match="reset_mask"):
        venv.reset(options={"reset_mask": [0, 5]})  # indices, not a mask: refused
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.ones(4, bool)})
    with pytest.raises(ValueError, match="seeds"):
        venv.reset(seed=[1, 2])
    with pytest.raises(TypeError, match="seed"):
        venv.reset(seed=1.5)
    before, _ = venv.reset(seed=0)
    mask = np.zeros(6, bool)
    mask[[0, 5]] = True
    after, _ = venv.reset(seed=10, options={"reset_mask": mask})
    np.testing.assert_array_equal(after[1:5], before[1:5])
    assert not np.array_equal(after[0], before[0]) and not np.array_equal(after[5], before[5])


def test_sb3_step_before_reset_is_refused(kw):
    venv = PubaSB3VecEnv("Puba-Reach-v0", num_envs=2, **kw)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 14), np.float32))
    venv.reset()
    venv.step(np.zeros((2, 14), np.float32))


@pytest.mark.parametrize("make", ["vector", "sb3"])
def test_horizon_and_max_episode_steps_must_agree(make, kw):
    with pytest.raises(ValueError, match="horizon=60 differs from max_episode_steps=120"):
        if make == "vector":
            gym.make_vec("Puba-Track-v0", num_envs=2, vectorization_mode="vector_entry_point",
                         max_episode_steps=120, horizon=60, **kw)
        else:
            PubaSB3VecEnv("Puba-Track-v0", num_envs=2, max_episode_steps=120, horizon=60, **kw)
    venv = PubaSB3VecEnv("Puba-Track-v0", num_envs=2, max_episode_steps=120, **kw)
    assert venv.core.config.horizon == 120


def test_long_episodes_keep_moving_targets_and_ending_pushes(kw):
    """gym.make(max_episode_steps=120): Track's targets move after step 50, a push that
    ends after step 50 ends, and a vector env of the same length sees the same targets."""
    push = {"joint": "waist_lateral", "torque": -2.0, "start": 45, "end": 60}
    args = dict(pushes=[push], fall_threshold_px=250.0, **kw)  # the toy model must not fall
    env = gym.make("Puba-Track-v0", max_episode_steps=120, **args)
    venv = gym.make_vec("Puba-Track-v0", num_envs=1, vectorization_mode="vector_entry_point",
                        max_episode_steps=120, **args)
    _, info = env.reset(seed=3)
    venv.reset(seed=3)
    targets, pushes, steps = [info["targets"]], [], 0
    for t in range(120):
        _, _, term, trunc, info = env.step(np.zeros(14, np.float32))
        vinfo = venv.step(np.zeros((1, 14), np.float32))[-1]
        targets.append(info["targets"])
        pushes.append(np.abs(info["push_torque"]).sum())
        np.testing.assert_array_equal(info["targets"], vinfo["targets"][0])
        steps += 1
        if term or trunc:
            break
    assert trunc and steps == 120, steps
    targets = np.asarray(targets)
    moves = np.abs(np.diff(targets[50:], axis=0)).sum(axis=(1, 2))
    assert (moves > 0).mean() > 0.5  # the trajectory goes on (back along itself)
    np.testing.assert_array_equal(targets[51:101], targets[49::-1])
    active = np.flatnonzero(np.asarray(pushes) > 0)
    assert active.min() == 45 and active.max() == 59  # steps 45 .. 59, then it ends


@pytest.mark.parametrize("env_id", ["Puba-Reach-v0", "Puba-Track-v0"])
@pytest.mark.parametrize("dynamics", ["learned", "mujoco"])
def test_observations_stay_inside_finite_bounds(env_id, dynamics, kw):
    """Bang-bang torques, pushes and start poses at the image edge: every observation is
    inside the (finite) observation space."""
    kwargs = dict(kw) if dynamics == "learned" else {"dynamics": "mujoco"}
    env = gym.make(env_id, random_push={"prob": 1.0, "magnitude": (200, 300)}, **kwargs)
    space = env.observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    rng = np.random.default_rng(0)
    for episode in range(4 if dynamics == "learned" else 2):
        options = None
        if episode == 1:
            _, info = env.reset(seed=episode)
            kp = info["keypoints"].astype(np.float64)
            kp[:, 0] += 255.0 - kp[:, 0].max()  # the body touches the image's right edge
            targets = [[0.0, 0.0], [255.0, 255.0]] if "Reach" in env_id else None
            options = {"keypoints": kp, **({"targets": targets} if targets else {})}
        if options is not None and dynamics == "mujoco":
            # The fixed pelvis cannot follow: the nearest pose starts, with a warning.
            with pytest.warns(RuntimeWarning, match="cannot take the start keypoints"):
                obs, _ = env.reset(seed=episode, options=options)
        else:
            obs, _ = env.reset(seed=episode, options=options)
        assert space.contains(obs)
        for _ in range(50):
            a = np.sign(rng.normal(size=14)).astype(np.float32)
            obs, _, term, trunc, _ = env.step(a)
            assert space.contains(obs), (obs < space.low) | (obs > space.high)
            if term or trunc:
                break


def test_autoreset_modes(kw):
    """same_step resets in the step that ends an episode and hands over its last observation;
    disabled leaves resets to the caller; NEXT_STEP stays the default."""
    from gymnasium.vector import AutoresetMode
    make = lambda mode: gym.make_vec("Puba-Reach-v0", num_envs=3, max_episode_steps=5,  # noqa
                                     vectorization_mode="vector_entry_point",
                                     autoreset_mode=mode, **kw)
    assert make("next_step").autoreset_mode == AutoresetMode.NEXT_STEP
    with pytest.raises(ValueError, match="autoreset_mode"):
        make("sometimes")
    same, nxt = make("same_step"), make(AutoresetMode.NEXT_STEP)
    same.reset(seed=0)
    nxt.reset(seed=0)
    zero = np.zeros((3, 14), np.float32)
    for _ in range(5):
        so, sr, st, strunc, sinfo = same.step(zero)
        no, nr, nt, ntrunc, ninfo = nxt.step(zero)
    assert strunc.all() and ntrunc.all()
    np.testing.assert_array_equal(np.stack(sinfo["final_obs"]), no)  # the last observation
    np.testing.assert_array_equal(sinfo["final_info"]["task_error_px"], ninfo["task_error_px"])
    assert sinfo["_final_obs"].all() and (sinfo["step"] == 0).all()  # already reset
    no, nr, nt, ntrunc, _ = nxt.step(zero)  # NEXT_STEP resets now
    np.testing.assert_array_equal(no, so)
    off = make("disabled")
    off.reset(seed=0)
    for _ in range(7):
        _, _, _, trunc, info = off.step(zero)
    assert (info["step"] == 7).all()  # nobody reset them


def test_single_env_info_values_are_numpy(kw):
    env = gym.make("Puba-Reach-v0", **kw)
    _, info = env.reset(seed=0)
    _, _, _, _, info2 = env.step(np.zeros(14, np.float32))
    for i in (info, info2):
        for k, val in i.items():
            assert hasattr(val, "dtype"), k


@pytest.mark.parametrize("dynamics", ["learned", "mujoco"])
def test_a_start_in_motion_moves_on(dynamics, tiny_model):
    """reset(options={"keypoints", "offsets"}) starts a body that is moving: on MuJoCo the
    first zero-torque step goes on by about the given offsets; at rest it barely moves."""
    kw = {"model_path": str(tiny_model)} if dynamics == "learned" else {}
    env = gym.make("Puba-Reach-v0", dynamics=dynamics, **kw)
    part = env.unwrapped.core.part
    speed = np.abs(part.dx).max(axis=(1, 2))
    k = int(np.argsort(speed)[int(0.95 * len(speed))])  # a brisk state of the pool
    x0, dx0 = part.keypoints[k].astype(np.float64), part.dx[k].astype(np.float64)
    first = {}
    for name, opts in (("rest", {"keypoints": x0}), ("moving", {"keypoints": x0, "offsets": dx0})):
        _, info = env.reset(seed=0, options=opts)
        start = info["keypoints"]
        _, _, _, _, info = env.step(np.zeros(14, np.float32))
        first[name] = info["keypoints"] - start
    if dynamics == "mujoco":
        assert np.abs(first["moving"] - dx0).mean() < 0.25 * np.abs(dx0).mean()
        assert np.abs(first["rest"]).mean() < 0.25 * np.abs(dx0).mean()
    else:  # the tiny model is not accurate, but it is told the start moves
        assert not np.allclose(first["moving"], first["rest"])


@pytest.mark.parametrize("dynamics", ["learned", "mujoco"])
def test_a_start_given_as_a_3d_pose(dynamics):
    """reset(options={"qpos", "qvel"}) starts from that body pose: the keypoints are its
    projection, and joint velocities set the start's offsets."""
    env = gym.make("Puba-Reach-v0", dynamics=dynamics)
    agent = env.unwrapped.core.agent
    q = agent.rest_qpos().copy()
    q[agent.dof_index("r_shoulder_flex")] = 0.8
    q[agent.dof_index("r_elbow")] = 0.5
    _, info = env.reset(seed=0, options={"qpos": q})
    np.testing.assert_allclose(info["keypoints"], agent.keypoints(q), atol=1e-4)
    assert np.allclose(env.unwrapped.core.dx, 0.0)
    qd = np.zeros(14)
    qd[agent.dof_index("r_elbow")] = 2.0
    env.reset(seed=0, options={"qpos": q, "qvel": qd})
    expect = agent.keypoints(q) - agent.keypoints(q - qd * agent.dt)
    np.testing.assert_allclose(env.unwrapped.core.dx, expect[None], atol=1e-4)
    assert np.abs(expect).max() > 0.5


def test_a_reset_from_body_state_goes_on_as_if_uninterrupted():
    """On MuJoCo, `body_state` handed back to reset continues the motion exactly (what the
    animator's re-plans do)."""
    a = gym.make("Puba-Reach-v0", dynamics="mujoco", passive=True)
    b = gym.make("Puba-Reach-v0", dynamics="mujoco", passive=True)
    a.reset(seed=3)
    b.reset(seed=3)
    zero = np.zeros(14, np.float32)
    for _ in range(5):
        a.step(zero)
        b.step(zero)
    core = b.unwrapped.core
    assert core.backend.reads_pose
    q, qd = core.body_state(0)
    assert np.abs(qd).max() > 0.01  # it is moving
    b.reset(seed=4, options={"keypoints": core.x[0].copy(), "offsets": core.dx[0].copy(),
                             "qpos": q, "qvel": qd})
    for _ in range(3):
        _, _, _, _, ia = a.step(zero)
        _, _, _, _, ib = b.step(zero)
    np.testing.assert_allclose(ib["keypoints"], ia["keypoints"], atol=1e-3)


@pytest.mark.parametrize("dynamics", ["learned", "mujoco"])
def test_episodes_chained_by_continue_are_one_motion(dynamics):
    """Reset option `continue` keeps the whole dynamics state (the learned model's hidden
    state, MuJoCo's bodies): four chained 25-step episodes of a policy are its one 100-step
    episode, step for step, while the targets and the step count start anew."""
    import puba_agents
    policy = puba_agents.pretrained("Puba-Reach-v0")
    long = gym.make("Puba-Reach-v0", dynamics=dynamics, horizon=100, max_episode_steps=100)
    short = gym.make("Puba-Reach-v0", dynamics=dynamics, horizon=25, max_episode_steps=25)
    obs_l, _ = long.reset(seed=5)
    obs_s, info = short.reset(seed=5)
    targets = info["targets"].astype(np.float64)
    long.reset(seed=5, options={"targets": targets})
    kl, ks = [], []
    for t in range(100):
        if t and t % 25 == 0:
            obs_s, info = short.reset(seed=t, options={"continue": True, "targets": targets})
            assert info["step"] == 0
        obs_l, *_, il = long.step(policy.predict(obs_l, deterministic=True)[0])
        obs_s, _, _, trunc, i_s = short.step(policy.predict(obs_s, deterministic=True)[0])
        kl.append(il["keypoints"])
        ks.append(i_s["keypoints"])
        assert trunc == (t % 25 == 24)
    np.testing.assert_allclose(np.array(ks), np.array(kl), atol=1e-3)
    assert np.abs(np.array(kl)[-1] - np.array(kl)[0]).max() > 0.5  # the policy moved it


def test_mujoco_says_when_the_body_cannot_take_the_start_keypoints():
    """MuJoCo's body starts from the nearest pose it can take; keypoints it cannot take (here
    the whole body 10 px off its fixed pelvis) are not met silently."""
    import warnings
    env = gym.make("Puba-Reach-v0", dynamics="mujoco")
    _, info = env.reset(seed=0)
    kp = info["keypoints"].astype(np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=1, options={"keypoints": kp})  # a pose it can take: no warning
    with pytest.warns(RuntimeWarning, match=r"misses r_hip by 10\.0 px"):
        _, info = env.reset(seed=1, options={"keypoints": kp + [10.0, 0.0]})
    assert np.abs(info["keypoints"][0] - kp[0]).max() < 0.5  # where the body starts
