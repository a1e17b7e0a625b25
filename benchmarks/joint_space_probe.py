"""Could a model whose state is the body's joints be right where the 2D GRU is not?

    python benchmarks/joint_space_probe.py --data runs/white/data [--epochs 10] [--model M]
        [--out P.pt | --load P.pt]

Trains, from the dataset's (q, qd, torque) transitions, a one-step model of the change of
the joint velocities (an MLP), rolls it out through the simulator's own projection into the
joint ranges (joint at a limit: the velocity into it is dropped) and
`puba_env.kinematics.TorchKinematics`, and prints its 50-step keypoint error on the test
windows of every data source beside the 2D GRU's (`--model`, default the shipped one) on the
same windows, and MuJoCo's own error from starts a little off (`--start-noise`). The loss is
taken after the projection, as the data's next state is.

This is a probe, not a dynamics model of the envs: it starts from the true 3D state of each
window, where the GRU starts from keypoints, offsets and (if it reads it) the start's holding
torque. What it shows is whether the joint-space dynamics under large torques, where joints
are pressed into their limits, can be learned from this data at all.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from puba_env.agent import ProxyAgent
from puba_env.dataset import load_dataset
from puba_env.dynamics.checkpoint import load_checkpoint
from puba_env.dynamics.evaluate import EvalWindows, errors, predict, setup_windows
from puba_env.dynamics.inference import default_weights_path
from puba_env.kinematics import TorchKinematics
from puba_env.simulation import Simulator

SOURCES = ("mocap", "noise", "passive", "reach", "ou", "bangbang", "push", "rest", "white")


class JointStep(nn.Module):
    """(q, qd, torque) -> next (q, qd): qd += MLP(features) x scale, q += dt qd, then the
    simulator's projection into the joint ranges."""

    def __init__(self, agent: ProxyAgent, qd_std: np.ndarray, dqd_std: np.ndarray,
                 hidden: int = 256) -> None:
        super().__init__()
        D = agent.num_dofs
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
        self.register_buffer("lo", t(agent.lower))
        self.register_buffer("hi", t(agent.upper))
        self.register_buffer("limit", t(agent.torque_limit))
        self.register_buffer("qd_std", t(qd_std))
        self.register_buffer("dqd_std", t(dqd_std))
        self.dt = agent.dt
        self.net = nn.Sequential(nn.Linear(7 * D, hidden), nn.SiLU(), nn.Linear(hidden, hidden),
                                 nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, D))

    def features(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        mid, half = (self.lo + self.hi) / 2, (self.hi - self.lo) / 2
        at_lo = (q <= self.lo + 1e-4).to(q.dtype)
        at_hi = (q >= self.hi - 1e-4).to(q.dtype)
        return torch.cat([(q - mid) / half, torch.sin(q), torch.cos(q), qd / self.qd_std,
                          torch.clamp(tau / self.limit, -1, 1), at_lo, at_hi], dim=-1)

    def forward(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        dqd = self.net(self.features(q, qd, tau).float()).double() * self.dqd_std
        qd = qd + dqd
        q = q + self.dt * qd
        above, below = q > self.hi, q < self.lo
        q = torch.minimum(torch.maximum(q, self.lo), self.hi)
        qd = torch.where(above, torch.clamp(qd, max=0.0), qd)
        qd = torch.where(below, torch.clamp(qd, min=0.0), qd)
        return q, qd


def train(step: JointStep, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, nxt: np.ndarray,
          epochs: int, batch: int = 4096, lr: float = 2e-3, seed: int = 0) -> list[float]:
    """One-step fit of the projected next joint velocity; returns the loss of each epoch
    (mean squared error in units of the data's per-DoF std of the velocity change)."""
    torch.manual_seed(seed)
    Q, QD, TAU, NXT = (torch.as_tensor(a, dtype=torch.float64) for a in (q, qd, tau, nxt))
    n = len(Q) // batch
    opt = torch.optim.Adam(step.net.parameters(), lr / 10)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * n)
    losses = []
    for _ in tqdm(range(epochs), desc="joint-space probe", unit="epoch"):
        perm, total = torch.randperm(len(Q)), 0.0
        for i in range(n):
            b = perm[i * batch:(i + 1) * batch]
            _, qd1 = step(Q[b], QD[b], TAU[b])
            loss = (((qd1 - NXT[b]) / step.dqd_std) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        losses.append(total / n)
    return losses


@torch.no_grad()
def rollout(step: JointStep, fk: TorchKinematics, w: EvalWindows) -> np.ndarray:
    """Keypoints (N, T, 13, 2) px from the windows' 3D starts: FK of the joint state plus the
    start's offset from FK (the data's keypoints are MuJoCo's, so that offset is ~0)."""
    q, qd = torch.as_tensor(w.qpos0), torch.as_tensor(w.qvel0)
    offset = torch.as_tensor(w.x0) - fk(q)
    tau = torch.as_tensor(w.torque, dtype=torch.float64)
    out = []
    for t in range(tau.shape[1]):
        q, qd = step(q, qd, tau[:, t])
        out.append(fk(q) + offset)
    return torch.stack(out, dim=1).numpy()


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
    ap.add_argument("--model", default=None, help="2D GRU checkpoint (default: shipped)")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="also save the probe's weights here (.pt)")
    ap.add_argument("--load", default=None, help="probe weights saved by --out: no training")
    ap.add_argument("--start-noise", type=float, default=0.01, metavar="RAD",
                    help="the last column: MuJoCo from starts this far off (rad, per joint)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    agent = ProxyAgent()
    ds = load_dataset(args.data)
    tr = ds.window_starts(1, "train")
    q, qd, tau = (ds[k][tr].astype(np.float64) for k in ("qpos", "qvel", "action"))
    nxt = ds["qvel"][tr + 1].astype(np.float64)
    step = JointStep(agent, qd.std(0) + 1e-6, (nxt - qd).std(0) + 1e-6, args.hidden)
    if args.load:
        saved = torch.load(args.load, weights_only=True)
        step = JointStep(agent, qd.std(0), qd.std(0), saved["hidden"])
        step.load_state_dict(saved["state_dict"])  # its own normalisation comes with it
        print(f"probe weights <- {args.load}")
    else:
        t0 = time.time()
        losses = train(step, q, qd, tau, nxt, args.epochs, seed=args.seed)
        print(f"trained on {len(tr)} transitions, {args.epochs} epochs in "
              f"{(time.time() - t0) / 60:.1f} min; loss {losses[0]:.4f} -> {losses[-1]:.4f}")
    if args.out and not args.load:
        tmp = Path(args.out).with_suffix(".tmp")
        torch.save({"state_dict": step.state_dict(), "hidden": args.hidden}, tmp)
        tmp.replace(args.out)
        print(f"probe weights -> {args.out}")
    gru = load_checkpoint(args.model or default_weights_path()).model
    fk = TorchKinematics(agent)
    step.eval()
    print(f"\n50-step mean keypoint L2 (px), test windows every 50 steps, {args.data}\n")
    print(f"| source | windows | 2D GRU | joint-space probe | MuJoCo, start {args.start_noise:g} "
          f"rad off |\n|---|---|---|---|---|")
    for s in SOURCES:
        w = setup_windows(ds, "synthetic", synthetic_sources=(s,))
        if len(w.x0) == 0:
            continue
        g = errors(predict(gru, w), w.x)["mean_l2"]
        j = errors(rollout(step, fk, w), w.x)["mean_l2"]
        m = errors(perturbed_physics(agent, w, args.start_noise, args.seed), w.x)["mean_l2"]
        print(f"| {s} | {len(w.x0)} | {g:.2f} | {j:.2f} | {m:.2f} |")


if __name__ == "__main__":
    main()
