"""What scales on Ray: a 4-trial sweep and data generation on a cluster of 1 and of 2 CPUs.

    python benchmarks/bench_ray.py [--frames 80000] [--frames-per-shard 5000] [--trials 4]
                                   [--timesteps 8192] [--repeat 3] [--rate-steps 8192]
                                   [--skip-sweep] [--skip-data]

Each workload runs on a local Ray cluster of 1 CPU, then of 2 (`ray.init(num_cpus=N)`), and
its wall time is measured from the command's start to its end with the cluster already up
(Ray's own start, about 8 s here, is paid once per cluster, not per command). Each runs
`--repeat` times and the best time counts: the cores are shared, and a run that another
program slowed says nothing about PUBA. Data generation is `puba-data generate --ray` (a
shard a task); the sweep is `puba-sweep` with one CPU per trial (PPO on Puba-Reach-v0, a
trial per seed, each scored on both backends). The plain local data run (no Ray) is timed
too, as the reference. Prints each wall time, the speed-up of 2 workers over 1, and the
training rate of one trial of each algorithm on one core (where docs/ray.md's estimate for
a large sweep starts from), with the machine's load average beside them.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import tempfile
import time
from pathlib import Path

import yaml

SWEEP = """\
name: bench
envs: [Puba-Reach-v0]
algos: [ppo]
seeds: {trials}
timesteps: {timesteps}
report_every: {report_every}
n_envs: 16
curve_episodes: 16
score_episodes: 50
hyperparams:
  ppo: {{n_steps: 64, batch_size: 256, n_epochs: 4}}
"""


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def time_data(root: Path, frames: int, per_shard: int, workers: int | None,
              repeat: int) -> list[float]:
    """Seconds of `repeat` `generate` runs (`workers`: Ray CPUs; None: the local run)."""
    from puba_env.datagen.pipeline import GenerateConfig, generate
    config = GenerateConfig(frames=frames, frames_per_shard=per_shard, seed=0)
    with _cluster(workers):
        times = []
        for r in range(repeat):
            out = root / f"data_{workers or 'local'}_{r}"
            t0 = time.perf_counter()
            generate(out, config, progress=False, log=lambda m: None, ray=workers is not None)
            times.append(time.perf_counter() - t0)
    return times


def time_sweep(root: Path, trials: int, timesteps: int, workers: int,
               repeat: int) -> list[float]:
    """Seconds of `repeat` `puba-sweep` runs of `trials` trials on `workers` CPUs."""
    from puba_agents.sweep import load_sweep_config, run_sweep
    cfg = root / "sweep.yml"
    cfg.write_text(SWEEP.format(trials=trials, timesteps=timesteps,
                                report_every=max(1024, timesteps // 2)))
    config = load_sweep_config(cfg)
    with _cluster(workers):
        times = []
        for r in range(repeat):
            t0 = time.perf_counter()
            run_sweep(config, root / f"sweeps_{workers}_{r}", log=lambda m: None, verbose=0)
            times.append(time.perf_counter() - t0)
    return times


@contextlib.contextmanager
def _cluster(workers: int | None):
    """A local Ray of `workers` CPUs for the block (None: no Ray)."""
    if workers is None:
        yield
        return
    import ray
    ray.init(num_cpus=workers, include_dashboard=False, logging_level="WARNING",
             log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def _times(ts: list[float]) -> str:
    return f"{min(ts):.1f} s" + (f" (best of {', '.join(f'{t:.1f}' for t in ts)})"
                                 if len(ts) > 1 else "")


def time_algos(root: Path, steps: int) -> dict[str, float]:
    """Training env steps per second of one trial of each algorithm on one core, with the
    settings of examples/sweep.yml (16 envs; PPO 256-step rollouts; SAC and TD3 four
    gradient steps per vector step), without Ray: the rate a sweep's trial trains at."""
    import torch
    torch.set_num_threads(1)
    from puba_agents.offpolicy import train_offpolicy
    from puba_agents.sweep_trial import ppo_section
    from puba_agents.train import train
    rates = {}
    trial = {"env_id": "Puba-Reach-v0", "hyperparams": {"n_steps": 256}, "n_envs": 16,
             "timesteps": steps}
    cfg = root / "ppo.yml"
    cfg.write_text(yaml.safe_dump({"Puba-Reach-v0": ppo_section(trial)}))
    res = train("Puba-Reach-v0", config=cfg, timesteps=steps, out=root / "rate_ppo",
                eval_freq=10 ** 12, progress=False, env_overrides={"num_threads": 1})
    rates["ppo"] = res.timesteps / res.seconds
    for algo in ("sac", "td3"):
        res = train_offpolicy(algo, "Puba-Reach-v0", {"learning_starts": 256,
                                                      "gradient_steps": 4},
                              timesteps=steps, out=root / f"rate_{algo}", n_envs=16,
                              eval_freq=10 ** 12, progress=False,
                              env_overrides={"num_threads": 1})
        rates[algo] = res.timesteps / res.seconds
    return rates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=80_000, help="frames of the data generation (default 80000)")
    ap.add_argument("--frames-per-shard", type=int, default=5000,
                    help="frames per shard, one Ray task each (default 5000)")
    ap.add_argument("--trials", type=int, default=4, help="trials of the sweep (default 4)")
    ap.add_argument("--timesteps", type=int, default=8192, help="env steps per sweep trial (default 8192)")
    ap.add_argument("--skip-sweep", action="store_true", help="do not measure the sweep")
    ap.add_argument("--skip-data", action="store_true", help="do not measure the data generation")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of each Ray workload per cluster; the best is compared")
    ap.add_argument("--rate-steps", type=int, default=8192,
                    help="env steps of each algorithm's throughput run (0: skip)")
    args = ap.parse_args()
    from puba_env.agent import ProxyAgent
    from puba_env.datagen.motions import MotionLibrary
    from puba_env.datagen.pipeline import calibrate_torque_sigma
    agent = ProxyAgent()
    calibrate_torque_sigma(agent, MotionLibrary(agent), 0)  # cached: no run pays it
    root = Path(tempfile.mkdtemp(prefix="bench_ray_"))
    print(f"{os.cpu_count()} cores; {load()}")
    try:
        if not args.skip_data:
            shards = -(-args.frames // args.frames_per_shard)
            local = time_data(root, args.frames, args.frames_per_shard, None, args.repeat)
            one = time_data(root, args.frames, args.frames_per_shard, 1, args.repeat)
            two = time_data(root, args.frames, args.frames_per_shard, 2, args.repeat)
            same = all((root / "data_local_0" / p.name).read_bytes() == p.read_bytes()
                       for p in (root / "data_2_0").glob("shard_*.npz"))
            print(f"data generation, {args.frames} frames in {shards} shards: local (no Ray) "
                  f"{_times(local)}; Ray 1 worker {_times(one)}, 2 workers {_times(two)}: "
                  f"{min(one) / min(two):.2f}x faster with 2 (shards byte-identical to the "
                  f"local run: {same}); {load()}", flush=True)
        if not args.skip_sweep:
            one = time_sweep(root, args.trials, args.timesteps, 1, args.repeat)
            two = time_sweep(root, args.trials, args.timesteps, 2, args.repeat)
            print(f"sweep of {args.trials} trials x {args.timesteps} env steps (PPO, "
                  f"Puba-Reach-v0, 1 CPU a trial): 1 worker {_times(one)}, 2 workers "
                  f"{_times(two)}: {min(one) / min(two):.2f}x faster with 2; "
                  f"{min(one) / args.trials:.1f} s a trial on 1 worker; {load()}", flush=True)
        if args.rate_steps > 0:
            rates = time_algos(root, args.rate_steps)
            print("training throughput of one trial on one core (16 envs, Puba-Reach-v0): "
                  + ", ".join(f"{a.upper()} {r:.0f} env steps/s" for a, r in rates.items())
                  + f"; {load()}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
