"""A learned model whose state is the body's joints: joint angles and velocities, not keypoints.

The 2D GRU is accurate on the motion it was trained on and several pixels off wherever large
torques press joints into their limits, and no data or size made it better there. This model
learns the body's dynamics where they are simple: an MLP maps (joint angles, joint velocities,
torque) to the change of the joint velocities over one 20 ms step, the angles follow by the
simulator's own integration, and the simulator's own projection keeps them in the joint
ranges (a joint at a limit keeps no velocity into it). Keypoints are the body's kinematics
of the angles (`puba_env.kinematics.TorchKinematics`), so every bone is one the body can
project. It is fitted one step at a time with the loss taken after the projection, as the
data's next state is.

Files are written by `save` (`*.joint.pt`); an env given such a file as `model_path` runs
on it (`puba_env.envs.joint_backend`). Experimental: no shipped weights yet.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from puba_env.agent import ProxyAgent
from puba_env.dynamics.config import JOINT_SPACE_SUFFIX as SUFFIX
from puba_env.dynamics.config import is_joint_space_file

FORMAT = "puba-joint-space-1"


class JointStep(nn.Module):
    """(q, qd, torque) -> next (q, qd), float64 in and out: qd += MLP(features) x scale,
    q += dt qd, then the simulator's projection into the joint ranges."""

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
        self.hidden = hidden
        self.net = nn.Sequential(nn.Linear(7 * D, hidden), nn.SiLU(), nn.Linear(hidden, hidden),
                                 nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, D))

    def features(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        mid, half = (self.lo + self.hi) / 2, (self.hi - self.lo) / 2
        # Which joints sit at an end: there the body's response changes abruptly.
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


def fit(q: np.ndarray, qd: np.ndarray, tau: np.ndarray, next_qd: np.ndarray, epochs: int,
        hidden: int = 256, batch: int = 4096, lr: float = 2e-3, seed: int = 0,
        agent: ProxyAgent | None = None, progress: bool = True
        ) -> tuple[JointStep, list[float]]:
    """A JointStep fitted to transitions (N, D) each: from (q, qd) under torque tau the data's
    next joint velocity is next_qd. Returns the model and each epoch's loss (mean squared
    error in units of the data's per-DoF std of the velocity change)."""
    agent = agent or ProxyAgent()
    if not (len(q) == len(qd) == len(tau) == len(next_qd)) or len(q) == 0:
        raise ValueError(f"need transitions with q, qd, tau and next_qd of one length, got "
                         f"{len(q)}, {len(qd)}, {len(tau)}, {len(next_qd)}")
    batch = min(batch, len(q))  # a small dataset is one batch
    torch.manual_seed(seed)
    step = JointStep(agent, qd.std(0) + 1e-6, (next_qd - qd).std(0) + 1e-6, hidden)
    Q, QD, TAU, NXT = (torch.as_tensor(a, dtype=torch.float64) for a in (q, qd, tau, next_qd))
    n = len(Q) // batch
    opt = torch.optim.Adam(step.net.parameters(), lr / 10)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * n)
    losses = []
    for _ in tqdm(range(epochs), desc="joint-space model", unit="epoch", disable=not progress):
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
    return step.eval(), losses


def fit_dataset(data: str | Path, epochs: int, hidden: int = 256, seed: int = 0,
                progress: bool = True) -> tuple[JointStep, list[float], int]:
    """`fit` on every one-step transition of a dataset's train split; returns the model, the
    losses and the number of transitions."""
    from puba_env.dataset import load_dataset
    ds = load_dataset(data)
    tr = ds.window_starts(1, "train")
    q, qd, tau = (ds[k][tr].astype(np.float64) for k in ("qpos", "qvel", "action"))
    step, losses = fit(q, qd, tau, ds["qvel"][tr + 1].astype(np.float64), epochs, hidden,
                       seed=seed, progress=progress)
    return step, losses, len(tr)


def save(step: JointStep, path: str | Path, info: dict | None = None) -> Path:
    """Write the model to `path` (which must end in `SUFFIX`) through a temporary file."""
    path = Path(path)
    if not is_joint_space_file(path):
        raise ValueError(f"a joint-space model file must end in {SUFFIX} (envs pick the "
                         f"backend by it), got {path}")
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save({"format": FORMAT, "hidden": step.hidden, "state_dict": step.state_dict(),
                "info": dict(info or {})}, tmp)
    tmp.replace(path)
    return path


def load(path: str | Path, agent: ProxyAgent | None = None) -> JointStep:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"joint-space model {path} does not exist")
    payload = torch.load(path, weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not a joint-space model file ({FORMAT})")
    agent = agent or ProxyAgent()
    D = agent.num_dofs
    step = JointStep(agent, np.ones(D), np.ones(D), int(payload["hidden"]))
    step.load_state_dict(payload["state_dict"])  # its normalisation comes with it
    return step.eval()


def train_main(data: str, out: str, epochs: int, hidden: int = 256, seed: int = 0,
               threads: int = 1) -> Path:
    """What `puba-dynamics joint-train` runs."""
    if not is_joint_space_file(out):  # before minutes of fitting, not after
        raise ValueError(f"a joint-space model file must end in {SUFFIX} (envs pick the "
                         f"backend by it), got {out}")
    torch.set_num_threads(threads)
    t0 = time.time()
    step, losses, n = fit_dataset(data, epochs, hidden, seed)
    minutes = (time.time() - t0) / 60
    path = save(step, out, {"data": str(data), "epochs": epochs, "transitions": n,
                            "losses": losses, "minutes": minutes, "seed": seed})
    print(f"trained on {n} transitions, {epochs} epochs in {minutes:.1f} min; loss "
          f"{losses[0]:.4f} -> {losses[-1]:.4f}\njoint-space model -> {path}")
    return path
