"""Models whose start state also holds the body's 3D pose (`pose_input`): gaining the inputs
keeps a trained 2D model's function, every inference route agrees, and the envs feed them."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

from puba_env.dynamics.model import (ModelConfig, NormStats, build_model, renormalize,
                                     rollout_loss, with_pose_input)

K, D = 13, 14


def _norm(scale: float = 1.0, shift: float = 0.0) -> NormStats:
    return NormStats(x_center=np.full((K, 2), 128.0 + shift), x_scale=np.full((K, 2), 60.0 * scale),
                     dx_scale=np.full((K, 2), 5.0 * scale), torque_mean=np.full(D, shift),
                     torque_std=np.full(D, 2.0 * scale), torque_limit=np.full(D, 100.0))


def _inputs(B=4, T=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, K, 2, generator=g) * 100 + 80, torch.randn(B, K, 2, generator=g) * 0.3,
            torch.randn(B, T, D, generator=g) * 2, torch.randn(B, D, generator=g) * 0.5,
            torch.randn(B, D, generator=g))


def test_gaining_pose_inputs_keeps_the_function_and_they_learn():
    torch.manual_seed(0)
    m = build_model(ModelConfig(hidden_size=16, action_size=8), _norm()).eval()
    p = with_pose_input(m).eval()
    p.pose_norm.set(-np.ones(D), np.ones(D), np.full(D, 2.0))
    assert p.config.pose_input and p.fc_h.in_features == 4 * K + 2 * D
    x0, dx0, a, q, qd = _inputs()
    with torch.no_grad():
        xa, _ = m.rollout(x0, dx0, a)
        xb, _ = p.rollout(x0, dx0, a, q, qd)
    assert torch.equal(xa, xb)
    x = torch.cat([x0[:, None], xa + 1.0], dim=1)
    dx = torch.cat([dx0[:, None], x[:, 1:] - x[:, :-1]], dim=1)
    loss, _ = rollout_loss(p, x, dx, a, qpos0=q, qvel0=qd)
    loss.backward()
    assert float(p.fc_h.weight.grad[:, 4 * K:].abs().sum()) > 0
    # ... and once they carry weight, another 3D pose behind the same keypoints answers
    # differently.
    with torch.no_grad():
        p.fc_h.weight[:, 4 * K:] = 0.1
        xc, _ = p.rollout(x0, dx0, a, q + 0.3, qd)
    assert float((xc - xb).abs().max()) > 1e-3
    with pytest.raises(ValueError, match="3D pose too"):
        p.rollout(x0, dx0, a)
    with pytest.raises(ValueError, match="must be"):
        p.rollout(x0, dx0, a, q[:, :5], qd)
    with pytest.raises(ValueError, match="GRU model only"):
        ModelConfig(arch="mlp", pose_input=True)


def test_renormalize_leaves_the_pose_columns_alone():
    torch.manual_seed(1)
    p = with_pose_input(build_model(ModelConfig(hidden_size=16, action_size=8), _norm()))
    with torch.no_grad():
        p.fc_h.weight[:, 4 * K:] = torch.randn(16, 2 * D)
    before = p.fc_h.weight[:, 4 * K:].clone()
    q = copy.deepcopy(p)
    renormalize(q, _norm(3.0, 7.0))
    assert torch.equal(q.fc_h.weight[:, 4 * K:], before)
    x0, dx0, _, qp, qd = _inputs(seed=2)
    with torch.no_grad():
        assert torch.allclose(p.initial_hidden(x0, dx0, qp, qd), q.initial_hidden(x0, dx0, qp, qd),
                              atol=1e-5)


@pytest.fixture(scope="module")
def pose_model(toy_flat_model):
    from puba_env.dynamics.train import TrainConfig, train
    tmp, base, flat = toy_flat_model
    logs: list[str] = []
    train(TrainConfig(out=str(tmp / "pose"), pose_input=True, init=str(flat), **base),
          log=logs.append)
    assert any("added the 3D start pose" in m for m in logs)
    return tmp / "pose" / "best.pt"


def test_trained_pose_model_routes_agree_and_demand_the_pose(pose_model):
    from puba_env.agent import ProxyAgent
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.inference import DynamicsModel
    ck = load_checkpoint(pose_model)
    agent = ProxyAgent()
    pn = ck.model.pose_norm.numpy()
    assert np.allclose(pn["q_center"], 0.5 * (agent.lower + agent.upper), atol=1e-6)
    x0, dx0, a, q, qd = (t.double().numpy() for t in _inputs(B=3, T=8, seed=3))
    with torch.no_grad():
        ref, _ = ck.model.double().rollout(*(torch.as_tensor(v) for v in (x0, dx0, a, q, qd)))
    for backend in ("numba", "numpy", "torch"):
        m = DynamicsModel.load(pose_model, dtype=np.float64, backend=backend)
        assert m.pose_input
        x, _ = m.rollout(x0, dx0, a, q, qd)
        np.testing.assert_allclose(x, ref.numpy(), atol=1e-8)
    with pytest.raises(ValueError, match="3D pose too"):
        m.initial_hidden(x0, dx0)


def test_envs_give_a_pose_model_the_start_pool_or_lifted_pose(pose_model):
    import puba_env  # noqa: F401
    env = gym.make("Puba-Reach-v0", model_path=str(pose_model))
    core = env.unwrapped.core
    backend = core.backend
    env.reset(seed=0)
    model = backend.model
    # A start from the pool: its own joint angles and velocities.
    x0 = core.x[:1].copy()
    part = core.part
    k = int(np.argmin(np.abs(part.keypoints - x0.astype(np.float32)).sum(axis=(1, 2))))
    np.testing.assert_allclose(backend.h[:1], model.initial_hidden(
        part.keypoints[k:k + 1], part.dx[k:k + 1], part.qpos[k:k + 1], part.qvel[k:k + 1]),
        atol=1e-5)
    for _ in range(3):
        env.step(env.action_space.sample())
    # A start given only as keypoints: lifted by 2D IK, like the MuJoCo backend does.
    from puba_env.envs.backends import lift_start
    from puba_env.ik import InverseKinematics
    q_lift, qd_lift = lift_start(InverseKinematics(core.agent), x0, np.zeros_like(x0))
    env.reset(seed=1, options={"keypoints": x0[0]})
    expect = model.initial_hidden(x0, np.zeros_like(x0), q_lift, qd_lift)
    np.testing.assert_allclose(backend.h[:1], expect, atol=1e-5)
    assert not np.allclose(backend.h[:1], model.initial_hidden(
        x0, np.zeros_like(x0), core.agent.rest_qpos()[None], np.zeros((1, D))), atol=1e-4)
    env.close()


def test_an_optional_pose_model_starts_from_keypoints_alone():
    torch.manual_seed(3)
    flat = build_model(ModelConfig(hidden_size=16, action_size=8), _norm()).eval()
    p = with_pose_input(flat)
    p.pose_norm.set(-np.ones(D), np.ones(D), np.full(D, 2.0))
    with torch.no_grad():
        p.fc_h.weight[:, 4 * K:] = torch.randn(16, 2 * D) * 0.3
    o = with_pose_input(p, optional=True).eval()
    assert o.config.pose_optional and o.fc_h.in_features == 4 * K + 2 * D + 1
    x0, dx0, a, q, qd = _inputs(B=3, seed=4)
    with torch.no_grad():
        # With the pose, the pose model's function; without (None or NaN rows), the 2D one's.
        assert torch.allclose(o.rollout(x0, dx0, a, q, qd)[0], p.rollout(x0, dx0, a, q, qd)[0])
        x2d, _ = flat.rollout(x0, dx0, a)
        assert torch.allclose(o.rollout(x0, dx0, a)[0], x2d, atol=1e-5)
        qn, qdn = q.clone(), qd.clone()
        qn[1] = float("nan")
        qdn[1] = float("nan")
        mixed, _ = o.rollout(x0, dx0, a, qn, qdn)
        assert torch.allclose(mixed[1], x2d[1], atol=1e-5)
        assert torch.allclose(mixed[0], p.rollout(x0, dx0, a, q, qd)[0][0], atol=1e-5)
    with pytest.raises(ValueError, match="finite"):
        p.rollout(x0, dx0, a, qn, qdn)
    with pytest.raises(ValueError, match="pose_optional needs pose_input"):
        ModelConfig(pose_optional=True)


def test_pose_dropout_training_and_numpy_routes(pose_model, tmp_path):
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.inference import DynamicsModel
    from puba_env.dynamics.train import TrainConfig, train
    data = pose_model.parent.parent / "data"
    logs: list[str] = []
    train(TrainConfig(data=str(data), out=str(tmp_path / "opt"), epochs=1, epoch_windows=20,
                      window=10, batch=10, progress=False, val_max_windows=8, threads=1,
                      hidden=16, action_size=8, pose_input=True, pose_dropout=0.5,
                      init=str(pose_model)), log=logs.append)
    assert any("whether it is known" in m for m in logs)
    path = tmp_path / "opt" / "best.pt"
    ck = load_checkpoint(path)
    assert ck.config.pose_optional
    x0, dx0, a, q, qd = (t.double().numpy() for t in _inputs(B=3, T=8, seed=5))
    q[2], qd[2] = np.nan, np.nan
    net = ck.model.double()
    with torch.no_grad():
        ref, _ = net.rollout(*(torch.as_tensor(v) for v in (x0, dx0, a, q, qd)))
        ref2d, _ = net.rollout(*(torch.as_tensor(v) for v in (x0, dx0, a)))
    for backend in ("numba", "numpy", "torch"):
        m = DynamicsModel.load(path, dtype=np.float64, backend=backend)
        np.testing.assert_allclose(m.rollout(x0, dx0, a, q, qd)[0], ref.numpy(), atol=1e-8)
        np.testing.assert_allclose(m.rollout(x0, dx0, a)[0], ref2d.numpy(), atol=1e-8)
    # The envs start it from keypoints alone: the 2D start, no IK guess.
    env = gym.make("Puba-Reach-v0", model_path=str(path))
    core = env.unwrapped.core
    env.reset(seed=0)
    x = core.x[:1].copy()
    env.reset(seed=1, options={"keypoints": x[0]})
    np.testing.assert_allclose(core.backend.h[:1], core.backend.model.initial_hidden(
        x, np.zeros_like(x)), atol=1e-6)
    env.close()


def test_pose_dropout_flag_is_checked(tmp_path, capsys):
    from puba_env.dynamics.cli import main
    for extra in (["--pose-dropout", "0.3"], ["--pose-input", "--pose-dropout", "1.5"]):
        assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "o")] + extra) == 2
        assert "--pose-dropout must lie in [0, 1) and needs --pose-input" in capsys.readouterr().err
