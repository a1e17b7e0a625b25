"""The Animator: one object stepping photo, fitted body, policy, dynamics and renderer."""

import numpy as np
import pytest

from puba_env.envs.core import Push
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.animator import Animator, Segment
from puba_render.demo_person import demo_person


class CountingPolicy:
    """Zero torque, counting calls and the episode step it was asked at."""

    def __init__(self):
        self.calls = 0

    def predict(self, obs, deterministic=True):
        self.calls += 1
        return np.zeros(14, np.float32), None


@pytest.fixture(scope="module")
def person():
    return demo_person(128)


def test_long_chained_plan_replans_every_50_steps(person, tiny_model):
    photo, kp = person
    policy = CountingPolicy()
    wr = kp[[K["r_wrist"], K["l_wrist"]]]
    plan = [Segment("reach", 70, wr + [[-10, -20], [10, -20]]), Segment("passive", 20),
            Segment("reach", 30, wr)]
    anim = Animator(photo, kp, plan, policy=policy, model_path=tiny_model)
    frames = list(anim.frames())
    anim.close()
    assert len(frames) == 121 and anim.step() is None
    assert [f.index for f in frames] == list(range(121))
    assert policy.calls == 100  # no policy during the passive segment
    # Episodes: 50 + 20 steps of the first reach, the passive segment, then the last reach.
    assert len(anim.episode_targets) == 4
    np.testing.assert_allclose(frames[0].photo_keypoints, kp, atol=1e-9)
    assert frames[75].segment.kind == "passive" and frames[-1].segment is plan[2]
    assert all(f.image.shape == photo.shape for f in frames)


def test_pushes_are_scheduled_in_global_steps(person, tiny_model):
    photo, kp = person
    push = Push({"waist_lateral": -250.0}, 55, 60)  # in the second episode
    anim = Animator(photo, kp, [Segment("passive", 70)], pushes=[push], model_path=tiny_model)
    anim.simulate()
    active = np.nonzero(np.abs(anim.push_torque).sum(axis=1))[0]
    np.testing.assert_array_equal(active, np.arange(56, 61))


def test_photo_less_animator_only_simulates(person, tiny_model):
    from puba_render.fit import identity_fit
    from puba_render.demo_person import rest_keypoints
    start = rest_keypoints()
    anim = Animator(None, start, [Segment("passive", 5)], fit=identity_fit(start),
                    model_path=tiny_model)
    assert anim.simulate().shape == (6, 13, 2)
    with pytest.raises(RuntimeError, match="no photo"):
        anim.step()


def test_targets_scale_with_the_photo_arm_length():
    from dataclasses import replace
    from puba_render.demo_person import rest_keypoints
    from puba_render.fit import identity_fit
    from puba_render.mapping import PoseMapping
    canon = rest_keypoints()
    photo = canon * 2.0  # photo px = 2 x canonical ...
    for name in ("r_elbow", "r_wrist"):  # ... and the right arm is 1.5 times the proxy's
        i = K[name]
        photo[i] = photo[K["r_shoulder"]] + 1.5 * (photo[i] - photo[K["r_shoulder"]])
    fit = replace(identity_fit(canon), photo_keypoints=photo, mapping=PoseMapping(0.5, 0.5, 0, 0))
    anim = Animator(None, photo, [Segment("passive", 1)], fit=fit)
    wr = photo[[K["r_wrist"], K["l_wrist"]]]
    got = anim.to_canonical_targets(wr + [[30.0, -60.0], [30.0, -60.0]])
    start = canon[[K["r_wrist"], K["l_wrist"]]]
    np.testing.assert_allclose(got[0] - start[0], np.array([30.0, -60.0]) * 0.5 / 1.5)
    np.testing.assert_allclose(got[1] - start[1], np.array([30.0, -60.0]) * 0.5)


def test_a_replan_carries_the_motion_on():
    """The re-plan every 50 steps restarts the episode from the pose reached *and its motion*:
    on MuJoCo physics, a body still swaying from a push moves as much in the step after the
    re-plan as in the step before it (it used to stop dead there). The push starts the
    dynamics of the body at rest at step 0, so the re-plan falls at step 50."""
    from puba_render.demo_person import rest_keypoints
    from puba_render.fit import identity_fit
    start = rest_keypoints()
    push = Push({"waist_lateral": -300.0}, 0, 6)
    anim = Animator(None, start, [Segment("passive", 60)], pushes=[push], dynamics="mujoco",
                    fit=identity_fit(start), smooth=False)
    x = anim.simulate()
    step = np.linalg.norm(np.diff(x, axis=0), axis=2).mean(axis=1)  # step t -> t + 1
    before, after = step[49], step[50]  # the steps into and out of the re-plan at 50
    assert before > 0.3  # the body moves there
    assert after == pytest.approx(before, rel=0.3)
