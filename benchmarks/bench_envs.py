"""Env throughput against gymnasium's Reacher-v5, side by side in one process.

    python benchmarks/bench_envs.py [--dynamics learned|joint] [--model-path PATH] [--repeats 5] [--busy-core] [--num-threads N]

Prints steps/s of a single `Puba-Reach-v0` against a single `Reacher-v5` (both from
`gym.make`, default wrappers), and env-steps/s of the native vector env at 1024 envs against
`Reacher-v5` in a 64-env `SyncVectorEnv`, each as the median of several interleaved runs, and
their ratios.

`--busy-core` keeps one core busy with another process for the whole measurement, as a
learner sharing the machine would; `--num-threads` sets the PUBA envs' `num_threads` (default:
the envs' own default, half the available cores).
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import time

import gymnasium as gym
import numpy as np

import puba_env  # noqa: F401
from puba_env.envs.backend_factory import DYNAMICS


def single_rate(env: gym.Env, steps: int) -> float:
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps,) + env.action_space.shape)
    actions = actions.astype(env.action_space.dtype)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def vector_rate(env, steps: int) -> float:
    env.reset(seed=0)
    shape = env.action_space.shape
    actions = np.random.default_rng(0).uniform(-1, 1, (steps,) + shape).astype(np.float32)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return steps * shape[0] / (time.perf_counter() - t0)


def _spin() -> None:
    while True:
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dynamics", choices=DYNAMICS, default="learned",
                        help="the PUBA envs' world (default learned: the paper's 2D GRU)")
    parser.add_argument("--model-path", nargs="+", default=None, metavar="FILE",
                        help="model file of that world (default: shipped); several 2D models: "
                             "an ensemble")
    parser.add_argument("--repeats", type=int, default=5,
                        help="runs of each measurement; the median is printed (default 5)")
    parser.add_argument("--steps", type=int, default=5000, help="env steps per single-env run (default 5000)")
    parser.add_argument("--vector-steps", type=int, default=100,
                        help="steps of each vector-env run (default 100)")
    parser.add_argument("--busy-core", action="store_true",
                        help="keep one core busy with another process while measuring")
    parser.add_argument("--num-threads", type=int, default=None,
                        help="num_threads of the PUBA envs (default: theirs)")
    args = parser.parse_args()
    kw = {"dynamics": args.dynamics}
    if args.model_path is not None:  # one file, or an ensemble
        kw["model_path"] = args.model_path if len(args.model_path) > 1 else args.model_path[0]
    if args.num_threads is not None:
        kw["num_threads"] = args.num_threads
    busy = None
    if args.busy_core:
        busy = multiprocessing.Process(target=_spin, daemon=True)
        busy.start()

    puba = gym.make("Puba-Reach-v0", **kw)
    reacher = gym.make("Reacher-v5")
    pv = gym.make_vec("Puba-Reach-v0", num_envs=1024, vectorization_mode="vector_entry_point",
                      **kw)
    rv = gym.make_vec("Reacher-v5", num_envs=64, vectorization_mode="sync")
    single_p, single_r, vec_p, vec_r = [], [], [], []
    for _ in range(args.repeats):
        single_p.append(single_rate(puba, args.steps))
        single_r.append(single_rate(reacher, args.steps))
        vec_p.append(vector_rate(pv, args.vector_steps))
        vec_r.append(vector_rate(rv, args.vector_steps * 4))
    med = statistics.median
    print(f"single env   Puba-Reach-v0 {med(single_p):10.0f} steps/s   Reacher-v5 "
          f"{med(single_r):10.0f} steps/s   ratio {med(single_p) / med(single_r):.2f}")
    print(f"vector env   Puba-Reach-v0 x1024 {med(vec_p):10.0f} env-steps/s   Reacher-v5 "
          f"SyncVectorEnv x64 {med(vec_r):10.0f} env-steps/s   ratio "
          f"{med(vec_p) / med(vec_r):.1f}")
    if busy is not None:
        busy.terminate()
        busy.join()
    from puba_env.dynamics.inference import available_cores
    threads = pv.unwrapped.core.num_threads if hasattr(pv, "unwrapped") else pv.core.num_threads
    print(f"(medians of {args.repeats} interleaved runs; {args.steps} single steps, "
          f"{args.vector_steps} vector steps per run; PUBA num_threads={threads} of "
          f"{available_cores()} cores" + ("; one core busy" if busy is not None else "") + ")")


if __name__ == "__main__":
    main()
