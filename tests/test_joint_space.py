"""The joint-space model: fit, files, the simulator's projection, and envs running on it."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch

import puba_env  # noqa: F401
from puba_env.dynamics import joint_space as js
from puba_env.kinematics import TorchKinematics


@pytest.fixture(scope="module")
def joint_model(tiny_joint_model):
    return tiny_joint_model


def test_fit_learns_and_the_file_round_trips(agent):
    rng = np.random.default_rng(0)
    n = 8192
    q = rng.uniform(agent.lower, agent.upper, (n, 14))
    qd = rng.normal(0, 1, (n, 14))
    tau = rng.normal(0, 0.2, (n, 14)) * agent.torque_limit
    from puba_env.simulation import Simulator
    _, nxt = Simulator(agent).step(q, qd, tau)
    step, losses = js.fit(q, qd, tau, nxt, epochs=25, hidden=32, batch=1024, progress=False)
    assert losses[-1] < 0.5 * losses[0]


def test_saved_model_loads_to_the_same_steps(joint_model, agent, tmp_path):
    step = js.load(joint_model, agent)
    q = torch.as_tensor(np.tile(agent.rest_qpos(), (3, 1)))
    qd, tau = torch.zeros(3, 14, dtype=torch.float64), torch.full((3, 14), 5.0,
                                                                   dtype=torch.float64)
    again = js.load(js.save(step, tmp_path / "copy.joint.npz"), agent)
    for a, b in zip(step(q, qd, tau), again(q, qd, tau)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="must end in .joint.npz"):
        js.save(step, tmp_path / "copy.pt")
    np.savez(tmp_path / "other.joint.npz", w0=np.zeros(3))
    with pytest.raises(ValueError, match="not a joint-space model"), \
            pytest.warns(UserWarning, match="carries no checksum"):
        js.load(tmp_path / "other.joint.npz")
    with pytest.raises(FileNotFoundError):
        js.load(tmp_path / "none.joint.npz")


@pytest.mark.parametrize("batch", [1, 7, 200])
def test_the_compiled_step_is_the_torch_modules(joint_model, agent, batch):
    """Small batches (one compiled loop) and large ones (BLAS products) both give the torch
    module's next state, to float32 rounding of the MLP; the kinematics are MuJoCo's."""
    from puba_env.dynamics.joint_inference import SMALL_BATCH, JointSpaceModel
    assert 7 <= SMALL_BATCH < 200
    rng = np.random.default_rng(batch)
    q = rng.uniform(agent.lower, agent.upper, (batch, 14))
    q[:, 3] = agent.upper[3]  # a joint at its end, where the limit features switch
    qd = rng.normal(0, 2, (batch, 14))
    tau = rng.uniform(-1.2, 1.2, (batch, 14)) * agent.torque_limit
    with torch.no_grad():
        tq, tqd = js.load(joint_model, agent)(*(torch.as_tensor(a) for a in (q, qd, tau)))
    model = JointSpaceModel(joint_model, agent, num_threads=1)
    q1, qd1 = q.copy(), qd.copy()
    model.step(q1, qd1, tau)
    np.testing.assert_allclose(qd1, tqd.numpy(), atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(q1, tq.numpy(), atol=1e-7)
    np.testing.assert_allclose(model.keypoints(q1), agent.keypoints(q1), atol=1e-9)


def test_a_file_with_wrong_layers_is_refused(joint_model, tmp_path):
    from puba_env.dynamics.joint_inference import JointSpaceModel, read_file, write_file
    arrays, info = read_file(joint_model)
    arrays["w0"] = arrays["w0"][:, :-1]
    bad = write_file(tmp_path / "bad.joint.npz", arrays, info)
    with pytest.raises(ValueError, match="do not fit"):
        JointSpaceModel(bad)
    del arrays["qd_std"]
    with pytest.raises(ValueError, match="lacks the array"):
        JointSpaceModel(write_file(tmp_path / "bad2.joint.npz", arrays, info))


def test_the_simulators_projection_stops_joints_at_their_ends(joint_model, agent):
    """Driven hard past its ranges, the model's joints stop exactly at the ends with no
    velocity into them, as the simulator's do."""
    step = js.load(joint_model, agent)
    q = torch.as_tensor(np.tile(agent.rest_qpos(), (2, 1)))
    qd = torch.as_tensor(np.stack([np.full(14, 400.0), np.full(14, -400.0)]))
    q1, qd1 = step(q, qd, torch.zeros(2, 14, dtype=torch.float64))
    lo, hi = torch.as_tensor(agent.lower), torch.as_tensor(agent.upper)
    assert torch.all(q1 >= lo) and torch.all(q1 <= hi)
    assert torch.all(qd1[0][q1[0] == hi] <= 0) and torch.all(qd1[1][q1[1] == lo] >= 0)
    assert (q1[0] == hi).sum() >= 12 and (q1[1] == lo).sum() >= 12


def test_env_on_a_joint_space_model_is_its_rollout(joint_model, agent):
    env = gym.make("Puba-Track-v0", dynamics="joint", model_path=str(joint_model)).unwrapped
    assert type(env.core.backend).__name__ == "JointSpaceBackend"
    _, info = env.reset(seed=3)
    step, fk = js.load(joint_model, agent), TorchKinematics(agent)
    q = torch.as_tensor(env.core.backend.qpos.copy())
    qd = torch.as_tensor(env.core.backend.qvel.copy())
    np.testing.assert_allclose(fk(q).numpy()[0], info["keypoints"], atol=1e-3)  # a pool start
    # ... is on the body (its float32 rounding is no offset the bone projection must follow)
    assert not env.core.backend.offset_set.any()
    rng = np.random.default_rng(1)
    for t in range(20):
        _, _, term, _, info = env.step(rng.uniform(-1, 1, 14).astype(np.float32))
        with torch.no_grad():
            q, qd = step(q, qd, torch.as_tensor(env.core.applied_torque.copy()))
            x = fk(q).numpy()[0]
        # The compiled MLP sums in float32 in another order than torch's.
        np.testing.assert_allclose(env.core.backend.qpos[0], q.numpy()[0], atol=1e-6)
        np.testing.assert_allclose(info["keypoints"], np.clip(x, env.core.kp_min,
                                                              env.core.kp_max), atol=1e-3)
        if term:
            break
    assert t >= 5


def test_pickled_and_vector_envs_and_starts_from_keypoints(joint_model):
    env = gym.make("Puba-Reach-v0", dynamics="joint", model_path=str(joint_model)).unwrapped
    env.reset(seed=2)
    a = np.full(14, 0.3, np.float32)
    for _ in range(4):
        env.step(a)
    copy = pickle.loads(pickle.dumps(env))
    for _ in range(3):
        np.testing.assert_array_equal(env.step(a)[0], copy.step(a)[0])
    x = env.core.x[0].copy()
    obs, info = env.reset(options={"keypoints": x})  # lifted by 2D IK
    np.testing.assert_allclose(info["keypoints"], x, atol=1e-6)  # starts where it was told
    venv = gym.make_vec("Puba-Reach-v0", num_envs=6, vectorization_mode="vector_entry_point",
                        dynamics="joint", model_path=str(joint_model))
    venv.reset(seed=0)
    o, r, *_ = venv.step(np.zeros((6, 14), np.float32))
    assert o.shape == (6, 56) and np.isfinite(r).all()


def test_each_world_refuses_the_other_worlds_files(joint_model, tiny_model):
    with pytest.raises(ValueError, match="joint-space model: it goes with dynamics='joint'"):
        gym.make("Puba-Reach-v0", model_path=[str(tiny_model), str(joint_model)])
    with pytest.raises(ValueError, match="goes with dynamics='joint'"):
        gym.make("Puba-Reach-v0", model_path=str(joint_model))
    with pytest.raises(ValueError, match="not a joint-space model"):
        gym.make("Puba-Reach-v0", dynamics="joint", model_path=str(tiny_model))
    with pytest.raises(ValueError, match="one joint-space model file, not a list"):
        gym.make("Puba-Reach-v0", dynamics="joint", model_path=[str(joint_model)] * 2)


def test_cli_refuses_another_suffix(tmp_path, capsys):
    from puba_env.dynamics.cli import main
    assert main(["joint-train", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt")]) == 2
    assert "must end in .joint.npz" in capsys.readouterr().err


def test_rollout_fine_tune_lowers_the_rollout_error(joint_model, tmp_path):
    """`joint-train --init M --rollout K` fine-tunes M on K-step rollouts: its rollout
    error on those windows falls, and the file records where it started from."""
    from puba_env.dynamics.cli import main
    from puba_env.dynamics.joint_inference import read_file
    data = read_file(joint_model)[1]["data"]
    q, qd, tau = js.rollout_windows(data, 6)
    fk = TorchKinematics()

    def error(path):
        step = js.load(path)
        qt, qdt, x = torch.as_tensor(q[:, 0]), torch.as_tensor(qd[:, 0]), 0.0
        with torch.no_grad():
            for t in range(tau.shape[1]):
                qt, qdt = step(qt, qdt, torch.as_tensor(tau[:, t]))
                x += (fk(qt) - fk(torch.as_tensor(q[:, t + 1]))).norm(dim=-1).mean().item()
        return x / tau.shape[1]

    out = tmp_path / "tuned.joint.npz"
    assert main(["joint-train", "--data", data, "--init", str(joint_model), "--rollout", "6",
                 "--epochs", "60", "--lr", "2e-3", "--out", str(out)]) == 0
    assert error(out) < 0.85 * error(joint_model)
    info = read_file(out)[1]
    assert info["init"] == str(joint_model) and info["rollout"] == 6
    with pytest.raises(ValueError, match="needs both"):
        js.train_main(data, str(tmp_path / "x.joint.npz"), 1, rollout=4)


def test_cli_weights_sources_only_of_a_rollout_fine_tune(joint_model, tmp_path, capsys):
    """`--focus-sources` draws a share of a rollout fine-tune's windows from those sources;
    without a fine-tune, or with a share that leaves nothing else, it is refused."""
    from puba_env.dynamics.cli import main
    from puba_env.dynamics.joint_inference import read_file
    data = read_file(joint_model)[1]["data"]
    out = str(tmp_path / "f.joint.npz")
    assert main(["joint-train", "--data", data, "--out", out, "--focus-sources", "mocap"]) == 2
    assert "--focus-sources weights the windows of a rollout fine-tune" in capsys.readouterr().err
    base = ["joint-train", "--data", data, "--init", str(joint_model), "--rollout", "4",
            "--epochs", "1", "--out", out, "--focus-sources", "mocap"]
    assert main(base + ["--focus-share", "1.0"]) == 2
    assert "--focus-share must lie in [0, 1)" in capsys.readouterr().err
    assert main(base + ["--focus-share", "0.5"]) == 0
    assert read_file(out)[1]["init"] == str(joint_model)
    all_windows = js.rollout_windows(data, 4)[0]
    focused = js.rollout_windows(data, 4, focus_sources=("mocap",), focus_share=0.5)[0]
    assert len(focused) > len(all_windows)  # the mocap windows repeated up to half
