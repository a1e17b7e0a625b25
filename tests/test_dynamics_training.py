"""Training, checkpoints (save/load, resume, bad files) and evaluation on a tiny dataset."""

import json

import numpy as np
import pytest
import torch

from puba_env.dynamics.checkpoint import (CheckpointError, load_checkpoint, save_atomic,
                                          save_checkpoint, strip_for_release)
from puba_env.dynamics.cli import main as cli_main
from puba_env.dynamics.evaluate import evaluate, setup_windows
from puba_env.dynamics.inference import DynamicsModel
from puba_env.dynamics.model import ModelConfig, build_model
from puba_env.dynamics.toydata import make_toy_dataset
from puba_env.dynamics.train import TrainConfig, train
from puba_env.dataset import load_dataset


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_toy_dataset(tmp_path_factory.mktemp("toy"), episodes=24, length=110, seed=0)


def _cfg(toy, out, **kw):
    base = dict(data=str(toy), out=str(out), hidden=32, batch=32, epochs=2, progress=False,
                threads=1, lr=3e-3)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def trained(toy, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    summary = train(_cfg(toy, out, epochs=3), log=lambda *_: None)
    return out, summary


def test_training_lowers_the_loss(toy, trained):
    out, summary = trained
    hist = summary["history"]
    assert len(hist) == 3 and summary["train_windows"] > 500
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert min(h["val_loss"] for h in hist) < hist[0]["val_loss"] or len(hist) == 1
    # An untrained model has a higher validation loss than the trained one.
    from puba_env.dynamics.train import Windows, frame_tensors, validation_metrics
    ds = load_dataset(toy)
    w = Windows(frame_tensors(ds), ds.window_starts(50, "val", stride=10), 50)
    best = load_checkpoint(out / "best.pt")
    fresh = build_model(best.config)
    fresh.load_state_dict({k: v for k, v in best.model.state_dict().items()
                           if k.startswith("norm.")}, strict=False)
    assert validation_metrics(best.model, w)["val_loss"] < validation_metrics(fresh, w)["val_loss"]
    assert json.loads((out / "summary.json").read_text())["epochs"] == 3


def test_checkpoint_round_trip_and_resume(toy, trained, tmp_path):
    out, _ = trained
    last = load_checkpoint(out / "last.pt")
    assert last.epoch == 3 and "optimizer" in last.payload
    assert last.stats == load_dataset(toy).stats
    path = save_checkpoint(tmp_path / "copy.pt", last.model, last.stats)
    again = load_checkpoint(path)
    for k, v in last.model.state_dict().items():
        torch.testing.assert_close(again.model.state_dict()[k], v)
    # Resume continues the epoch count, keeps the history and the optimiser.
    run = tmp_path / "resume"
    run.mkdir()
    (run / "last.pt").write_bytes((out / "last.pt").read_bytes())
    summary = train(_cfg(toy, run, epochs=4, resume=True, keep_epochs=True),
                    log=lambda *_: None)
    assert summary["epochs"] == 4 and len(summary["history"]) == 4
    assert summary["history"][:3] == last.payload["history"]
    # --keep-epochs: the epoch run here is kept beside last.pt, with the envs' mirror.
    assert sorted(p.name for p in run.glob("epoch_*")) == ["epoch_004.npz", "epoch_004.pt"]
    kept, now = load_checkpoint(run / "epoch_004.pt"), load_checkpoint(run / "last.pt")
    for k, v in now.model.state_dict().items():
        torch.testing.assert_close(kept.model.state_dict()[k], v)
    with pytest.raises(CheckpointError, match="cannot resume"):
        train(_cfg(toy, run, epochs=5, resume=True, hidden=16), log=lambda *_: None)
    small = strip_for_release(out / "last.pt", tmp_path / "small.pt")
    assert "optimizer" not in load_checkpoint(small).payload
    assert small.stat().st_size < (out / "last.pt").stat().st_size


def test_bad_checkpoints_name_the_file(trained, tmp_path):
    out, _ = trained
    good = torch.load(out / "best.pt", weights_only=True)

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"this is not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt.pt"):
        load_checkpoint(corrupt)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((out / "best.pt").read_bytes()[:5000])
    with pytest.raises(CheckpointError, match="truncated.pt.*(corrupt|truncated)"):
        load_checkpoint(truncated)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty.pt"):
        load_checkpoint(empty)
    with pytest.raises(CheckpointError, match="missing.pt.*does not exist"):
        load_checkpoint(tmp_path / "missing.pt")

    shapes = dict(good, config=dict(good["config"], hidden_size=48))
    save_atomic(shapes, tmp_path / "shapes.pt")
    with pytest.raises(CheckpointError, match=r"shapes.pt.*shape.*fc_h.weight"):
        load_checkpoint(tmp_path / "shapes.pt")

    kp = dict(good, keypoint_names=list(good["keypoint_names"][:12]),
              config=dict(good["config"], num_keypoints=12))
    save_atomic(kp, tmp_path / "kp12.pt")
    with pytest.raises(CheckpointError, match=r"kp12.pt.*another keypoint set: 12 keypoints"):
        load_checkpoint(tmp_path / "kp12.pt")

    dofs = dict(good, config=dict(good["config"], num_dofs=10))
    save_atomic(dofs, tmp_path / "dofs.pt")
    with pytest.raises(CheckpointError, match=r"dofs.pt.*10 DoFs.*14"):
        load_checkpoint(tmp_path / "dofs.pt")

    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="foreign.pt.*not a PUBA"):
        load_checkpoint(foreign)
    # The numpy path and the CLI report the same errors.
    with pytest.raises(CheckpointError, match="corrupt.pt"):
        DynamicsModel.load(corrupt)
    assert cli_main(["info", "--model-path", str(corrupt)]) == 2


def test_default_weights_missing_is_a_clear_error(monkeypatch, tmp_path):
    import puba_env.dynamics.inference as inf
    monkeypatch.setattr(inf, "default_weights_path", lambda: tmp_path / "nope.pt")
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        DynamicsModel.load()


def test_mlp_and_mocap_only_ablations_train(toy, tmp_path):
    s = train(_cfg(toy, tmp_path / "mlp", arch="mlp", epochs=1, mlp_hidden=32, mlp_layers=2),
              log=lambda *_: None)
    assert s["config"]["train_window"] == 1
    s2 = train(_cfg(toy, tmp_path / "mocap", epochs=1, sources=("mocap",)),
               log=lambda *_: None)
    assert s2["train_windows"] < s["train_windows"]
    with pytest.raises(ValueError, match="unknown sources"):
        train(_cfg(toy, tmp_path / "x", sources=("dance",)), log=lambda *_: None)


def test_idle_ground_truth_is_simulated_with_zero_torque(toy, agent):
    ds = load_dataset(toy)
    w = setup_windows(ds, "idle", agent=agent)
    assert len(w.x0) > 0 and np.all(w.torque == 0)
    mocap = setup_windows(ds, "mocap", agent=agent)
    np.testing.assert_allclose(w.x0, mocap.x0)
    # Zero torque differs from the recorded torques, so the futures differ.
    assert np.abs(w.x - mocap.x).max() > 1.0
    # Step 1 is one zero-torque simulator step from the dataset's (qpos, qvel), projected.
    from puba_env.simulation import Simulator
    starts = ds.window_starts(50, "test", ("mocap",), stride=50)
    q1, _ = Simulator(agent, nthread=1).step(ds["qpos"][starts], ds["qvel"][starts],
                                             np.zeros((len(starts), agent.num_dofs)))
    np.testing.assert_allclose(w.x[:, 0], agent.keypoints(q1), atol=1e-9)


def test_eval_writes_csv_json_png(toy, trained, tmp_path):
    out, _ = trained
    rc = cli_main(["eval", "--model-path", str(out / "best.pt"), "--ablation-nodata",
                   str(out / "last.pt"), "--data", str(toy), "--out", str(tmp_path / "ev"),
                   "--threads", "1"])
    assert rc == 0
    rep = json.loads((tmp_path / "ev" / "ablation.json").read_text())
    assert set(rep["setups"]) == {"synthetic", "mocap", "idle"}
    for setup in rep["setups"].values():
        for e in setup["models"].values():
            assert len(e["per_step_l2"]) == 50 and len(e["per_step_l1"]) == 50
            assert e["mean_l1"] >= e["mean_l2"] > 0
    lines = (tmp_path / "ev" / "ablation.csv").read_text().strip().splitlines()
    assert len(lines) == 51 and lines[0].startswith("step,") and lines[-1].startswith("50,")
    assert (tmp_path / "ev" / "ablation.png").stat().st_size > 1000
    # Same numbers through the Python API with in-memory models.
    rep2 = evaluate({"gru": load_checkpoint(out / "best.pt").model}, toy, log=lambda *_: None)
    assert rep2["setups"]["mocap"]["models"]["gru"]["mean_l2"] == pytest.approx(
        rep["setups"]["mocap"]["models"]["gru"]["mean_l2"], rel=1e-6)


def test_model_config_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({"arch": "gru", "colour": 1})


def test_cli_train_with_time_budget(toy, tmp_path):
    out = tmp_path / "cli"
    rc = cli_main(["train", "--data", str(toy), "--out", str(out), "--hidden", "16",
                   "--batch", "16", "--epochs", "5", "--minutes", "0.0001", "--threads", "1",
                   "--no-progress"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["epochs"] == 1 and summary["stop_reason"].startswith("time budget")
    assert (out / "best.pt").is_file() and (out / "last.pt").is_file()
    assert not list(out.glob("*.tmp"))
    assert cli_main(["info", "--model-path", str(out / "best.pt")]) == 0
    assert cli_main(["export", "--model-path", str(out / "last.pt"), "--out",
                     str(tmp_path / "ship.pt")]) == 0
    assert "optimizer" not in load_checkpoint(tmp_path / "ship.pt").payload


def test_cli_widens_and_focuses(toy, trained, tmp_path, capsys):
    """--init of a smaller GRU with a larger --hidden widens it; --focus-sources draws its
    share of each epoch from those sources; a share outside [0, 1) is refused."""
    init = trained[0] / "best.pt"
    cfg = load_checkpoint(init).config
    small = cfg.hidden_size
    base = ["train", "--data", str(toy), "--batch", "16", "--epochs", "1", "--threads", "1",
            "--no-progress", "--action-size", str(cfg.action_size)]
    rc = cli_main(base + ["--out", str(tmp_path / "wide"), "--hidden", str(small + 8),
                          "--init", str(init), "--focus-sources", "passive",
                          "--focus-share", "0.5"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert f"widened {init}: hidden {small} -> {small + 8}" in out
    assert "50 % of each epoch from" in out
    assert load_checkpoint(tmp_path / "wide" / "best.pt").config.hidden_size == small + 8
    assert cli_main(base + ["--out", str(tmp_path / "bad"), "--focus-sources", "passive",
                            "--focus-share", "1.5"]) == 2
    assert "--focus-share" in capsys.readouterr().err


def test_conflict_projection_never_trades_the_data_loss_to_first_order():
    from puba_env.dynamics.train import _project_conflict
    torch.manual_seed(0)
    w, unused = torch.nn.Parameter(torch.randn(6)), torch.nn.Parameter(torch.randn(2))
    A, B = torch.randn(6), torch.randn(6)
    for sign in (1.0, -1.0):  # an extra term along the data's, then against it
        extra_dir = sign * A + 0.5 * B
        _project_conflict([w, unused], (A * w).sum(), (extra_dir * w).sum())
        g = w.grad.clone()
        if float(A @ extra_dir) >= 0:  # no conflict: the plain sum
            torch.testing.assert_close(g, A + extra_dir)
        else:  # the data loss falls along the step exactly as under its own gradient
            torch.testing.assert_close(g @ A, A @ A)
            # and the extra term keeps all of its gradient that is free of the conflict.
            torch.testing.assert_close(g - A, extra_dir - (extra_dir @ A) / (A @ A) * A)
        assert torch.equal(unused.grad, torch.zeros(2))
        w.grad = unused.grad = None
