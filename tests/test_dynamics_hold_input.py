"""Models whose torque embedding also reads the start's holding torque (`hold_input`):
gaining the input keeps a trained model's function, every inference route agrees, and the
envs feed them the start pose (lifted by IK when a start comes as keypoints only)."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

from puba_env.dynamics.model import ModelConfig, rollout_loss, with_hold_input
from puba_env.inverse_dynamics import holding_torque, holding_torques, inverse_dynamics


def test_holding_torques_are_inverse_dynamics_of_a_still_pose(agent):
    rng = np.random.default_rng(0)
    q = agent.lower + (agent.upper - agent.lower) * rng.uniform(0, 1, (20, agent.num_dofs))
    want = np.stack([inverse_dynamics(agent, np.stack([p, p, p])).torque[0] for p in q])
    np.testing.assert_allclose(holding_torques(agent, q), want, atol=1e-9)
    np.testing.assert_allclose(holding_torque(agent, q[3]), want[3], atol=1e-9)


@pytest.fixture(scope="module")
def hold_model(toy_flat_model):
    from puba_env.dynamics.train import TrainConfig, train
    from puba_env.npz_mirror import read_fresh
    tmp, base, flat = toy_flat_model
    logs: list[str] = []
    train(TrainConfig(out=str(tmp / "hold"), hold_input=True, init=str(flat), hold_share=0.3,
                      hold_weight=5.0, **base), log=logs.append)
    assert any("holding torque" in m for m in logs)
    assert read_fresh(tmp / "hold" / "best.pt") is not None  # training wrote its mirror
    return flat, tmp / "hold" / "best.pt"


def _inputs(agent, B=3, T=8, seed=0):
    rng = np.random.default_rng(seed)
    q = agent.lower + (agent.upper - agent.lower) * rng.uniform(0.3, 0.7, (B, agent.num_dofs))
    x0 = agent.keypoints(q)
    return x0, rng.normal(0, 0.3, x0.shape), rng.normal(0, 5, (B, T, agent.num_dofs)), q, \
        np.zeros_like(q)


def test_gaining_the_input_keeps_the_function_and_it_learns(hold_model, agent):
    from puba_env.dynamics.checkpoint import load_checkpoint
    flat = load_checkpoint(hold_model[0]).model.double()
    hold = with_hold_input(copy.deepcopy(flat))
    assert hold.config.hold_input and not flat.config.hold_input
    x0, dx0, a, q, qd = (torch.as_tensor(v) for v in _inputs(agent))
    with torch.no_grad():
        assert torch.equal(flat.rollout(x0, dx0, a)[0], hold.rollout(x0, dx0, a, q, qd)[0])
    xa, _ = flat.rollout(x0, dx0, a)
    x = torch.cat([x0[:, None], xa.detach() + 1.0], dim=1)
    dx = torch.cat([dx0[:, None], x[:, 1:] - x[:, :-1]], dim=1)
    loss, _ = rollout_loss(hold, x, dx, a, qpos0=q, qvel0=qd)
    loss.backward()
    assert float(hold.fc_r.weight.grad.abs().sum()) > 0
    with torch.no_grad():  # once it carries weight, another pose behind the keypoints differs
        hold.fc_r.weight.fill_(0.05)
        assert float((hold.rollout(x0, dx0, a, q + 0.3, qd)[0]
                      - hold.rollout(x0, dx0, a, q, qd)[0]).abs().max()) > 1e-3
    with pytest.raises(ValueError, match="holds the start pose"):
        hold.rollout(x0, dx0, a)
    with pytest.raises(ValueError, match="one-layer GRU"):
        ModelConfig(hold_input=True, num_layers=2)


def test_trained_hold_model_routes_agree_and_envs_feed_it(hold_model, agent):
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.inference import DynamicsModel
    path = hold_model[1]
    ck = load_checkpoint(path)
    assert ck.config.hold_input and float(ck.model.fc_r.weight.detach().abs().max()) > 0
    x0, dx0, a, q, qd = _inputs(agent, seed=3)
    with torch.no_grad():
        ref, _ = ck.model.double().rollout(*(torch.as_tensor(v) for v in (x0, dx0, a, q, qd)))
    for backend in ("numba", "numpy", "torch"):
        m = DynamicsModel.load(path, dtype=np.float64, backend=backend)
        assert m.needs_pose and m.hidden_shape == (16 + 8,)
        np.testing.assert_allclose(m.rollout(x0, dx0, a, q, qd)[0], ref.numpy(), atol=1e-8)
        with pytest.raises(ValueError, match="holds the start pose"):
            m.initial_hidden(x0, dx0)
    env = gym.make("Puba-Reach-v0", model_path=str(path))
    core = env.unwrapped.core
    assert core.backend.reads_pose
    env.reset(seed=0)  # a pool start: its own pose
    m = core.backend.model
    np.testing.assert_allclose(core.backend.h[:1], m.initial_hidden(
        core.x[:1], core.dx[:1], core.q_estimate[:1], np.zeros((1, 14))), atol=1e-5)
    x = core.x[0].copy()
    env.reset(seed=1, options={"keypoints": x})  # keypoints only: the pose lifted by IK
    assert np.isfinite(core.backend.h).all()
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    assert np.isfinite(obs).all()
    env.close()


def test_each_start_poses_holding_torque_is_worked_out_once(hold_model, agent, monkeypatch):
    """Envs restart from the same pool poses again and again; a model remembers each pose's
    holding torque, and what it remembers is what it would compute (whatever the order of
    the batch, and after its memory fills and starts over)."""
    import puba_env.inverse_dynamics as inverse_dynamics
    from puba_env.dynamics import inference
    real, rows = inverse_dynamics.holding_torques, []
    monkeypatch.setattr(inverse_dynamics, "holding_torques",
                        lambda ag, q: rows.append(len(q)) or real(ag, q))
    x0, dx0, _, q, qd = _inputs(agent, B=6, seed=4)
    m = inference.DynamicsModel.load(hold_model[1], dtype=np.float64)
    first = m.initial_hidden(x0, dx0, q, qd)
    assert rows == [6]
    order = np.array([5, 0, 3, 3, 1, 2])
    again = m.initial_hidden(x0[order], dx0[order], q[order], qd[order])
    assert rows == [6]  # nothing recomputed
    np.testing.assert_array_equal(again, first[order])
    monkeypatch.setattr(inference, "HOLD_CACHE_POSES", 4)
    small = inference.DynamicsModel.load(hold_model[1], dtype=np.float64)
    # (other batch sizes: BLAS may sum in another order)
    np.testing.assert_allclose(small.initial_hidden(x0[:3], dx0[:3], q[:3], qd[:3]), first[:3],
                               atol=1e-12, rtol=0)
    np.testing.assert_allclose(small.initial_hidden(x0, dx0, q, qd), first, atol=1e-12, rtol=0)
    assert rows[-2:] == [3, 3] and len(small._hold_cache) == 3  # full: started over
    # Other poses, other torques: the memory is keyed by the pose itself.
    assert np.abs(small.initial_hidden(x0, dx0, q + 0.05, qd) - first).max() > 1e-6


def test_still_windows_are_what_physics_does(agent, tmp_path):
    from puba_env.dataset import load_dataset
    from puba_env.dynamics.toydata import make_toy_dataset
    from puba_env.dynamics.train import Windows, frame_tensors, still_windows
    from puba_env.simulation import Simulator
    ds = load_dataset(make_toy_dataset(tmp_path / "data", episodes=6, length=30, seed=1))
    w = Windows(frame_tensors(ds), ds.window_starts(10, "train", None), 10)
    batch = w.batch(torch.arange(min(len(w), 24)))
    limit = torch.as_tensor(agent.torque_limit, dtype=torch.float32)
    (x, dx, a, q, qd), mask = still_windows(batch, 0.5, limit, torch.Generator().manual_seed(0))
    still = torch.nonzero((dx == 0).flatten(1).all(dim=1)).flatten()
    assert 0 < len(still) < len(x) and torch.equal(torch.nonzero(mask).flatten(), still)
    moved = [i for i in range(len(x)) if i not in set(still.tolist())]
    assert torch.equal(x[moved], batch[0][moved]) and torch.equal(a[moved], batch[2][moved])
    sim = Simulator(agent)
    for i in still.tolist():
        q0 = q[i].double().numpy()
        qs, _ = sim.simulate(q0, np.zeros_like(q0), a[i].double().numpy())
        np.testing.assert_allclose(agent.keypoints(qs), np.broadcast_to(
            agent.keypoints(q0), (len(qs), 13, 2)), atol=1e-3)
        np.testing.assert_allclose(x[i].numpy(), np.broadcast_to(agent.keypoints(q0), (11, 13, 2)),
                                   atol=1e-3)
        assert float(qd[i].abs().max()) == 0.0


def test_a_hold_model_trained_with_pose_dropout_starts_from_keypoints_alone(hold_model, agent,
                                                                          toy_flat_model):
    """Fine-tuned with pose dropout, a hold model reads no holding torque where the start
    pose is unknown (a 2D IK guess misplaces the arms' gravity load): every route then
    computes the embedding without W_r's term, and the envs lift no pose for it."""
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.inference import DynamicsModel
    from puba_env.dynamics.model import with_optional_hold
    from puba_env.dynamics.train import TrainConfig, train
    hold = load_checkpoint(hold_model[1]).model.double()
    opt = with_optional_hold(copy.deepcopy(hold))
    assert opt.config.pose_optional and not hold.config.pose_optional
    x0, dx0, a, q, qd = (torch.as_tensor(v) for v in _inputs(agent, seed=5))
    unknown = q.clone()
    unknown[1] = float("nan")
    with torch.no_grad():
        # The same weights: a known pose gives what the hold model gives.
        np.testing.assert_array_equal(opt.rollout(x0, dx0, a, q, qd)[0],
                                      hold.rollout(x0, dx0, a, q, qd)[0])
        # An unknown one runs the embedding as if W_r were zero.
        bare = copy.deepcopy(opt)
        bare.fc_r.weight.zero_()
        got = opt.rollout(x0, dx0, a, unknown, qd)[0]
        np.testing.assert_allclose(got[1], bare.rollout(x0, dx0, a, q, qd)[0][1], atol=1e-12)
        np.testing.assert_array_equal(got[[0, 2]], hold.rollout(x0, dx0, a, q, qd)[0][[0, 2]])
        np.testing.assert_allclose(opt.rollout(x0, dx0, a)[0], bare.rollout(x0, dx0, a, q, qd)[0],
                                   atol=1e-12)
    with pytest.raises(TypeError, match="hold_input GRU"):
        with_optional_hold(load_checkpoint(hold_model[0]).model)

    tmp, base, _ = toy_flat_model
    logs: list[str] = []
    train(TrainConfig(out=str(tmp / "hold_opt"), hold_input=True, pose_dropout=0.5,
                      init=str(hold_model[1]), hold_share=0.3, **base), log=logs.append)
    assert any("read no holding torque" in m for m in logs)
    path = tmp / "hold_opt" / "best.pt"
    ck = load_checkpoint(path)
    assert ck.config.hold_input and ck.config.pose_optional
    x0, dx0, a, q, qd = _inputs(agent, seed=6)
    qn = q.copy()
    qn[0] = np.nan
    with torch.no_grad():
        net = ck.model.double()
        ref = net.rollout(*(torch.as_tensor(v) for v in (x0, dx0, a, qn, qd)))[0].numpy()
        ref2d = net.rollout(*(torch.as_tensor(v) for v in (x0, dx0, a)))[0].numpy()
    for backend in ("numba", "numpy", "torch"):
        m = DynamicsModel.load(path, dtype=np.float64, backend=backend)
        assert m.reads_pose and not m.needs_pose
        np.testing.assert_allclose(m.rollout(x0, dx0, a, qn, qd)[0], ref, atol=1e-8)
        np.testing.assert_allclose(m.rollout(x0, dx0, a)[0], ref2d, atol=1e-8)
    env = gym.make("Puba-Reach-v0", model_path=str(path))
    core = env.unwrapped.core
    env.reset(seed=1, options={"keypoints": env.reset(seed=0)[1]["keypoints"]})
    assert core.backend._ik is None  # keypoints only: nothing lifted, no holding torque
    np.testing.assert_allclose(core.backend.h[0, 16:], 0.0)
    env.reset(seed=0)  # a pool start reads its pose's holding torque
    assert float(np.abs(core.backend.h[0, 16:]).max()) > 0
    env.close()


def test_fine_tuning_a_model_that_starts_without_a_pose_needs_pose_dropout(hold_model,
                                                                          toy_flat_model):
    """Training on from a pose_optional model without pose dropout would drop the start it
    serves from keypoints alone: refused with the reason, before any epoch."""
    from puba_env.dynamics.train import TrainConfig, train
    tmp, base, _ = toy_flat_model
    train(TrainConfig(out=str(tmp / "opt_init"), hold_input=True, pose_dropout=0.5,
                      init=str(hold_model[1]), **base))
    with pytest.raises(ValueError, match="--pose-dropout"):
        train(TrainConfig(out=str(tmp / "refused"), hold_input=True,
                          init=str(tmp / "opt_init" / "best.pt"), **base))
    assert not (tmp / "refused" / "best.pt").exists()
