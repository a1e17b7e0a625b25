"""How far the paper's waist push moves the person, with zero policy torque.

The evaluation's perturbation (an impulse torque on waist_lateral for t = 20..30,
`puba_env.envs.core.PAPER_PUSH`) should visibly move the person on both backends. This runs
passive test episodes with and without a push of each magnitude and reports the thorax and
wrist displacement (pushed minus unpushed, pixels of the 256x256 canonical image):

    python benchmarks/push_displacement.py [--model-path P] [--episodes 64]
"""

from __future__ import annotations

import argparse

import numpy as np

from puba_env.envs.core import CoreConfig, PubaCore
from puba_env.pool import WRISTS
from puba_env.skeleton import KEYPOINT_INDEX


def passive_run(dynamics: str, torque: float, episodes: int, model_path=None) -> np.ndarray:
    pushes = () if torque == 0 else (
        {"joint": "waist_lateral", "torque": torque, "start": 20, "end": 30},)
    core = PubaCore(episodes, CoreConfig(task="track", dynamics=dynamics, pool_split="test",
                                         model_path=model_path if dynamics == "learned" else None,
                                         pushes=pushes, passive=True))
    core.reset(np.arange(episodes), seeds=list(range(episodes)))
    xs = [core.x.copy()]
    for _ in range(50):
        core.step(np.zeros((episodes, 14)))
        xs.append(core.x.copy())
    return np.stack(xs, axis=1)  # (N, 51, 13, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model-path", default=None, metavar="FILE",
                    help="dynamics model file (default: the shipped one)")
    ap.add_argument("--episodes", type=int, default=64, help="passive test episodes per push (default 64)")
    ap.add_argument("--torques", default="50,100,150,200,300",
                    help="comma-separated push magnitudes in N·m (default 50,100,150,200,300)")
    args = ap.parse_args()
    th = KEYPOINT_INDEX["thorax"]
    print("| backend | torque (N·m) | thorax at t=30 (px) | thorax max (px) | wrists max (px) |")
    print("|---|---|---|---|---|")
    for dyn in ("mujoco", "learned"):
        base = passive_run(dyn, 0.0, args.episodes, args.model_path)
        for mag in (float(v) for v in args.torques.split(",")):
            for tau in (-mag, mag):
                x = passive_run(dyn, tau, args.episodes, args.model_path)
                d = np.linalg.norm(x[:, :, th] - base[:, :, th], axis=-1)
                w = np.linalg.norm(x[:, :, list(WRISTS)] - base[:, :, list(WRISTS)], axis=-1)
                print(f"| {dyn} | {tau:+g} | {d[:, 30].mean():.1f} | {d.max(1).mean():.1f} "
                      f"| {w.max(1).mean():.1f} |")


if __name__ == "__main__":
    main()
