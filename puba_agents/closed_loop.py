"""`puba-closed-loop`: fit the learned model to the policies' closed loops on the body.

A model fitted to recorded torques (open loop) can be close to physics on every recorded
trajectory and still drift from it once a policy acts on its states: the policy answers the
model's small errors, and those answers are torques no recording held. Where the envs are
used, the policy is always in the loop, so this module puts it in the training loop too:

1. **records** each policy's closed loops on MuJoCo physics (`record`): per step the
   observation it saw, the exploration noise added to its action and the pushes, from start
   poses of the pool's training part;
2. **replays** them on the model with the policy acting on the *model's* states
   (`closed_loop_rollout`: the same observation as the envs build, the same noise and
   pushes, the keypoints clipped into the envs' box), every step differentiable through the
   frozen policy;
3. **fine-tunes** the model with the mean squared keypoint distance between the two closed
   loops as a loss term beside the data's (`ClosedLoopTerm`, via `train(..., extra=)`).

The ground truth stays MuJoCo's: the model learns how the body answers the policy's
feedback, not a policy's score. A share of held-out closed loops scores every epoch.

    puba-closed-loop --data runs/rest_ft/data --out runs/dyn_cl --init MODEL.pt \\
        --policy Puba-Reach-v0=pretrained:distilled --policy Puba-Track-v0=pretrained:distilled
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from puba_agents.recording import (CONDITIONS, ClosedLoops, ReleasePush,  # noqa: F401
                                   ReleasePushes, record, record_mix)
from puba_env import ENV_TASKS
from puba_env.dataset import SOURCES


def torch_actor(policy):
    """The deterministic actor of a `NormalizedPolicy` as a frozen torch module on raw
    observations (the statistics' normalisation and clipping inside)."""
    import torch
    from torch import nn
    sb3 = policy.policy

    class Actor(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net, self.head = sb3.mlp_extractor.policy_net, sb3.action_net
            for p in self.parameters():
                p.requires_grad_(False)
            dim = sb3.observation_space.shape[0]
            mean = np.zeros(dim) if policy.obs_mean is None else policy.obs_mean
            std = np.ones(dim) if policy.obs_var is None else \
                np.sqrt(policy.obs_var + policy.epsilon)
            self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(std, dtype=torch.float32))
            self.clip = float(policy.clip_obs) if policy.obs_mean is not None else float("inf")

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            o = torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip)
            return self.head(self.net(o))

    return Actor().float()


class _Loops:
    """`ClosedLoops` as float32 tensors, with the policy's torch actor."""

    def __init__(self, loops: ClosedLoops, actor, name: str | None = None) -> None:
        import torch
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
        self.env_id, self.actor, self.n = loops.env_id, actor, len(loops)
        self.name = name or loops.env_id  # what its validation metrics are called
        self.obs, self.x, self.dx = f(loops.obs), f(loops.x), f(loops.dx)
        self.qpos0, self.qvel0 = f(loops.qpos0), f(loops.qvel0)
        self.noise, self.push = f(loops.noise), f(loops.push)
        self.half, self.n_goal = float(loops.half), int(loops.n_goal)
        self.dx_scale, self.limit = f(loops.dx_scale), f(loops.torque_limit)
        self.lo, self.hi = f(loops.kp_min), f(loops.kp_max)


def closed_loop_rollout(model, loops: _Loops, idx):
    """Keypoints (B, T, 13, 2) after each step of the policy acting on the model's own
    states from the starts of episodes `idx`, as an env with the model would step (without
    the bone projection), differentiable in the model's weights."""
    import torch
    from puba_env.envs.kernels import LAYOUT
    wrists = [int(k) for k in LAYOUT[:2]]
    obs_ref, x_ref, dx_ref = loops.obs[idx], loops.x[idx], loops.dx[idx]
    B, T = obs_ref.shape[:2]
    x, dx, q0 = x_ref[:, 0], dx_ref[:, 0], loops.qpos0[idx]
    h = model.initial_hidden(x, dx, q0, loops.qvel0[idx])
    hold = model.hold_embedding(q0)
    out = []
    for t in range(T):
        # The observation is linear in the state: the recorded one plus the difference.
        d = x - x_ref[:, t]
        obs = obs_ref[:, t] + torch.cat([
            (d / loops.half).reshape(B, -1), ((dx - dx_ref[:, t]) / loops.dx_scale).reshape(B, -1),
            (d[:, wrists] / loops.half).reshape(B, -1).repeat(1, loops.n_goal)], dim=1)
        a = torch.clamp(loops.actor(obs) + loops.noise[idx, t], -1.0, 1.0)
        step, h = model.step(h, a * loops.limit + loops.push[idx, t], hold)
        # The envs clip keypoints into their box (the pelvis stays put, and the policy's
        # statistics of its offsets are zero): so must the replay.
        x_new = torch.maximum(torch.minimum(x + step, loops.hi), loops.lo)
        dx, x = x_new - x, x_new
        out.append(x)
    return torch.stack(out, dim=1)


class ClosedLoopTerm:
    """The `ExtraTerm` of `puba_env.dynamics.train.train`: per training batch the mean
    squared keypoint distance (in the data loss's units) between `batch` closed loops of
    each training set on the model and on MuJoCo, plus `bone_weight` x the penalty on bones
    longer than the body can project (`bone_excess`: a fit to closed loops alone lets the
    torso's bones, which the body holds near their longest, grow past it); per epoch the
    same over the validation sets, with their mean distance in px and the share of steps
    where a bone is too long, per set."""

    def __init__(self, train_sets: Sequence[_Loops], val_sets: Sequence[_Loops],
                 weight: float, batch: int = 32, seed: int = 0,
                 bone_weight: float = 1.0) -> None:
        import torch
        from puba_env.bones import load_bone_limits
        if weight <= 0 or bone_weight < 0:
            raise ValueError(f"weight must be > 0 and bone_weight >= 0, got {weight} and "
                             f"{bone_weight}")
        self.train_sets, self.val_sets = list(train_sets), list(val_sets)
        self.weight, self.batch, self.bone_weight = float(weight), int(batch), float(bone_weight)
        self.bone_max = torch.as_tensor(load_bone_limits(), dtype=torch.float32)
        self.rng = np.random.default_rng(seed)

    def _loss(self, model, s: _Loops, idx):
        from puba_env.dynamics.model import bone_excess
        xp = closed_loop_rollout(model, s, idx)
        err = xp - s.x[idx, 1:]
        loss = ((err / model.norm.loss_x_scale) ** 2).mean()
        if self.bone_weight > 0:
            loss = loss + self.bone_weight * bone_excess(xp, self.bone_max)
        return loss, err, xp

    def batch_loss(self, model):
        import torch
        total = 0.0
        for s in self.train_sets:
            idx = torch.as_tensor(self.rng.choice(s.n, min(self.batch, s.n), replace=False))
            total = total + self._loss(model, s, idx)[0] / len(self.train_sets)
        return total

    def validate(self, model) -> dict[str, float]:
        import torch
        from puba_env.bones import bone_lengths
        out: dict[str, float] = {"loss": 0.0}
        for s in self.val_sets:
            loss, err, xp = self._loss(model, s, torch.arange(s.n))
            out["loss"] += float(loss) / len(self.val_sets)
            out[f"{s.name}_px"] = float(torch.linalg.norm(err, dim=-1).mean())
            long = bone_lengths(xp.double().numpy()) > self.bone_max.double().numpy()
            out[f"{s.name}_long_bones"] = float(long.any(axis=-1).mean())
        return out


def _parse_policies(items: Sequence[str]) -> list[tuple[str, str]]:
    out = []
    for item in items:
        env_id, sep, spec = item.partition("=")
        if not sep or env_id not in ENV_TASKS or not spec:
            raise SystemExit(f"--policy takes ENV_ID=POLICY with ENV_ID one of "
                             f"{', '.join(ENV_TASKS)}, got {item!r}")
        out.append((env_id, spec))
    return out


def _cached(path: Path, make: Callable[[], ClosedLoops]) -> ClosedLoops:
    """The closed loops saved at `path`, recorded and saved first if missing (a rerun
    replays the same ones)."""
    if not path.exists():
        make().save(path)
    return ClosedLoops.load(path)


def fit(data: str, out: str, init: str, policies: Sequence[tuple[str, str]], weight: float,
        bone_weight: float = 1.0, episodes: int = 1500, val_episodes: int = 200, loops_batch: int = 32,
        lr: float = 1e-4,
        minutes: float | None = 45.0, epochs: int = 200, epoch_windows: int = 50_000,
        focus_share: float = 0.5, focus_sources: Sequence[str] = ("policy", "rest"),
        patience: int = 30, threads: int = 2, seed: int = 0,
        progress: bool = True, log=print, release_episodes: int = 0,
        release: ReleasePush = ReleasePush(), hold_episodes: int = 0, hold_horizon: int = 250,
        **train_overrides: Any) -> dict[str, Any]:
    """Record (or reuse) the closed loops in OUT/closed_loops/, then fine-tune `init` on
    `data` with the closed-loop term; returns `train`'s summary. The first policy given per
    env is also held out for validation (episodes of other seeds). `release_episodes` per
    policy are `release` pushes and their recovery (half with exploration noise 0.1), a set
    of their own beside the `CONDITIONS` mix, held out likewise; `hold_episodes` per policy
    are holds from rest of `hold_horizon` steps (`record`), another such set (0: none).
    `focus_share` of every
    epoch comes from the data's `focus_sources` (by default the policy rollouts and the
    starts at rest; 0: none);
    `train_overrides` are further `TrainConfig` fields; a larger `hidden` or `action_size`
    than the checkpoint's widens it first."""
    import torch
    from puba_agents.evaluate import load_policy
    from puba_env.dynamics.checkpoint import load_checkpoint
    from puba_env.dynamics.train import TrainConfig, kept_settings, train
    out_dir = Path(out)
    loops_dir = out_dir / "closed_loops"
    loops_dir.mkdir(parents=True, exist_ok=True)
    ck = load_checkpoint(init)
    if ck.config.arch != "gru" or ck.config.pose_input:
        raise ValueError(f"{init}: closed loops replay a GRU that reads at most the start's "
                         f"holding torque")
    train_sets, val_sets, seen = [], [], set()
    t0 = time.time()
    for k, (env_id, spec) in enumerate(policies):
        policy = load_policy(spec, env_id)
        actor = torch_actor(policy)
        loops = _cached(loops_dir / f"train_{k}.npz", lambda: record_mix(
            env_id, policy, spec, episodes, seed=300_000 + 100_000 * k))
        train_sets.append(_Loops(loops, actor))
        held_out = env_id not in seen
        if held_out:
            seen.add(env_id)
            v = _cached(loops_dir / f"val_{k}.npz", lambda: record(
                env_id, policy, spec, val_episodes, seed=900_000 + k))
            val_sets.append(_Loops(v, actor))
        # Sets of their own: studio-like pushes let go, and holds from rest.
        for name, count, seed0, val_seed, kind in (
                ("release", release_episodes, 500_000, 950_000, {"release": release}),
                ("hold", hold_episodes, 700_000, 970_000, {"hold_horizon": hold_horizon})):
            if count <= 0:
                continue
            n = max(1, count // 2)  # half without exploration noise, half with 0.1
            loops = _cached(loops_dir / f"{name}_{k}.npz", lambda: ClosedLoops.concat([
                record(env_id, policy, spec, n, seed0 + 100_000 * k + 10_000 * j, noise,
                       **kind) for j, noise in enumerate((0.0, 0.1))]))
            train_sets.append(_Loops(loops, actor, f"{env_id}_{name}"))
            if held_out:
                v = _cached(loops_dir / f"val_{name}_{k}.npz", lambda: record(
                    env_id, policy, spec, max(1, val_episodes // 2), val_seed + k, **kind))
                val_sets.append(_Loops(v, actor, f"{env_id}_{name}"))
    log(f"closed loops: {', '.join(f'{s.env_id} {s.n}' for s in train_sets)} for training, "
        f"{', '.join(f'{s.env_id} {s.n}' for s in val_sets)} held out "
        f"({time.time() - t0:.0f} s; {loops_dir})")
    torch.manual_seed(seed)
    # An override of what the checkpoint fixes (e.g. a wider hidden state) widens it first.
    kept = kept_settings(ck)
    kept.update({k: train_overrides.pop(k) for k in list(train_overrides) if k in kept})
    cfg = TrainConfig(data=str(data), out=str(out_dir / "dyn"), init=str(init),
                      **kept, lr=lr, minutes=minutes, epochs=epochs,
                      epoch_windows=epoch_windows, patience=patience, resume=True,
                      threads=threads, progress=progress, seed=seed,
                      focus_sources=tuple(focus_sources) if focus_share > 0 else None,
                      focus_share=focus_share, **train_overrides)
    return train(cfg, log=log, extra=ClosedLoopTerm(train_sets, val_sets, weight, loops_batch,
                                                             seed, bone_weight))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="puba-closed-loop", allow_abbrev=False, description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="dataset folder (puba-data generate)")
    ap.add_argument("-o", "--out", required=True, help="folder for the closed loops and the model")
    ap.add_argument("--init", required=True, help="the model to fine-tune (checkpoint)")
    ap.add_argument("--policy", action="append", required=True, metavar="ENV_ID=POLICY",
                    help="a policy whose closed loops the model must follow (repeatable): "
                         "'pretrained', a run folder or a *policy.pt")
    ap.add_argument("--weight", type=float, default=3.0,
                    help="weight of the closed-loop term beside the data's loss")
    ap.add_argument("--bone-weight", type=float, default=1.0,
                    help="weight, within the term, of the penalty on bones too long")
    ap.add_argument("--episodes", type=int, default=1500, help="closed loops per policy")
    ap.add_argument("--val-episodes", type=int, default=200,
                    help="held-out closed loops per policy (default 200)")
    ap.add_argument("--release-episodes", type=int, default=0,
                    help="closed loops per policy of a studio-like push that is let go "
                         "(0: none); half as many held out")
    ap.add_argument("--release-horizon", type=int, default=ReleasePush.horizon,
                    help="steps of each such loop (the push starts and ends early enough "
                         "to leave 30 %% of it to the recovery)")
    ap.add_argument("--hold-episodes", type=int, default=0,
                    help="closed loops per policy that start at rest and hold (Reach keeps "
                         "the wrists where they are in every other one; 0: none); half as "
                         "many held out")
    ap.add_argument("--hold-horizon", type=int, default=250, help="steps of each such loop")
    ap.add_argument("--loops-batch", type=int, default=32,
                    help="closed loops per set and training batch")
    ap.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default 1e-4)")
    ap.add_argument("--minutes", type=float, default=45.0,
                    help="wall-clock budget of the fine-tuning in minutes (default 45)")
    ap.add_argument("--epochs", type=int, default=200, help="most epochs (default 200)")
    ap.add_argument("--epoch-windows", type=int, default=50_000,
                    help="data windows per epoch (default 50000)")
    ap.add_argument("--focus-share", type=float, default=0.5,
                    help="share of every epoch drawn from the --focus-sources")
    ap.add_argument("--focus-sources", nargs="+", default=["policy", "rest"],
                    choices=SOURCES, metavar="SOURCE",
                    help=f"the data's sources that --focus-share draws from, of "
                         f"{', '.join(SOURCES)} (default: policy rest)")
    ap.add_argument("--threads", type=int, default=2,
                    help="torch threads (torch.set_num_threads) of the fine-tuning (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the closed loops and batches (default 0)")
    ap.add_argument("--hidden", type=int, default=None,
                    help="widen the model's hidden state to this size first "
                         "(function-preserving; default: the --init model's)")
    ap.add_argument("--action-size", type=int, default=None,
                    help="widen its torque embedding to this size first")
    ap.add_argument("--project", action="store_true",
                    help="drop the part of the closed-loop gradient that opposes the data's "
                         "(PCGrad), so that the closed loops are not bought with the data's fit")
    ap.add_argument("--keep-epochs", action="store_true",
                    help="also keep every epoch's weights as OUT/dyn/epoch_NNN.pt")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if args.episodes < len(CONDITIONS) or args.val_episodes < 1 or args.loops_batch < 1 \
            or args.release_episodes < 0 or args.release_horizon < 10 \
            or args.hold_episodes < 0 or args.hold_horizon < 2:
        ap.error(f"--episodes must be >= {len(CONDITIONS)}, --val-episodes and --loops-batch "
                 f">= 1, --release-episodes and --hold-episodes >= 0, --release-horizon "
                 f">= 10, --hold-horizon >= 2")
    summary = fit(args.data, args.out, args.init, _parse_policies(args.policy), args.weight,
                  args.bone_weight,
                  args.episodes, args.val_episodes, args.loops_batch, args.lr, args.minutes,
                  args.epochs, args.epoch_windows, args.focus_share,
                  focus_sources=args.focus_sources, threads=args.threads,
                  seed=args.seed, progress=not args.no_progress,
                  release_episodes=args.release_episodes,
                  release=ReleasePush.within(args.release_horizon),
                  hold_episodes=args.hold_episodes, hold_horizon=args.hold_horizon,
                  keep_epochs=args.keep_epochs, extra_projection=args.project,
                  **{k: v for k, v in (("hidden", args.hidden),
                                       ("action_size", args.action_size)) if v is not None})
    print(f"model: {Path(args.out) / 'dyn' / 'best.pt'} ({summary['stop_reason']})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
