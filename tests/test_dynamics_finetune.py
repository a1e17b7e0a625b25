"""Fine-tuning: re-normalising a GRU to new data ranges, or widening it, keeps what it
computes."""

import copy

import numpy as np
import torch

import pytest

from puba_env.dynamics.model import (ModelConfig, NormStats, build_model, renormalize,
                                     rollout_loss, widen)


def _norm(scale: float, shift: float) -> NormStats:
    K, D = 13, 14
    return NormStats(x_center=np.full((K, 2), 128.0 + shift), x_scale=np.full((K, 2), 60.0 * scale),
                     dx_scale=np.full((K, 2), 5.0 * scale), torque_mean=np.full(D, shift),
                     torque_std=np.full(D, 2.0 * scale), torque_limit=np.full(D, 100.0))


def test_renormalize_keeps_the_function():
    torch.manual_seed(0)
    m = build_model(ModelConfig(hidden_size=24, action_size=12), _norm(1.0, 0.0)).eval()
    m2 = copy.deepcopy(m)
    renormalize(m2, _norm(3.0, 7.0))
    assert torch.allclose(m2.norm.x_scale, torch.full((13, 2), 180.0))
    x0 = torch.rand(4, 13, 2) * 100 + 80
    dx0 = torch.randn(4, 13, 2) * 0.3
    a = torch.randn(4, 20, 14)
    with torch.no_grad():
        # Inputs enter linearly: the hidden states are the same.
        assert torch.allclose(m.initial_hidden(x0, dx0), m2.initial_hidden(x0, dx0), atol=1e-5)
        xa, _ = m.rollout(x0, dx0, a)
        xb, _ = m2.rollout(x0, dx0, a)
    # Offsets go through tanh, so they agree to first order only.
    assert float((xa - xb).abs().mean()) < 0.1 * float((xa - x0[:, None]).abs().mean())
    m3 = copy.deepcopy(m)
    with torch.no_grad():
        m3.fc_h.bias += 1.0  # a changed model must be seen
        xc, _ = m3.rollout(x0, dx0, a)
    assert float((xa - xc).abs().mean()) > float((xa - xb).abs().mean())


@pytest.mark.parametrize("layers", [1, 2])
def test_widen_keeps_the_function_and_the_new_units_learn(layers):
    torch.manual_seed(0)
    small = build_model(ModelConfig(hidden_size=12, action_size=6, num_layers=layers),
                        _norm(1.0, 0.0)).eval()
    big = widen(small, ModelConfig(hidden_size=20, action_size=10, num_layers=layers)).eval()
    assert big.config.hidden_size == 20 and big.fc_a.out_features == 10
    x0 = torch.rand(4, 13, 2) * 100 + 80
    dx0 = torch.randn(4, 13, 2) * 0.3
    a = torch.randn(4, 20, 14) * 2
    with torch.no_grad():
        xa, _ = small.rollout(x0, dx0, a)
        xb, _ = big.rollout(x0, dx0, a)
    assert torch.allclose(xa, xb, atol=1e-5)
    # The new units are alive and the weights out of them get gradients.
    h = big.initial_hidden(x0, dx0)
    assert float(h[:, :, 12:].detach().abs().mean()) > 1e-4
    x = torch.cat([x0[:, None], xa + 1.0], dim=1)
    dx = torch.cat([dx0[:, None], x[:, 1:] - x[:, :-1]], dim=1)
    loss, _ = rollout_loss(big, x, dx, a)
    loss.backward()
    assert float(big.fc_dx.weight.grad[:, 12:].abs().sum()) > 0
    assert float(big.gru.weight_hh_l0.grad[:12, 12:].abs().sum()) > 0
    with pytest.raises(ValueError, match="shrink"):
        widen(big, ModelConfig(hidden_size=12, action_size=6, num_layers=layers))
    with pytest.raises(ValueError, match="only hidden_size"):
        widen(small, ModelConfig(hidden_size=20, action_size=10, num_layers=layers + 1))
    with pytest.raises(TypeError):
        widen(small, ModelConfig(arch="mlp", hidden_size=20, num_layers=layers))


def test_training_widens_a_smaller_init(tmp_path):
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.toydata import make_toy_dataset
    from puba_env.dynamics.train import TrainConfig, train
    data = make_toy_dataset(tmp_path / "data", episodes=12, length=30, seed=0)
    base = dict(data=str(data), epochs=1, epoch_windows=20, window=10, batch=10,
                progress=False, val_max_windows=8, threads=1)
    train(TrainConfig(out=str(tmp_path / "small"), hidden=8, action_size=4, **base))
    logs: list[str] = []
    train(TrainConfig(out=str(tmp_path / "big"), hidden=16, action_size=8,
                      init=str(tmp_path / "small" / "best.pt"), **base), log=logs.append)
    assert any("widened" in m and "8 -> 16" in m for m in logs)
    assert load_checkpoint(tmp_path / "big" / "best.pt").config.hidden_size == 16
    from puba_env.dynamics.checkpoint import CheckpointError
    with pytest.raises(CheckpointError, match="cannot start from it"):
        train(TrainConfig(out=str(tmp_path / "mlp"), arch="mlp",
                          init=str(tmp_path / "small" / "best.pt"), **base))


def test_dx_loss_scale_weighs_offsets():
    m = build_model(ModelConfig(hidden_size=8, action_size=4), _norm(1.0, 0.0))
    x = torch.rand(2, 6, 13, 2) * 100
    dx = torch.randn(2, 6, 13, 2)
    a = torch.randn(2, 5, 14)
    _, p1 = rollout_loss(m, x, dx, a)
    _, p2 = rollout_loss(m, x, dx, a, dx_loss_scale=torch.full((13, 2), 0.5))
    assert p2["loss_dx"] > 50 * p1["loss_dx"]  # (5 / 0.5)^2 = 100 times


def test_focus_share_draws_windows_from_the_focus_sources(tmp_path):
    from puba_env.dynamics.toydata import make_toy_dataset
    from puba_env.dynamics.train import TrainConfig, train
    data = make_toy_dataset(tmp_path / "data", episodes=18, length=40, seed=0)
    logs: list[str] = []
    base = dict(data=str(data), hidden=8, action_size=4, epochs=1, epoch_windows=40, window=10,
                batch=20, progress=False, val_max_windows=16, threads=1)
    train(TrainConfig(out=str(tmp_path / "a"), focus_sources=("passive",), focus_share=0.5,
                      **base), log=logs.append)
    assert any("50 % of each epoch from" in m and "passive" in m for m in logs)
    with pytest.raises(ValueError, match="focus_share"):
        train(TrainConfig(out=str(tmp_path / "b"), focus_sources=("passive",), focus_share=1.5,
                          **base), log=logs.append)
    with pytest.raises(ValueError, match="unknown sources"):
        train(TrainConfig(out=str(tmp_path / "c"), focus_sources=("everything",),
                          focus_share=0.5, **base), log=logs.append)
