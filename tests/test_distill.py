"""`puba-distill`: the 3D teacher really solves the tasks on physics, and DAgger's student is
an ordinary, resumable PUBA policy."""

import json

import numpy as np
import pytest

from puba_agents.distill import Teacher, distill, main
from puba_agents.evaluate import load_policy
from puba_agents.gap import _task_scores, run


@pytest.mark.parametrize("plan", ["step", "once"])
def test_teacher_reaches_on_physics(plan):
    teacher = Teacher("reach", reach_plan=plan)
    # (the per-step teacher solves an IK every step: fewer episodes keep the test short)
    n = 8 if plan == "once" else 4
    scores = _task_scores(run("Puba-Reach-v0", teacher, n, seed=10_000, dynamics="mujoco"))
    teacher.close()
    # 98 % (step) and 97 % (once) of 64 test episodes, final wrist error 2 px; zero torque
    # succeeds in few.
    assert scores["success"] >= 0.75
    assert scores["wrist_l2_final"] < 5.0
    with pytest.raises(ValueError, match="reach_plan"):
        Teacher("reach", reach_plan="sometimes")


def test_teacher_tracks_on_physics():
    teacher = Teacher("track")
    tracked = _task_scores(run("Puba-Track-v0", teacher, 3, seed=10_000, dynamics="mujoco"))
    teacher.close()
    # 2.1 px on 64 test episodes; zero torque is at about 29 px.
    assert tracked["wrist_l2"] < 5.0


def test_teacher_needs_the_joint_state():
    teacher = Teacher("track")
    with pytest.raises(ValueError, match="mujoco"):
        run("Puba-Track-v0", teacher, 2, seed=0, dynamics="learned")
    teacher.close()


def test_dagger_student_is_a_resumable_policy(tmp_path):
    out = tmp_path / "reach"
    recs = distill("Puba-Reach-v0", out, iterations=2, episodes=4, epochs=2, eval_episodes=2,
                   log=lambda m: None)
    assert [r["iteration"] for r in recs] == [0, 1]
    assert recs[0]["beta"] == 1.0 and recs[1]["beta"] == 0.5
    with np.load(out / "iter_0.npz") as z:
        obs, labels = z["obs"], z["labels"]
    # One labelled observation per living step (the teacher rarely lets anyone fall).
    assert obs.shape[1] == 56 and labels.shape == (obs.shape[0], 14)
    assert 150 <= obs.shape[0] <= 4 * 50
    assert np.all(np.abs(labels) <= 1.0) and np.abs(labels).max() > 0.05
    sizes = [np.load(out / f"iter_{k}.npz")["obs"].shape[0] for k in range(2)]
    assert recs[1]["samples"] == sum(sizes)
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["env_id"] == "Puba-Reach-v0" and len(summary["iterations"]) == 2
    for name in ("model.zip", "vecnormalize.pkl", "policy.pt", "obs_stats.npz"):
        assert (out / name).exists(), name
    assert not list(out.glob(".*tmp*"))
    pol = load_policy(str(out), "Puba-Reach-v0")
    a, _ = pol.predict(obs[:3])
    assert a.shape == (3, 14) and np.all(np.isfinite(a))
    # A rerun with more iterations keeps the finished ones and goes on from their student.
    before = (out / "iter_0.npz").stat().st_mtime_ns
    recs2 = distill("Puba-Reach-v0", out, iterations=3, episodes=4, epochs=1,
                    eval_episodes=2, log=lambda m: None)
    assert (out / "iter_0.npz").stat().st_mtime_ns == before
    assert recs2[:2] == [json.loads((out / f"iter_{k}.done.json").read_text())
                         for k in range(2)]
    assert recs2[2]["samples"] == sum(sizes) + np.load(out / "iter_2.npz")["obs"].shape[0]


def test_cli_refuses_bad_arguments(capsys, tmp_path):
    assert main(["--env", "Puba-Track-v0", "--out", str(tmp_path), "--iterations", "0"]) == 2
    assert "--iterations" in capsys.readouterr().err
    assert main(["--env", "Puba-Track-v0", "--out", str(tmp_path), "--noise", "nan"]) == 2
    assert "--noise" in capsys.readouterr().err
    assert main(["--env", "Puba-Reach-v0", "--out", str(tmp_path), "--net-arch", "256,x"]) == 2
    assert "--net-arch" in capsys.readouterr().err
    assert main(["--env", "Puba-Reach-v0", "--out", str(tmp_path), "--rest-share", "1.5"]) == 2
    assert "--rest-share" in capsys.readouterr().err
    assert main(["--env", "Puba-Reach-v0", "--out", str(tmp_path), "--raised-share", "-1"]) == 2
    assert "--raised-share" in capsys.readouterr().err


def test_cli_rollouts_take_env_arguments(tmp_path, capsys, monkeypatch):
    """--env-kwarg reaches the rollouts (on top of the config's arguments) and the summary."""
    import puba_agents.gap as gap
    seen, shares, raised = [], [], []
    real_run = gap.run

    def recording_run(*args, **kwargs):
        seen.append(kwargs.get("env_kwargs"))
        shares.append(kwargs.get("rest_share", 0.0))
        raised.append(kwargs.get("raised_share", 0.0))
        return real_run(*args, **kwargs)

    monkeypatch.setattr(gap, "run", recording_run)
    common = ["--env", "Puba-Reach-v0", "--iterations", "1", "--episodes", "2", "--epochs", "1",
              "--eval-episodes", "2"]
    push = ("random_push={prob: 1.0, magnitude: [300, 300], duration: [10, 10], "
            "start: [5, 5], joints: [waist_lateral]}")
    assert main(common + ["--out", str(tmp_path / "pushed"), "--env-kwarg", push]) == 0
    rollouts = [kw for kw in seen if kw]  # the scoring episodes run without env arguments
    assert rollouts and rollouts[0]["random_push"]["magnitude"] == [300, 300]
    summary = json.loads((tmp_path / "pushed" / "train_summary.json").read_text())
    assert summary["env_overrides"]["random_push"]["joints"] == ["waist_lateral"]
    # --rest-share reaches the rollouts (not the scoring episodes) and the summary.
    shares.clear()
    assert main(common + ["--out", str(tmp_path / "rest"), "--rest-share", "0.5"]) == 0
    assert shares[0] == 0.5 and set(shares[1:]) == {0.0}
    assert json.loads((tmp_path / "rest" / "train_summary.json").read_text())["rest_share"] == 0.5
    raised.clear()
    assert main(common + ["--out", str(tmp_path / "raised"), "--raised-share", "0.5"]) == 0
    assert raised[0] == 0.5 and set(raised[1:]) == {0.0}
    summary = json.loads((tmp_path / "raised" / "train_summary.json").read_text())
    assert summary["raised_share"] == 0.5
    capsys.readouterr()
    assert main(common + ["--out", str(tmp_path / "bad"), "--env-kwarg",
                          "random_push={bogus: 1}"]) == 2
    assert "random_push" in capsys.readouterr().err
    assert main(common + ["--out", str(tmp_path / "bad"), "--env-kwarg", "random_push"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_members_side_by_side_are_one_policy_that_acts_as_their_mean():
    import torch
    from puba_agents.distill import Members, fit_student, new_student
    from puba_agents.policy import NormalizedPolicy
    model, venv = new_student("Puba-Reach-v0", None, [16, 16], members=3)
    policy = model.policy
    assert [m.out_features for m in policy.mlp_extractor.policy_net
            if isinstance(m, torch.nn.Linear)] == [48, 48]
    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 56)).astype(np.float32)
    Y = np.tanh(0.5 * X[:, :14]).astype(np.float32)
    mean, var = X.mean(0).astype(np.float64), X.var(0).astype(np.float64)
    fit_student(policy, X, Y, mean, var, epochs=3, lr=1e-3, batch=64, seed=0, members=3)
    net = Members(policy, 3)  # split back out of the policy's layers
    Xn = torch.as_tensor(NormalizedPolicy(policy, mean, var).normalize(X))
    with torch.no_grad():
        whole = policy.get_distribution(Xn).distribution.mean
        each = net.forward(Xn.expand(3, -1, -1))
    np.testing.assert_allclose(whole.numpy(), each.mean(0).numpy(), atol=1e-5)
    # Fitted from their own initialisations and batch orders, the members differ.
    assert float((each[0] - each[1]).abs().mean()) > 1e-3
    # and the policy is an ordinary one: block 0 of layer 2 sees nothing of block 1.
    w2 = policy.mlp_extractor.policy_net[2].weight.detach()
    assert float(w2[:16, 16:].abs().max()) == 0.0 and float(w2[:16, :16].abs().max()) > 0
    with pytest.raises(ValueError, match="members"):
        Members(policy, 5)
    venv.close()


def test_labels_copied_from_another_run_are_refitted(tmp_path):
    """A folder with every iteration's labels but no student (copied, to be fitted with other
    --members) gets a student fitted to all of them, and a policy that loads."""
    import shutil
    src, dst = tmp_path / "src", tmp_path / "dst"
    distill("Puba-Reach-v0", src, iterations=1, episodes=3, epochs=1, eval_episodes=2,
            log=lambda m: None)
    dst.mkdir()
    for f in src.glob("iter_*"):
        shutil.copy(f, dst / f.name)
    logs: list[str] = []
    recs = distill("Puba-Reach-v0", dst, iterations=1, episodes=3, epochs=1, eval_episodes=2,
                   members=2, log=logs.append)
    assert any("refitted" in m for m in logs) and recs[0]["refit"]
    assert json.loads((dst / "train_summary.json").read_text())["members"] == 2
    pol = load_policy(str(dst), "Puba-Reach-v0")
    with np.load(dst / "iter_0.npz") as z:
        assert pol.predict(z["obs"][:2])[0].shape == (2, 14)
    assert main(["--env", "Puba-Reach-v0", "--out", str(tmp_path / "x"), "--members", "0"]) == 2
