"""puba_agents: config parsing, PPO training with checkpoints and resume, evaluation, baselines."""

import json
import math

import numpy as np
import pytest
import torch
import yaml

from puba_agents.config import default_config_path, load_config

TINY = {
    "n_envs": 8, "n_timesteps": 1024, "policy": "MlpPolicy", "n_steps": 64, "batch_size": 256,
    "gamma": 0.98, "learning_rate": "lin_3e-4", "ent_coef": 0.0, "clip_range": 0.2,
    "n_epochs": 1, "gae_lambda": 0.95,
    "policy_kwargs": "dict(net_arch=dict(pi=[16], vf=[16]), activation_fn=nn.Tanh)",
    "normalize": True, "env_kwargs": {"success_threshold_px": 12.0},
}


@pytest.fixture(scope="module")
def tiny_run(tiny_model, tmp_path_factory):
    from puba_agents.train import train
    root = tmp_path_factory.mktemp("ppo")
    cfg = root / "tiny.yml"
    cfg.write_text(yaml.safe_dump({"Puba-Reach-v0": TINY}))
    res = train("Puba-Reach-v0", config=cfg, seed=3, out=root / "run",
                model_path=tiny_model, eval_freq=512, eval_episodes=8, checkpoint_freq=512,
                progress=True)
    return res, cfg


def test_shipped_config_parses():
    for env_id in ("Puba-Reach-v0", "Puba-Track-v0"):
        spec = load_config(None, env_id)
        assert spec.policy == "MlpPolicy" and spec.n_envs >= 32
        assert "net_arch" in spec.policy_kwargs and spec.norm_kwargs is not None
        assert {"n_steps", "batch_size", "gamma", "learning_rate"} <= set(spec.ppo_kwargs)
        tune = load_config(default_config_path().with_name("ppo_finetune.yml"), env_id)
        assert tune.ppo_kwargs["learning_rate"](1.0) < spec.ppo_kwargs["learning_rate"](1.0)
        assert "random_push" in tune.env_kwargs
    track = load_config(default_config_path(), "puba_env:Puba-Track-v0")
    assert "waist_lateral" in track.env_kwargs["random_push"]["joints"]


def test_config_errors(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text(yaml.safe_dump({"Puba-Reach-v0": {"n_steps": 8, "nsteps": 8}}))
    with pytest.raises(ValueError, match="unknown keys"):
        load_config(bad, "Puba-Reach-v0")
    with pytest.raises(ValueError, match="no section"):
        load_config(bad, "Puba-Track-v0")
    bad.write_text(yaml.safe_dump({"Puba-Reach-v0": {"policy_kwargs": "__import__('os')"}}))
    with pytest.raises(ValueError, match="policy_kwargs"):
        load_config(bad, "Puba-Reach-v0")
    spec = load_config(tmp_path / "x.yml" if False else default_config_path(), "Puba-Reach-v0")
    assert spec.env_id == "Puba-Reach-v0"


def test_training_saves_model_stats_logs_and_curves(tiny_run):
    res, _ = tiny_run
    out = res.out
    assert res.timesteps >= 1024
    for f in ("model.zip", "vecnormalize.pkl", "policy.pt", "obs_stats.npz", "config.yml", "train_summary.json",
              "learning_curves.png", "eval/evaluations.npz", "eval/task_errors.npz",
              "best/best_model.zip", "best/vecnormalize.pkl", "best/policy.pt",
              "best/obs_stats.npz", "train_from0.monitor.csv"):
        assert (out / f).exists(), f
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "rl_model_1024_steps.zip", "rl_model_512_steps.zip",
        "rl_model_vecnormalize_1024_steps.pkl", "rl_model_vecnormalize_512_steps.pkl"]
    assert any((out / "tb").rglob("events.out.tfevents*"))
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["env_kwargs"]["success_threshold_px"] == 12.0
    errs = np.load(out / "eval" / "task_errors.npz")
    assert errs["timesteps"].tolist() == [512, 1024] and np.isfinite(errs["mean_errors"]).all()
    # best/ is the evaluation of the lowest mean wrist error, not of the highest return.
    from stable_baselines3 import PPO
    best = PPO.load(str(out / "best" / "best_model.zip"), device="cpu")
    assert best.num_timesteps == errs["timesteps"][np.argmin(errs["mean_errors"])]


def test_best_model_is_the_lowest_wrist_error_not_the_highest_return(tmp_path, monkeypatch):
    """Two evaluations where the return and the wrist error disagree: best/ takes the one
    that tracked closer, and a resumed run keeps the best error it had."""
    import stable_baselines3.common.callbacks as sb3_callbacks
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure

    from puba_agents.callbacks import SaveVecNormalizeCallback, TaskErrorEvalCallback
    model = PPO("MlpPolicy", make_vec_env("Pendulum-v1", 1), n_steps=64, batch_size=64,
                device="cpu")
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    evals = iter([(10.0, 30.0), (1.0, 5.0), (20.0, 8.0)])  # (return, wrist error px)

    def fake_evaluate(model, env, n_eval_episodes, callback=None, **kw):
        ret, err = next(evals)
        for _ in range(n_eval_episodes):
            callback({"done": True, "info": {"task_error_px": err}}, {})
        return [ret] * n_eval_episodes, [50] * n_eval_episodes

    monkeypatch.setattr(sb3_callbacks, "evaluate_policy", fake_evaluate)
    saved = []
    monkeypatch.setattr(SaveVecNormalizeCallback, "_on_step",
                        lambda self: saved.append(model.num_timesteps) or True)
    cb = TaskErrorEvalCallback(make_vec_env("Pendulum-v1", 1), n_eval_episodes=2, eval_freq=1,
                               log_path=str(tmp_path / "eval"),
                               best_model_save_path=str(tmp_path / "best"),
                               callback_on_new_best=SaveVecNormalizeCallback(tmp_path / "x"))
    cb.init_callback(model)
    for step in (100, 200, 300):
        model.num_timesteps = step
        cb.on_step()
    assert saved == [100, 200] and cb.best_task_error == 5.0
    assert PPO.load(str(tmp_path / "best" / "best_model.zip"), device="cpu").num_timesteps == 200
    again = TaskErrorEvalCallback(make_vec_env("Pendulum-v1", 1), eval_freq=1,
                                  log_path=str(tmp_path / "eval"))
    again.restore_history(300)
    assert again.best_task_error == 5.0


def test_resume_continues_model_and_normalisation(tiny_run, tiny_model):
    import pickle

    from puba_agents.train import main
    res, cfg = tiny_run
    ckpt = res.out / "checkpoints" / "rl_model_512_steps.zip"
    with open(res.out / "checkpoints" / "rl_model_vecnormalize_512_steps.pkl", "rb") as fh:
        count_before = pickle.load(fh).obs_rms.count
    out = res.out.parent / "resumed"
    # A resumed segment trains at the learning rate of the config it is given (fine-tuning).
    slow = res.out.parent / "slow.yml"
    slow.write_text(yaml.safe_dump({"Puba-Reach-v0": {**TINY, "learning_rate": 1.0e-5}}))
    rc = main(["--env", "Puba-Reach-v0", "--config", str(slow), "--timesteps", "1536",
               "--resume", str(ckpt), "--trust-pickle", "--out", str(out),
               "--model-path", str(tiny_model),
               "--eval-freq", "512", "--eval-episodes", "8", "--no-progress"])
    assert rc == 0
    assert json.loads((out / "train_summary.json").read_text())["timesteps"] == 1536
    with open(out / "vecnormalize.pkl", "rb") as fh:
        vn = pickle.load(fh)
    # 1024 more env steps (plus the 8 reset observations) on top of the checkpoint's statistics
    assert vn.obs_rms.count == pytest.approx(count_before + 1024 + 8, abs=1)
    assert (out / "train_from512.monitor.csv").exists()
    from stable_baselines3 import PPO
    resumed = PPO.load(out / "model.zip", device="cpu")
    assert resumed.lr_schedule(0.5) == pytest.approx(1.0e-5)
    assert PPO.load(ckpt, device="cpu").lr_schedule(0.5) == pytest.approx(1.5e-4)


def test_normalized_policy_equals_manual(tiny_run):
    from stable_baselines3 import PPO

    from puba_agents.policy import NormalizedPolicy
    res, _ = tiny_run
    pol = NormalizedPolicy.load(res.model_path, res.vecnormalize_path, trust=True)
    model = PPO.load(res.model_path, device="cpu")
    import pickle
    with open(res.vecnormalize_path, "rb") as fh:
        vn = pickle.load(fh)
    obs = np.random.default_rng(0).normal(size=(5, 56)).astype(np.float32)
    manual = np.clip((obs - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon),
                     -vn.clip_obs, vn.clip_obs).astype(np.float32)
    want, _ = model.predict(manual, deterministic=True)
    got, state = pol.predict(obs, deterministic=True)
    assert state is None and np.allclose(got, want, atol=1e-6)
    single, _ = pol.predict(obs[0])
    assert single.shape == (14,) and np.allclose(single, want[0], atol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        pol.predict(np.zeros(55))


def test_evaluation_cli_reports(tiny_run, tiny_model, tmp_path):
    from puba_agents.evaluate import main
    res, _ = tiny_run
    rc = main(["--env", "Puba-Reach-v0", "--policy", str(res.out), "--model-path",
               str(tiny_model), "--push", "waist", "--episodes", "3", "--out", str(tmp_path),
               "--video", str(tmp_path / "videos"), "--videos", "1"])
    assert rc == 0
    data = json.loads((tmp_path / "eval_Puba-Reach-v0_learned_push.json").read_text())
    assert set(data["results"]) == {"ppo", "sim3d", "zero", "random"}
    for method, by in data["results"].items():
        assert set(by) == {"none", "waist"}
        for cond, r in by.items():
            for k in ("l1", "l2", "l1_final", "l2_final", "success_rate", "fall_rate"):
                assert math.isfinite(r[k]), (method, cond, k)
            assert r["l1"] >= r["l2"] - 1e-9  # |du| + |dv| >= sqrt(du² + dv²)
        assert 0.0 <= by["waist"]["recovered_frac"] <= 1.0
        assert math.isfinite(by["waist"]["push_peak_extra_l2"])
    md = (tmp_path / "eval_Puba-Reach-v0_learned_push.md").read_text()
    assert "3D simulation" in md and "L2 w/ waist push" in md
    assert len(list((tmp_path / "videos").glob("*.mp4"))) + \
        len(list((tmp_path / "videos").glob("*.webm"))) == 8


def test_metrics_and_recovery_by_hand():
    from puba_agents.evaluate import Episodes, episode_metrics, recovery_steps
    T = 4
    kp = np.zeros((1, T + 1, 13, 2))
    tg = np.zeros((1, T + 1, 2, 2))
    kp[0, 1:, 12] = [3.0, 4.0]  # right wrist off by (3, 4) after every step: L1 7, L2 5
    m = episode_metrics(Episodes(kp, tg, np.ones((1, T + 1), bool)), threshold_px=10.0)
    assert m["l1"][0] == pytest.approx(3.5) and m["l2"][0] == pytest.approx(2.5)
    assert m["success"][0]
    unpushed = np.full((2, 6), 4.0)
    pushed = np.array([[4, 4, 30, 20, 4.5, 9], [4, 4, 30, 30, 30, 30]], float)
    rec = recovery_steps(pushed, unpushed, push_end=3, threshold_px=1.0)
    assert rec[0] == 2 and np.isnan(rec[1])


def test_baselines_on_physics():
    from puba_agents.baselines import RandomTorque, Sim3DBaseline, ZeroTorque
    from puba_agents.evaluate import Episodes, _all_targets, _core, episode_metrics, run_controller
    n = 3
    zero, _ = run_controller("Puba-Reach-v0", ZeroTorque(), n, seed=5, dynamics="mujoco")
    rand, _ = run_controller("Puba-Reach-v0", RandomTorque(0), n, seed=5, dynamics="mujoco")
    core = _core("Puba-Reach-v0", n, "mujoco", None, (), None)
    core.reset(np.arange(n), seeds=[5 + i for i in range(n)])
    tg = _all_targets(core)
    base = Sim3DBaseline()
    trajs = base.rollout(core.x.copy(), tg, {"none": None})
    base.close()
    sim = Episodes(trajs["none"], tg, np.ones(trajs["none"].shape[:2], bool))
    e = {k: episode_metrics(v, 10.0)["l2_final"].mean()
         for k, v in (("zero", zero), ("random", rand), ("sim3d", sim))}
    assert np.allclose(zero.keypoints[:, 0], sim.keypoints[:, 0], atol=1.0)  # same starts
    assert e["sim3d"] < 0.5 * e["zero"], e


def test_reuse_merges_only_matching_results():
    from puba_agents.evaluate import merge_results
    base = {"env_id": "Puba-Track-v0", "episodes": 5, "seed": 0, "push": None,
            "success_threshold_px": 10.0, "dynamics": "learned"}
    now = {**base, "dynamics": "mujoco", "results": {"ppo": {"none": {}}}, "seconds": {}}
    earlier = {**base, "results": {"sim3d": {"none": {"l2": 1}}, "zero": {"none": {}}},
               "seconds": {"sim3d": 3.0}}
    merged = merge_results(now, earlier)
    assert list(merged["results"]) == ["ppo", "sim3d"]  # zero was on another backend
    with pytest.raises(ValueError, match="episodes"):
        merge_results({**now, "episodes": 6}, earlier)


def test_cli_reuse_is_checked_first_and_not_rerun(tiny_model, tmp_path, capsys):
    """--reuse is refused before any episode runs, and the methods it holds are not run."""
    import json
    from puba_agents.evaluate import main
    base = ["--env", "Puba-Track-v0", "--episodes", "3", "--push", "none",
            "--model-path", str(tiny_model)]
    assert main(base + ["--methods", "zero", "--out", str(tmp_path / "a")]) == 0
    first = json.loads((tmp_path / "a" / "eval_Puba-Track-v0_learned.json").read_text())
    earlier = {**first, "results": {"sim3d": {"none": {**first["results"]["zero"]["none"],
                                                        "l2": 123.0}}}}
    (tmp_path / "earlier.json").write_text(json.dumps(earlier))
    capsys.readouterr()
    assert main(base + ["--methods", "zero,sim3d", "--reuse", str(tmp_path / "earlier.json"),
                        "--out", str(tmp_path / "b")]) == 0
    printed = capsys.readouterr().out
    assert "sim3d:" not in printed  # not simulated again
    merged = json.loads((tmp_path / "b" / "eval_Puba-Track-v0_learned.json").read_text())
    assert merged["results"]["sim3d"]["none"]["l2"] == 123.0
    assert merged["results"]["zero"] == first["results"]["zero"]
    (tmp_path / "other.json").write_text(json.dumps({**earlier, "env_id": "Puba-Reach-v0"}))
    assert main(base + ["--methods", "zero", "--reuse", str(tmp_path / "other.json"),
                        "--out", str(tmp_path / "c")]) == 2
    captured = capsys.readouterr()
    assert "env_id differs" in captured.err and "zero:" not in captured.out
    assert not (tmp_path / "c").exists()


def test_resume_refuses_pickles_without_trust(tiny_run, tiny_model, capsys):
    from puba_agents.train import main
    res, cfg = tiny_run
    ckpt = res.out / "checkpoints" / "rl_model_512_steps.zip"
    rc = main(["--env", "Puba-Reach-v0", "--config", str(cfg), "--resume", str(ckpt),
               "--model-path", str(tiny_model), "--no-progress"])
    assert rc == 2 and "--trust-pickle" in capsys.readouterr().err


def test_run_folder_safe_policy_equals_sb3(tiny_run):
    """The run's policy.pt + obs_stats.npz act like its model.zip + vecnormalize.pkl (the safe
    file's deterministic actions are computed in numpy, SB3's in torch: float32 round-off)."""
    from puba_agents.evaluate import load_policy
    from puba_agents.policy import NormalizedPolicy, UntrustedFileError
    res, _ = tiny_run
    safe = load_policy(str(res.out), "Puba-Reach-v0")
    assert safe.path.name == "policy.pt"
    sb3 = NormalizedPolicy.load(res.model_path, res.vecnormalize_path, trust=True)
    obs = np.random.default_rng(3).normal(size=(16, 56)).astype(np.float32)
    np.testing.assert_allclose(safe.predict(obs)[0], sb3.predict(obs)[0], atol=1e-6)
    # Sampled actions come from SB3's policy, built from the same weights on first use.
    assert safe._policy is None
    safe.policy  # built first: building draws from torch's generator too
    torch.manual_seed(0)
    a = safe.predict(obs, deterministic=False)[0]
    torch.manual_seed(0)
    np.testing.assert_array_equal(a, sb3.predict(obs, deterministic=False)[0])
    with pytest.raises(UntrustedFileError, match="trust"):
        load_policy(str(res.model_path), "Puba-Reach-v0")
    with pytest.raises(UntrustedFileError, match="puba-export-policy"):
        NormalizedPolicy.load(res.model_path, res.vecnormalize_path)


def test_convert_sb3_run_to_safe_format(tiny_run, tmp_path, capsys):
    """The documented conversion: puba-export-policy RUN --env ID --out DIR --trust-pickle."""
    import puba_agents
    from puba_agents.export import main
    from puba_agents.policy import NormalizedPolicy
    res, _ = tiny_run
    dest = tmp_path / "pretrained"
    assert main([str(res.out), "--env", "Puba-Reach-v0", "--out", str(dest)]) == 2
    assert "--trust-pickle" in capsys.readouterr().err and not dest.exists()
    assert main([str(res.out), "--env", "Puba-Reach-v0", "--out", str(dest),
                 "--trust-pickle"]) == 0
    assert {p.name for p in dest.iterdir()} == {
        "reach_policy.pt", "reach_policy.npz", "reach_obs_stats.npz", "reach_learning_curves.png",
        "info.json"}
    info = json.loads((dest / "info.json").read_text())
    assert info["Puba-Reach-v0"]["timesteps"] == res.timesteps
    pol = puba_agents.pretrained("Puba-Reach-v0", directory=dest)
    sb3 = NormalizedPolicy.load(res.model_path, res.vecnormalize_path, trust=True)
    obs = np.random.default_rng(4).normal(size=(8, 56)).astype(np.float32)
    np.testing.assert_allclose(pol.predict(obs)[0], sb3.predict(obs)[0], atol=1e-6)
    np.testing.assert_array_equal(  # the same weights, bit for bit
        pol.policy.action_net.weight.detach().numpy(),
        sb3.policy.action_net.weight.detach().numpy())
    with np.load(dest / "reach_obs_stats.npz", allow_pickle=False) as z:
        assert np.array_equal(z["mean"], sb3.obs_mean)
    # Another policy exported over it without curves or summary leaves none of the old ones.
    from puba_agents.export import export_policy
    export_policy(pol, "Puba-Reach-v0", dest)
    assert not (dest / "reach_learning_curves.png").exists()
    assert json.loads((dest / "info.json").read_text())["Puba-Reach-v0"] == {}


def test_train_export_writes_the_safe_format(tiny_model, tmp_path):
    """puba-train --export DIR: the pickle-free files pretrained(directory=DIR) reads."""
    import puba_agents
    from puba_agents.train import main
    cfg = tmp_path / "tiny.yml"
    cfg.write_text(yaml.safe_dump({"Puba-Reach-v0": {**TINY, "n_timesteps": 512}}))
    dest = tmp_path / "pretrained"
    assert main(["--env", "Puba-Reach-v0", "--config", str(cfg), "--out", str(tmp_path / "run"),
                 "--model-path", str(tiny_model), "--eval-freq", "512", "--eval-episodes", "4",
                 "--export", str(dest), "--no-progress"]) == 0
    assert {"reach_policy.pt", "reach_obs_stats.npz", "info.json"} <= {
        p.name for p in dest.iterdir()}
    assert not list(dest.glob("*.zip")) and not list(dest.glob("*.pkl"))
    assert json.loads((dest / "info.json").read_text())["Puba-Reach-v0"]["timesteps"] >= 512
    pol = puba_agents.pretrained("Puba-Reach-v0", directory=dest)
    assert pol.predict(np.zeros(56, np.float32))[0].shape == (14,)


def test_eval_dynamics_mujoco_picks_best_on_physics(tiny_model, tmp_path, monkeypatch, capsys):
    """puba-train --eval-dynamics mujoco: training stays on the model, the evaluations that
    pick best/ run on MuJoCo (their envs built without the model file)."""
    import puba_agents.train as tr
    built = []
    make = tr.make_venv

    def spy(env_id, n_envs, seed, env_kwargs):
        venv = make(env_id, n_envs, seed, env_kwargs)
        built.append((dict(env_kwargs), type(venv.core.backend).__name__))
        return venv

    monkeypatch.setattr(tr, "make_venv", spy)
    cfg = tmp_path / "tiny.yml"
    cfg.write_text(yaml.safe_dump({"Puba-Reach-v0": {**TINY, "n_timesteps": 512}}))
    args = ["--env", "Puba-Reach-v0", "--config", str(cfg), "--model-path", str(tiny_model),
            "--eval-freq", "512", "--eval-episodes", "4", "--no-progress"]
    assert tr.main(args + ["--out", str(tmp_path / "run"), "--eval-dynamics", "mujoco"]) == 0
    (train_kw, train_backend), (eval_kw, eval_backend) = built
    assert train_kw["model_path"] == str(tiny_model) and "model_path" not in eval_kw
    assert eval_kw["dynamics"] == "mujoco" and eval_kw["pool_split"] == "test"
    assert train_backend != eval_backend
    assert (tmp_path / "run" / "best" / "policy.pt").exists()
    assert yaml.safe_load((tmp_path / "run" / "config.yml").read_text())["_run"][
        "eval_dynamics"] == "mujoco"
    with pytest.raises(SystemExit):
        tr.main(args + ["--out", str(tmp_path / "bad"), "--eval-dynamics", "physics"])
    assert "invalid choice" in capsys.readouterr().err


def test_value_warmup_trains_the_critic_only_on_frozen_statistics(tiny_run, tiny_model):
    import torch
    from stable_baselines3 import PPO

    from puba_agents.train import main
    res, cfg = tiny_run
    ckpt = res.out / "checkpoints" / "rl_model_512_steps.zip"
    out = res.out.parent / "warm"
    argv = ["--env", "Puba-Reach-v0", "--config", str(cfg), "--resume", str(ckpt),
            "--trust-pickle", "--model-path", str(tiny_model), "--eval-freq", "512",
            "--eval-episodes", "8", "--no-progress"]
    # Three updates after the checkpoint: the first within the warm-up, the last at learning
    # rate 0 (the end of the linear schedule). A checkpoint is saved before each update.
    assert main(argv + ["--timesteps", "2048", "--out", str(out), "--value-warmup", "512",
                        "--checkpoint-freq", "512", "--freeze-obs-stats"]) == 0
    before = PPO.load(ckpt, device="cpu").policy.state_dict()
    after = PPO.load(out / "checkpoints" / "rl_model_1536_steps.zip", device="cpu").policy.state_dict()
    actor = [k for k in before if k.startswith(("mlp_extractor.policy_net", "action_net"))] + ["log_std"]
    critic = [k for k in before if k.startswith(("mlp_extractor.value_net", "value_net"))]
    assert actor and critic
    for k in actor:
        torch.testing.assert_close(after[k], before[k], rtol=0, atol=0)
    assert any(not torch.equal(after[k], before[k]) for k in critic)
    # After the warm-up the actor learns again.
    final = PPO.load(out / "model.zip", device="cpu").policy.state_dict()
    assert any(not torch.equal(final[k], after[k]) for k in actor)
    assert main(argv + ["--out", str(out / "bad"), "--value-warmup", "-1"]) == 2
    assert main(["--env", "Puba-Reach-v0", "--config", str(cfg), "--freeze-obs-stats",
                 "--out", str(out / "bad")]) == 2  # nothing to keep without --resume
    assert not (out / "bad").exists()
    # The observation statistics stayed those of the checkpoint.
    import pickle
    with open(res.out / "checkpoints" / "rl_model_vecnormalize_512_steps.pkl", "rb") as fh:
        start = pickle.load(fh).obs_rms
    with open(out / "vecnormalize.pkl", "rb") as fh:
        end = pickle.load(fh).obs_rms
    np.testing.assert_array_equal(end.mean, start.mean)
    np.testing.assert_array_equal(end.var, start.var)
    assert end.count == start.count
