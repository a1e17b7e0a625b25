import gymnasium as gym
import numpy as np
import pytest

import puba_env  # noqa: F401
from puba_env.skeleton import KEYPOINT_INDEX
from puba_env.wrappers import ImageSpacePush, ImpulsePush, PassiveMode, RandomPushes


def run(env, seed=2, steps=20, actions=None):
    env.reset(seed=seed)
    infos = []
    for t in range(steps):
        a = np.zeros(14, np.float32) if actions is None else actions[t]
        *_, info = env.step(a)
        infos.append(info)
    return infos


def test_impulse_push_wrapper_matches_constructor_kwarg():
    base = dict(dynamics="mujoco")
    w = ImpulsePush(gym.make("Puba-Reach-v0", **base), joint="waist_lateral", torque=-150.0,
                    start=3, end=10)
    k = gym.make("Puba-Reach-v0", pushes=[{"joint": "waist_lateral", "torque": -150.0,
                                           "start": 3, "end": 10}], **base)
    calm = run(gym.make("Puba-Reach-v0", **base))
    a, b = run(w), run(k)
    for ia, ib in zip(a, b):
        np.testing.assert_array_equal(ia["keypoints"], ib["keypoints"])
    assert [i["push_torque"][1] for i in a[:12]] == [0.0] * 3 + [-150.0] * 7 + [0.0] * 2
    shift = a[-1]["keypoints"][KEYPOINT_INDEX["thorax"], 0] - calm[-1]["keypoints"][4, 0]
    assert shift < -5.0  # bent to the person's right: image left
    with pytest.raises(ValueError):
        ImpulsePush(gym.make("Puba-Reach-v0", **base), joint="nope", torque=1.0)


def test_random_pushes_are_seeded(tiny_model):
    make = lambda: RandomPushes(gym.make("Puba-Reach-v0", model_path=str(tiny_model)),  # noqa
                                prob=1.0, magnitude=(80, 100), duration=(4, 6), start=(2, 5))
    pa = np.array([i["push_torque"] for i in run(make(), seed=9)])
    pb = np.array([i["push_torque"] for i in run(make(), seed=9)])
    np.testing.assert_array_equal(pa, pb)
    active = np.abs(pa).sum(axis=1) > 0
    assert 4 <= active.sum() <= 6
    assert 80 <= np.abs(pa[active]).max() <= 100
    none = RandomPushes(gym.make("Puba-Reach-v0", model_path=str(tiny_model)), prob=0.0)
    assert all(not i["push_torque"].any() for i in run(none))


def test_passive_mode_ignores_the_policy(tiny_model):
    acts = np.random.default_rng(0).uniform(-1, 1, (20, 14)).astype(np.float32)
    a = run(PassiveMode(gym.make("Puba-Reach-v0", dynamics="mujoco")), actions=acts)
    b = run(gym.make("Puba-Reach-v0", dynamics="mujoco"))
    c = run(gym.make("Puba-Reach-v0", dynamics="mujoco", passive=True), actions=acts)
    for ia, ib, ic in zip(a, b, c):
        np.testing.assert_array_equal(ia["keypoints"], ib["keypoints"])
        np.testing.assert_array_equal(ic["keypoints"], ib["keypoints"])
    assert a[-1]["reward_ctrl"] == 0.0


def test_image_space_push_moves_the_hand_along_the_force():
    base = dict(dynamics="mujoco")
    calm = run(gym.make("Puba-Reach-v0", **base), steps=12)
    env = ImageSpacePush(gym.make("Puba-Reach-v0", render_mode="rgb_array", **base),
                         keypoint="l_wrist", force=(60.0, 0.0), start=2, end=10)
    pushed = run(env, steps=12)
    k = KEYPOINT_INDEX["l_wrist"]
    du = pushed[-1]["keypoints"][k, 0] - calm[-1]["keypoints"][k, 0]
    assert du > 5.0  # moved right in the image, as pushed
    tau = pushed[5]["push_torque"]
    left_arm = tau[6:10]
    assert np.abs(left_arm).sum() > 5 * np.abs(tau[10:]).sum()
    with pytest.raises(ValueError):
        ImageSpacePush(gym.make("Puba-Reach-v0", **base), keypoint="tail", force=(1, 0))
