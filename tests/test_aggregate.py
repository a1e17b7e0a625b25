"""Policy-driven data rounds and the gap probes they are judged by."""

import json

import numpy as np
import pytest

from puba_agents.gap import BangBang, OUTorque, Replay, mean_distance, run


@pytest.fixture(scope="module")
def tiny_policies(tmp_path_factory, tiny_model):
    from puba_agents.train import train
    root = tmp_path_factory.mktemp("pol")
    out = {}
    for env_id in ("Puba-Reach-v0", "Puba-Track-v0"):
        res = train(env_id, timesteps=1024, n_envs=16, model_path=tiny_model,
                    out=root / env_id, eval_freq=10**9, eval_episodes=4, progress=False,
                    env_overrides={"random_push": None})
        out[env_id] = res.out
    return out


def test_replay_on_the_same_backend_is_exact(tiny_model):
    closed = run("Puba-Track-v0", OUTorque(0.6, 1), 6, seed=3, model_path=tiny_model)
    again = run("Puba-Track-v0", Replay(closed.actions), 6, seed=3, model_path=tiny_model)
    assert mean_distance(closed, again) == 0.0
    mj = run("Puba-Track-v0", Replay(closed.actions), 6, seed=3, dynamics="mujoco")
    np.testing.assert_allclose(mj.keypoints[:, 0], closed.keypoints[:, 0], atol=1e-4)  # same start
    assert mean_distance(closed, mj) > 0.0


def test_mujoco_rollouts_record_states_that_replay(agent):
    from puba_env.simulation import Simulator
    r = run("Puba-Reach-v0", BangBang(2), 4, dynamics="mujoco", pool_split="train")
    nq, _ = Simulator(agent).step(r.qpos[:, :-1].reshape(-1, 14), r.qvel[:, :-1].reshape(-1, 14),
                                  r.torque.reshape(-1, 14))
    np.testing.assert_allclose(nq, r.qpos[:, 1:].reshape(-1, 14), atol=1e-9)


def test_pushes_let_go_are_collected_with_the_torques_that_moved_the_body(agent, tiny_model):
    """`collect`'s release share: 150-step episodes of a studio-like push and its release,
    whose recorded torques (the policy's plus the push's) replay the recorded states."""
    import puba_agents
    from puba_agents.aggregate import collect
    from puba_env.simulation import Simulator
    policy = puba_agents.pretrained("Puba-Reach-v0", method="distilled")
    eps = collect("Puba-Reach-v0", policy, tiny_model, 8, seed=1, noise=0.1,
                  release_share=0.5)
    long = [e for e in eps if e.qpos.shape[0] == 151]
    assert len(eps) == 8 and len(long) == 4
    sim = Simulator(agent)
    for e in long:
        nq, _ = sim.step(e.qpos[:-1], e.qvel[:-1], e.action[:-1])
        np.testing.assert_allclose(nq, e.qpos[1:], atol=1e-9)
    # A push held: the waist bends further from its start than in the 50-step episodes.
    bend = lambda e: np.abs(e.qpos[:51, :3] - e.qpos[:1, :3]).max()  # noqa: E731
    assert np.median([bend(e) for e in long]) > np.median([bend(e) for e in eps
                                                            if len(e) == 51])


def test_rest_starts_begin_still_and_half_of_reachs_hold(tiny_model):
    from puba_agents.baselines import ZeroTorque
    r = run("Puba-Reach-v0", ZeroTorque(), 6, seed=3, dynamics="mujoco", pool_split="train",
            rest_share=0.5)
    moving = np.abs(r.qvel[:, 0]).max(axis=1)
    assert np.all(moving[:3] == 0) and np.all(moving[3:] > 0)
    wrists = r.keypoints[:, 0, [12, 9]]
    held = np.abs(wrists - r.targets[:, 0]).max(axis=(1, 2))
    assert held[1] == 0 and held[0] > 1 and held[2] > 1
    # A rest start is the same pose as the drawn start, only still.
    drawn = run("Puba-Reach-v0", ZeroTorque(), 6, seed=3, dynamics="mujoco", pool_split="train")
    np.testing.assert_allclose(r.qpos[:, 0], drawn.qpos[:, 0], atol=1e-9)
    with pytest.raises(ValueError, match="rest_share"):
        run("Puba-Reach-v0", ZeroTorque(), 2, model_path=tiny_model, rest_share=1.5)


def test_raised_targets_reach_overhead_from_the_same_starts(tiny_model):
    from puba_agents.baselines import ZeroTorque
    from puba_agents.gap import raised_targets
    from puba_env.skeleton import KEYPOINT_INDEX
    kw = dict(episodes=10, seed=5, dynamics="mujoco", pool_split="train")
    r = run("Puba-Reach-v0", ZeroTorque(), raised_share=0.5, **kw)
    drawn = run("Puba-Reach-v0", ZeroTorque(), **kw)
    shoulders = r.keypoints[:, 0, [KEYPOINT_INDEX["r_shoulder"], KEYPOINT_INDEX["l_shoulder"]], 1]
    up = (r.targets[:, 0, :, 1] < shoulders - 40).any(axis=1)
    assert up[5:].all()
    np.testing.assert_array_equal(r.targets[:5], drawn.targets[:5])
    # The same starts, in their motion.
    np.testing.assert_allclose(r.qpos[:, 0], drawn.qpos[:, 0], atol=1e-9)
    np.testing.assert_allclose(r.qvel[:, 0], drawn.qvel[:, 0], atol=1e-9)
    pool = np.array([[[100.0, 50.0], [150.0, 120.0]], [[100.0, 120.0], [150.0, 120.0]]])
    start = np.zeros((13, 2))
    start[[KEYPOINT_INDEX["r_shoulder"], KEYPOINT_INDEX["l_shoulder"]], 1] = 100.0
    assert raised_targets(pool, start).tolist() == [True, False]
    # Shares that round up together leave the rest episodes at rest.
    both = run("Puba-Reach-v0", ZeroTorque(), episodes=3, seed=5, dynamics="mujoco",
               pool_split="train", rest_share=0.5, raised_share=0.5)
    assert np.all(both.qvel[:2, 0] == 0) and np.abs(both.qvel[2, 0]).max() > 0
    sh = both.keypoints[2, 0, [KEYPOINT_INDEX["r_shoulder"], KEYPOINT_INDEX["l_shoulder"]], 1]
    assert (both.targets[2, 0, :, 1] < sh - 40).any()
    for bad in (dict(raised_share=1.5), dict(raised_share=0.6, rest_share=0.6)):
        with pytest.raises(ValueError, match="share"):
            run("Puba-Reach-v0", ZeroTorque(), 2, model_path=tiny_model, **bad)
    with pytest.raises(ValueError, match="Reach"):
        run("Puba-Track-v0", ZeroTorque(), 2, model_path=tiny_model, raised_share=0.5)


def test_rounds_run_and_resume(tmp_path, tiny_model, tiny_policies, capsys):
    from puba_agents.aggregate import main
    from puba_env.datagen.pipeline import GenerateConfig, generate
    from puba_env.dataset import SOURCES, load_dataset
    data = tmp_path / "data"
    generate(data, GenerateConfig(frames=1000, frames_per_shard=1000, seed=1), progress=False,
             log=lambda s: None)
    args = ["--data", str(data), "--out", str(tmp_path / "agg"), "--rounds", "1",
            "--model-path", str(tiny_model), "--reach", str(tiny_policies["Puba-Reach-v0"]),
            "--track", str(tiny_policies["Puba-Track-v0"]), "--episodes", "6",
            "--dyn-minutes", "0.02", "--policy-steps", "512", "--report-episodes", "3",
            "--rest-share", "0.5"]
    assert main(args) == 0
    r1 = tmp_path / "agg" / "round_1"
    for stage in ("collect", "dyn", "policies", "report"):
        assert (r1 / f"{stage}.done.json").exists(), stage
    ds = load_dataset(r1 / "data")
    pol = ds["source"] == SOURCES.index("policy")
    assert pol.sum() == 2 * 6 * 51
    assert (~pol).sum() == len(load_dataset(data))
    rep = json.loads((r1 / "report.done.json").read_text())
    assert set(rep["policies"]) == {"Puba-Reach-v0", "Puba-Track-v0"}
    # Held-out errors of the round's model on the base data, per setup that has test windows.
    assert set(rep["heldout"]) <= {"synthetic", "mocap", "idle"}
    assert all(np.isfinite(v) and v > 0 for v in rep["heldout"].values())
    table = (tmp_path / "agg" / "rounds.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    assert len(rows) == 3 and rows[1].startswith("| 0 |") and rows[2].startswith("| 1 |")
    # A rerun finds every stage done and changes nothing.
    stamp = (r1 / "dyn" / "best.pt").stat().st_mtime_ns
    assert main(args) == 0
    assert (r1 / "dyn" / "best.pt").stat().st_mtime_ns == stamp
    # With no policy steps a round refits only the model and keeps the policies.
    more = [a if a != "1" else "2" for a in args]
    more[more.index("--policy-steps") + 1] = "0"
    assert main(more) == 0
    r2 = tmp_path / "agg" / "round_2"
    assert (r2 / "dyn" / "best.pt").exists() and not list(r2.glob("ppo_*"))
    rep2 = json.loads((r2 / "report.done.json").read_text())
    assert rep2["policies_dirs"] == {e: str(r1 / f"ppo_{e}") for e in rep["policies"]}
    assert rep2["model"] == str(r2 / "dyn" / "best.pt")
    # Rounds started from one model are not continued from another.
    other = tmp_path / "other.pt"
    other.write_bytes(tiny_model.read_bytes() + b"\0")
    moved = list(more)
    moved[moved.index("--model-path") + 1] = str(other)
    assert main(moved) == 2
    assert "another model_sha256_16" in capsys.readouterr().err
    start = tmp_path / "agg" / "start.json"
    assert json.loads(start.read_text())["model"] == str(tiny_model.resolve())
    # A folder made before start.json was kept is checked against its round 0 report.
    start.unlink()
    assert main(moved) == 2
    assert "round 0 report" in capsys.readouterr().err
    assert main(more) == 0 and start.exists()


def test_bad_arguments_are_refused(capsys):
    from puba_agents.aggregate import main
    assert main(["--data", "d", "--out", "o", "--model-path", "m", "--reach", "r", "--track", "t",
                 "--noise", "nan"]) == 2
    assert "--noise" in capsys.readouterr().err
    assert main(["--data", "d", "--out", "o", "--model-path", "m", "--reach", "r", "--track", "t",
                 "--rest-share", "2"]) == 2
    assert "--rest-share" in capsys.readouterr().err
    # A policy that is not there fails before any work; fine-tuning needs its SB3 run.
    for reach, steps in (("nowhere", "0"), ("pretrained", "100")):
        assert main(["--data", "d", "--out", "o", "--model-path", "m", "--reach", reach, "--track",
                     "pretrained", "--rounds", "1", "--policy-steps", steps]) == 2
        assert "puba-aggregate: error:" in capsys.readouterr().err
    assert main(["--data", "d", "--out", "o", "--model-path", "missing.pt", "--reach", "r",
                 "--track", "t", "--rounds", "1"]) == 2


def test_a_refit_keeps_a_hold_models_inputs_and_still_windows(tmp_path, tiny_model,
                                                              tiny_policies):
    from puba_agents.aggregate import main
    from puba_env.datagen.pipeline import GenerateConfig, generate
    from puba_env.dynamics.checkpoint import load_checkpoint, save_checkpoint
    from puba_env.dynamics.model import with_hold_input
    ck = load_checkpoint(tiny_model)
    hold = tmp_path / "hold.pt"
    save_checkpoint(hold, with_hold_input(ck.model), ck.stats,
                    train={"hold_share": 0.2, "hold_weight": 3.0})
    data = tmp_path / "data"
    generate(data, GenerateConfig(frames=1000, frames_per_shard=1000, seed=1), progress=False,
             log=lambda s: None)
    assert main(["--data", str(data), "--out", str(tmp_path / "agg"), "--rounds", "1",
                 "--model-path", str(hold), "--reach", str(tiny_policies["Puba-Reach-v0"]),
                 "--track", str(tiny_policies["Puba-Track-v0"]), "--episodes", "4",
                 "--dyn-minutes", "0.02", "--policy-steps", "0",
                 "--report-episodes", "2"]) == 0
    refit = load_checkpoint(tmp_path / "agg" / "round_1" / "dyn" / "best.pt")
    assert refit.config.hold_input
    assert refit.payload["train"]["hold_share"] == 0.2
    assert refit.payload["train"]["hold_weight"] == 3.0


def test_a_round_on_a_joint_space_model_fine_tunes_it_on_rollouts(tmp_path, tiny_joint_model,
                                                                   tiny_policies):
    from puba_agents.aggregate import main
    from puba_env.datagen.pipeline import GenerateConfig, generate
    from puba_env.dynamics.joint_inference import read_file
    data = tmp_path / "data"
    generate(data, GenerateConfig(frames=1000, frames_per_shard=1000, seed=1), progress=False,
             log=lambda s: None)
    args = ["--data", str(data), "--out", str(tmp_path / "agg"), "--rounds", "1",
            "--model-path", str(tiny_joint_model), "--reach", str(tiny_policies["Puba-Reach-v0"]),
            "--track", str(tiny_policies["Puba-Track-v0"]), "--episodes", "6",
            "--policy-steps", "0", "--report-episodes", "3", "--joint-epochs", "1",
            "--joint-rollout", "4", "--dyn-lr", "2e-4"]
    assert main(args) == 0
    r1 = tmp_path / "agg" / "round_1"
    tuned = r1 / "dyn.joint.npz"
    info = read_file(tuned)[1]
    assert info["init"] == str(tiny_joint_model) and info["rollout"] == 4
    assert info["focus_sources"] == ["policy", "rest"]
    rep = json.loads((r1 / "report.done.json").read_text())
    assert rep["model"] == str(tuned)
    assert all(np.isfinite(v) and v > 0 for v in rep["heldout"].values())
    stamp = tuned.stat().st_mtime_ns
    assert main(args) == 0  # a rerun finds the round done
    assert tuned.stat().st_mtime_ns == stamp
