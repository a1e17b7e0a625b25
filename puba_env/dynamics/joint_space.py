"""A learned model whose state is the body's joints: joint angles and velocities, not keypoints.

The 2D GRU is accurate on the motion it was trained on and several pixels off wherever large
torques press joints into their limits, and no data or size made it better there. This model
learns the body's dynamics where they are simple: an MLP maps (joint angles, joint velocities,
torque) to the change of the joint velocities over one 20 ms step, the angles follow by the
simulator's own integration, and the simulator's own projection keeps them in the joint
ranges (a joint at a limit keeps no velocity into it). Keypoints are the body's kinematics
of the angles (`puba_env.kinematics.TorchKinematics`), so every bone is one the body can
project. It is fitted one step at a time with the loss taken after the projection, as the
data's next state is, then fine-tuned on rollouts of a few steps (`fit_rollout`), where the
errors a one-step fit leaves add up. The envs' default dynamics.

Files are written by `save` (`*.joint.npz`, plain arrays read without torch by
`puba_env.dynamics.joint_inference`, whose compiled step the envs run); an env given such a
file as `model_path` runs on it (`puba_env.envs.joint_backend`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from puba_env.agent import ProxyAgent
from puba_env.dynamics.joint_inference import (AT_LIMIT_RAD, check_output_path, num_layers,
                                               read_file, write_file)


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
        at_lo = (q <= self.lo + AT_LIMIT_RAD).to(q.dtype)
        at_hi = (q >= self.hi - AT_LIMIT_RAD).to(q.dtype)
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


def _descend(opt: torch.optim.Optimizer, sched, loss: torch.Tensor) -> float:
    """One optimiser and learning-rate step on `loss`; its value."""
    opt.zero_grad()
    loss.backward()
    opt.step()
    sched.step()
    return loss.item()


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
            total += _descend(opt, sched, (((qd1 - NXT[b]) / step.dqd_std) ** 2).mean())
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


def fit_rollout(step: JointStep, q: np.ndarray, qd: np.ndarray, tau: np.ndarray,
                epochs: int, windows_per_epoch: int = 200_000, batch: int = 1024,
                lr: float = 2e-4, seed: int = 0, agent: ProxyAgent | None = None,
                progress: bool = True) -> list[float]:
    """Fine-tune `step` in place on windows rolled out from their first state: q, qd
    (N, K+1, D) and tau (N, K, D). The loss is each step's keypoint error (px², the body's
    kinematics of the angles) plus its joint-velocity error in units of the data's joint
    speeds, so that what a one-step fit leaves to accumulate is paid for where it grows.
    Returns each epoch's mean loss."""
    from puba_env.kinematics import TorchKinematics
    if not (len(q) == len(qd) == len(tau)) or len(q) == 0 or q.shape[1] != tau.shape[1] + 1:
        raise ValueError(f"need windows q, qd (N, K+1, D) and tau (N, K, D), got {q.shape}, "
                         f"{qd.shape}, {tau.shape}")
    fk = TorchKinematics(agent or ProxyAgent())
    gen = torch.Generator().manual_seed(seed)
    Q, QD, TAU = (torch.as_tensor(a, dtype=torch.float64) for a in (q, qd, tau))
    per_epoch = min(windows_per_epoch, len(Q))
    batch = min(batch, per_epoch)
    n = per_epoch // batch
    opt = torch.optim.Adam(step.net.parameters(), lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs * n)
    with torch.no_grad():  # the data's keypoints, (N, K+1, 13, 2), in chunks to bound memory
        X = torch.cat([fk(Q[i:i + 20_000]) for i in range(0, len(Q), 20_000)])
    step.train()
    losses = []
    for _ in tqdm(range(epochs), desc="joint-space rollout fit", unit="epoch",
                  disable=not progress):
        perm, total = torch.randperm(len(Q), generator=gen)[:n * batch], 0.0
        for i in range(n):
            b = perm[i * batch:(i + 1) * batch]
            qt, qdt, loss = Q[b, 0], QD[b, 0], 0.0
            for t in range(TAU.shape[1]):
                qt, qdt = step(qt, qdt, TAU[b, t])
                loss = loss + ((fk(qt) - X[b, t + 1]) ** 2).sum(-1).mean() \
                    + (((qdt - QD[b, t + 1]) / step.qd_std) ** 2).mean()
            total += _descend(opt, sched, loss / TAU.shape[1])
        losses.append(total / n)
    step.eval()
    return losses


def _linears(step: JointStep) -> list[nn.Linear]:
    return [m for m in step.net if isinstance(m, nn.Linear)]


def save(step: JointStep, path: str | Path, info: dict | None = None) -> Path:
    """Write the model to `path` (which must end in `.joint.npz`) through a temporary file."""
    arrays = {"qd_std": step.qd_std.numpy(), "dqd_std": step.dqd_std.numpy()}
    for i, lin in enumerate(_linears(step)):
        arrays[f"w{i}"] = lin.weight.detach().numpy().astype(np.float32)
        arrays[f"b{i}"] = lin.bias.detach().numpy().astype(np.float32)
    return write_file(path, arrays, dict(info or {}, hidden=step.hidden))


def load(path: str | Path, agent: ProxyAgent | None = None) -> JointStep:
    return from_arrays(read_file(path)[0], path, agent)


def from_arrays(arrays: dict[str, np.ndarray], path: str | Path,
                agent: ProxyAgent | None = None) -> JointStep:
    """The torch module of a joint-space file's arrays (`read_file`; `path` names it in
    errors)."""
    agent = agent or ProxyAgent()
    D = agent.num_dofs
    if num_layers(arrays) != 4 or "w0" not in arrays or "qd_std" not in arrays:
        raise ValueError(f"{path}: not the layers of a JointStep (four linear layers)")
    step = JointStep(agent, arrays["qd_std"], arrays["dqd_std"], int(arrays["w0"].shape[0]))
    if arrays["w0"].shape != (step.hidden, 7 * D):
        raise ValueError(f"{path}: first layer {arrays['w0'].shape}, expected "
                         f"{(step.hidden, 7 * D)} for {D} DoFs")
    with torch.no_grad():
        for i, lin in enumerate(_linears(step)):
            lin.weight.copy_(torch.as_tensor(arrays[f"w{i}"]))
            lin.bias.copy_(torch.as_tensor(arrays[f"b{i}"]))
    return step.eval()


def rollout_windows(data: str | Path, length: int, seed: int = 0, limit: int | None = None,
                    focus_sources: tuple[str, ...] = (), focus_share: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, qd (N, length+1, D) and tau (N, length, D) of the train split's windows, every
    `length // 2` steps (at most `limit` of them, drawn at random). Windows of
    `focus_sources` are repeated until they make up `focus_share` of them (policy rollouts,
    few beside the base data, are where the model must be right)."""
    from puba_env.dataset import load_dataset
    ds = load_dataset(data)
    stride = max(1, length // 2)
    starts = ds.window_starts(length, "train", stride=stride)
    rng = np.random.default_rng(seed)
    if focus_sources and focus_share > 0:
        focus = ds.window_starts(length, "train", tuple(focus_sources), stride)
        if len(focus):
            extra = int((focus_share * len(starts) - len(focus)) / (1 - focus_share))
            if extra > 0:
                starts = np.concatenate([starts, rng.choice(focus, extra)])
    if limit is not None and len(starts) > limit:
        starts = np.sort(rng.choice(starts, limit, replace=False))
    idx = starts[:, None] + np.arange(length + 1)
    q, qd = (ds[k][idx].astype(np.float64) for k in ("qpos", "qvel"))
    return q, qd, ds["action"][idx[:, :-1]].astype(np.float64)


def train_main(data: str, out: str, epochs: int, hidden: int = 256, seed: int = 0,
               threads: int = 1, init: str | None = None, rollout: int = 0,
               lr: float | None = None, windows_per_epoch: int = 200_000,
               focus_sources: tuple[str, ...] = (), focus_share: float = 0.0) -> Path:
    """What `puba-dynamics joint-train` runs: a one-step fit from scratch, or with `init`
    and `rollout` K a fine-tune of that model on K-step rollouts (`fit_rollout`)."""
    check_output_path(out)  # before minutes of fitting, not after
    if (init is None) != (rollout <= 0):
        raise ValueError("a rollout fine-tune needs both --init (the model to start from) and "
                         "--rollout K > 0 steps")
    torch.set_num_threads(threads)
    t0 = time.time()
    info = {"data": str(data), "epochs": epochs, "seed": seed}
    if init is None:
        step, losses, n = fit_dataset(data, epochs, hidden, seed)
    else:
        arrays, previous = read_file(init)
        step = from_arrays(arrays, init)
        q, qd, tau = rollout_windows(data, rollout, seed, focus_sources=focus_sources,
                                     focus_share=focus_share)
        n = len(q)
        losses = fit_rollout(step, q, qd, tau, epochs, windows_per_epoch,
                             lr=lr if lr is not None else 2e-4, seed=seed)
        info.update(init=str(init), rollout=rollout, lr=lr, windows_per_epoch=windows_per_epoch,
                    focus_sources=list(focus_sources), focus_share=focus_share,
                    first_fit=previous)
    minutes = (time.time() - t0) / 60
    path = save(step, out, dict(info, transitions=n, losses=losses, minutes=minutes))
    what = f"{rollout}-step windows" if init else "transitions"
    print(f"trained on {n} {what}, {epochs} epochs in {minutes:.1f} min; loss "
          f"{losses[0]:.4f} -> {losses[-1]:.4f}\njoint-space model -> {path}")
    return path
