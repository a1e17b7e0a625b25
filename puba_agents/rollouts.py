"""Running controllers on the envs' batched core: many seeded episodes at once, on the
learned model or on MuJoCo, with everything that acted recorded.

`run` plays `controller.act(obs, core)` over test (or training) episodes and returns a
`Rollout` (keypoints, targets, actions, applied torques, who stayed alive, MuJoCo's joint
states). The controllers here are the open-loop probes (`OUTorque`, `BangBang`), replays of
recorded actions (`Replay`), a policy with exploration noise (`NoisyPolicy`) and recorded
pushes on top of any of them (`Pushed`). `puba_agents.gap` measures with them,
`puba_agents.recording` and `puba_agents.aggregate` collect data with them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from puba_env import ENV_TASKS
from puba_env.skeleton import KEYPOINT_INDEX

#: A Reach target this far (px) above a shoulder of the start counts as raised.
RAISED_PX = 40.0


@dataclass
class Rollout:
    """N episodes of T steps: keypoints after each step (index 0 = start) and what acted."""

    keypoints: np.ndarray  # (N, T+1, 13, 2) px
    targets: np.ndarray  # (N, T+1, 2, 2) px
    actions: np.ndarray  # (N, T, 14) normalised actions the controller chose
    torque: np.ndarray  # (N, T, 14) N·m applied (policy + pushes, saturated at the limits)
    alive: np.ndarray  # (N, T+1) bool
    qpos: np.ndarray | None  # (N, T+1, 14) MuJoCo backend only
    qvel: np.ndarray | None
    bone_projections: int  # env-steps where the envs' bone projection shortened a bone


class OUTorque:
    """Smooth random actions: a_t = rho a_{t-1} + (1 - rho) sigma eps_t (rho = 0.85, per DoF,
    eps standard normal), clipped to [-1, 1]; sigma in units of the torque limit."""

    def __init__(self, sigma: float, seed: int = 0, rho: float = 0.85) -> None:
        self.sigma, self.rho = float(sigma), float(rho)
        self.rng = np.random.default_rng(seed)
        self.a: np.ndarray | None = None
        self.name = f"ou{sigma:g}"

    def act(self, obs: np.ndarray, core=None) -> np.ndarray:
        n = np.atleast_2d(obs).shape[0]
        if self.a is None:
            self.a = np.zeros((n, 14))
        self.a = self.rho * self.a + (1 - self.rho) * self.sigma * self.rng.normal(0, 1, (n, 14))
        return np.clip(self.a, -1, 1).astype(np.float32)


class BangBang:
    """Held bang-bang actions: every DoF holds -1, 0 or +1 for 5-20 steps at a time."""

    name = "bangbang"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.a: np.ndarray | None = None
        self.left: np.ndarray | None = None

    def act(self, obs: np.ndarray, core=None) -> np.ndarray:
        n = np.atleast_2d(obs).shape[0]
        if self.a is None:
            self.a = np.zeros((n, 14))
            self.left = np.zeros((n, 14), dtype=np.int64)
        new = self.left <= 0
        self.a[new] = self.rng.choice([-1.0, 0.0, 1.0], size=int(new.sum()))
        self.left[new] = self.rng.integers(5, 21, size=int(new.sum()))
        self.left -= 1
        return self.a.astype(np.float32)


class Replay:
    """Replays recorded actions (N, T, 14) step by step."""

    name = "replay"

    def __init__(self, actions: np.ndarray) -> None:
        self.actions, self.t = actions, 0

    def act(self, obs: np.ndarray, core=None) -> np.ndarray:
        a = self.actions[:, self.t]
        self.t += 1
        return a


class NoisyPolicy:
    """A policy's stochastic actions plus extra Gaussian exploration noise (std in action
    units), for collecting data around what the policy does."""

    def __init__(self, policy, noise: float = 0.0, seed: int = 0,
                 deterministic: bool = False) -> None:
        from puba_agents.sampling import SeededSampler
        self.policy, self.noise, self.deterministic = policy, float(noise), deterministic
        self.rng = np.random.default_rng(seed)
        # The policy's own sampling, seeded too: apart from torch's global generator.
        self._sampler = None if deterministic else SeededSampler((seed, 1))
        self.name = "ppo"

    def act(self, obs: np.ndarray, core=None) -> np.ndarray:
        a = self._sampler.sample(self.policy, obs) if self._sampler is not None \
            else self.policy.predict(obs, deterministic=True)[0]
        a = np.asarray(a, dtype=np.float64)
        if self.noise > 0:
            a = a + self.noise * self.rng.normal(0, 1, a.shape)
        return np.clip(a, -1, 1).astype(np.float32)


def raised_targets(targets: np.ndarray, start: np.ndarray, px: float = RAISED_PX) -> np.ndarray:
    """Which Reach targets (M, 2, 2) raise a wrist more than `px` above its shoulder in the
    start pose (13, 2): the overhead reaches, a tenth of the pool's, where the 2D policies
    fail most."""
    shoulders = start[[KEYPOINT_INDEX["r_shoulder"], KEYPOINT_INDEX["l_shoulder"]], 1]
    return (targets[:, :, 1] < shoulders - px).any(axis=1)


def run(env_id: str, controller, episodes: int, seed: int = 0, dynamics: str = "learned",
        model_path=None, pushes: Sequence = (), env_kwargs: dict[str, Any] | None = None,
        bone_limits: bool = True, pool_split: str = "test", rest_share: float = 0.0,
        raised_share: float = 0.0) -> Rollout:
    """Run `controller.act(obs, core)` on episodes seeded `seed .. seed + N - 1` (start
    poses and targets from the `pool_split` part of the pool; `env_kwargs` may add e.g.
    `random_push`).

    `rest_share` of the episodes (the first ones) start at rest from their start pose, as a
    photo or the studio starts a person; in every other one of those, Reach holds the wrists
    where they are (the studio's idle person) instead of its drawn targets. `raised_share`
    of Reach's episodes (the last ones, never a rest one) draw their targets from the pool's
    raised ones (`raised_targets`) instead, from the same start in its motion; such an
    episode's random push (`env_kwargs`) is drawn again, with the same odds, and a start
    that no raised target suits keeps its own targets.
    """
    from puba_agents.evaluate import _all_targets
    from puba_env.envs.backend_factory import resolve_dynamics
    from puba_env.envs.core import PubaCore, make_config
    if env_id not in ENV_TASKS:
        raise ValueError(f"unknown PUBA env id {env_id!r}; known: {', '.join(ENV_TASKS)}")
    for name, share in (("rest_share", rest_share), ("raised_share", raised_share)):
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"{name} must lie in [0, 1], got {share}")
    if raised_share > 0 and ENV_TASKS.get(env_id) != "reach":
        raise ValueError(f"raised_share is for Reach's targets; {env_id} has none to raise")
    if rest_share + raised_share > 1.0:
        raise ValueError(f"rest_share + raised_share must not exceed 1, got "
                         f"{rest_share} + {raised_share}")
    kw = dict(env_kwargs or {})
    dynamics, model_path = resolve_dynamics(dynamics, model_path)
    core = PubaCore(episodes, make_config(
        ENV_TASKS[env_id], dynamics=dynamics, pool_split=pool_split,
        model_path=model_path, pushes=tuple(pushes),
        bone_limits=bone_limits, **kw))
    core.reset(np.arange(episodes), seeds=[seed + i for i in range(episodes)])
    n_rest = int(round(rest_share * episodes))
    for i in range(n_rest):
        opts = {"keypoints": core.x[i].copy(), "qpos": core.q_estimate[i].copy()}
        if ENV_TASKS[env_id] == "reach" and i % 2:
            opts["targets"] = core.x[i][[KEYPOINT_INDEX["r_wrist"], KEYPOINT_INDEX["l_wrist"]]]
        core.reset([i], seeds=[seed + i], options=opts)
    n_raised = min(int(round(raised_share * episodes)), episodes - n_rest)
    for i in range(episodes - n_raised, episodes):
        pool = core.part.reach_targets
        cand = np.flatnonzero(raised_targets(pool, core.x[i]))
        if cand.size:  # the same start, in its motion; new targets
            pick = np.random.default_rng([seed, i]).choice(cand)
            core.reset([i], options={"continue": True, "targets": pool[pick]})
    T = core.config.horizon
    N = episodes
    kps = np.empty((N, T + 1) + core.x.shape[1:])
    acts = np.empty((N, T, 14))
    torque = np.empty((N, T, 14))
    alive = np.ones((N, T + 1), dtype=bool)
    mj = dynamics == "mujoco"
    qpos = np.empty((N, T + 1, 14)) if mj else None
    qvel = np.empty((N, T + 1, 14)) if mj else None
    kps[:, 0] = core.x
    if mj:
        qpos[:, 0], qvel[:, 0] = core.backend.qpos, core.backend.qvel
    limit = core.torque_limit
    for t in range(T):
        a = np.asarray(controller.act(core.observations(), core), dtype=np.float64)
        acts[:, t] = a
        _, terminated = core.step(a)
        torque[:, t] = np.clip(core.applied_torque, -limit, limit)
        alive[:, t + 1] = alive[:, t] & ~terminated
        kps[:, t + 1] = core.x
        if mj:
            qpos[:, t + 1], qvel[:, t + 1] = core.backend.qpos, core.backend.qvel
    counts = getattr(core.backend, "bone_counts", None)
    return Rollout(kps, _all_targets(core), acts, torque, alive, qpos, qvel,
                   int(counts[-1]) if counts is not None else 0)


class Pushed:
    """A controller acting while recorded one-step torques (N, T, 14) N·m push the bodies
    (the core's `external_torque`, set before the controller acts)."""

    def __init__(self, controller, torques: np.ndarray) -> None:
        self.controller, self.torques = controller, np.asarray(torques, dtype=np.float64)
        self.name = getattr(controller, "name", "controller")

    def act(self, obs: np.ndarray, core) -> np.ndarray:
        core.external_torque[:] = self.torques[:, int(core.t[0])]
        return self.controller.act(obs, core)
