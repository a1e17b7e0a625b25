"""The learned dynamics model: a GRU that maps a 2D start state and 3D torques to 2D motion.

Following the paper's "Dynamic Model" section, with s_0 = (x_0, dx_0):

    h_0   = tanh(W_h [x_0, dx_0] + b_h)
    h_t   = GRU(h_{t-1}, tanh(W_a a_t + b_a))            t >= 1
    dx_t  = tanh(W_dx h_t + b_dx)                         (normalised into [-1, 1])
    x_t   = x_0 + sum_{t' <= t} dx_t'

With `pose_input`, h_0 also reads the proxy body's joint angles and velocities
(q_0, qd_0): a 2D start state fits many 3D poses (an arm raised towards the camera and one
hanging foreshortened look alike) that fall in different ways, and the envs know the 3D
start of every episode drawn from the start pool. (The shipped model is a 2D one: see
CHANGELOG.md for what these models gained and where they lost.)

    h_0   = tanh(W_h [x_0, dx_0, q_0, qd_0] + b_h)

With `pose_optional` as well the pose block carries a "known" column, [q_0, qd_0, 1] or
zeros where no 3D pose is known: then h_0 is the 2D model's tanh(W_h [x_0, dx_0] + b_h).
Trained with some windows' poses dropped (`--pose-dropout`), one model serves starts from
the start pool (the true 3D state) and starts given only as keypoints, whose 3D pose 2D IK
can only guess (an arm's mirror pose, a joint speed from two guesses).

With `hold_input`, every step's torque embedding also reads the torque that holds the start
pose still, tau_hold(q_0) (MuJoCo's inverse dynamics of the proxy body at rest in q_0):

    h_t   = GRU(h_{t-1}, tanh(W_a a_t + W_r tau_hold(q_0) + b_a))

A still body is one whose torque is its holding torque, a nonlinear function of its pose that
a 2D model must otherwise work out from x_0 alone to the precision that keeps a pose still.
With `pose_optional` (pose dropout in training) a start without a known 3D pose reads no
holding torque, W_r tau_hold = 0: a pose that 2D IK guesses from keypoints misplaces the
arms' depth, and with it their gravity load, by as much as the load itself.

The recurrence never sees its own predictions, so a "free rollout" of a window is one call of
`torch.nn.GRU` over the whole torque sequence; that is what makes multi-step training cheap.

The single-step ablation (`MLPDynamics`) maps (x_t, dx_t, a_t) to dx_{t+1} with an MLP and is
rolled out autoregressively.

All normalisation constants live in the model as buffers (`Normalizer`), so a checkpoint
carries them and every user of a model (training, evaluation, the numpy inference path) applies
exactly the same transforms. Public methods take and return pixels and N·m.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

# Re-exported: the architecture and normalisation numbers are plain data (torch-free).
from puba_env.dynamics.config import ARCHS, ModelConfig, NormStats  # noqa: F401


class Normalizer(nn.Module):
    """Normalisation constants as buffers, so they travel inside `state_dict`."""

    def __init__(self, num_keypoints: int, num_dofs: int) -> None:
        super().__init__()
        K, D = num_keypoints, num_dofs
        self.register_buffer("x_center", torch.zeros(K, 2))
        self.register_buffer("x_scale", torch.ones(K, 2))
        self.register_buffer("dx_scale", torch.ones(K, 2))
        self.register_buffer("torque_mean", torch.zeros(D))
        self.register_buffer("torque_std", torch.ones(D))
        self.register_buffer("torque_limit", torch.full((D,), float("inf")))
        self.register_buffer("loss_x_scale", torch.tensor(128.0))

    def set(self, norm: NormStats) -> None:
        with torch.no_grad():
            for name in ("x_center", "x_scale", "dx_scale", "torque_mean", "torque_std",
                         "torque_limit"):
                value = torch.as_tensor(np.asarray(getattr(norm, name)), dtype=torch.float32)
                buf = getattr(self, name)
                if value.shape != buf.shape:
                    raise ValueError(f"normalisation {name} has shape {tuple(value.shape)}, "
                                     f"the model expects {tuple(buf.shape)}")
                buf.copy_(value)
            self.loss_x_scale.fill_(float(norm.loss_x_scale))

    def get(self) -> NormStats:
        a = {n: getattr(self, n).detach().cpu().double().numpy().copy()
             for n in ("x_center", "x_scale", "dx_scale", "torque_mean", "torque_std",
                       "torque_limit")}
        return NormStats(**a, loss_x_scale=float(self.loss_x_scale))

    def x_in(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.x_center) / self.x_scale

    def dx_in(self, dx: torch.Tensor) -> torch.Tensor:
        return dx / self.dx_scale

    def torque_in(self, a: torch.Tensor) -> torch.Tensor:
        a = torch.clamp(a, -self.torque_limit, self.torque_limit)
        return (a - self.torque_mean) / self.torque_std


class PoseNormalizer(nn.Module):
    """Joint angles to [-1, 1] over their ranges, joint velocities in units of the data's
    per-DoF speed; buffers, so they travel inside `state_dict`."""

    def __init__(self, num_dofs: int) -> None:
        super().__init__()
        self.register_buffer("q_center", torch.zeros(num_dofs))
        self.register_buffer("q_scale", torch.ones(num_dofs))
        self.register_buffer("qvel_scale", torch.ones(num_dofs))

    def set(self, lower: np.ndarray, upper: np.ndarray, qvel_scale: np.ndarray) -> None:
        lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        with torch.no_grad():
            self.q_center.copy_(torch.as_tensor(0.5 * (lower + upper)))
            self.q_scale.copy_(torch.as_tensor(np.maximum(0.5 * (upper - lower), 1e-3)))
            self.qvel_scale.copy_(torch.as_tensor(np.maximum(
                np.asarray(qvel_scale, dtype=np.float64), 1e-2)))

    def numpy(self) -> dict[str, np.ndarray]:
        return {n: getattr(self, n).detach().cpu().double().numpy().copy()
                for n in ("q_center", "q_scale", "qvel_scale")}

    def angles(self, qpos: torch.Tensor) -> torch.Tensor:
        """Joint angles (..., D) scaled to [-1, 1] over their ranges."""
        return (qpos - self.q_center) / self.q_scale

    def forward(self, qpos: torch.Tensor, qvel: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.angles(qpos), qvel / self.qvel_scale], dim=1)


class DynamicsNet(nn.Module):
    """Common interface of both architectures (pixels and N·m in and out)."""

    config: ModelConfig

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.norm = Normalizer(config.num_keypoints, config.num_dofs)

    def rollout(self, x0: torch.Tensor, dx0: torch.Tensor, torque: torch.Tensor,
                qpos0: torch.Tensor | None = None, qvel0: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predict states 1..T from s_0 and torques a_0..a_{T-1}.

        x0, dx0: (B, K, 2) px; torque: (B, T, D) N·m; qpos0, qvel0: (B, D) rad, rad/s, the
        start's 3D pose (read by `pose_input` and `hold_input` models, required there unless
        `pose_optional`, ignored otherwise).
        Returns x, dx of shape (B, T, K, 2) px.
        """
        raise NotImplementedError

    def _check(self, x0: torch.Tensor, dx0: torch.Tensor, torque: torch.Tensor) -> None:
        K, D = self.config.num_keypoints, self.config.num_dofs
        if x0.shape[1:] != (K, 2) or dx0.shape != x0.shape:
            raise ValueError(f"x0 and dx0 must be (B, {K}, 2), got {tuple(x0.shape)} and "
                             f"{tuple(dx0.shape)}")
        if torque.ndim != 3 or torque.shape[0] != x0.shape[0] or torque.shape[2] != D:
            raise ValueError(f"torque must be (B={x0.shape[0]}, T, {D}), got "
                             f"{tuple(torque.shape)}")


class GRUDynamics(DynamicsNet):
    """The paper's model: FC_h initialises the GRU from s_0, FC_a embeds torques, FC_dx reads
    out normalised offsets."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        K, D, H, L = config.num_keypoints, config.num_dofs, config.hidden_size, config.num_layers
        pose_cols = (2 * D + int(config.pose_optional)) if config.pose_input else 0
        self.fc_h = nn.Linear(4 * K + pose_cols, L * H)
        if config.pose_input:
            self.pose_norm = PoseNormalizer(D)
        self.fc_a = nn.Linear(D, config.embed_size)
        if config.hold_input:
            # Adds W_r n(tau_hold(q_0)) to every step's embedding: no bias (fc_a has one).
            self.fc_r = nn.Linear(D, config.embed_size, bias=False)
        self.gru = nn.GRU(config.embed_size, H, num_layers=L, batch_first=True)
        self.fc_dx = nn.Linear(H, 2 * K)

    def hold_embedding(self, qpos0: torch.Tensor | None) -> torch.Tensor | None:
        """W_r n(tau_hold(q_0)) (B, E) of a `hold_input` model (None for others), where
        tau_hold is the torque that holds the start pose still (MuJoCo's inverse dynamics of
        the proxy body; no gradient flows into it). A `pose_optional` model reads none for
        rows with a non-finite pose, and none at all (None) without qpos0."""
        if not self.config.hold_input:
            return None
        optional = self.config.pose_optional
        if qpos0 is None and optional:
            return None
        if qpos0 is None or not (optional or bool(torch.isfinite(qpos0).all())):
            raise ValueError("this model reads the torque that holds the start pose: pass "
                             "finite qpos0 (B, num_dofs)")
        from puba_env.agent import shared_agent
        from puba_env.inverse_dynamics import holding_torques
        known = torch.isfinite(qpos0).all(dim=1)
        q = torch.where(known[:, None], qpos0, 0.0).detach().cpu().double().numpy()
        tau = torch.as_tensor(holding_torques(shared_agent(), q), dtype=self.fc_r.weight.dtype)
        return self.fc_r(self.norm.torque_in(tau)) * known[:, None].to(tau.dtype)

    def initial_hidden(self, x0: torch.Tensor, dx0: torch.Tensor,
                       qpos0: torch.Tensor | None = None, qvel0: torch.Tensor | None = None
                       ) -> torch.Tensor:
        """h_0 = tanh(W_h [x_0, dx_0(, q_0, qd_0(, known))] + b_h) as (num_layers, B, H),
        the layout of nn.GRU. A `pose_optional` model takes qpos0 None, or NaN rows, as
        "no 3D pose known"."""
        B = x0.shape[0]
        parts = [self.norm.x_in(x0).reshape(B, -1), self.norm.dx_in(dx0).reshape(B, -1)]
        if self.config.pose_input:
            parts.append(self._pose_block(B, qpos0, qvel0, x0.dtype))
        s0 = torch.cat(parts, dim=1)
        h = torch.tanh(self.fc_h(s0))
        return h.reshape(B, self.config.num_layers, self.config.hidden_size).transpose(0, 1) \
            .contiguous()

    def _pose_block(self, B: int, qpos0: torch.Tensor | None, qvel0: torch.Tensor | None,
                    dtype: torch.dtype) -> torch.Tensor:
        D, optional = self.config.num_dofs, self.config.pose_optional
        if qpos0 is None or qvel0 is None:
            if not optional:
                raise ValueError("this model starts from the body's 3D pose too: pass qpos0 "
                                 "and qvel0 (B, num_dofs)")
            qpos0 = torch.full((B, D), float("nan"), dtype=dtype)
            qvel0 = qpos0
        if qpos0.shape != (B, D) or qvel0.shape != (B, D):
            raise ValueError(f"qpos0 and qvel0 must be ({B}, {D}), got "
                             f"{tuple(qpos0.shape)} and {tuple(qvel0.shape)}")
        qpos0, qvel0 = qpos0.to(dtype), qvel0.to(dtype)
        known = torch.isfinite(qpos0).all(dim=1) & torch.isfinite(qvel0).all(dim=1)
        if not optional and not bool(known.all()):
            raise ValueError("qpos0 and qvel0 must be finite for this model (it has no "
                             "2D-only start; see pose_optional)")
        k = known.to(dtype)[:, None]
        block = self.pose_norm(torch.nan_to_num(qpos0), torch.nan_to_num(qvel0)) * k
        return torch.cat([block, k], dim=1) if optional else block

    def rollout_normalized(self, h0: torch.Tensor, torque: torch.Tensor,
                           hold: torch.Tensor | None = None
                           ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised offsets (B, T, K, 2) in [-1, 1] and the final hidden state; `hold`
        (B, E) is a `hold_input` model's `hold_embedding`."""
        dxn, _, h_last = self._run(h0, torque, hold)
        return dxn, h_last

    def _embed(self, torque: torch.Tensor, hold: torch.Tensor | None) -> torch.Tensor:
        pre = self.fc_a(self.norm.torque_in(torque))
        return torch.tanh(pre if hold is None else pre + hold[:, None])

    def step(self, h: torch.Tensor, torque: torch.Tensor, hold: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step from hidden state h (num_layers, B, H) under torque (B, D) N·m: the
        offsets (B, K, 2) px and the next hidden state; for loops that choose each torque
        from the last state (a policy in the loop). `hold` as in `rollout_normalized`."""
        o, h = self.gru(self._embed(torque[:, None], hold), h)
        dxn = torch.tanh(self.fc_dx(o[:, 0])).reshape(o.shape[0], self.config.num_keypoints, 2)
        return dxn * self.norm.dx_scale, h

    def _run(self, h0: torch.Tensor, torque: torch.Tensor, hold: torch.Tensor | None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        hs, h_last = self.gru(self._embed(torque, hold), h0)
        dxn = torch.tanh(self.fc_dx(hs))
        return dxn.reshape(hs.shape[0], hs.shape[1], self.config.num_keypoints, 2), hs, h_last

    def rollout_states(self, x0: torch.Tensor, dx0: torch.Tensor, torque: torch.Tensor,
                       qpos0: torch.Tensor | None = None, qvel0: torch.Tensor | None = None
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`rollout`, plus the last GRU layer's hidden state after each step (B, T, H)."""
        self._check(x0, dx0, torque)
        dxn, hs, _ = self._run(self.initial_hidden(x0, dx0, qpos0, qvel0), torque,
                               self.hold_embedding(qpos0))
        dx = dxn * self.norm.dx_scale
        return x0.unsqueeze(1) + torch.cumsum(dx, dim=1), dx, hs

    def rollout(self, x0: torch.Tensor, dx0: torch.Tensor, torque: torch.Tensor,
                qpos0: torch.Tensor | None = None, qvel0: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        x, dx, _ = self.rollout_states(x0, dx0, torque, qpos0, qvel0)
        return x, dx


class MLPDynamics(DynamicsNet):
    """Single-step ablation: dx_{t+1} = tanh(MLP([x_t, dx_t, a_t])), no memory beyond s_t."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        K, D = config.num_keypoints, config.num_dofs
        layers: list[nn.Module] = []
        width = 4 * K + D
        for _ in range(config.mlp_layers):
            layers += [nn.Linear(width, config.mlp_hidden), nn.Tanh()]
            width = config.mlp_hidden
        layers.append(nn.Linear(width, 2 * K))
        self.net = nn.Sequential(*layers)

    def step_normalized(self, x: torch.Tensor, dx: torch.Tensor, torque: torch.Tensor
                        ) -> torch.Tensor:
        """Normalised next offset (B, K, 2) from the pixel state and torque (B, D)."""
        B = x.shape[0]
        inp = torch.cat([self.norm.x_in(x).reshape(B, -1), self.norm.dx_in(dx).reshape(B, -1),
                         self.norm.torque_in(torque)], dim=1)
        return torch.tanh(self.net(inp)).reshape(B, self.config.num_keypoints, 2)

    def rollout(self, x0: torch.Tensor, dx0: torch.Tensor, torque: torch.Tensor,
                qpos0: torch.Tensor | None = None, qvel0: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        self._check(x0, dx0, torque)
        x, dx = x0, dx0
        xs, dxs = [], []
        for t in range(torque.shape[1]):
            dx = self.step_normalized(x, dx, torque[:, t]) * self.norm.dx_scale
            x = x + dx
            xs.append(x)
            dxs.append(dx)
        return torch.stack(xs, dim=1), torch.stack(dxs, dim=1)


@torch.no_grad()
def renormalize(model: GRUDynamics, norm: NormStats) -> None:
    """Give a trained GRU new normalisation constants (e.g. a wider dataset's) and adjust its
    input and output layers so that it computes the same function as before: exactly for
    the inputs (they enter linearly), to first order for the offsets read out through tanh.
    Fine-tuning from it then starts where the old model was. (A `pose_optional` hold model
    is exact for starts with a pose; for those without, which read no holding torque, the
    embedding moves by W_r (m1 - m0) / s0 when the torque mean moves, as fc_r has no bias
    to take that shift for the known starts alone.)"""
    if not isinstance(model, GRUDynamics):
        raise TypeError("renormalize applies to the GRU model")
    old = model.norm.get()
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64).reshape(-1),  # noqa: E731
                                  dtype=torch.float32)
    n2 = 2 * model.config.num_keypoints
    W, b = model.fc_h.weight, model.fc_h.bias
    # W (x - c0) / s0 = W (s1 / s0) (x - c1) / s1 + W (c1 - c0) / s0
    b += W[:, :n2] @ ((t(norm.x_center) - t(old.x_center)) / t(old.x_scale))
    W[:, :n2] *= t(norm.x_scale) / t(old.x_scale)
    W[:, n2:2 * n2] *= t(norm.dx_scale) / t(old.dx_scale)  # pose columns (if any) follow
    Wa, ba = model.fc_a.weight, model.fc_a.bias
    ba += Wa @ ((t(norm.torque_mean) - t(old.torque_mean)) / t(old.torque_std))
    Wa *= t(norm.torque_std) / t(old.torque_std)
    if model.config.hold_input:  # the holding torque is normalised as the torque is
        Wr = model.fc_r.weight
        ba += Wr @ ((t(norm.torque_mean) - t(old.torque_mean)) / t(old.torque_std))
        Wr *= t(norm.torque_std) / t(old.torque_std)
    ratio = t(old.dx_scale) / t(norm.dx_scale)  # tanh(z) ~ z for the offsets it knows
    model.fc_dx.weight *= ratio[:, None]
    model.fc_dx.bias *= ratio
    model.norm.set(norm)


def widen(model: GRUDynamics, config: ModelConfig, seed: int = 0) -> GRUDynamics:
    """A GRU with the larger `config` (hidden and torque-embedding widths) that computes
    exactly what `model` computes, so that fine-tuning a bigger model starts from a trained
    one instead of from scratch.

    The old units keep their weights; the new ones get a fresh initialisation scaled by 0.1
    (they start almost silent), and every weight from a new unit into an old unit or into
    the read-out is zero. Those weights still receive gradients, so training can use the
    new capacity."""
    old = model.config
    if not isinstance(model, GRUDynamics) or config.arch != "gru":
        raise TypeError("widen applies to the GRU model")
    same = {k: v for k, v in old.to_dict().items() if k not in ("hidden_size", "action_size")}
    if same != {k: v for k, v in config.to_dict().items()
                if k not in ("hidden_size", "action_size")}:
        raise ValueError(f"only hidden_size and action_size can grow: {old.to_dict()} -> "
                         f"{config.to_dict()}")
    H0, H1, E0, E1 = old.hidden_size, config.hidden_size, old.embed_size, config.embed_size
    if H1 < H0 or E1 < E0:
        raise ValueError(f"cannot shrink a model: hidden {H0} -> {H1}, embedding {E0} -> {E1}")
    with torch.random.fork_rng(devices=[]):  # the caller's random stream stays untouched
        torch.manual_seed(int(seed))
        big = GRUDynamics(config)
    src = dict(model.named_parameters())
    with torch.no_grad():
        for name, p in big.named_parameters():
            p.mul_(0.1)
            q = src[name]
            if name.startswith("gru."):
                rows = q.shape[0] // 3
                for g in range(3):  # gates r, z, n stacked along the rows
                    dst = p[g * H1:g * H1 + rows]
                    if q.ndim == 2:
                        dst[:, q.shape[1]:] = 0.0
                        dst[:, :q.shape[1]] = q[g * rows:(g + 1) * rows]
                    else:
                        dst.copy_(q[g * rows:(g + 1) * rows])
            elif name == "fc_dx.weight":
                p.zero_()
                p[:, :H0] = q
            elif name.startswith(("fc_h.", "fc_a.", "fc_r.")):
                # fc_h's rows are one block per GRU layer; the old rows head each block.
                blocks = config.num_layers if name.startswith("fc_h.") else 1
                n_old, n_new = q.shape[0] // blocks, p.shape[0] // blocks
                for k in range(blocks):
                    p[k * n_new:k * n_new + n_old] = q[k * n_old:(k + 1) * n_old]
            else:  # fc_dx.bias
                p.copy_(q)
        big.norm.set(model.norm.get())
        if config.pose_input:
            big.pose_norm.load_state_dict(model.pose_norm.state_dict())
    return big


def with_pose_input(model: GRUDynamics, optional: bool = False) -> GRUDynamics:
    """A `pose_input` GRU (`pose_optional` if `optional`) that computes exactly what `model`
    computes wherever `model` is defined: the new columns of FC_h, which read the joint
    angles and velocities (and whether they are known), start at zero, so fine-tuning starts
    from the trained model and learns what the 3D start adds. Applied to a 2D model, its
    `pose_norm` is left for the caller to set."""
    if not isinstance(model, GRUDynamics):
        raise TypeError("with_pose_input applies to the GRU model")
    c = model.config
    if c.pose_input and (c.pose_optional or not optional):
        return model
    from dataclasses import replace
    new = GRUDynamics(replace(c, pose_input=True, pose_optional=optional))
    src = model.state_dict()
    with torch.no_grad():
        for name, p in new.state_dict().items():
            if name == "fc_h.weight":
                p.zero_()
                p[:, :src[name].shape[1]] = src[name]
            elif name in src:
                p.copy_(src[name])
    return new


def with_hold_input(model: GRUDynamics) -> GRUDynamics:
    """A `hold_input` GRU that computes exactly what `model` computes (the new weights that
    read the start's holding torque start at zero), for fine-tuning."""
    if not isinstance(model, GRUDynamics):
        raise TypeError("with_hold_input applies to the GRU model")
    if model.config.hold_input:
        return model
    return _rebuilt(model, hold_input=True)


def with_optional_hold(model: GRUDynamics) -> GRUDynamics:
    """The `hold_input` GRU `model` (without a pose block) as a `pose_optional` one: the same
    weights, and starts without a known pose read no holding torque; for fine-tuning with
    pose dropout."""
    c = model.config
    if not isinstance(model, GRUDynamics) or not c.hold_input or c.pose_input:
        raise TypeError("with_optional_hold applies to a hold_input GRU without pose_input")
    if c.pose_optional:
        return model
    return _rebuilt(model, pose_optional=True)


def _rebuilt(model: GRUDynamics, **changes: Any) -> GRUDynamics:
    """A GRU with `model`'s config changed by `changes`, its weights copied where the names
    match and zero where they are new."""
    from dataclasses import replace
    new = GRUDynamics(replace(model.config, **changes)).to(model.fc_a.weight.dtype)
    src = model.state_dict()
    with torch.no_grad():
        for name, p in new.state_dict().items():
            if name in src:
                p.copy_(src[name])
            else:
                p.zero_()
    return new


def build_model(config: ModelConfig, norm: NormStats | None = None) -> DynamicsNet:
    """A fresh model of the given architecture, with normalisation constants if given."""
    model: DynamicsNet = GRUDynamics(config) if config.arch == "gru" else MLPDynamics(config)
    if norm is not None:
        model.norm.set(norm)
    return model


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def bone_excess(x: torch.Tensor, bone_max: torch.Tensor) -> torch.Tensor:
    """Mean squared relative excess of 2D bone lengths over their physical maxima.

    x: (..., K, 2) px keypoints; bone_max: (K - 1,) px, bone k joining keypoint k + 1 to its
    parent (the skeleton lists every keypoint after its parent). Zero for a physical pose.
    """
    from puba_env.skeleton import PARENTS
    child = torch.arange(1, x.shape[-2])
    parent = torch.as_tensor(PARENTS[1:x.shape[-2]])
    length = torch.linalg.norm(x[..., child, :] - x[..., parent, :], dim=-1)
    return (torch.relu(length / bone_max - 1.0) ** 2).mean()


def random_torques(shape: tuple[int, int, int], limit: torch.Tensor,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """Probe torques (B, T, D) for the bone penalty: per sequence, either held bang-bang
    levels or uniform noise, at a random fraction of the limits."""
    B, T, D = shape
    scale = torch.rand(B, 1, 1, generator=generator)
    held = torch.rand(B, 1, D, generator=generator) * 2 - 1
    held = torch.sign(held) * (held.abs() > 0.33)
    noise = torch.rand(B, T, D, generator=generator) * 2 - 1
    pick = (torch.rand(B, 1, 1, generator=generator) < 0.5).float()
    return (pick * held + (1 - pick) * noise) * scale * limit


def rollout_loss(model: DynamicsNet, x: torch.Tensor, dx: torch.Tensor, torque: torch.Tensor,
                 bone_max: torch.Tensor | None = None, bone_weight: float = 0.0,
                 probe_torque: torch.Tensor | None = None,
                 dx_loss_scale: torch.Tensor | None = None,
                 qpos0: torch.Tensor | None = None, qvel0: torch.Tensor | None = None,
                 weights: torch.Tensor | None = None,
                 pose_head: nn.Module | None = None, pose_target: torch.Tensor | None = None,
                 pose_weight: float = 0.0
                 ) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's loss: MSE of keypoints plus MSE of offsets over a free rollout.

    x, dx: (B, T + 1, K, 2) px, ground truth with index 0 the start state; torque: (B, T, D);
    qpos0, qvel0: (B, D) the start's 3D pose, for `pose_input` models (NaN rows: unknown,
    for `pose_optional` ones).
    Keypoint errors are measured in units of `loss_x_scale` (half the image), offsets in units
    of `dx_scale` (the network's output space), so both terms are O(1) for a bad model.
    `dx_loss_scale` (K, 2) px replaces `dx_scale` in the offset term: `dx_scale` must cover
    the fastest step in the data, and a few violent steps would otherwise make everyday
    offsets count for nothing.

    With `bone_max` and `bone_weight` > 0, bones longer than the body can project are
    penalised on the prediction and, if `probe_torque` (B, T', D) is given, on a second
    rollout from the first B' start states under those torques (no ground truth needed: no
    torque may stretch a bone), which covers torques that the data does not.

    `weights` (B,) weighs the windows' keypoint and offset terms (relative to their mean).

    With `pose_head` (a GRU's training-only read-out, H -> D), `pose_target` (B, T, D) the
    normalised joint angles after each step and `pose_weight` > 0, the hidden state must
    also tell the 3D pose: MSE of the read-out of every step's hidden state, times the weight.
    """
    aux = pose_head is not None and pose_weight > 0
    if aux:
        if not isinstance(model, GRUDynamics) or pose_target is None:
            raise ValueError("the pose read-out needs a GRU model and pose_target (B, T, D)")
        xp, dxp, hs = model.rollout_states(x[:, 0], dx[:, 0], torque, qpos0, qvel0)
    else:
        xp, dxp = model.rollout(x[:, 0], dx[:, 0], torque, qpos0, qvel0)
    n = model.norm
    w = 1.0 if weights is None else (weights / weights.mean()).reshape(-1, 1, 1, 1)
    lx = (w * ((xp - x[:, 1:]) / n.loss_x_scale) ** 2).mean()
    ldx = (w * ((dxp - dx[:, 1:]) / (n.dx_scale if dx_loss_scale is None else dx_loss_scale))
           ** 2).mean()
    loss = lx + ldx
    parts = {"loss_x": float(lx.detach()), "loss_dx": float(ldx.detach())}
    if aux:
        lq = ((pose_head(hs) - pose_target) ** 2).mean()
        loss = loss + pose_weight * lq
        parts["loss_pose"] = float(lq.detach())
    if bone_max is not None and bone_weight > 0:
        lb = bone_excess(xp, bone_max)
        if probe_torque is not None:
            nb = probe_torque.shape[0]
            xq, _ = model.rollout(x[:nb, 0], dx[:nb, 0], probe_torque,
                                  None if qpos0 is None else qpos0[:nb],
                                  None if qvel0 is None else qvel0[:nb])
            lb = lb + bone_excess(xq, bone_max)
        loss = loss + bone_weight * lb
        parts["loss_bone"] = float(lb.detach())
    return loss, {"loss": float(loss.detach()), **parts}


__all__ = ["ARCHS", "ModelConfig", "NormStats", "Normalizer", "PoseNormalizer", "DynamicsNet",
           "GRUDynamics", "MLPDynamics", "build_model", "count_parameters", "rollout_loss",
           "bone_excess", "random_torques", "renormalize", "widen", "with_pose_input",
           "with_hold_input", "with_optional_hold"]

