"""The shipped default dynamics weights: present, loadable, consistent and small."""

import numpy as np
import pytest
import torch

from puba_env.dynamics.checkpoint import load_checkpoint
from puba_env.dynamics.inference import DynamicsModel, default_weights_path

pytestmark = pytest.mark.skipif(not default_weights_path().is_file(),
                                reason="no shipped dynamics weights in this tree")


def test_shipped_weights_load_and_match_torch(agent):
    path = default_weights_path()
    assert path.stat().st_size < 5_000_000
    ck = load_checkpoint(path)
    assert "optimizer" not in ck.payload
    model = DynamicsModel.load()
    assert model.num_keypoints == 13 and model.num_dofs == agent.num_dofs
    assert model.hidden_size == ck.config.hidden_size
    assert len(model.stats["dx_scale"]) == 13
    # Realistic start states: the rest pose and a few random in-range poses, at rest.
    rng = np.random.default_rng(0)
    q = np.vstack([agent.rest_qpos(), agent.lower + (agent.upper - agent.lower)
                   * rng.uniform(0.3, 0.7, (3, agent.num_dofs))])
    x0 = agent.keypoints(q)
    dx0 = np.zeros_like(x0)
    qd = np.zeros_like(q)  # the 3D start, which a pose_input model reads
    torque = rng.normal(0, 1, (4, 50, agent.num_dofs)) * np.asarray(model.stats["torque_std"])
    with torch.no_grad():
        xt, _ = ck.model.rollout(*(torch.tensor(v, dtype=torch.float32)
                                   for v in (x0, dx0, torque, q, qd)))
    xn, _ = model.rollout(x0, dx0, torque, q, qd)
    # float32 rounding, amplified by 50 recurrent steps, stays far below a pixel (v4's model
    # amplified it to 0.7e-3 px, v5's to 1.3e-3; exactness is the float64 check below).
    np.testing.assert_allclose(xn, xt.numpy(), atol=5e-3)
    # float64 numpy follows the float32 torch model to 1e-5 px per offset over 50 steps.
    _, dx64 = DynamicsModel.load(dtype=np.float64, backend="numpy").rollout(x0, dx0, torque,
                                                                             q, qd)
    with torch.no_grad():
        _, dxt = ck.model.rollout(*(torch.tensor(v, dtype=torch.float32)
                                    for v in (x0, dx0, torque, q, qd)))
    np.testing.assert_allclose(dx64, dxt.numpy(), atol=1e-5, rtol=0)
    # One float32 numpy step from torch's own hidden state matches torch's step to 1e-5 px.
    net = ck.model
    m32 = DynamicsModel.load(backend="numpy")
    with torch.no_grad():
        h = net.initial_hidden(*(torch.tensor(v, dtype=torch.float32) for v in (x0, dx0, q, qd)))
        # A hold model's numpy state carries the start's holding-torque term after h.
        hold = net.hold_embedding(torch.tensor(q, dtype=torch.float32))
        for t in range(0, 50, 7):
            a = torch.tensor(torque[:, t:t + 1], dtype=torch.float32)
            dxn, h_next = net.rollout_normalized(h, a, hold)
            state = h[0] if hold is None else torch.cat([h[0], hold], dim=1)
            _, dx_np = m32.step(state.numpy(), a[:, 0].numpy())
            np.testing.assert_allclose(dx_np, (dxn[:, 0] * net.norm.dx_scale).numpy(),
                                       atol=1e-5, rtol=0)
            h = h_next
    # The pelvis and hips never move; the model must keep them (nearly) still.
    assert np.abs(xn[:, :, :3] - x0[:, None, :3]).max() < 1.0
