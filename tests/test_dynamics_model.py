"""Equations of the dynamics model and agreement of the numpy inference path with torch."""

import itertools

import numpy as np
import pytest
import torch

from puba_env.dynamics.checkpoint import save_checkpoint
from puba_env.dynamics.inference import DynamicsModel
from puba_env.dynamics.model import (GRUDynamics, MLPDynamics, ModelConfig, NormStats,
                                     build_model, rollout_loss)

K, D = 13, 14


def _norm(rng: np.random.Generator) -> NormStats:
    kmin = rng.uniform(20, 100, (K, 2))
    return NormStats(x_center=kmin + 40, x_scale=rng.uniform(10, 60, (K, 2)),
                     dx_scale=rng.uniform(1, 12, (K, 2)), torque_mean=rng.normal(0, 2, D),
                     torque_std=rng.uniform(1, 15, D), torque_limit=np.full(D, 40.0),
                     loss_x_scale=128.0)


def _inputs(rng, B=5, T=7):
    x0 = torch.tensor(rng.uniform(40, 200, (B, K, 2)), dtype=torch.float32)
    dx0 = torch.tensor(rng.normal(0, 1, (B, K, 2)), dtype=torch.float32)
    a = torch.tensor(rng.normal(0, 10, (B, T, D)), dtype=torch.float32)
    return x0, dx0, a


def _model(arch="gru", layers=1, hidden=32, seed=0):
    torch.manual_seed(seed)
    cfg = ModelConfig(arch=arch, hidden_size=hidden, num_layers=layers, mlp_hidden=48,
                      mlp_layers=2)
    return build_model(cfg, _norm(np.random.default_rng(seed)))


@pytest.mark.parametrize("layers", [1, 2])
@torch.no_grad()
def test_gru_equations(layers):
    rng = np.random.default_rng(1)
    m = _model(layers=layers)
    x0, dx0, a = _inputs(rng)
    n = m.norm
    # h0 = tanh(W_h [x0, dx0] + b_h) with normalised inputs.
    s0 = torch.cat([((x0 - n.x_center) / n.x_scale).reshape(5, -1),
                    (dx0 / n.dx_scale).reshape(5, -1)], 1)
    h0 = torch.tanh(s0 @ m.fc_h.weight.T + m.fc_h.bias).reshape(5, layers, 32)
    torch.testing.assert_close(m.initial_hidden(x0, dx0), h0.transpose(0, 1))
    x, dx = m.rollout(x0, dx0, a)
    assert x.shape == dx.shape == (5, 7, K, 2)
    # Offsets are bounded by dx_scale (tanh output) and x integrates them from x0.
    assert torch.all(dx.abs() <= n.dx_scale + 1e-5)
    torch.testing.assert_close(x, x0[:, None] + torch.cumsum(dx, 1))
    # The GRU is stepped with the tanh action embedding, one step at a time.
    h = h0.transpose(0, 1).contiguous()
    e = torch.tanh(m.fc_a(n.torque_in(a)))
    for t in range(7):
        out, h = m.gru(e[:, t:t + 1], h)
        torch.testing.assert_close(dx[:, t], torch.tanh(m.fc_dx(out[:, 0])).reshape(5, K, 2)
                                   * n.dx_scale)


def test_torques_saturate_at_limits():
    m = _model()
    rng = np.random.default_rng(2)
    x0, dx0, a = _inputs(rng)
    big = a.sign() * 1000.0
    torch.testing.assert_close(m.rollout(x0, dx0, big)[0], m.rollout(x0, dx0, a.sign() * 40)[0])


def test_mlp_is_single_step_and_autoregressive():
    rng = np.random.default_rng(3)
    m = _model("mlp")
    x0, dx0, a = _inputs(rng)
    x, dx = m.rollout(x0, dx0, a)
    assert x.shape == (5, 7, K, 2)
    d1 = m.step_normalized(x0, dx0, a[:, 0]) * m.norm.dx_scale
    torch.testing.assert_close(dx[:, 0], d1)
    d2 = m.step_normalized(x[:, 0], dx[:, 0], a[:, 1]) * m.norm.dx_scale
    torch.testing.assert_close(dx[:, 1], d2)
    torch.testing.assert_close(x[:, 1], x0 + d1 + d2)


def test_loss_is_zero_for_perfect_prediction_and_has_both_terms():
    rng = np.random.default_rng(4)
    m = _model()
    x0, dx0, a = _inputs(rng, B=3, T=4)
    with torch.no_grad():
        xp, dxp = m.rollout(x0, dx0, a)
    x = torch.cat([x0[:, None], xp], 1)
    dx = torch.cat([dx0[:, None], dxp], 1)
    loss, parts = rollout_loss(m, x, dx, a)
    assert float(loss.detach()) < 1e-10
    loss, parts = rollout_loss(m, x + 1.0, dx + 0.5, a)
    assert parts["loss_x"] > 0 and parts["loss_dx"] > 0


def test_bad_shapes_raise():
    m = _model()
    x0, dx0, a = _inputs(np.random.default_rng(5))
    with pytest.raises(ValueError, match="torque"):
        m.rollout(x0, dx0, a[..., :13])
    with pytest.raises(ValueError, match="x0"):
        m.rollout(x0[:, :12], dx0[:, :12], a)
    with pytest.raises(ValueError):
        ModelConfig(arch="lstm")


@pytest.mark.parametrize("arch,layers", [("gru", 1), ("gru", 2), ("mlp", 1)])
def test_numpy_inference_matches_torch(tmp_path, arch, layers):
    rng = np.random.default_rng(6)
    m = _model(arch, layers=layers).eval()
    path = save_checkpoint(tmp_path / "m.pt", m, stats={"note": "test"})
    x0, dx0, a = _inputs(rng, B=4, T=50)
    with torch.no_grad():
        xt, dxt = m.rollout(x0, dx0, a)
    for dtype, backend in itertools.product((np.float64, np.float32),
                                            ("numba", "numpy", "torch")):
        tol = 1e-5
        npm = DynamicsModel.load(path, dtype=dtype, backend=backend)
        h = npm.initial_hidden(x0.numpy(), dx0.numpy())
        assert h.shape == (4,) + npm.hidden_shape
        if arch == "gru":
            expect = m.initial_hidden(x0, dx0).transpose(0, 1).detach().numpy()
            np.testing.assert_allclose(h.reshape(expect.shape), expect, atol=1e-6)
        for t in range(50):
            h, dx = npm.step(h, a[:, t].numpy())
            assert dx.shape == (4, K, 2) and dx.dtype == dtype
            np.testing.assert_allclose(dx, dxt[:, t].numpy(), atol=tol, rtol=0)
        xr, _ = npm.rollout(x0.numpy(), dx0.numpy(), a.numpy())
        np.testing.assert_allclose(xr, xt.numpy(), atol=1e-4, rtol=0)
    assert npm.num_keypoints == K and npm.num_dofs == D and npm.stats == {"note": "test"}
    with pytest.raises(ValueError, match="torque"):
        npm.step(h, np.zeros((4, 13)))


def test_isinstance_of_builders():
    assert isinstance(_model("gru"), GRUDynamics)
    assert isinstance(_model("mlp"), MLPDynamics)


def test_auto_backend_switches_by_batch(tmp_path):
    m = _model().eval()
    path = save_checkpoint(tmp_path / "m.pt", m, stats={})
    npm = DynamicsModel.load(path)
    assert npm.backend == "auto" and npm.hidden_shape == (32,)
    rng = np.random.default_rng(7)
    for B in (1, npm.blas_min_batch + 3):
        assert npm.route(B) == ("numba" if B < npm.blas_min_batch else "numpy")
        x0, dx0, a = _inputs(rng, B=B, T=3)
        with torch.no_grad():
            _, dxt = m.rollout(x0, dx0, a)
        h = npm.initial_hidden(x0.numpy(), dx0.numpy())
        for t in range(3):
            h, dx = npm.step(h, a[:, t].numpy())
            assert h.shape == (B, 32) and h.dtype == np.float32
            np.testing.assert_allclose(dx, dxt[:, t].numpy(), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="backend"):
        DynamicsModel.load(path, backend="jax")
    # Resetting no env at all is a no-op, not an error.
    empty = npm.initial_hidden(np.zeros((0, 13, 2)), np.zeros((0, 13, 2)))
    assert empty.shape == (0, 32)
    for backend in ("auto", "numba", "numpy", "torch"):
        h, dx = DynamicsModel.load(path, backend=backend).step(empty, np.zeros((0, 14)))
        assert h.shape == (0, 32) and dx.shape == (0, 13, 2)


def test_fast_tanh_is_float32_accurate():
    from puba_env.dynamics.kernels import fast_tanh_array
    x = np.concatenate([np.linspace(-12, 12, 400_001), [0.0, -0.0, 1e-30, 40.0, -40.0]])
    for dtype, tol in ((np.float32, 4e-7), (np.float64, 5e-8)):
        xd = x.astype(dtype)
        out = np.empty_like(xd)
        fast_tanh_array(xd, out)
        assert np.abs(out.astype(np.float64) - np.tanh(xd.astype(np.float64))).max() < tol
    assert np.all(np.abs(out) <= 1.0)


def test_fast_silu_is_float32_accurate():
    from puba_env.dynamics.kernels import bias_silu
    x = np.concatenate([np.linspace(-80, 80, 400_002), [0.0, -0.0, 1e-30, -1e-30]])
    out = x.astype(np.float32).reshape(-1, 2)
    bias_silu(out, np.zeros(2, np.float32))
    xd = x.astype(np.float32).astype(np.float64)
    ref = xd / (1.0 + np.exp(-xd))
    rel = np.abs(out.reshape(-1) - ref) / np.maximum(np.abs(ref), 1e-30)
    assert rel.max() < 4e-7  # 2-3 float32 steps; torch's float32 SiLU 1.6e-7
    far = np.array([[-200.0, np.nan, np.inf, -np.inf]], np.float32)
    bias_silu(far, np.zeros(4, np.float32))
    assert abs(far[0, 0]) < 1e-35 and np.isnan(far[0, 1]) and far[0, 2] == np.inf
    shifted = np.array([[0.5, -1.0]], np.float32)
    bias_silu(shifted, np.array([1.5, 3.0], np.float32))  # SiLU(a + bias)
    np.testing.assert_allclose(shifted[0], [2 / (1 + np.exp(-2)), 2 / (1 + np.exp(-2))],
                               rtol=1e-6)


def test_advance_in_place_agrees_across_routes(tmp_path):
    m = _model().eval()
    path = save_checkpoint(tmp_path / "m.pt", m, stats={})
    rng = np.random.default_rng(8)
    x0, dx0, a = _inputs(rng, B=5, T=20)
    results = {}
    for backend in ("numba", "numpy", "torch"):
        npm = DynamicsModel.load(path, backend=backend)
        h = npm.initial_hidden(x0.numpy(), dx0.numpy())
        h_before = h.copy()
        h_step, _ = npm.step(h, a[:, 0].numpy())
        np.testing.assert_array_equal(h, h_before)  # step leaves the caller's array alone
        dx = np.empty((5, 2 * K), np.float32)
        outs = []
        for t in range(20):
            npm.advance(h, a[:, t].numpy().astype(np.float64), dx)
            if t == 0:
                np.testing.assert_allclose(h, h_step, atol=1e-6)
            outs.append(dx.copy())
        results[backend] = np.stack(outs)
    np.testing.assert_allclose(results["numba"], results["torch"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(results["numpy"], results["torch"], atol=1e-5, rtol=0)
