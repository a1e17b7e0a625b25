"""Could a model whose state is the body's joints be right where the 2D GRU is not?

    python benchmarks/joint_space_probe.py --data runs/white/data [--load M.joint.npz] [--model-path G]

Rolls a joint-space model (`puba_env.dynamics.joint_space`, made by `puba-dynamics
joint-train`) out from the 3D start of every test window of each data source, and prints its
50-step keypoint error beside the 2D GRU's (`--model-path`, default the shipped one) on the same
windows and MuJoCo's own error from starts a little off (`--start-noise`), the floor under
any model's.

The joint-space model starts from the true 3D state of each window, where the GRU starts
from keypoints, offsets and (if it reads it) the start's holding torque, as the envs start
them from the pool. What it shows is whether the joint-space dynamics under large torques,
where joints are pressed into their limits, are learned from this data.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from puba_env.agent import ProxyAgent
from puba_env.dataset import load_dataset
from puba_env.dynamics.checkpoint import load_checkpoint
from puba_env.dynamics.evaluate import EvalWindows, errors, predict, setup_windows
from puba_env.dynamics.inference import default_weights_path
from puba_env.dynamics.joint_inference import JointSpaceModel, default_path
from puba_env.simulation import Simulator

SOURCES = ("mocap", "noise", "passive", "reach", "ou", "bangbang", "push", "rest", "white")


def perturbed_physics(agent: ProxyAgent, w: EvalWindows, rad: float, seed: int = 0
                      ) -> np.ndarray:
    """MuJoCo's keypoints (N, T, 13, 2) from the windows' starts moved by N(0, rad) in every
    joint, under the windows' torques: how much the body itself parts from a start that is a
    little off, the floor under any model's error."""
    rng = np.random.default_rng(seed)
    q0 = agent.clip_qpos(w.qpos0 + rng.normal(0.0, rad, w.qpos0.shape))
    sim = Simulator(agent)
    try:
        qs, _ = sim.simulate(q0, w.qvel0, w.torque)
    finally:
        sim.close()
    return agent.keypoints(qs[:, 1:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="dataset folder (puba-data generate / link)")
    ap.add_argument("--model-path", default=None, metavar="FILE",
                    help="2D GRU checkpoint (default: shipped)")
    ap.add_argument("--load", default=None, help="the joint-space model (*.joint.npz; default: "
                    "the shipped one)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (torch.set_num_threads; default 1)")
    ap.add_argument("--seed", type=int, default=0, help="of the start noise")
    ap.add_argument("--start-noise", type=float, default=0.01, metavar="RAD",
                    help="the last column: MuJoCo from starts this far off (rad, per joint)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    agent = ProxyAgent()
    ds = load_dataset(args.data)
    step = JointSpaceModel(args.load or default_path(), agent)
    gru = load_checkpoint(args.model_path or default_weights_path()).model
    print(f"\n50-step mean keypoint L2 (px), test windows every 50 steps, {args.data}\n")
    print(f"| source | windows | 2D GRU | joint-space model | MuJoCo, start {args.start_noise:g} "
          f"rad off |\n|---|---|---|---|---|")
    for s in SOURCES:
        w = setup_windows(ds, "synthetic", synthetic_sources=(s,))
        if len(w.x0) == 0:
            continue
        g = errors(predict(gru, w), w.x)["mean_l2"]
        j = errors(predict(step, w), w.x)["mean_l2"]
        m = errors(perturbed_physics(agent, w, args.start_noise, args.seed), w.x)["mean_l2"]
        print(f"| {s} | {len(w.x0)} | {g:.2f} | {j:.2f} | {m:.2f} |")


if __name__ == "__main__":
    main()
