"""SAC and TD3 on the PUBA envs the way `puba-train` runs PPO, for sweeps over algorithms.

`puba-train` (`puba_agents.train.train`) is PPO's trainer. A sweep that compares algorithms
needs SAC and TD3 trained on the same footing, so this builds them from train.py's own
pieces: the batched `PubaSB3VecEnv` (`make_venv`) behind `VecMonitor` and `VecNormalize`,
the env settings of the shipped config's section for the env, the evaluation on the test
part of the pool that records the wrist error (`TaskErrorEvalCallback`), and the run folder's
files (`model.zip`, `vecnormalize.pkl`, `eval/`, `train_from*.monitor.csv`,
`learning_curves.png`, `train_summary.json`), so curves and scores read both alike. The
replay buffer is saved beside the model: a run continues where it stopped (`resume=True`).

Off-policy learners take one gradient step per vector step by default (`train_freq` 1,
`gradient_steps` 1), i.e. one per `n_envs` transitions; raise `gradient_steps` for more.
"""

from __future__ import annotations

import json
import pickle
import time
from pathlib import Path
from typing import Any

from puba_agents.config import _expression, load_config
from puba_agents.train import (TrainResult, _jsonable, _on_backend, dynamics_model_file,
                               file_digest, make_venv)

#: The algorithms this trains, by their sweep name.
ALGOS = ("sac", "td3")
#: Constructor arguments a sweep may set (per algorithm, SB3's names).
KEYS = {
    "sac": ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
            "train_freq", "gradient_steps", "ent_coef", "target_update_interval",
            "target_entropy", "use_sde", "sde_sample_freq", "policy_kwargs"),
    "td3": ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
            "train_freq", "gradient_steps", "policy_delay", "target_policy_noise",
            "target_noise_clip", "action_noise", "policy_kwargs"),
}
#: TD3 explores only through added noise: Gaussian of this std (action units) by default.
TD3_ACTION_NOISE = 0.1
REPLAY_FILE = "replay_buffer.pkl"


def _algo_class(algo: str):
    from stable_baselines3 import SAC, TD3
    try:
        return {"sac": SAC, "td3": TD3}[algo]
    except KeyError:
        raise ValueError(f"unknown off-policy algorithm {algo!r}; known: "
                         f"{', '.join(ALGOS)}") from None


def algo_kwargs(algo: str, hyperparams: dict[str, Any], timesteps: int,
                action_dim: int) -> dict[str, Any]:
    """SB3 constructor arguments from a sweep's hyperparameters (refused when unknown)."""
    unknown = set(hyperparams) - set(KEYS[algo])
    if unknown:
        raise ValueError(f"{algo}: unknown hyperparameters {sorted(unknown)}; known: "
                         f"{', '.join(KEYS[algo])}")
    kw = dict(hyperparams)
    # SB3 allocates the whole buffer up front (and saves it whole): no more than the run.
    kw.setdefault("buffer_size", min(1_000_000, max(1, int(timesteps))))
    pk = kw.get("policy_kwargs")
    if isinstance(pk, str):
        kw["policy_kwargs"] = _expression(pk, "policy_kwargs")
    if algo == "td3":
        import numpy as np
        from stable_baselines3.common.noise import NormalActionNoise
        sigma = float(kw.pop("action_noise", TD3_ACTION_NOISE))
        if sigma > 0:
            kw["action_noise"] = NormalActionNoise(np.zeros(action_dim),
                                                   sigma * np.ones(action_dim))
    return kw


def train_offpolicy(algo: str, env_id: str, hyperparams: dict[str, Any] | None = None,
                    timesteps: int = 100_000, seed: int = 0, out: str | Path = "runs/offpolicy",
                    resume: bool = False, dynamics: str | None = None,
                    model_path: str | Path | None = None, n_envs: int = 16, threads: int = 1,
                    eval_freq: int = 100_000, eval_episodes: int = 50,
                    env_overrides: dict[str, Any] | None = None, progress: bool = True,
                    verbose: int = 0) -> TrainResult:
    """Train `algo` ("sac" or "td3") on `env_id` to `timesteps` env steps in all; with
    `resume`, continue the run in `out` (its model, statistics and replay buffer)."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from puba_agents.callbacks import TaskErrorEvalCallback, TqdmProgressCallback
    cls = _algo_class(algo)
    torch.set_num_threads(max(1, int(threads)))
    spec = load_config(None, env_id)  # the env's settings of the shipped config
    env_id = spec.env_id
    env_kwargs = {**spec.env_kwargs, **(env_overrides or {})}
    if model_path is not None:
        env_kwargs["model_path"] = str(model_path)
    env_kwargs = _on_backend(env_kwargs, dynamics)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n_envs, total = int(n_envs), int(timesteps)

    model = None
    start = 0
    if resume:
        if not (out / "model.zip").exists():
            raise FileNotFoundError(f"{out}: no model.zip to resume from")
        model = cls.load(str(out / "model.zip"), device="cpu")
        start = int(model.num_timesteps)
    venv = VecMonitor(make_venv(env_id, n_envs, seed, {**env_kwargs, "pool_split": "train"}),
                      filename=str(out / f"train_from{start}"),
                      info_keywords=("task_error_px", "is_success"))
    eval_env = VecMonitor(make_venv(env_id, min(n_envs, eval_episodes), seed + 10_000,
                                    {**env_kwargs, "pool_split": "test"}))
    if resume:
        venv = VecNormalize.load(str(out / "vecnormalize.pkl"), venv)
        venv.training = True
        model.set_env(venv)
        if (out / REPLAY_FILE).exists():
            model.load_replay_buffer(str(out / REPLAY_FILE))
    else:
        if spec.norm_kwargs is not None:
            gamma = float((hyperparams or {}).get("gamma", 0.99))
            venv = VecNormalize(venv, **{"gamma": gamma, "norm_obs": True, "norm_reward": True,
                                         **spec.norm_kwargs})
        model = cls("MlpPolicy", venv, seed=seed, verbose=verbose, device="cpu",
                    **algo_kwargs(algo, dict(hyperparams or {}), total,
                                  venv.action_space.shape[0]))
    if isinstance(venv, VecNormalize):
        eval_env = VecNormalize(eval_env, training=False, norm_obs=venv.norm_obs,
                                norm_reward=False, clip_obs=venv.clip_obs)
    remaining = max(0, total - model.num_timesteps)
    evaluator = TaskErrorEvalCallback(eval_env, n_eval_episodes=eval_episodes,
                                      eval_freq=max(1, eval_freq // n_envs),
                                      log_path=str(out / "eval"), deterministic=True,
                                      verbose=verbose)
    if resume:
        evaluator.restore_history(model.num_timesteps)
    callbacks = [evaluator] + ([TqdmProgressCallback(total=remaining)] if progress else [])
    t0 = time.time()
    model.learn(total_timesteps=remaining, callback=CallbackList(callbacks),
                reset_num_timesteps=not resume, progress_bar=False)
    seconds = time.time() - t0
    model.save(str(out / "model.zip"))
    model.save_replay_buffer(str(out / REPLAY_FILE))
    vn_file = None
    if isinstance(venv, VecNormalize):
        vn_file = out / "vecnormalize.pkl"
        venv.save(str(vn_file))
    summary = {"algo": algo, "env_id": env_id, "timesteps": int(model.num_timesteps),
               "seconds": seconds, "fps": remaining / max(seconds, 1e-9), "seed": seed,
               "n_envs": n_envs, "hyperparams": _jsonable(dict(hyperparams or {})),
               "env_kwargs": _jsonable(env_kwargs),
               "dynamics_sha256_16": file_digest(dynamics_model_file(env_kwargs))}
    (out / "train_summary.json").write_text(json.dumps(summary, indent=2))
    try:
        from puba_agents.curves import plot_learning_curves
        plot_learning_curves(out, out / "learning_curves.png", title=f"{algo} {env_id}")
    except Exception as exc:  # a plot must never lose a finished training run
        print(f"warning: learning curves not drawn: {exc}")
    venv.close()
    eval_env.close()
    return TrainResult(out, out / "model.zip", vn_file, int(model.num_timesteps), seconds)


def load_offpolicy(out: str | Path, algo: str, env_id: str):
    """The run's final policy as a `NormalizedPolicy` (raw observations in). It unpickles the
    run's own model zip and statistics: only for runs you made."""
    from puba_agents.policy import NormalizedPolicy
    out = Path(out)
    model = _algo_class(algo).load(str(out / "model.zip"), device="cpu")
    mean = var = None
    clip, eps = 10.0, 1e-8
    vn_path = out / "vecnormalize.pkl"
    if vn_path.exists():
        with open(vn_path, "rb") as fh:
            vn = pickle.load(fh)  # the statistics, without the wrapped env
        if vn.norm_obs:
            mean, var = vn.obs_rms.mean, vn.obs_rms.var
        clip, eps = float(vn.clip_obs), float(vn.epsilon)
    return NormalizedPolicy(model.policy, mean, var, clip, eps, env_id=env_id,
                            path=out / "model.zip")
