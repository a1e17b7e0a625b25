"""One trial of a `puba-sweep`: training in segments, reports with checkpoints, final scores.

This is the Ray Tune function trainable. It trains to each report boundary in turn (PPO
through `puba_agents.train.train`, resumed from the run's own model at every boundary, as a
user resumes `puba-train`; SAC and TD3 through `puba_agents.offpolicy.train_offpolicy`),
reports that segment's curve point with a checkpoint of the run's state, and with the last
report the final policy's scores on the test part of the pool, on the learned model and on
MuJoCo physics (`puba_agents.evaluate.evaluate`). A restored trial (an interrupted sweep
resumed, a node lost) copies its last checkpoint back and goes on from its boundary.

The run folder lives in the trial's own folder on the node that runs it; the checkpoints,
which Tune copies to the sweep's storage, are what lasts: the last one holds the whole run
(model, statistics, pickle-free policy for PPO, evaluation files, monitor logs, curves).
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from puba_agents.offpolicy import REPLAY_FILE

PROGRESS_FILE = "progress.json"
#: The key of a trial's last report, the one with its scores (Tune's own "done" is set on
#: the last result of every ended trial, a stopped one's too).
FINAL = "scored"
TRIAL_CONFIG = "trial_config.yml"
#: What a segment's checkpoint holds: what the next segment resumes from and the curve so far.
ESSENTIALS = ("model.zip", "vecnormalize.pkl", REPLAY_FILE, "eval", TRIAL_CONFIG,
              PROGRESS_FILE)
#: Each segment draws its training episodes from its own seed (a resumed run re-seeds its
#: envs, and the same seed would replay the first segment's episodes).
SEGMENT_SEED_STRIDE = 100_003


def segment_ends(total: int, every: int, unit: int) -> list[int]:
    """The env-step counts the trial reports at: every `every` steps and at the end, rounded
    up to whole `unit`s (PPO's rollout of n_steps x n_envs; n_envs for SAC and TD3)."""
    unit = max(1, int(unit))
    step = -(-int(every) // unit) * unit
    end = -(-int(total) // unit) * unit
    ends = list(range(step, end, step))
    return ends + [end]


def ppo_section(trial: dict[str, Any]) -> dict[str, Any]:
    """The trial's `puba-train` config section: the shipped one of its env, with the
    trial's hyperparameters, envs and budget."""
    from puba_agents.config import default_config_path
    shipped = yaml.safe_load(default_config_path().read_text())[trial["env_id"]]
    section = {**shipped, **trial["hyperparams"]}
    section["n_envs"] = int(trial["n_envs"])
    section["n_timesteps"] = int(trial["timesteps"])
    return section


def _unit(trial: dict[str, Any]) -> int:
    if trial["algo"] == "ppo":
        return int(ppo_section(trial)["n_steps"]) * int(trial["n_envs"])
    return int(trial["n_envs"])


def _env_kwargs(trial: dict[str, Any]) -> dict[str, Any]:
    return {**trial.get("env_kwargs", {}), "num_threads": int(trial["env_threads"])}


def train_segment(trial: dict[str, Any], run_dir: Path, upto: int, k: int,
                  length: int) -> None:
    """Train the trial's run in `run_dir` to `upto` env steps; segment `k` (from 0),
    `length` steps long, ends with one evaluation (its curve point)."""
    seed = int(trial["seed"]) + SEGMENT_SEED_STRIDE * k
    common = dict(dynamics=trial["dynamics"], model_path=trial.get("model_path"),
                  n_envs=int(trial["n_envs"]), threads=int(trial["torch_threads"]),
                  eval_freq=length, eval_episodes=int(trial["curve_episodes"]),
                  progress=False)
    if trial["algo"] == "ppo":
        from puba_agents.train import train
        cfg = run_dir / TRIAL_CONFIG
        if not cfg.exists():
            cfg.write_text(yaml.safe_dump({trial["env_id"]: ppo_section(trial)},
                                          sort_keys=False))
        train(trial["env_id"], config=cfg, timesteps=upto, seed=seed, out=run_dir,
              resume=run_dir / "model.zip" if k > 0 else None, trust_pickle=True,
              checkpoint_freq=10 ** 15, env_overrides=_env_kwargs(trial), **common)
    else:
        from puba_agents.offpolicy import train_offpolicy
        train_offpolicy(trial["algo"], trial["env_id"], trial["hyperparams"], timesteps=upto,
                        seed=seed, out=run_dir, resume=k > 0,
                        env_overrides={**_env_kwargs(trial)}, **common)


def curve_point(run_dir: Path, since: int) -> dict[str, float]:
    """The last evaluation's mean final wrist error and return, and the training episodes'
    mean return and final wrist error since env step `since`."""
    from puba_agents.curves import read_monitor_logs
    out = {"eval_error_px": float("nan"), "eval_return": float("nan"),
           "train_return": float("nan"), "train_error_px": float("nan")}
    te = run_dir / "eval" / "task_errors.npz"
    if te.exists():
        with np.load(te) as d:
            if d["mean_errors"].size:
                out["eval_error_px"] = float(d["mean_errors"][-1])
    ev = run_dir / "eval" / "evaluations.npz"
    if ev.exists():
        with np.load(ev) as d:
            if d["results"].size:
                out["eval_return"] = float(d["results"][-1].mean())
    mon = read_monitor_logs(run_dir)
    recent = mon["steps"] > since
    if recent.any():
        out["train_return"] = float(mon["return"][recent].mean())
        out["train_error_px"] = float(np.nanmean(mon["task_error_px"][recent]))
    return out


def final_policy(trial: dict[str, Any], run_dir: Path):
    """The run's final policy (raw observations in)."""
    if trial["algo"] == "ppo":
        from puba_agents.evaluate import load_policy
        return load_policy(str(run_dir), trial["env_id"])  # its pickle-free policy.pt
    from puba_agents.offpolicy import load_offpolicy
    return load_offpolicy(run_dir, trial["algo"], trial["env_id"])


def score(trial: dict[str, Any], run_dir: Path) -> dict[str, float]:
    """The final policy on `score_episodes` test episodes on its learned world and on
    MuJoCo: final-step wrist L2 (px), mean L2 over the episode, success rate."""
    from puba_agents.config import load_config
    from puba_agents.evaluate import evaluate
    policy = final_policy(trial, run_dir)
    env_kwargs = {**load_config(None, trial["env_id"]).env_kwargs, **_env_kwargs(trial)}
    out: dict[str, float] = {}
    # "learned" scores the trial's own learned world: the joint-space one for a trial that
    # trained there, else the 2D model (`model_path`, or the shipped GRU).
    world = "joint" if trial.get("dynamics") == "joint" else "learned"
    for dyn in ("learned", "mujoco"):
        res = evaluate(trial["env_id"], policy=policy, dynamics=world if dyn == "learned" else dyn,
                       model_path=trial.get("model_path"), push=None,
                       episodes=int(trial["score_episodes"]), seed=int(trial["score_seed"]),
                       methods=("ppo",), env_kwargs=env_kwargs, log=lambda m: None)
        r = res["results"]["ppo"]["none"]  # "ppo" is evaluate()'s name for "the policy"
        out[f"{dyn}_l2_final"] = r["l2_final"]
        out[f"{dyn}_l2"] = r["l2"]
        out[f"{dyn}_success"] = r["success_rate"]
    return out


def _snapshot(run_dir: Path, dest: Path, whole: bool) -> None:
    """Copy the run's state (`ESSENTIALS` and monitor logs; `whole`: all but TensorBoard's
    logs) into `dest`."""
    for p in run_dir.iterdir():
        keep = whole and p.name not in ("tb", "checkpoints") or p.name in ESSENTIALS \
            or p.name.endswith(".monitor.csv")
        if keep:
            (shutil.copytree if p.is_dir() else shutil.copy2)(p, dest / p.name)


def run_trial(config: dict[str, Any]) -> None:
    """Tune's function trainable (`config["trial"]`: one of `SweepConfig.trials()`)."""
    from ray import tune
    trial = config["trial"]
    run_dir = Path(tune.get_context().get_trial_dir()) / "run"
    done, seconds = 0, 0.0
    ckpt = tune.get_checkpoint()
    if ckpt is not None:
        # The checkpoint is the run as of its report: anything newer here is a segment that
        # did not finish.
        shutil.rmtree(run_dir, ignore_errors=True)
        with ckpt.as_directory() as d:
            shutil.copytree(d, run_dir)
        progress = json.loads((run_dir / PROGRESS_FILE).read_text())
        done, seconds = int(progress["timesteps"]), float(progress["train_seconds"])
        resumed = progress.get("resumed_at", []) + [done]
    else:
        resumed = []
    run_dir.mkdir(parents=True, exist_ok=True)
    ends = segment_ends(int(trial["timesteps"]), int(trial["report_every"]), _unit(trial))
    reported = False
    for k, end in enumerate(ends):
        if end <= done:
            continue
        t0 = time.time()
        train_segment(trial, run_dir, end, k, end - (ends[k - 1] if k else 0))
        seconds += time.time() - t0
        metrics: dict[str, Any] = {"timesteps": end, **curve_point(run_dir, done),
                                   "train_minutes": seconds / 60.0}
        last = end == ends[-1]
        if last:
            metrics.update(score(trial, run_dir))
            metrics[FINAL] = 1
        done = end
        # `resumed_at`: the steps this trial was restored at (an interrupted sweep resumed).
        (run_dir / PROGRESS_FILE).write_text(json.dumps({"timesteps": end,
                                                         "train_seconds": seconds,
                                                         "resumed_at": resumed}))
        _report(tune, run_dir, metrics, whole=last)
        reported = True
    if not reported:
        # Restored from its last checkpoint, which Tune had not yet seen the trial end on:
        # only the final report is missing.
        since = ends[-2] if len(ends) > 1 else 0
        _report(tune, run_dir, {"timesteps": done, **curve_point(run_dir, since),
                                "train_minutes": seconds / 60.0, **score(trial, run_dir),
                                FINAL: 1}, whole=True)


def _report(tune, run_dir: Path, metrics: dict[str, Any], whole: bool) -> None:
    with tempfile.TemporaryDirectory(prefix="puba-sweep-") as tmp:
        _snapshot(run_dir, Path(tmp), whole=whole)
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))
