"""Closed loops of a policy replayed on the model (`puba_agents.closed_loop`): the replay is
the env's own closed loop, and a fine-tuning with it moves the model towards physics along
the policy's closed loops."""

import numpy as np
import pytest
import torch

from puba_agents.closed_loop import (ClosedLoops, ClosedLoopTerm, ReleasePush, _Loops,
                                     closed_loop_rollout, fit, main, record, torch_actor)
from puba_agents.gap import run
from puba_agents.baselines import PolicyController


@pytest.fixture(scope="module")
def reach():
    import puba_agents
    return puba_agents.pretrained("Puba-Reach-v0", method="distilled")


def test_the_replay_on_the_model_is_the_envs_closed_loop(reach, tmp_path):
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.inference import default_weights_path
    loops = record("Puba-Reach-v0", reach, "pretrained:distilled", 8, seed=5, push=True)
    assert len(loops) >= 6 and loops.obs.shape[1:] == (50, 56)
    loops = ClosedLoops.load(loops.save(tmp_path / "l.npz"))  # survives its file
    assert loops.env_id == "Puba-Reach-v0" and np.abs(loops.push).max() > 0
    model = load_checkpoint(default_weights_path()).model.float()
    with torch.no_grad():
        xp = closed_loop_rollout(model, _Loops(loops, torch_actor(reach)),
                                 torch.arange(len(loops))).numpy()
    # The env's learned closed loop of the same episodes (no noise, pushes as recorded:
    # the same seeds draw them), without the bone projection the replay leaves out.
    from puba_agents.aggregate import COLLECT_PUSH
    env = run("Puba-Reach-v0", PolicyController(reach), 8, seed=5, dynamics="learned",
              model_path=default_weights_path(), pool_split="train",
              env_kwargs={"random_push": COLLECT_PUSH}, bone_limits=False)
    mj = run("Puba-Reach-v0", PolicyController(reach), 8, seed=5, dynamics="mujoco",
             pool_split="train", env_kwargs={"random_push": COLLECT_PUSH})
    kept = env.keypoints[mj.alive[:, -1]][:, 1:]
    gap_env = np.linalg.norm(kept - loops.x[:, 1:], axis=-1).mean()
    assert np.linalg.norm(xp - kept, axis=-1).max() < 0.05
    assert gap_env > 0.5  # the model is not physics: there is something to fit


def test_a_push_let_go_is_replayed_as_the_env_steps_it(reach):
    """The studio's push recorded on MuJoCo (torques of a force through the body's Jacobian,
    then released) and replayed: the torch replay of a 2D GRU is the env's closed loop on it under
    the same torques (`gap.Pushed`), which is also what the gap report's probe runs."""
    from puba_agents.gap import Pushed
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.inference import default_weights_path
    rp = ReleasePush(start=(3, 5), duration=(10, 20), horizon=60)
    loops = record("Puba-Reach-v0", reach, "pretrained:distilled", 6, seed=2, release=rp)
    assert len(loops) == 6 and loops.x.shape[1] == 61  # falls are kept too
    pushed = np.abs(loops.push).sum(-1) > 1.0
    assert pushed[:, :3].sum() == 0 and pushed[:, 25:].sum() == 0 and pushed[:, 5:13].all()
    mj_move = np.linalg.norm(loops.x[:, 25] - loops.x[:, 0], axis=-1).max(-1)
    assert np.median(mj_move) > 3.0  # the push moves the body
    env = run("Puba-Reach-v0", Pushed(PolicyController(reach), loops.push), 6, seed=2,
              model_path=default_weights_path(), pool_split="train",
              env_kwargs={"horizon": 60}, rest_share=0.5, bone_limits=False)
    model = load_checkpoint(default_weights_path()).model.float()
    with torch.no_grad():
        xp = closed_loop_rollout(model, _Loops(loops, torch_actor(reach)),
                                 torch.arange(len(loops))).numpy()
    assert np.linalg.norm(xp - env.keypoints[:, 1:], axis=-1).max() < 0.05


def test_holds_from_rest_start_still_and_keep_every_episode(reach):
    """The holds that `--hold-episodes` records: every episode starts at rest (the body
    still, as a photo's person starts), every other Reach one with its wrists as targets,
    and none is dropped, however it ends."""
    from puba_env.skeleton import NUM_KEYPOINTS as K
    loops = record("Puba-Reach-v0", reach, "pretrained:distilled", 4, seed=3, hold_horizon=40)
    assert len(loops) == 4 and loops.x.shape[1] == 41
    assert np.all(loops.qvel0 == 0) and np.abs(loops.dx[:, 0]).max() < 1e-9
    goal = loops.obs[:, 0, 4 * K:4 * K + 4]  # (wrist - target) / half at the start
    assert np.abs(goal[1::2]).max() < 1e-6 and np.abs(goal[0::2]).max() > 0.02
    assert np.abs(loops.push).max() == 0
    with pytest.raises(ValueError, match="not both"):
        record("Puba-Reach-v0", reach, "pretrained:distilled", 2, seed=3, hold_horizon=40,
               release=ReleasePush())


def test_fitting_the_closed_loops_brings_the_model_closer(reach, tiny_model, tmp_path):
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.toydata import make_toy_dataset
    data = make_toy_dataset(tmp_path / "data", episodes=12, length=30, seed=0)
    logs: list[str] = []
    summary = fit(str(data), str(tmp_path / "run"), str(tiny_model),
                  [("Puba-Reach-v0", "pretrained:distilled")], weight=50.0, episodes=8,
                  val_episodes=4,
                  loops_batch=4, lr=1e-2, minutes=None, epochs=6, epoch_windows=20, focus_share=0.0,
                  threads=1, progress=False, log=logs.append, window=10, batch=10,
                  val_max_windows=8)
    assert summary["epochs"] == 6
    hist = summary["history"]
    px = [h["val_extra_Puba-Reach-v0_px"] for h in hist]
    assert all(h["val_loss"] > h["val_loss_data"] for h in hist)
    before = load_checkpoint(tiny_model).model.float()
    after = load_checkpoint(tmp_path / "run" / "dyn" / "best.pt").model.float()
    val = ClosedLoops.load(tmp_path / "run" / "closed_loops" / "val_0.npz")
    term = ClosedLoopTerm([], [_Loops(val, torch_actor(reach))], weight=1.0)
    with torch.no_grad():
        b, a = term.validate(before)["loss"], term.validate(after)["loss"]
    assert a < 0.8 * b, (b, a, px)
    assert any("closed loops: Puba-Reach-v0" in m for m in logs)
    # A rerun reuses the recorded closed loops.
    stamp = (tmp_path / "run" / "closed_loops" / "train_0.npz").stat().st_mtime_ns
    fit(str(data), str(tmp_path / "run"), str(tiny_model),
        [("Puba-Reach-v0", "pretrained:distilled")],
        weight=50.0, episodes=8, val_episodes=4, loops_batch=4, minutes=None, epochs=4,
        epoch_windows=20, focus_share=0.0, threads=1, progress=False, log=logs.append,
        window=10, batch=10, val_max_windows=8)
    assert (tmp_path / "run" / "closed_loops" / "train_0.npz").stat().st_mtime_ns == stamp


def test_a_wider_model_starts_from_the_narrow_one(tiny_model, tmp_path):
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.toydata import make_toy_dataset
    data = make_toy_dataset(tmp_path / "data", episodes=8, length=30, seed=1)
    narrow = load_checkpoint(tiny_model).config
    logs: list[str] = []
    summary = fit(str(data), str(tmp_path / "run"), str(tiny_model),
                  [("Puba-Reach-v0", "pretrained:distilled")], weight=1.0, episodes=4,
                  val_episodes=2,
                  loops_batch=2, minutes=None, epochs=1, epoch_windows=10, focus_share=0.0,
                  threads=1, progress=False, log=logs.append, window=10, batch=10,
                  val_max_windows=4, hidden=narrow.hidden_size + 8, extra_projection=True,
                  hold_episodes=2, hold_horizon=12)
    wide = load_checkpoint(tmp_path / "run" / "dyn" / "best.pt").config
    assert wide.hidden_size == narrow.hidden_size + 8
    assert wide.embed_size == narrow.embed_size
    assert any(m.startswith("widened") for m in logs)
    # The holds from rest are a set of their own, scored with the others.
    hist = summary["history"]
    assert any("closed loops: Puba-Reach-v0 4, Puba-Reach-v0 2" in m for m in logs), logs
    assert np.isfinite(hist[-1]["val_extra_Puba-Reach-v0_hold_px"])


def test_bad_arguments_are_refused():
    with pytest.raises(SystemExit):
        main(["--data", "d", "--out", "o", "--init", "m", "--policy", "Puba-Nope=pretrained"])
    with pytest.raises(SystemExit):
        main(["--data", "d", "--out", "o", "--init", "m", "--policy", "Puba-Reach-v0=x",
              "--episodes", "2"])
    with pytest.raises(SystemExit):
        main(["--data", "d", "--out", "o", "--init", "m", "--policy", "Puba-Reach-v0=x",
              "--focus-sources", "nope"])
    with pytest.raises(SystemExit):
        main(["--data", "d", "--out", "o", "--init", "m", "--policy", "Puba-Reach-v0=x",
              "--hold-horizon", "1"])
    with pytest.raises(ValueError, match="weight must be"):
        ClosedLoopTerm([], [], weight=0.0)
