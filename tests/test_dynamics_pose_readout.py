"""The auxiliary pose read-out (`puba-dynamics train --pose-aux-weight`): trained with the
model, kept in `last.pt` for resuming, and never part of the model the envs load."""

import numpy as np
import pytest
import torch

from puba_env.dynamics.checkpoint import load_checkpoint


def test_the_pose_read_out_trains_with_the_model_and_ships_nothing(toy_flat_model, agent):
    from puba_env.dataset import load_dataset
    from puba_env.dynamics.train import (PoseReadout, TrainConfig, Windows, fit_readout,
                                         frame_tensors, train)
    tmp, base, flat = toy_flat_model
    logs: list[str] = []
    out = tmp / "readout"
    summary = train(TrainConfig(out=str(out), init=str(flat), pose_aux_weight=0.05, **base),
                    log=logs.append)
    assert any("pose read-out fitted" in m for m in logs)
    assert np.isfinite(summary["history"][-1]["train_loss_pose"])
    best, last = load_checkpoint(out / "best.pt"), load_checkpoint(out / "last.pt")
    # The shipped format is unchanged: same config as the model it started from, no read-out.
    assert best.config == load_checkpoint(flat).config and "pose_readout" not in best.payload
    head = last.payload["pose_readout"]
    assert tuple(head["fc.weight"].shape) == (agent.num_dofs, base["hidden"])

    # Resuming picks the read-out up again instead of refitting it.
    logs.clear()
    summary = train(TrainConfig(out=str(out), init=str(flat), pose_aux_weight=0.05,
                                resume=True, **{**base, "epochs": 2}), log=logs.append)
    assert summary["epochs"] == 2 and not any("read-out fitted" in m for m in logs)

    # The least-squares fit reads the pose better than knowing nothing (a zero read-out).
    ds = load_dataset(base["data"])
    w = Windows(frame_tensors(ds), ds.window_starts(10, "train", None), 10)
    readout = PoseReadout(base["hidden"], agent.lower, agent.upper)
    model = best.model
    mse = fit_readout(readout, model, w, seed=0, n=len(w))
    idx = torch.arange(len(w))
    zero = float((readout.target(w.poses(idx)) ** 2).mean())
    assert mse < 0.8 * zero
    x, dx, a, q, qd = w.batch(idx[:4])
    with torch.no_grad():
        xs, dxs, hs = model.rollout_states(x[:, 0], dx[:, 0], a)
        xr, dxr = model.rollout(x[:, 0], dx[:, 0], a)
    assert torch.equal(xs, xr) and torch.equal(dxs, dxr) and hs.shape == (4, 10, base["hidden"])


def test_the_pose_read_out_needs_the_gru(toy_flat_model):
    from puba_env.dynamics.train import TrainConfig, train
    tmp, base, _ = toy_flat_model
    with pytest.raises(ValueError, match="pose_aux_weight"):
        train(TrainConfig(out=str(tmp / "mlp_readout"), arch="mlp", pose_aux_weight=0.1,
                          **base), log=lambda m: None)
