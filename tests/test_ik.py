import numpy as np
import pytest

from puba_env.ik import InverseKinematics
from puba_env.skeleton import KEYPOINT_INDEX, L_WRIST, R_WRIST


@pytest.fixture(scope="module")
def ik(agent):
    return InverseKinematics(agent)


def test_random_reachable_poses_are_recovered(agent, ik):
    rng = np.random.default_rng(0)
    worst = 0.0
    for q in rng.uniform(agent.lower, agent.upper, size=(40, agent.num_dofs)):
        target = agent.landmarks(q)
        sol = ik.solve(target)
        err = np.linalg.norm(agent.landmarks(sol.qpos) - target, axis=1).max()
        worst = max(worst, err)
        assert np.all(sol.qpos >= agent.lower) and np.all(sol.qpos <= agent.upper)
    assert worst < 0.005


def test_sequence_is_continuous_and_accurate(agent, ik):
    t = np.arange(60) / 50
    q = agent.rest_qpos() + 0.5 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.linspace(0.2, 1, 14)
    q = agent.clip_qpos(q)
    res = ik.solve_sequence(agent.landmarks(q), q_init=q[0])
    assert res.error.max() < 0.001
    assert np.abs(np.diff(res.qpos, axis=0)).max() < 0.2


def test_unreachable_target_gives_nearest_pose(agent, ik):
    target = agent.landmarks(agent.rest_qpos())
    shoulder = target[KEYPOINT_INDEX["r_shoulder"]]
    direction = np.array([-1.0, -0.3, 0.4]) / np.linalg.norm([-1.0, -0.3, 0.4])
    target[R_WRIST] = shoulder + 3.0 * direction  # 3 m away
    w = np.zeros(13)
    w[R_WRIST] = 1.0
    sol = ik.solve(target, weights=w)
    dist = np.linalg.norm(agent.landmarks(sol.qpos)[R_WRIST] - target[R_WRIST])
    # Closer than a stretched arm alone could get (the torso leans in too) ...
    assert dist < 3.0 - (0.2789 + 0.2517) - 0.05
    # ... and no nearby pose inside the ranges gets closer.
    rng = np.random.default_rng(5)
    for _ in range(200):
        q = agent.clip_qpos(sol.qpos + rng.normal(0, 0.05, 14))
        assert np.linalg.norm(agent.landmarks(q)[R_WRIST] - target[R_WRIST]) >= dist - 1e-4


def test_restarts_stop_when_they_stop_helping(agent, monkeypatch):
    """Keypoints off the body's fixed pelvis: no pose reaches them and every restart ends in
    the same minimum. The restarts stop after `patience` that do not help, with the answer
    that trying them all gives."""
    from puba_env import ik as ik_module
    runs = []
    real = ik_module.minimize.least_squares
    monkeypatch.setattr(ik_module.minimize, "least_squares",
                        lambda *a, **kw: runs.append(1) or real(*a, **kw))
    px = agent.keypoints(agent.rest_qpos()) + [10.0, 0.0]  # the whole body 10 px aside
    results = {}
    for patience in (None, 4):
        runs.clear()
        solver = InverseKinematics(agent, restarts=20, patience=patience)
        results[patience] = (solver.solve_2d(px), len(runs))
    (full, n_full), (early, n_early) = results[None], results[4]
    assert n_full == 1 + 20 + 1 and n_early < 10
    assert abs(float(early.error) - float(full.error)) < 0.01 and float(full.error) > 2.0
    with pytest.raises(ValueError, match="patience"):
        InverseKinematics(agent, patience=0)


def test_2d_ik_with_depth_prior(agent, ik):
    rng = np.random.default_rng(2)
    for _ in range(8):
        q = agent.clip_qpos(agent.rest_qpos() + rng.normal(0, 0.3, 14))
        px = agent.keypoints(q)
        sol = ik.solve_2d(px)
        assert np.abs(agent.keypoints(sol.qpos) - px).max() < 2.0
    # A wrist depth pins the otherwise unobservable depth.
    q = agent.rest_qpos()
    q[agent.dof_index("r_shoulder_flex")] = np.radians(70)
    px = agent.keypoints(q)
    depths = np.full(13, np.nan)
    depths[R_WRIST] = agent.camera.depth(agent.landmarks(q)[R_WRIST])
    w = np.zeros(13)
    w[[R_WRIST, L_WRIST]] = 1.0
    sol = ik.solve_2d(px, weights=w, depths=depths)
    got = agent.landmarks(sol.qpos)[R_WRIST]
    np.testing.assert_allclose(got, agent.landmarks(q)[R_WRIST], atol=0.01)


def test_bad_ik_input(agent, ik):
    with pytest.raises(ValueError):
        ik.solve(np.zeros((12, 3)))
    with pytest.raises(ValueError):
        ik.solve(np.full((13, 3), np.nan))
    with pytest.raises(ValueError):
        ik.solve_2d(np.zeros((13, 3)))
    with pytest.raises(ValueError):
        ik.solve(np.zeros((13, 3)), weights=-np.ones(13))
