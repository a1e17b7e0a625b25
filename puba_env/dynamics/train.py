"""Training of the dynamics model on length-T windows of a PUBA dataset.

Read top to bottom: load the dataset, cut every length-T window of the training split (only the
chosen sources), roll the model out freely over each window (the GRU never sees ground-truth
states after s_0) and minimise the paper's loss, MSE(x) + MSE(dx). After every epoch the same
loss on the validation split decides the learning-rate schedule, the best checkpoint and early
stopping. `last.pt` holds everything needed to resume (weights, optimiser, scheduler, epoch,
best validation loss, history, time used); `best.pt` the best weights only, with its
torch-free mirror `best.npz` (the envs read that without importing torch).

The single-step ablation (`arch="mlp"`) is trained on one-step windows (T = 1): it learns
s_t, a_t -> dx_{t+1} and is only rolled out autoregressively at evaluation time.
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np
import torch

from puba_env.agent import ProxyAgent
from puba_env.dataset import SOURCES, Dataset, load_dataset, write_json_atomic
from puba_env.dynamics.checkpoint import (Checkpoint, CheckpointError, load_checkpoint,
                                          make_payload, save_atomic)
from puba_env.dynamics.model import (DynamicsNet, ModelConfig, NormStats, PoseNormalizer,
                                     build_model,
                                     count_parameters, random_torques, renormalize,
                                     rollout_loss, widen, with_hold_input,
                                     with_optional_hold,
                                     with_pose_input)


@dataclass
class TrainConfig:
    """Settings of one training run; every field has a `puba-dynamics train` flag."""

    data: str
    out: str
    arch: str = "gru"
    hidden: int = 96
    #: Width of the torque embedding tanh(W_a a + b_a); 0 means "same as hidden".
    action_size: int = 48
    layers: int = 1
    mlp_hidden: int = 512
    mlp_layers: int = 3
    window: int = 50
    batch: int = 128
    lr: float = 1e-3
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    epochs: int = 200
    #: Windows drawn per epoch (None: all). Overlapping windows are highly redundant, so a
    #: capped epoch gives more frequent validation for the same compute.
    epoch_windows: int | None = None
    val_stride: int = 10
    val_max_windows: int = 4000
    patience: int = 8
    lr_patience: int = 3
    minutes: float | None = None
    resume: bool = False
    sources: tuple[str, ...] | None = None
    tensorboard: bool = False
    threads: int = 2
    seed: int = 0
    progress: bool = True
    #: Weight of the penalty on bones longer than the body can project (0: off), applied to
    #: the prediction and to a rollout under random probe torques from the same starts.
    bone_weight: float = 1.0
    #: Start from these weights (e.g. the previous model, to fine-tune on aggregated data);
    #: a GRU is re-normalised to this dataset's ranges first (`renormalize`).
    init: str | None = None
    #: The offset loss measures errors in this quantile of |dx| per keypoint (x 1.1, at
    #: least 1 px) instead of the output scale; None: the output scale (the paper's loss).
    dx_loss_quantile: float | None = 0.999
    #: Draw this share of every epoch's windows from `focus_sources` (e.g. the policies' own
    #: rollouts, which are few beside the base data but are where the model must be right).
    focus_sources: tuple[str, ...] | None = None
    focus_share: float = 0.0
    #: GRU only: h_0 also reads the start's joint angles and velocities (`ModelConfig`); a
    #: 2D `init` model gains the inputs with zero weights, so it starts as it was.
    pose_input: bool = False
    #: With pose_input or hold_input: this share of every batch's windows starts without its
    #: 3D pose, so the model (then `pose_optional`) also learns the 2D-only start it gets
    #: from keypoints (a hold model reads no holding torque there).
    pose_dropout: float = 0.0
    #: GRU only: the torque embedding also reads the torque that holds the start pose
    #: (`ModelConfig.hold_input`); a model without it gains it with zero weights.
    hold_input: bool = False
    #: This share of every training batch is replaced by still windows: each one's start
    #: pose held for the whole window by its exact holding torque, at rest (`still_windows`).
    hold_share: float = 0.0
    #: Weight of those still windows in the loss (the others weigh 1): a drift of a few
    #: pixels is a small error beside the data's violent windows, but it is all a still
    #: body shows.
    hold_weight: float = 1.0
    #: GRU only: weight of an auxiliary loss that makes the hidden state tell the body's 3D
    #: pose after every step (a linear read-out of it, trained with the model and not part
    #: of the shipped model, so the envs' step is unchanged). 0: off.
    pose_aux_weight: float = 0.0
    #: With an extra term (`train(extra=)`): where its gradient opposes the data loss's,
    #: drop its component along the data's (as in PCGrad), so that to first order no step
    #: buys the extra term with the data's loss.
    extra_projection: bool = False
    #: Also keep every epoch's weights as `epoch_NNN.pt` (with its mirror), for choosing
    #: among the epochs by what the validation loss does not see (the envs' probes).
    keep_epochs: bool = False

    @property
    def train_window(self) -> int:
        return 1 if self.arch == "mlp" else self.window


class Windows:
    """Length-T windows over shared frame tensors; `batch(idx)` gathers ground truth."""

    def __init__(self, frames: dict[str, torch.Tensor], starts: np.ndarray, length: int) -> None:
        self.frames = frames
        self.starts = torch.as_tensor(starts, dtype=torch.long)
        self.offsets = torch.arange(length + 1)
        self.length = length

    def __len__(self) -> int:
        return int(self.starts.numel())

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """x, dx (n, T + 1, K, 2), torques (n, T, D), start joint angles and velocities
        (n, D)."""
        rows = self.starts[idx][:, None] + self.offsets
        f = self.frames
        s = rows[:, 0]
        return f["x"][rows], f["dx"][rows], f["a"][rows[:, :-1]], f["qpos"][s], f["qvel"][s]

    def poses(self, idx: torch.Tensor) -> torch.Tensor:
        """Joint angles (n, T, D) after each step of the windows."""
        return self.frames["qpos"][self.starts[idx][:, None] + self.offsets[1:]]


class PoseReadout(torch.nn.Module):
    """The auxiliary read-out of `TrainConfig.pose_aux_weight`: the GRU's hidden state to the
    joint angles, each scaled to [-1, 1] over its range."""

    def __init__(self, hidden: int, lower: np.ndarray, upper: np.ndarray) -> None:
        super().__init__()
        self.fc = torch.nn.Linear(hidden, len(lower))
        self.pose_norm = PoseNormalizer(len(lower))
        self.pose_norm.set(lower, upper, np.ones(len(lower)))  # (speeds are not read out)

    def target(self, qpos: torch.Tensor) -> torch.Tensor:
        return self.pose_norm.angles(qpos)

    def forward(self, hs: torch.Tensor) -> torch.Tensor:
        return self.fc(hs)


def still_windows(batch: tuple[torch.Tensor, ...], share: float, limit: torch.Tensor,
                  gen: torch.Generator) -> tuple[tuple[torch.Tensor, ...], torch.Tensor]:
    """The batch (x, dx, a, q, qd) with a random `share` of its windows made still, and the
    mask (B,) of those windows. A still window has the start's keypoints at every step, zero
    offsets and joint speeds, and the torque that holds the start pose (inverse dynamics)
    throughout, which keeps the body exactly where it is on MuJoCo. Poses whose holding
    torque exceeds a limit (they would sag) keep their window.

    Every window start of the data then also teaches the model what holding still looks
    like, over the whole pose distribution, without simulating anything."""
    from puba_env.agent import shared_agent
    from puba_env.inverse_dynamics import holding_torques
    x, dx, a, q, qd = batch
    pick = torch.nonzero(torch.rand(len(x), generator=gen) < share).flatten()
    mask = torch.zeros(len(x), dtype=torch.bool)
    if len(pick) == 0:
        return batch, mask
    tau = torch.as_tensor(holding_torques(shared_agent(), q[pick].double().numpy()),
                          dtype=a.dtype)
    ok = (tau.abs() <= limit).all(dim=1)
    pick, tau = pick[ok], tau[ok]
    x, dx, a, qd = x.clone(), dx.clone(), a.clone(), qd.clone()
    x[pick] = x[pick, :1]
    dx[pick] = 0.0
    a[pick] = tau[:, None]
    qd[pick] = 0.0
    mask[pick] = True
    return (x, dx, a, q, qd), mask


@torch.no_grad()
def fit_readout(readout: PoseReadout, model: DynamicsNet, windows: Windows, seed: int,
                n: int = 2048) -> float:
    """Least-squares fit of the read-out to the model's hidden states over `n` random
    windows (ridge 1e-3); returns its mean squared error there."""
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randperm(len(windows), generator=gen)[:n]
    x, dx, a, q, qd = windows.batch(idx)
    _, _, hs = model.rollout_states(x[:, 0], dx[:, 0], a, q, qd)
    H = hs.reshape(-1, hs.shape[-1]).double()
    Y = readout.target(windows.poses(idx)).reshape(-1, readout.fc.out_features).double()
    A = torch.cat([H, torch.ones(len(H), 1, dtype=H.dtype)], dim=1)
    W = torch.linalg.solve(A.T @ A + 1e-3 * torch.eye(A.shape[1], dtype=H.dtype), A.T @ Y)
    readout.fc.weight.copy_(W[:-1].T.float())
    readout.fc.bias.copy_(W[-1].float())
    return float(((A @ W - Y) ** 2).mean())


def save_best(payload: dict, path: Path) -> None:
    """Write the best weights with their torch-free mirror (`puba_env.npz_mirror`), so that
    the envs load a freshly trained model without importing torch."""
    from puba_env.npz_mirror import write_mirror
    write_mirror(save_atomic(payload, path), payload)


def frame_tensors(ds: Dataset) -> dict[str, torch.Tensor]:
    act = np.array(ds["action"], dtype=np.float32)
    # The last frame of an episode has no action (NaN); windows never use it, but a NaN
    # gathered by mistake must not poison a batch.
    act[~np.isfinite(act)] = 0.0
    return {"x": torch.from_numpy(np.ascontiguousarray(ds["keypoints"], dtype=np.float32)),
            "dx": torch.from_numpy(np.ascontiguousarray(ds["dx"], dtype=np.float32)),
            "a": torch.from_numpy(act),
            "qpos": torch.from_numpy(np.ascontiguousarray(ds["qpos"], dtype=np.float32)),
            "qvel": torch.from_numpy(np.ascontiguousarray(ds["qvel"], dtype=np.float32))}


def check_sources(sources: tuple[str, ...] | None) -> tuple[str, ...] | None:
    if sources is None:
        return None
    bad = [s for s in sources if s not in SOURCES]
    if bad:
        raise ValueError(f"unknown sources {bad}; known: {', '.join(SOURCES)}")
    return tuple(sources)


def dx_loss_scale(ds: Dataset, quantile: float | None) -> torch.Tensor | None:
    """Per-keypoint scale (K, 2) px of the offset loss from the training split, or None."""
    if quantile is None:
        return None
    dx = np.abs(np.asarray(ds["dx"])[ds["split"] == 0])
    return torch.as_tensor(np.maximum(1.1 * np.quantile(dx, quantile, axis=0), 1.0),
                           dtype=torch.float32)


@torch.no_grad()
def validation_metrics(model: DynamicsNet, windows: Windows, batch: int = 512,
                       loss_scale: torch.Tensor | None = None) -> dict[str, float]:
    """Mean loss and mean keypoint L2 error (px) over windows."""
    model.eval()
    tot_loss, tot_l2, n = 0.0, 0.0, 0
    for i in range(0, len(windows), batch):
        idx = torch.arange(i, min(i + batch, len(windows)))
        x, dx, a, q, qd = windows.batch(idx)
        loss, _ = rollout_loss(model, x, dx, a, dx_loss_scale=loss_scale, qpos0=q, qvel0=qd)
        xp, _ = model.rollout(x[:, 0], dx[:, 0], a, q, qd)
        tot_loss += float(loss) * len(idx)
        tot_l2 += float(torch.linalg.norm(xp - x[:, 1:], dim=-1).mean()) * len(idx)
        n += len(idx)
    model.train()
    if n == 0:
        return {"val_loss": float("nan"), "val_l2_px": float("nan")}
    return {"val_loss": tot_loss / n, "val_l2_px": tot_l2 / n}


def _subsample(starts: np.ndarray, max_n: int, seed: int) -> np.ndarray:
    if len(starts) <= max_n:
        return starts
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(starts, size=max_n, replace=False))


def _progress(iterable, total: int, desc: str, enabled: bool):
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is a dependency, but training must not die for a progress bar
        return iterable
    # Logs of background runs get one line every 30 s instead of a carriage-return storm.
    interactive = sys.stderr.isatty()
    return tqdm(iterable, total=total, desc=desc, disable=not enabled, leave=False,
                mininterval=0.5 if interactive else 30.0, dynamic_ncols=interactive)


def kept_settings(ck: Checkpoint) -> dict[str, Any]:
    """The `TrainConfig` fields a fine-tuning of checkpoint `ck` keeps: its architecture,
    and for a model that reads the 3D start (or its holding torque) the share of pose-less
    (or still) windows it was trained with."""
    mc, was = ck.config, ck.payload.get("train", {})
    out: dict[str, Any] = dict(
        arch=mc.arch, hidden=mc.hidden_size, action_size=mc.action_size,
        layers=mc.num_layers, pose_input=mc.pose_input,
        pose_dropout=float(was.get("pose_dropout") or 0.3) if mc.pose_optional else 0.0)
    if mc.hold_input:
        out.update(hold_input=True, hold_share=float(was.get("hold_share") or 0.0),
                   hold_weight=float(was.get("hold_weight") or 1.0))
    return out


def _project_conflict(params: list[torch.nn.Parameter], data_loss: torch.Tensor,
                      extra_loss: torch.Tensor) -> None:
    """Set the parameters' gradients to the data loss's plus the extra term's, the latter
    without its component against the former's (`TrainConfig.extra_projection`)."""
    zeros = [torch.zeros_like(p) for p in params]
    g_d = [z if g is None else g for g, z in zip(
        torch.autograd.grad(data_loss, params, allow_unused=True), zeros)]
    g_e = [z if g is None else g for g, z in zip(
        torch.autograd.grad(extra_loss, params, allow_unused=True), zeros)]
    dot = sum((a * b).sum() for a, b in zip(g_d, g_e))
    norm2 = sum((a * a).sum() for a in g_d)
    c = torch.clamp(dot, max=0.0) / torch.clamp(norm2, min=1e-30)
    for p, a, b in zip(params, g_d, g_e):
        p.grad = a + b - c * a


class ExtraTerm(Protocol):
    """A loss term beside the data's, e.g. the policies' closed loops of
    `puba_agents.closed_loop`: `weight` x `batch_loss(model)` is added to every training
    batch's loss, and `weight` x `validate(model)["loss"]` to the validation loss that picks
    the best epoch and drives the learning rate (the data's own is kept as `val_loss_data`)."""

    weight: float

    def batch_loss(self, model: DynamicsNet) -> torch.Tensor: ...

    def validate(self, model: DynamicsNet) -> dict[str, float]: ...


def train(cfg: TrainConfig, log: Callable[[str], None] | None = None,
          extra: ExtraTerm | None = None) -> dict[str, Any]:
    """Run (or resume) training; returns a summary dict also written to `out/summary.json`.
    `extra`: a loss term beside the data's (`ExtraTerm`).

    A run that fails before it wrote a checkpoint (a bad `init` file, say) removes the `out`
    folder it made, so it leaves nothing behind; checkpoints written before a later failure
    stay, for `resume`."""
    out = Path(cfg.out)
    made = not out.exists()
    try:
        return _train(cfg, log, extra)
    except BaseException:
        if made and out.is_dir() and not any(out.glob("*.pt")):
            shutil.rmtree(out)
        raise


def _train(cfg: TrainConfig, log: Callable[[str], None] | None,
           extra: ExtraTerm | None) -> dict[str, Any]:
    if log is None:
        # Flushed, so a log file of a background run is current.
        def log(msg: str) -> None:
            print(msg, flush=True)
    torch.set_num_threads(max(1, cfg.threads))
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    sources = check_sources(cfg.sources)
    ds = load_dataset(cfg.data)
    agent = ProxyAgent()
    if ds["action"].shape[1] != agent.num_dofs:
        raise ValueError(f"{cfg.data}: actions have {ds['action'].shape[1]} DoFs, the proxy "
                         f"agent has {agent.num_dofs}")
    T = cfg.train_window
    frames = frame_tensors(ds)
    train_w = Windows(frames, ds.window_starts(T, "train", sources), T)
    focus_idx = None
    if cfg.focus_sources and cfg.focus_share > 0:
        if not 0.0 < cfg.focus_share < 1.0:
            raise ValueError(f"focus_share must lie in (0, 1), got {cfg.focus_share}")
        focus_starts = ds.window_starts(T, "train", check_sources(tuple(cfg.focus_sources)))
        focus_idx = torch.as_tensor(np.nonzero(np.isin(train_w.starts.numpy(),
                                                       focus_starts))[0])
        if focus_idx.numel() == 0:
            raise ValueError(f"{cfg.data}: no training windows of sources {cfg.focus_sources}")
        log(f"{100 * cfg.focus_share:.0f} % of each epoch from {focus_idx.numel()} windows of "
            f"{', '.join(cfg.focus_sources)}")
    val_starts = ds.window_starts(T, "val", sources, stride=cfg.val_stride if T > 1 else 1)
    val_w = Windows(frames, _subsample(val_starts, cfg.val_max_windows, cfg.seed), T)
    if len(train_w) == 0:
        raise ValueError(f"{cfg.data}: no length-{T} training windows for sources {sources}")
    log(f"dataset {cfg.data}: {len(ds)} frames, {len(train_w)} train windows, "
        f"{len(val_w)} val windows (T={T}, sources={sources or 'all'})")

    mcfg = ModelConfig(arch=cfg.arch, num_keypoints=ds["keypoints"].shape[1],
                       num_dofs=agent.num_dofs, hidden_size=cfg.hidden, num_layers=cfg.layers,
                       action_size=cfg.action_size,
                       mlp_hidden=cfg.mlp_hidden, mlp_layers=cfg.mlp_layers,
                       pose_input=cfg.pose_input, pose_optional=cfg.pose_dropout > 0,
                       hold_input=cfg.hold_input)
    if not 0.0 <= cfg.hold_share < 1.0 or cfg.hold_weight <= 0:
        raise ValueError(f"hold_share must lie in [0, 1) and hold_weight be positive, got "
                         f"{cfg.hold_share} and {cfg.hold_weight}")
    if cfg.pose_dropout > 0 and not ((cfg.pose_input or cfg.hold_input)
                                     and cfg.pose_dropout < 1):
        raise ValueError(f"pose_dropout must lie in [0, 1) and needs pose_input or "
                         f"hold_input, got {cfg.pose_dropout}")
    norm = NormStats.from_stats(ds.stats, agent.torque_limit,
                                image_size=(agent.camera.width, agent.camera.height))
    last_path, best_path = out / "last.pt", out / "best.pt"
    pose_norm_known = False  # from an init model that already reads the pose
    if cfg.init and not (cfg.resume and last_path.is_file()):
        init = load_checkpoint(cfg.init)
        if init.config.pose_optional and not mcfg.pose_optional:
            raise ValueError(f"{cfg.init} also starts without a 3D pose (pose_optional); "
                             f"fine-tune it with pose dropout (--pose-dropout P > 0) to keep "
                             f"that start")
        pose_norm_known = init.config.pose_input
        model = init.model
        if mcfg.pose_input and (not init.config.pose_input or
                                (mcfg.pose_optional and not init.config.pose_optional)):
            model = with_pose_input(model, optional=mcfg.pose_optional)
            known = " and whether it is known" if mcfg.pose_optional else ""
            log(f"{cfg.init}: added the 3D start pose{known} to h_0's inputs (zero weights)")
        if mcfg.hold_input and not init.config.hold_input:
            model = with_hold_input(model)
            log(f"{cfg.init}: added the start's holding torque to the torque embedding's "
                f"inputs (zero weights)")
        if mcfg.hold_input and mcfg.pose_optional and not mcfg.pose_input \
                and not model.config.pose_optional:
            # Without a pose block, whether the pose is optional changes no weight.
            model = with_optional_hold(model)
            log(f"{cfg.init}: starts without a 3D pose read no holding torque")
        if model.config != mcfg:
            # A larger hidden state or torque embedding starts from the smaller trained model.
            try:
                model = widen(model, mcfg, seed=cfg.seed)
            except (TypeError, ValueError) as exc:
                raise CheckpointError(f"{cfg.init}: cannot start from it, its model config "
                                      f"{init.config.to_dict()} differs from "
                                      f"{mcfg.to_dict()} ({exc})") from None
            log(f"widened {cfg.init}: hidden {init.config.hidden_size} -> {mcfg.hidden_size}, "
                f"torque embedding {init.config.embed_size} -> {mcfg.embed_size}")
        if mcfg.arch == "gru":
            renormalize(model, norm)
        log(f"initialised from {cfg.init}")
    else:
        model = build_model(mcfg, norm)
    if mcfg.pose_input and not pose_norm_known:  # (a resumed run loads its own below)
        qvel = np.asarray(ds["qvel"])[ds["split"] == 0]
        model.pose_norm.set(agent.lower, agent.upper, np.std(qvel, axis=0))
    bone_max = None
    if cfg.bone_weight > 0:
        from puba_env.bones import load_bone_limits
        bone_max = torch.as_tensor(load_bone_limits(), dtype=torch.float32)
    limit = torch.as_tensor(agent.torque_limit, dtype=torch.float32)
    loss_scale = dx_loss_scale(ds, cfg.dx_loss_quantile)
    readout = None
    if cfg.pose_aux_weight < 0 or (cfg.pose_aux_weight > 0 and cfg.arch != "gru"):
        raise ValueError(f"pose_aux_weight must be >= 0 and needs the GRU, got "
                         f"{cfg.pose_aux_weight} with arch {cfg.arch!r}")
    if cfg.pose_aux_weight > 0:
        readout = PoseReadout(cfg.hidden, agent.lower, agent.upper)
        if not (cfg.resume and last_path.is_file()):
            # A random read-out would first push random gradients into a trained GRU.
            mse = fit_readout(readout, model, train_w, cfg.seed)
            log(f"pose read-out fitted to the hidden states: MSE {mse:.4f} (joint ranges "
                f"scaled to [-1, 1])")
    params = list(model.parameters()) + ([] if readout is None else list(readout.parameters()))
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5,
                                                       patience=cfg.lr_patience)
    state: dict[str, Any] = {"epoch": 0, "best_val": math.inf, "bad_epochs": 0, "history": [],
                             "train_seconds": 0.0}
    if cfg.resume and last_path.is_file():
        ck = load_checkpoint(last_path)
        if ck.config != mcfg:
            raise CheckpointError(f"{last_path}: cannot resume, its model config "
                                  f"{ck.config.to_dict()} differs from the requested "
                                  f"{mcfg.to_dict()}")
        model.load_state_dict(ck.model.state_dict())
        if readout is not None and "pose_readout" in ck.payload:
            readout.load_state_dict(ck.payload["pose_readout"])
        if "optimizer" in ck.payload:
            opt.load_state_dict(ck.payload["optimizer"])
        if "scheduler" in ck.payload:
            sched.load_state_dict(ck.payload["scheduler"])
        for k in state:
            if k in ck.payload:
                state[k] = ck.payload[k]
        log(f"resumed {last_path} at epoch {state['epoch']} (best val {state['best_val']:.5g})")
    elif cfg.resume:
        log(f"--resume: no {last_path} yet, starting from "
            f"{cfg.init if cfg.init else 'scratch'}")
    log(f"model {cfg.arch}: {count_parameters(model)} parameters, config {mcfg.to_dict()}")

    writer = None
    if cfg.tensorboard:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:
            raise RuntimeError("--tensorboard needs the tensorboard package "
                               "(pip install tensorboard)") from exc
        writer = SummaryWriter(str(out / "tb"))

    train_meta = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    train_meta["train_window"] = T

    def payload(full: bool) -> dict:
        extra = {k: state[k] for k in state}
        extra["train"] = train_meta
        if full:
            if readout is not None:
                extra["pose_readout"] = readout.state_dict()
            extra["optimizer"] = opt.state_dict()
            extra["scheduler"] = sched.state_dict()
        return make_payload(model, ds.stats, agent.dof_names, **extra)

    budget = cfg.minutes * 60.0 if cfg.minutes is not None else math.inf
    t_start = time.monotonic()
    gen = torch.Generator().manual_seed(cfg.seed + 1000 * int(state["epoch"]))
    stop_reason = "epochs"
    model.train()
    while state["epoch"] < cfg.epochs:
        epoch = int(state["epoch"]) + 1
        perm = torch.randperm(len(train_w), generator=gen)
        if cfg.epoch_windows:
            perm = perm[:cfg.epoch_windows]
        if focus_idx is not None:
            n_focus = int(round(cfg.focus_share * len(perm)))
            pick = focus_idx[torch.randint(len(focus_idx), (n_focus,), generator=gen)]
            perm = torch.cat([perm[:len(perm) - n_focus], pick])
            perm = perm[torch.randperm(len(perm), generator=gen)]
        nb = math.ceil(len(perm) / cfg.batch)
        t_epoch = time.monotonic()
        run_loss, run_pose, run_n, out_of_time = 0.0, 0.0, 0, False
        bar = _progress(range(nb), nb, f"epoch {epoch}", cfg.progress)
        for b in bar:
            idx = perm[b * cfg.batch:(b + 1) * cfg.batch]
            x, dx, a, q, qd = train_w.batch(idx)
            q_seq = train_w.poses(idx) if readout is not None else None
            weights = None
            if cfg.hold_share > 0:
                (x, dx, a, q, qd), still = still_windows((x, dx, a, q, qd), cfg.hold_share,
                                                         limit, gen)
                if q_seq is not None:
                    q_seq = torch.where(still[:, None, None], q[:, None], q_seq)
                if cfg.hold_weight != 1.0:
                    weights = 1.0 + (cfg.hold_weight - 1.0) * still.float()
            if cfg.pose_dropout > 0:
                drop = torch.rand(len(q), generator=gen) < cfg.pose_dropout
                q, qd = q.clone(), qd.clone()
                q[drop] = float("nan")
                qd[drop] = float("nan")
            # A quarter of the batch is enough to keep every torque in check.
            probe = random_torques((max(1, a.shape[0] // 4),) + tuple(a.shape[1:]), limit,
                                   gen) if bone_max is not None and T > 1 else None
            loss, parts = rollout_loss(model, x, dx, a, bone_max, cfg.bone_weight, probe,
                                       dx_loss_scale=loss_scale, qpos0=q, qvel0=qd,
                                       weights=weights, pose_head=readout,
                                       pose_target=None if readout is None
                                       else readout.target(q_seq),
                                       pose_weight=cfg.pose_aux_weight)
            opt.zero_grad(set_to_none=True)
            if extra is None:
                loss.backward()
            elif cfg.extra_projection:
                _project_conflict(params, loss, extra.weight * extra.batch_loss(model))
            else:
                (loss + extra.weight * extra.batch_loss(model)).backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            run_loss += parts["loss"] * len(x)
            run_n += len(x)
            if "loss_pose" in parts:
                run_pose += parts["loss_pose"] * len(x)
            if hasattr(bar, "set_postfix") and b % 20 == 0:
                bar.set_postfix(loss=f"{run_loss / run_n:.4g}", refresh=False)
            if time.monotonic() - t_start > budget:
                out_of_time = True
                break
        if hasattr(bar, "close"):
            bar.close()
        val = validation_metrics(model, val_w, loss_scale=loss_scale)
        if extra is not None:
            model.eval()
            with torch.no_grad():
                ev = extra.validate(model)
            model.train()
            val = {**val, "val_loss_data": val["val_loss"],
                   "val_loss": val["val_loss"] + extra.weight * ev["loss"],
                   **{f"val_extra_{k}": v for k, v in ev.items()}}
        sched.step(val["val_loss"])
        state["epoch"] = epoch
        state["train_seconds"] = float(state["train_seconds"]) + time.monotonic() - t_epoch
        rec = {"epoch": epoch, "train_loss": run_loss / max(run_n, 1), **val,
               "lr": opt.param_groups[0]["lr"], "seconds": time.monotonic() - t_epoch,
               "windows": run_n,
               **({"train_loss_pose": run_pose / max(run_n, 1)} if readout is not None
                  else {})}
        state["history"] = list(state["history"]) + [rec]
        improved = val["val_loss"] < float(state["best_val"])
        if improved:
            state["best_val"] = val["val_loss"]
            state["bad_epochs"] = 0
        else:
            state["bad_epochs"] = int(state["bad_epochs"]) + 1
        weights = payload(full=False) if improved or cfg.keep_epochs else None
        if improved:
            save_best(weights, best_path)
        save_atomic(payload(full=True), last_path)
        if cfg.keep_epochs:
            save_best(weights, out / f"epoch_{epoch:03d}.pt")
        log(f"epoch {epoch}: train {rec['train_loss']:.5g}  val {val['val_loss']:.5g}  "
            f"val L2 {val['val_l2_px']:.3f} px  lr {rec['lr']:.2g}  {rec['seconds']:.0f} s"
            + (f"  pose {rec['train_loss_pose']:.4f}" if readout is not None else "")
            + "".join(f"  {k[10:]} {v:.4g}" for k, v in rec.items()
                      if k.startswith("val_extra_"))
            + ("  *" if improved else ""))
        if writer is not None:
            for k in ("train_loss", "val_loss", "val_l2_px", "lr"):
                writer.add_scalar(k, rec[k], epoch)
            writer.flush()
        if out_of_time:
            stop_reason = f"time budget of {cfg.minutes} min"
            break
        if int(state["bad_epochs"]) >= cfg.patience:
            stop_reason = f"early stopping (no improvement in {cfg.patience} epochs)"
            break
    if writer is not None:
        writer.close()
    if not best_path.is_file():  # zero epochs run (e.g. resumed a finished run)
        save_best(payload(full=False), best_path)
    summary = {"stop_reason": stop_reason, "epochs": state["epoch"],
               "best_val": state["best_val"], "train_seconds": state["train_seconds"],
               "wall_seconds_this_run": time.monotonic() - t_start,
               "parameters": count_parameters(model), "train_windows": len(train_w),
               "val_windows": len(val_w), "config": train_meta, "model": mcfg.to_dict(),
               "history": state["history"]}
    write_json_atomic(out / "summary.json", summary)
    log(f"stopped: {stop_reason}; best val {state['best_val']:.5g}; checkpoints in {out}")
    return summary


__all__ = ["ExtraTerm", "TrainConfig", "kept_settings", "Windows", "train", "validation_metrics", "frame_tensors"]
