"""Perturbation wrappers: push the person, or let them go limp.

The paper's user pushes the person with an impulse torque on some joints over a time
interval, added to the policy's torque. These wrappers configure the push schedule held by the
env's core (the same mechanism as the `pushes` / `random_push` / `passive` constructor
arguments, which the native vector env needs because `make_vec` refuses wrappers).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np

from puba_env.envs.core import Push, RandomPush
from puba_env.skeleton import KEYPOINT_INDEX, KEYPOINT_NAMES


def _core(env: gym.Env):
    core = getattr(env.unwrapped, "core", None)
    if core is None or core.num_envs != 1:
        raise TypeError("PUBA wrappers need a single PUBA env (Puba-Reach-v0 / Puba-Track-v0)")
    return core


def force_torques(agent, qpos: np.ndarray, keypoint: str, force, data=None) -> np.ndarray:
    """Joint torques (num_dofs,) N·m of a 2D force (newtons, image axes: +u right, +v down)
    on `keypoint` of the proxy agent at joint angles `qpos`: τ = Jᵀ F. The image plane of the
    canonical camera is the agent's x-z plane, so the force has no depth component. `data`:
    an `mujoco.MjData` of the agent's model to reuse (it is overwritten)."""
    import mujoco
    m = agent.model
    d = mujoco.MjData(m) if data is None else data
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, None, int(agent.site_ids[KEYPOINT_INDEX[keypoint]]))
    f = np.asarray(force, dtype=np.float64)
    return jacp.T @ np.array([f[0], 0.0, -f[1]])


class ImpulsePush(gym.Wrapper):
    """Add fixed impulse torques every episode: `ImpulsePush(env, joint="waist_lateral",
    torque=150.0, start=20, end=30)` or `ImpulsePush(env, pushes=[{...}, ...])`."""

    def __init__(self, env: gym.Env, joint: str | None = None, torque: float | None = None,
                 start: int = 20, end: int = 30,
                 pushes: Sequence[Mapping[str, Any] | Push] | None = None) -> None:
        super().__init__(env)
        core = _core(env)
        if pushes is None:
            if joint is None or torque is None:
                raise ValueError("give joint and torque, or a list of pushes")
            pushes = [Push({joint: float(torque)}, int(start), int(end))]
        self.pushes = [Push.parse(p) for p in pushes]
        for p in self.pushes:
            core._push_vector(p)  # validate now

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        core = _core(self.env)
        for p in self.pushes:
            core.add_push(0, p)
        return obs, info


class RandomPushes(gym.Wrapper):
    """Each episode, with probability `prob`, one push of random joint, sign, magnitude
    (N·m), start and duration (steps), drawn from the env's own generator (seeded resets
    repeat it)."""

    def __init__(self, env: gym.Env, prob: float = 0.5,
                 magnitude: tuple[float, float] = (50.0, 200.0),
                 duration: tuple[int, int] = (5, 15), start: tuple[int, int] = (5, 35),
                 joints: tuple[str, ...] = ("waist_lateral", "waist_twist", "waist_flex")) -> None:
        super().__init__(env)
        self.spec_ = RandomPush.parse(dict(prob=prob, magnitude=magnitude, duration=duration,
                                           start=start, joints=joints))
        core = _core(env)
        for j in joints:
            core._dof(j)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        core = _core(self.env)
        push = core.sample_random_push(0, self.spec_)
        if push is not None:
            core.add_push(0, push)
        return obs, info


class PassiveMode(gym.ActionWrapper):
    """Ignore the policy: zero policy torque, so only gravity and pushes move the person (the
    paper's force control). Actions are still validated by the env."""

    def action(self, action):
        a = np.asarray(action, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            return a  # let the env raise its error naming the entries
        return np.zeros_like(a, dtype=np.float32)


class ImageSpacePush(gym.Wrapper):
    """A 2D force (newtons, image axes: +u right, +v down) on one keypoint over steps
    [start, end), turned into joint torques τ = Jᵀ F through the proxy agent's Jacobian at the
    current pose (`PubaCore.joint_angles`: exact on MuJoCo, fitted by 2D IK on the learned
    model).

    The image plane of the canonical camera is the agent's x-z plane, so the force acts on the
    body's frontal plane; its depth component is zero.
    """

    def __init__(self, env: gym.Env, keypoint: str, force: tuple[float, float],
                 start: int = 20, end: int = 30) -> None:
        super().__init__(env)
        if keypoint not in KEYPOINT_INDEX:
            raise ValueError(f"unknown keypoint {keypoint!r}; known: {', '.join(KEYPOINT_NAMES)}")
        f = np.asarray(force, dtype=np.float64)
        if f.shape != (2,) or not np.all(np.isfinite(f)):
            raise ValueError(f"force must be two finite numbers (newtons), got {force}")
        self.keypoint = keypoint
        self.force = f
        self.start, self.end = int(start), int(end)

    def torques(self) -> np.ndarray:
        """Joint torques (14,) N·m of the force at the current pose."""
        core = _core(self.env)
        return force_torques(core.agent, core.joint_angles(0), self.keypoint, self.force)

    def step(self, action):
        core = _core(self.env)
        t = int(core.t[0])
        if self.start <= t < self.end:
            core.external_torque[0] = self.torques()
            point = core.x[0, KEYPOINT_INDEX[self.keypoint]]
            vec = self.force / max(np.linalg.norm(self.force), 1e-9) * 40.0
            core.push_arrow[0] = np.concatenate([point, vec])
        else:
            core.push_arrow[0] = np.nan
        return self.env.step(action)
