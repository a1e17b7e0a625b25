"""`puba-sweep`: seeds × algorithms × hyperparameters × envs × dynamics on Ray Tune.

A benchmark claim needs several seeds per cell, and a cell per algorithm, setting and env:
more trials than one machine runs in a day. This lays the grid out as Ray Tune trials, each
the `puba-train` path on the batched vector env (PPO through `puba_agents.train.train`; SAC
and TD3 through `puba_agents.offpolicy`, built from the same pieces), with the CPUs and
threads per trial the config gives. Each trial is scored at the end on the test part of the
start-pose pool on the learned model and on MuJoCo physics (`puba_agents.evaluate`), and
the sweep writes `trials.csv`, `results.csv`, `results.md` (mean ± std over seeds per cell)
and `curves/<cell>.png` into `OUT/<name>/`.

    puba-sweep sweep.yml                       # a local Ray on this machine's cores
    puba-sweep sweep.yml --address auto        # the cluster `ray start --head` runs here
    puba-sweep sweep.yml --resume              # go on after an interruption (Ctrl+C, a crash)

Trials report (and checkpoint) every `report_every` env steps: an interrupted sweep resumes
each unfinished trial from its last report (Tune's restore), and ASHA early stopping
(`asha:` in the config) acts on those reports. The config (YAML):

    name: reach-algos                # the sweep's folder under --out (default: the file's stem)
    envs: [Puba-Reach-v0]
    algos: [ppo, sac, td3]
    seeds: [0, 1, 2]                 # or a count: 3
    dynamics: [learned]              # what trials train on: learned, joint and/or mujoco
    timesteps: 300000
    report_every: 50000              # env steps between reports (curve points, checkpoints)
    n_envs: 64
    curve_episodes: 50               # test episodes per curve point (training dynamics)
    score_episodes: 200              # test episodes of the final scores, per backend
    score_seed: 0                    # the first of those episodes' seeds
    model_path: null                 # the learned dynamics (default: the shipped model)
    env_kwargs: {}                   # env constructor arguments of every trial
    resources: {cpus_per_trial: 1, torch_threads: 1, env_threads: 1}
    max_concurrent_trials: null
    hyperparams:                     # per algorithm; a list is a grid axis
      ppo: {learning_rate: [3.0e-4, 1.0e-3]}
      sac: {learning_starts: 1000}
    asha: {grace_period: 50000, reduction_factor: 3}   # optional
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import itertools
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml

from puba_agents.config import PPO_KEYS
from puba_agents.offpolicy import KEYS as OFFPOLICY_KEYS
from puba_env.envs.backend_factory import DYNAMICS

ALGOS = ("ppo", "sac", "td3")
ENV_IDS = ("Puba-Reach-v0", "Puba-Track-v0")
#: PPO settings a sweep may vary: the config file's keys (`puba_agents.config`).
PPO_SWEEP_KEYS = PPO_KEYS + ("policy_kwargs", "normalize")
#: The metric ASHA compares trials by (lower is better) and its time axis.
ASHA_METRIC, ASHA_TIME = "eval_error_px", "timesteps"
SWEEP_FILE = "sweep.yml"


@dataclass
class Resources:
    cpus_per_trial: float = 1.0
    torch_threads: int = 1
    env_threads: int = 1


@dataclass
class SweepConfig:
    """A sweep, checked; `trials()` lays out its grid."""

    name: str
    envs: list[str]
    algos: list[str]
    seeds: list[int]
    dynamics: list[str] = field(default_factory=lambda: ["learned"])
    timesteps: int = 100_000
    report_every: int | None = None
    n_envs: int = 16
    curve_episodes: int = 20
    score_episodes: int = 200
    score_seed: int = 0
    model_path: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    resources: Resources = field(default_factory=Resources)
    max_concurrent_trials: int | None = None
    hyperparams: dict[str, dict[str, Any]] = field(default_factory=dict)
    asha: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        def listed(name: str, known: Sequence[str]) -> None:
            vals = getattr(self, name)
            if not isinstance(vals, list) or not vals:
                raise ValueError(f"{name} must be a non-empty list, got {vals!r}")
            bad = [v for v in vals if v not in known]
            if bad:
                raise ValueError(f"{name}: unknown {bad}; known: {', '.join(known)}")
            if len(set(vals)) != len(vals):
                raise ValueError(f"{name} lists a value twice: {vals}")
        listed("envs", ENV_IDS)
        listed("algos", ALGOS)
        listed("dynamics", DYNAMICS)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) \
                or not all(isinstance(s, int) and not isinstance(s, bool) for s in self.seeds):
            raise ValueError(f"seeds must be distinct integers (or a count), got {self.seeds!r}")
        for name in ("timesteps", "n_envs", "curve_episodes", "score_episodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.report_every is None:
            self.report_every = max(1, self.timesteps // 10)
        if not isinstance(self.report_every, int) or self.report_every < 1:
            raise ValueError(f"report_every must be a positive integer, got "
                             f"{self.report_every!r}")
        r = self.resources
        if not r.cpus_per_trial > 0 or r.torch_threads < 1 or r.env_threads < 1:
            raise ValueError(f"resources: cpus_per_trial must be > 0 and the thread counts "
                             f">= 1, got {asdict(r)}")
        unknown = set(self.hyperparams) - set(ALGOS)
        if unknown:
            raise ValueError(f"hyperparams: unknown algorithms {sorted(unknown)}")
        for algo, hp in self.hyperparams.items():
            if not isinstance(hp, dict):
                raise ValueError(f"hyperparams.{algo} must be a mapping, got {hp!r}")
            known = PPO_SWEEP_KEYS if algo == "ppo" else OFFPOLICY_KEYS[algo]
            bad = set(hp) - set(known)
            if bad:
                raise ValueError(f"hyperparams.{algo}: unknown keys {sorted(bad)}; known: "
                                 f"{', '.join(known)}")
            for k, v in hp.items():
                if isinstance(v, list) and not v:
                    raise ValueError(f"hyperparams.{algo}.{k}: an empty list")
        if self.asha is not None:
            if not isinstance(self.asha, dict) or set(self.asha) - {"grace_period",
                                                                     "reduction_factor"}:
                raise ValueError(f"asha takes grace_period and reduction_factor, got "
                                 f"{self.asha!r}")
            if int(self.asha.get("grace_period", self.report_every)) < 1 \
                    or float(self.asha.get("reduction_factor", 3)) <= 1:
                raise ValueError(f"asha: grace_period must be >= 1 step and reduction_factor "
                                 f"> 1, got {self.asha}")
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"env_kwargs must be a mapping, got {self.env_kwargs!r}")
        if self.max_concurrent_trials is not None and int(self.max_concurrent_trials) < 1:
            raise ValueError("max_concurrent_trials must be >= 1")

    def grid(self, algo: str) -> list[dict[str, Any]]:
        """The hyperparameter settings of `algo`: the product of its listed values."""
        hp = self.hyperparams.get(algo, {})
        keys = sorted(hp)
        axes = [hp[k] if isinstance(hp[k], list) else [hp[k]] for k in keys]
        return [dict(zip(keys, combo)) for combo in itertools.product(*axes)]

    def trials(self) -> list[dict[str, Any]]:
        """Every trial as a plain dict (what each Tune trial receives)."""
        from puba_agents.sweep_report import hyperparams_label
        out = []
        for env_id, algo, dyn in itertools.product(self.envs, self.algos, self.dynamics):
            for hp in self.grid(algo):
                cell = f"{env_id} {algo} {dyn} {hyperparams_label(hp)}"
                for seed in self.seeds:
                    short = env_id.split("-")[1].lower()
                    h = hashlib.sha256(cell.encode()).hexdigest()[:6]
                    out.append(dict(
                        cell=cell, name=f"{short}-{algo}-{dyn}-{h}-s{seed}", env_id=env_id,
                        algo=algo, dynamics=dyn, hyperparams=hp, seed=seed,
                        timesteps=self.timesteps, report_every=self.report_every,
                        n_envs=self.n_envs, curve_episodes=self.curve_episodes,
                        score_episodes=self.score_episodes, score_seed=self.score_seed,
                        model_path=self.model_path, env_kwargs=self.env_kwargs,
                        torch_threads=self.resources.torch_threads,
                        env_threads=self.resources.env_threads))
        return out


def load_sweep_config(path: str | Path) -> SweepConfig:
    """Read and check a sweep config (see the module docstring); a relative `model_path`
    is taken from the config file's folder."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read sweep config {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a sweep config is a YAML mapping")
    data = copy.deepcopy(data)
    data.setdefault("name", path.stem)
    for key in ("envs", "algos", "dynamics"):
        if isinstance(data.get(key), str):
            data[key] = [data[key]]
    if isinstance(data.get("seeds"), int) and not isinstance(data.get("seeds"), bool):
        data["seeds"] = list(range(data["seeds"]))
    for key in ("envs", "algos", "seeds"):
        if key not in data:
            raise ValueError(f"{path}: missing {key!r}")
    res = data.pop("resources", None) or {}
    if not isinstance(res, dict) or set(res) - {"cpus_per_trial", "torch_threads",
                                                "env_threads"}:
        raise ValueError(f"{path}: resources takes cpus_per_trial, torch_threads and "
                         f"env_threads, got {res!r}")
    known = {f for f in SweepConfig.__dataclass_fields__} - {"resources"}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; known: "
                         f"{', '.join(sorted(known | {'resources'}))}")
    if data.get("model_path") is not None:
        mp = Path(data["model_path"]).expanduser()
        mp = mp if mp.is_absolute() else (path.parent / mp)
        if not mp.is_file():
            raise ValueError(f"{path}: model_path {mp} is not a file")
        data["model_path"] = str(mp.resolve())
    if not isinstance(data.get("name"), str) or not data["name"] \
            or Path(data["name"]).name != data["name"]:
        raise ValueError(f"{path}: name must be a plain folder name, got {data.get('name')!r}")
    try:
        return SweepConfig(resources=Resources(**res), **data)
    except TypeError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _trial_dirname(trial) -> str:
    return f"{trial.config['trial']['name']}_{trial.trial_id}"


def run_sweep(config: SweepConfig, out: str | Path, address: str | None = None,
              resume: bool = False, log=print, verbose: int = 1) -> dict[str, Path]:
    """Run (or, with `resume`, continue) the sweep in `out/<name>`; returns the paths of its
    tables and curves. Raises `SweepInterrupted` when trials are left unfinished.
    `verbose`: Tune's (0 silent, 1 a status table now and then, 2 every result)."""
    from puba_env.ray_cluster import cluster
    exp = Path(out).resolve() / config.name
    saved = exp / SWEEP_FILE
    text = yaml.safe_dump(asdict(config), sort_keys=True)
    if resume:
        if not saved.exists():
            raise ValueError(f"{exp}: no sweep to resume (no {SWEEP_FILE}); run it without "
                             f"--resume first")
        if saved.read_text() != text:
            raise ValueError(f"{exp} holds a sweep of other settings ({saved}); resume it "
                             f"with the config it was started with, or give another --out")
    elif saved.exists():
        from puba_env.ray_cluster import require_ray
        require_ray("puba-sweep")
        from ray import tune
        # A start interrupted before Tune saved anything left only the config: begin again.
        if tune.Tuner.can_restore(str(exp)):
            raise ValueError(f"{exp} holds a sweep already: add --resume to continue it, or "
                             f"give another --out or name")
    import os
    # Each trial checkpoints at every report, which is the point; Tune warns of it otherwise.
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    with cluster(address, what="puba-sweep") as ray_module:
        from ray import tune

        from puba_agents.sweep_trial import run_trial
        trainable = tune.with_resources(run_trial, {"cpu": config.resources.cpus_per_trial})
        if resume:
            if not tune.Tuner.can_restore(str(exp)):
                raise ValueError(f"{exp}: the sweep stopped before Tune saved its state, so "
                                 f"there is nothing to resume: run it again without --resume")
            tuner = tune.Tuner.restore(str(exp), trainable=trainable, resume_unfinished=True,
                                       resume_errored=True)
        else:
            exp.mkdir(parents=True, exist_ok=True)
            tmp = saved.with_name(saved.name + ".tmp")
            tmp.write_text(text)
            tmp.replace(saved)
            scheduler = None
            if config.asha is not None:
                from puba_agents.sweep_asha import RecordingASHA
                scheduler = RecordingASHA(
                    exp, time_attr=ASHA_TIME, max_t=config.timesteps,
                    grace_period=int(config.asha.get("grace_period", config.report_every)),
                    reduction_factor=float(config.asha.get("reduction_factor", 3)))
            tuner = tune.Tuner(
                trainable, param_space={"trial": tune.grid_search(config.trials())},
                tune_config=tune.TuneConfig(
                    scheduler=scheduler, metric=ASHA_METRIC if scheduler else None,
                    mode="min" if scheduler else None,
                    max_concurrent_trials=config.max_concurrent_trials,
                    trial_name_creator=lambda t: t.config["trial"]["name"],
                    trial_dirname_creator=_trial_dirname),
                run_config=tune.RunConfig(
                    name=config.name, storage_path=str(exp.parent),
                    checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
                    failure_config=tune.FailureConfig(max_failures=0), verbose=verbose))
        log(f"puba-sweep: {len(config.trials())} trials on a cluster of "
            f"{ray_module.cluster_resources().get('CPU', 0):g} CPUs, "
            f"{config.resources.cpus_per_trial:g} per trial -> {exp}")
        grid = tuner.fit()
    stopped: set[str] = set()
    if config.asha is not None:
        from puba_agents.sweep_asha import read_stopped
        stopped = read_stopped(exp)
    records = [_record(r, stopped) for r in grid]
    from puba_agents.sweep_report import write_report
    paths = write_report(records, exp, title=f"Sweep {config.name}: {config.timesteps} env "
                         f"steps per trial, scored on {config.score_episodes} test episodes")
    left = [r.name for r in records if r.status == "unfinished"]
    if left:
        raise SweepInterrupted(f"{len(left)} of {len(records)} trials unfinished "
                               f"({', '.join(left)}); the tables so far are in {exp}. "
                               f"Continue with the same command and --resume.")
    return paths


class SweepInterrupted(RuntimeError):
    """The sweep stopped with trials left to run (Ctrl+C, a lost node)."""


def _record(result, stopped: set[str]):
    """A Tune result as a `TrialRecord`; `stopped`: the trials ASHA stopped."""
    import numpy as np

    from puba_agents.sweep_report import SCORES, TrialRecord
    from puba_agents.sweep_trial import FINAL
    m = result.metrics or {}
    trial = (result.config or {}).get("trial", {})
    if m.get(FINAL):
        status = "done"
    elif result.error is not None:
        status = "error"
    elif trial.get("name") in stopped:
        status = "stopped early"
    else:
        status = "unfinished"
    curve = {}
    df = result.metrics_dataframe
    if df is not None and ASHA_TIME in df:
        df = df.drop_duplicates(subset=ASHA_TIME, keep="last").sort_values(ASHA_TIME)
        for key in (ASHA_TIME, "eval_error_px", "train_return"):
            if key in df:
                curve[key] = np.asarray(df[key], dtype=np.float64)
    ckpt = result.checkpoint.path if result.checkpoint is not None else ""
    return TrialRecord(cell=trial.get("cell", "?"), name=trial.get("name", "?"),
                       env_id=trial.get("env_id", "?"), algo=trial.get("algo", "?"),
                       dynamics=trial.get("dynamics", "?"),
                       hyperparams=trial.get("hyperparams", {}), seed=trial.get("seed", -1),
                       status=status, timesteps=int(m.get(ASHA_TIME, 0)),
                       scores={k: float(m[k]) for k in SCORES if k in m}, curve=curve,
                       checkpoint=str(ckpt))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="puba-sweep", allow_abbrev=False, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("config", help="the sweep's YAML file")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="the Ray cluster to join (auto: the one `ray start` runs here); "
                        "default: a local one on this machine's cores")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in OUT/<name> after an interruption")
    p.add_argument("-o", "--out", default="runs/sweeps",
                   help="folder of the sweeps (default runs/sweeps); the sweep's own is "
                        "OUT/<name>")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from puba_env.ray_cluster import RayMissingError
    try:
        config = load_sweep_config(args.config)
        paths = run_sweep(config, args.out, address=args.address, resume=args.resume)
    except SweepInterrupted as exc:
        print(f"puba-sweep: {exc}", file=sys.stderr)
        return 1
    except (ValueError, RayMissingError, ConnectionError) as exc:
        print(f"puba-sweep: error: {exc}", file=sys.stderr)
        return 2
    print(Path(paths["results_md"]).read_text())
    print(f"tables: {paths['results_md']}, {paths['results_csv']}, {paths['trials_csv']}; "
          f"curves: {Path(paths['results_md']).parent / 'curves'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
