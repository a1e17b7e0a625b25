"""`puba-train`: PPO on the PUBA envs, the way the shipped policies were made.

One batched `PubaSB3VecEnv` (one dynamics-model call per step for all envs) behind SB3's
`VecMonitor` and `VecNormalize` (observations and rewards); hyperparameters from an RL-Zoo3
style YAML file (`puba_agents/configs/ppo.yml` by default); checkpoints with their
normalisation statistics, an evaluation on the test part of the start-pose pool, TensorBoard
logs, learning-curve plots, and resuming from any checkpoint.

A policy trained on the learned model scores best there late in training, when it has found
the model's errors; on the body it may have done better earlier. `--eval-dynamics mujoco`
runs the evaluations on MuJoCo physics instead, so that `eval/` holds the curve on the body
and `best/` the checkpoint of the lowest wrist error there.

    puba-train --env Puba-Reach-v0 --out runs/ppo_reach
    puba-train --env Puba-Track-v0 --timesteps 3000000 --seed 1 --out runs/ppo_track
    puba-train --env Puba-Reach-v0 --resume runs/ppo_reach/checkpoints/rl_model_500000_steps.zip --trust-pickle
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import yaml

from puba_agents.config import TrainSpec, load_config, parse_env_kwargs
from puba_agents.run_files import vecnormalize_for  # noqa: F401  (also imported from here)
from puba_env.envs import validation as check
from puba_env.envs.backend_factory import DYNAMICS

MONITOR_KEYS = ("task_error_px", "is_success")


@dataclass
class TrainResult:
    out: Path
    model_path: Path
    vecnormalize_path: Path | None
    timesteps: int
    seconds: float


def make_venv(env_id: str, n_envs: int, seed: int | None, env_kwargs: dict[str, Any]):
    """A `PubaSB3VecEnv`; `env_kwargs` are the env's constructor arguments."""
    from puba_env.envs.sb3_vec import PubaSB3VecEnv
    kwargs = dict(env_kwargs)
    for key in ("pushes",):
        if key in kwargs and kwargs[key] is not None:
            kwargs[key] = tuple(kwargs[key])
    return PubaSB3VecEnv(env_id, num_envs=n_envs, seed=seed, **kwargs)


def file_digest(path: str | Path | list[Path] | None) -> str | list[str | None] | None:
    """First 16 hex digits of a file's SHA-256 (which dynamics model a policy was trained on);
    of each file, for an ensemble's list."""
    if isinstance(path, list):
        return [file_digest(p) for p in path]
    if path is None or not Path(path).exists():
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def dynamics_model_file(env_kwargs: dict[str, Any]) -> Path | list[Path] | None:
    """The learned model file the envs of `env_kwargs` run (None: MuJoCo)."""
    dynamics = env_kwargs.get("dynamics", "learned")
    if dynamics == "mujoco":
        return None
    paths = env_kwargs.get("model_path")
    if isinstance(paths, (list, tuple)):
        return [Path(p) for p in paths]
    if paths is not None:
        return Path(paths)
    if dynamics == "joint":
        from puba_env.dynamics.joint_inference import default_path
        return default_path()
    from puba_env.dynamics.inference import default_weights_path
    return default_weights_path()


def train(env_id: str, config: str | Path | None = None, timesteps: int | None = None,
          seed: int = 0, out: str | Path | None = None, resume: str | Path | None = None,
          dynamics: str | None = None,
          model_path: str | Path | Sequence[str | Path] | None = None,
          n_envs: int | None = None, threads: int = 1, eval_freq: int = 100_000,
          eval_episodes: int = 200, checkpoint_freq: int = 500_000, progress: bool = True,
          verbose: int = 0, env_overrides: dict[str, Any] | None = None,
          export: str | Path | None = None, command: str | None = None,
          trust_pickle: bool = False, value_warmup: int = 0,
          freeze_obs_stats: bool = False, eval_dynamics: str | None = None) -> TrainResult:
    """Train (or continue training) PPO on `env_id`; returns where the results are.

    `timesteps` is the total budget (default: the config's `n_timesteps`); a resumed run
    trains the remainder. `eval_freq` and `checkpoint_freq` count env steps over all envs.
    `value_warmup` env steps at the start of this segment train the value function only (for
    fine-tuning a policy whose critic never learned, such as a `puba-distill` student).
    `freeze_obs_stats` keeps the resumed observation statistics as they are.
    `eval_dynamics` ("learned", "joint" or "mujoco"; default: the training envs' backend) is the
    backend of the evaluations that pick `best/`.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from puba_agents.callbacks import (FrozenRunningMeanStd, SaveVecNormalizeCallback,
                                       TaskErrorEvalCallback, TqdmProgressCallback,
                                       ValueWarmupCallback)

    # Two cores: the env step and PPO's update alternate, so more torch threads mostly add
    # contention with the batched dynamics model.
    torch.set_num_threads(max(1, int(threads)))
    spec: TrainSpec = load_config(config, env_id)
    env_id = spec.env_id
    env_kwargs = dict(spec.env_kwargs)
    env_kwargs.update(env_overrides or {})
    if model_path is not None:  # one file (a list of one is that file) or an ensemble's
        paths = check.model_paths("model_path", model_path)
        env_kwargs["model_path"] = [str(p) for p in paths] if isinstance(paths, tuple) \
            else str(paths)
    env_kwargs = _on_backend(env_kwargs, dynamics)
    if freeze_obs_stats and resume is None:
        raise ValueError("freeze_obs_stats keeps a resumed run's statistics: it needs resume")
    if int(value_warmup) < 0:
        raise ValueError(f"value_warmup must be >= 0 env steps, got {value_warmup}")
    n_envs = int(n_envs or spec.n_envs)
    total = int(timesteps if timesteps is not None else spec.n_timesteps)
    resume = Path(resume) if resume is not None else None
    if resume is not None and not trust_pickle:
        from puba_agents.policy import pickle_refusal
        raise pickle_refusal(resume, "an SB3 checkpoint (resuming unpickles it and its "
                             "VecNormalize file)")
    if out is None:
        out = resume.parent.parent if resume is not None and resume.parent.name == "checkpoints" \
            else (resume.parent if resume is not None else Path("runs") / f"ppo_{env_id}_{seed}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    train_kwargs = {**env_kwargs, "pool_split": env_kwargs.get("pool_split", "train")}
    eval_kwargs = _on_backend({**env_kwargs, "pool_split": "test"}, eval_dynamics)
    venv = make_venv(env_id, n_envs, seed, train_kwargs)
    start_steps = 0
    if resume is not None:
        # Peek at the checkpoint's step count so this segment's monitor log gets its own file.
        start_steps = int(PPO.load(str(resume), device="cpu").num_timesteps)
    venv = VecMonitor(venv, filename=str(out / f"train_from{start_steps}"),
                      info_keywords=MONITOR_KEYS)
    eval_env = VecMonitor(make_venv(env_id, min(n_envs, eval_episodes), seed + 10_000,
                                    eval_kwargs))
    if resume is not None:
        venv = VecNormalize.load(str(vecnormalize_for(resume)), venv)
        venv.training = True
        if freeze_obs_stats:
            venv.obs_rms = FrozenRunningMeanStd.of(venv.obs_rms)
        # The config's learning rate applies to the resumed segment (the same one when an
        # interrupted run goes on; a lower one when a policy is fine-tuned elsewhere, e.g. on
        # MuJoCo physics, where the checkpoint's own schedule would start too high).
        overrides = {k: spec.ppo_kwargs[k] for k in ("learning_rate",) if k in spec.ppo_kwargs}
        model = PPO.load(str(resume), env=venv, device="cpu", tensorboard_log=str(out / "tb"),
                         **overrides)
    else:
        if spec.norm_kwargs is not None:
            venv = VecNormalize(venv, **{"gamma": spec.ppo_kwargs.get("gamma", 0.99),
                                         "norm_obs": True, "norm_reward": True,
                                         **spec.norm_kwargs})
        model = PPO(spec.policy, venv, seed=seed, verbose=verbose, device="cpu",
                    tensorboard_log=str(out / "tb"), policy_kwargs=spec.policy_kwargs,
                    **spec.ppo_kwargs)
    if isinstance(venv, VecNormalize):
        eval_env = VecNormalize(eval_env, training=False, norm_obs=venv.norm_obs,
                                norm_reward=False, clip_obs=venv.clip_obs)
    remaining = max(0, total - model.num_timesteps)

    best_dir = out / "best"
    evaluator = TaskErrorEvalCallback(
        eval_env, n_eval_episodes=eval_episodes, eval_freq=max(1, eval_freq // n_envs),
        log_path=str(out / "eval"), best_model_save_path=str(best_dir),
        callback_on_new_best=SaveVecNormalizeCallback(best_dir / "vecnormalize.pkl"),
        deterministic=True, verbose=verbose)
    if resume is not None:
        evaluator.restore_history(model.num_timesteps)
    callbacks = [
        CheckpointCallback(save_freq=max(1, checkpoint_freq // n_envs),
                           save_path=str(out / "checkpoints"), name_prefix="rl_model",
                           save_vecnormalize=True),
        evaluator,
    ]
    if value_warmup > 0:
        callbacks.append(ValueWarmupCallback(value_warmup))
    if progress:
        callbacks.append(TqdmProgressCallback(total=remaining))

    _write_run_config(out, spec, env_kwargs, dict(env_id=env_id, seed=seed, total=total,
                                                  n_envs=n_envs, resume=str(resume or ""),
                                                  eval_dynamics=eval_kwargs.get(
                                                      "dynamics", "learned")))
    t0 = time.time()
    model.learn(total_timesteps=remaining, callback=CallbackList(callbacks),
                reset_num_timesteps=resume is None, tb_log_name="PPO", progress_bar=False)
    seconds = time.time() - t0
    model_file = out / "model.zip"
    model.save(str(model_file))
    vn_file = None
    if isinstance(venv, VecNormalize):
        vn_file = out / "vecnormalize.pkl"
        venv.save(str(vn_file))
    # The same policy in the pickle-free format, which loads without --trust-pickle.
    from puba_agents.policy import NormalizedPolicy
    safe = NormalizedPolicy.from_model(model, venv if isinstance(venv, VecNormalize) else None)
    safe.env_id = env_id
    safe.save(out)
    best_zip, best_vn = best_dir / "best_model.zip", best_dir / "vecnormalize.pkl"
    if best_zip.exists() and best_vn.exists():  # written by this run's evaluations
        NormalizedPolicy.load_sb3(best_zip, best_vn, env_id=env_id).save(best_dir)
    summary = {"env_id": env_id, "timesteps": int(model.num_timesteps), "seconds": seconds,
               "fps": remaining / max(seconds, 1e-9), "seed": seed, "n_envs": n_envs,
               "env_kwargs": _jsonable(env_kwargs),
               "dynamics_sha256_16": file_digest(dynamics_model_file(env_kwargs)),
               "command": command}
    (out / "train_summary.json").write_text(json.dumps(summary, indent=2))
    try:
        from puba_agents.curves import plot_learning_curves
        plot_learning_curves(out, out / "learning_curves.png", title=env_id)
    except Exception as exc:  # a plot must never lose a finished training run
        print(f"warning: learning curves not drawn: {exc}", file=sys.stderr)
    venv.close()
    eval_env.close()
    if export is not None:
        from puba_agents.export import export_policy
        export_policy(safe, env_id, export, summary, out / "learning_curves.png")
    return TrainResult(out, model_file, vn_file, int(model.num_timesteps), seconds)


def _on_backend(env_kwargs: dict[str, Any], dynamics: str | None) -> dict[str, Any]:
    """`env_kwargs` on the `dynamics` backend (None: as they are). The model file goes with
    its own world (a joint-space file makes "learned" "joint"); another world runs its own
    shipped model, and MuJoCo physics none."""
    from puba_env.envs.backend_factory import resolve_dynamics
    out = dict(env_kwargs)
    own, model_path = resolve_dynamics(out.get("dynamics", "learned"), out.pop("model_path", None))
    if dynamics is not None and dynamics != own:
        own, model_path = dynamics, None  # another world: its own shipped model
    out["dynamics"] = own
    if model_path is not None:
        out["model_path"] = model_path
    return out


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(d, default=str))


def _write_run_config(out: Path, spec: TrainSpec, env_kwargs: dict[str, Any],
                      extra: dict[str, Any]) -> None:
    section = dict(spec.raw)
    section["env_kwargs"] = _jsonable(env_kwargs)
    (out / "config.yml").write_text(yaml.safe_dump({spec.env_id: section, "_run": extra},
                                                   sort_keys=False))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="puba-train", allow_abbrev=False, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Puba-Reach-v0", help="Puba-Reach-v0 or Puba-Track-v0")
    p.add_argument("--config", default=None, help="RL-Zoo3 style YAML (default: shipped ppo.yml)")
    p.add_argument("--timesteps", type=float, default=None,
                   help="total env steps (default: the config's); PPO rounds it up to whole "
                   "updates of n_envs x n_steps (4096 with the shipped config)")
    p.add_argument("--seed", type=int, default=0, help="seed of the envs, the policy and "
                   "the evaluations (default 0)")
    p.add_argument("-o", "--out", default=None, help="run folder (default runs/ppo_<env>_<seed>)")
    p.add_argument("--resume", default=None, help="model zip to continue from (its "
                   "VecNormalize pickle is found next to it); both are unpickled, so this "
                   "needs --trust-pickle")
    p.add_argument("--trust-pickle", action="store_true",
                   help="allow unpickling the --resume checkpoint (only for files you trust)")
    p.add_argument("--dynamics", choices=DYNAMICS, default=None,
                   help="the training envs' dynamics: learned (default; the paper's 2D GRU), "
                   "joint (the joint-space world) or mujoco")
    p.add_argument("--model-path", nargs="+", default=None, metavar="FILE",
                   help="learned model file (default: the shipped one of --dynamics; a "
                        "*.joint.npz runs the joint-space world); several 2D models: an "
                        "ensemble, each episode on one of them")
    p.add_argument("--n-envs", type=int, default=None,
                   help="envs stepped together (default: the config's, 64)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads of the PPO update (default 1); the envs' BLAS and "
                   "MuJoCo threads are their num_threads (--env-kwarg num_threads=N)")
    p.add_argument("--eval-freq", type=int, default=100_000, help="env steps between evals")
    p.add_argument("--eval-episodes", type=int, default=200,
                   help="test episodes per evaluation (default 200)")
    p.add_argument("--eval-dynamics", choices=DYNAMICS, default=None,
                   help="backend of the evaluations that pick best/ (default: the training "
                   "envs'); mujoco keeps the checkpoint that did best on the body")
    p.add_argument("--checkpoint-freq", type=int, default=500_000,
                   help="env steps between checkpoints in OUT/checkpoints (default 500000)")
    p.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE",
                   help="override an env constructor argument, e.g. w_task=0.03")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="also write the final policy to DIR in the pickle-free format, under "
                   "the names pretrained() reads")
    p.add_argument("--value-warmup", type=int, default=0, metavar="STEPS",
                   help="train only the value function for the first STEPS env steps (before "
                   "fine-tuning a policy whose critic is untrained, e.g. a puba-distill student)")
    p.add_argument("--freeze-obs-stats", action="store_true",
                   help="keep the --resume checkpoint's observation statistics fixed (for "
                   "fine-tuning: the policy's layers were fitted to them)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", type=int, default=0, metavar="LEVEL",
                   help="SB3's verbosity: 0 quiet (default), 1 training logs, 2 debug")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        res = train(args.env, config=args.config,
                    timesteps=None if args.timesteps is None else int(args.timesteps),
                    seed=args.seed, out=args.out, resume=args.resume, dynamics=args.dynamics,
                    model_path=args.model_path, n_envs=args.n_envs, threads=args.threads,
                    eval_freq=args.eval_freq, eval_episodes=args.eval_episodes,
                    checkpoint_freq=args.checkpoint_freq, progress=not args.no_progress,
                    verbose=args.verbose, env_overrides=parse_env_kwargs(args.env_kwarg),
                    export=args.export, trust_pickle=args.trust_pickle,
                    value_warmup=args.value_warmup, freeze_obs_stats=args.freeze_obs_stats,
                    eval_dynamics=args.eval_dynamics,
                    command=" ".join(["puba-train", *(argv if argv is not None else sys.argv[1:])]))
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"puba-train: error: {exc}", file=sys.stderr)
        return 2
    print(f"trained {res.timesteps} steps in {res.seconds / 60:.1f} min -> {res.model_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
