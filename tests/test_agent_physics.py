import numpy as np
import pytest

from puba_env.agent import ProxyAgent
from puba_env.inverse_dynamics import inverse_dynamics
from puba_env.simulation import Simulator
from puba_env.skeleton import KEYPOINT_INDEX


def smooth_trajectory(agent, T=60, seed=0, amplitude=0.2):
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 50.0
    mid = (agent.lower + agent.upper) / 2
    amp = (agent.upper - agent.lower) * amplitude
    freq = rng.uniform(0.2, 0.5, agent.num_dofs)
    phase = rng.uniform(0, 2 * np.pi, agent.num_dofs)
    return mid + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)


def test_dofs_masses_and_limits(agent):
    assert agent.num_dofs == 14
    assert agent.dof_names[:3] == ("waist_flex", "waist_lateral", "waist_twist")
    # Winter fractions of 70 kg above the pelvis: 0.355 + 0.081 + 2 * (0.028 + 0.016 + 0.006).
    assert agent.total_mass == pytest.approx(70 * (0.355 + 0.081 + 2 * 0.05), rel=1e-3)
    el = agent.dofs[agent.dof_index("l_elbow")]
    assert np.degrees(el.range_rad) == pytest.approx((0.0, 150.0))
    sh = agent.dofs[agent.dof_index("r_shoulder_flex")]
    assert np.degrees(sh.range_rad) == pytest.approx((-60.0, 180.0))
    assert np.all(agent.torque_limit > 0)
    with pytest.raises(KeyError):
        agent.dof_index("tail")


def test_segment_lengths_follow_h36m(agent):
    p = agent.landmarks(np.zeros(agent.num_dofs))
    k = KEYPOINT_INDEX
    dist = lambda a, b: np.linalg.norm(p[k[a]] - p[k[b]]) * 1000  # noqa: E731
    assert dist("hip", "spine") == pytest.approx(233.5, abs=0.5)
    assert dist("spine", "thorax") == pytest.approx(257.1, abs=0.5)
    assert dist("thorax", "nose") == pytest.approx(121.1, abs=2)
    assert dist("nose", "head") == pytest.approx(115.0, abs=2)
    assert dist("thorax", "l_shoulder") == pytest.approx(151.0, abs=0.5)
    assert dist("l_shoulder", "l_elbow") == pytest.approx(278.9, abs=0.5)
    assert dist("r_elbow", "r_wrist") == pytest.approx(251.7, abs=0.5)
    # The nose lies in front of the head axis (towards the camera, -y).
    assert p[k["nose"], 1] < p[k["head"], 1] - 0.03


def test_batched_fk_matches_single_frames(agent):
    q = smooth_trajectory(agent, T=8)
    batched = agent.keypoints(q.reshape(2, 4, -1))
    assert batched.shape == (2, 4, 13, 2)
    single = np.stack([agent.keypoints(qi) for qi in q])
    np.testing.assert_allclose(batched.reshape(8, 13, 2), single)
    with pytest.raises(ValueError):
        agent.landmarks(np.zeros(13))
    with pytest.raises(ValueError):
        agent.landmarks(np.full(14, np.nan))


def test_inverse_dynamics_replays_exactly(agent):
    sim = Simulator(agent)
    q = smooth_trajectory(agent, T=60)
    idyn = inverse_dynamics(agent, q)
    assert not idyn.saturated.any()
    assert idyn.torque.shape == (58, 14)
    qs, _ = sim.simulate(idyn.qpos[0], idyn.qvel[0], idyn.torque[:50])
    assert np.abs(qs - idyn.qpos[:51]).max() < 1e-6
    # The replayed keypoints agree to well below a pixel too.
    assert np.abs(agent.keypoints(qs) - agent.keypoints(idyn.qpos[:51])).max() < 1e-4


def test_inverse_dynamics_flags_saturation(agent):
    q = smooth_trajectory(agent, T=30, amplitude=0.3)
    q *= 1.0
    fast = q[::6]  # the same path five times faster needs far more torque
    fast = np.concatenate([fast, fast[::-1]])
    idyn = inverse_dynamics(agent, fast)
    assert idyn.saturated.any()
    with pytest.raises(ValueError):
        inverse_dynamics(agent, q[:2])


def test_batched_simulation_equals_single_runs(agent):
    sim = Simulator(agent, nthread=2)
    rng = np.random.default_rng(3)
    B, T = 6, 20
    q0 = rng.uniform(agent.lower, agent.upper, (B, 14)) * 0.5
    tau = rng.normal(0, 0.3, (B, T, 14)) * agent.torque_limit
    qs, vs = sim.simulate(q0, np.zeros((B, 14)), tau)
    assert qs.shape == (B, T + 1, 14)
    for b in range(B):
        qb, vb = sim.simulate(q0[b], np.zeros(14), tau[b])
        np.testing.assert_allclose(qb, qs[b], atol=1e-12)
    with pytest.raises(ValueError):
        sim.simulate(q0, np.zeros((B, 14)), tau[:, :, :3])
    bad = tau.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        sim.simulate(q0, np.zeros((B, 14)), bad)


def test_no_joint_range_or_torque_violation_under_adversarial_torques(agent):
    sim = Simulator(agent, nthread=2)
    rng = np.random.default_rng(4)
    B, T = 200, 150
    q0 = rng.uniform(agent.lower, agent.upper, (B, 14))
    # Bang-bang torques at up to 3x the limit, switching at random intervals.
    hold = rng.integers(1, 25, (B, 1, 1))
    signs = rng.choice([-3.0, 3.0], (B, T, 14))
    idx = (np.arange(T)[None, :, None] // hold) * hold
    tau = np.take_along_axis(signs, np.broadcast_to(idx, signs.shape), axis=1) * agent.torque_limit
    qs, vs = sim.simulate(q0, np.zeros((B, 14)), tau)
    assert np.all(np.isfinite(qs)) and np.all(np.isfinite(vs))
    assert np.all(qs >= agent.lower) and np.all(qs <= agent.upper)
    # Torques beyond the limit act exactly like torques at the limit.
    clipped = np.clip(tau, -agent.torque_limit, agent.torque_limit)
    qc, _ = sim.simulate(q0[:20], np.zeros((20, 14)), clipped[:20])
    np.testing.assert_allclose(qc, qs[:20], atol=1e-12)


def test_zero_torque_keeps_torso_up_and_drops_arms(agent):
    sim = Simulator(agent)
    q0 = agent.rest_qpos()
    q0[agent.dof_index("l_shoulder_abd")] = np.radians(90)
    qs, _ = sim.simulate(q0, np.zeros(14), np.zeros((25, 14)))
    px = agent.keypoints(qs)
    k = KEYPOINT_INDEX
    assert px[-1, k["l_wrist"], 1] - px[0, k["l_wrist"], 1] > 30  # the raised arm falls
    assert abs(px[-1, k["head"], 1] - px[0, k["head"], 1]) < 5  # the head stays up


def test_bad_model_file_is_reported(tmp_path):
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ValueError, match="broken.xml"):
        ProxyAgent(bad)
