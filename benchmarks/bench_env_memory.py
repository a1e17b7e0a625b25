"""Memory and make time of many single envs in one process (gymnasium's SyncVectorEnv).

    python benchmarks/bench_env_memory.py [--num-envs 1000] [--dynamics learned|mujoco]
                                          [--model-path PATH]

Prints the resident memory the vector env added (after its first reset and step) and how long
making it took. The envs share their read-only start-pose pool and model weights
(`puba_env.shared`), so each adds only its own state.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import puba_env  # noqa: F401  (registers the envs)


def rss_mb() -> float:
    """This process's resident memory, MB (Linux)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status (not Linux?)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=1000, help="envs created (default 1000)")
    ap.add_argument("--dynamics", default="learned", choices=("learned", "mujoco"),
                    help="the envs' world (default learned)")
    ap.add_argument("--model-path", default=None, metavar="FILE",
                    help="dynamics model file (default: the shipped one)")
    args = ap.parse_args()
    kw = {"dynamics": args.dynamics}
    if args.model_path:
        kw["model_path"] = args.model_path
    n = args.num_envs
    warm = gym.make("Puba-Reach-v0", **kw)  # loads the files and compiles the step first
    warm.reset(seed=0)
    warm.step(np.zeros(14, np.float32))
    before, t0 = rss_mb(), time.perf_counter()
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Puba-Reach-v0", **kw)
                                     for _ in range(n)])
    made = time.perf_counter() - t0
    envs.reset(seed=0)
    envs.step(np.zeros((n, 14), np.float32))
    added = rss_mb() - before
    print(f"{n} x Puba-Reach-v0 {kw} in a SyncVectorEnv: +{added:.0f} MB "
          f"({added / n * 1024:.0f} kB an env), made in {made:.1f} s")


if __name__ == "__main__":
    main()
