"""Per-frame cost of the proxy agent's kinematics and dynamics.

    python benchmarks/bench_agent.py [--frames 2000] [--repeats 5]

Prints medians over several runs of: forward kinematics + projection (batched), exact
inverse dynamics, forward simulation (batched, 256 states at a time), 3D IK from the rest pose
on random reachable poses, 3D IK along a smooth sequence (warm-started), and 2D IK.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.ik import InverseKinematics
from puba_env.inverse_dynamics import inverse_dynamics
from puba_env.simulation import Simulator


def timed(fn, repeats: int) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=2000, help="frames (poses) per measurement (default 2000)")
    p.add_argument("--repeats", type=int, default=5, help="runs of each measurement; the median is printed (default 5)")
    args = p.parse_args()
    agent = ProxyAgent()
    sim = Simulator(agent)
    ik = InverseKinematics(agent)
    rng = np.random.default_rng(0)
    n = args.frames
    t = np.arange(n) / 50.0
    mid, amp = (agent.lower + agent.upper) / 2, (agent.upper - agent.lower) * 0.2
    traj = mid + amp * np.sin(2 * np.pi * rng.uniform(0.2, 0.5, 14) * t[:, None]
                              + rng.uniform(0, 6, 14))
    random_q = rng.uniform(agent.lower, agent.upper, (50, 14))
    tau = rng.normal(0, 0.2, (256, n // 256 + 1, 14)) * agent.torque_limit
    rows = [
        ("forward kinematics + projection", n, lambda: agent.keypoints(traj)),
        ("inverse dynamics", n, lambda: inverse_dynamics(agent, traj)),
        ("forward simulation (256 states)", tau.shape[0] * tau.shape[1],
         lambda: sim.simulate(np.tile(mid, (256, 1)), np.zeros((256, 14)), tau)),
        ("3D IK from rest, random poses", len(random_q),
         lambda: [ik.solve(agent.landmarks(q)) for q in random_q]),
        ("3D IK along a sequence", 200, lambda: ik.solve_sequence(agent.landmarks(traj[:200]))),
        ("2D IK with depth prior", 50,
         lambda: [ik.solve_2d(agent.keypoints(agent.clip_qpos(agent.rest_qpos() + 0.3 * d)))
                  for d in rng.standard_normal((50, 14))]),
    ]
    for name, count, fn in rows:
        sec = timed(fn, args.repeats)
        print(f"{name:36s} {sec / count * 1e6:9.1f} µs/frame   ({count} frames, median of "
              f"{args.repeats})")


if __name__ == "__main__":
    main()
