"""Exact discrete inverse dynamics: the joint torques that reproduce a 50 FPS joint trajectory.

The paper derives its actions from mocap by inverse dynamics on finite differences. Here the
differences match MuJoCo's Euler step exactly (velocity = backward difference, acceleration =
difference of consecutive velocities) and `mjENBL_INVDISCRETE` makes `mj_inverse` the inverse of
`mj_step`, so simulating the returned torques reproduces the trajectory to round-off.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import mujoco
import numpy as np

from puba_env.agent import ProxyAgent


@dataclass(frozen=True)
class InverseDynamicsResult:
    """States and torques of a trajectory q_0..q_{T-1}.

    `qpos[i], qvel[i]` is the state at frame i + 1 (frame 0 has no backward velocity);
    `torque[i]` (N·m) drives state i to state i + 1, so there is one torque fewer than states.
    `saturated[i]` marks torques beyond the agent's limits: simulating such a step with the
    clipped torque will not reproduce the trajectory.
    """

    qpos: np.ndarray  # (T - 1, nq)
    qvel: np.ndarray  # (T - 1, nq)
    torque: np.ndarray  # (T - 2, nq)
    saturated: np.ndarray  # (T - 2,) bool


def finite_differences(qpos: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Backward-difference velocities (T - 1, nq) and accelerations (T - 2, nq)."""
    qvel = np.diff(qpos, axis=0) / dt
    qacc = np.diff(qvel, axis=0) / dt
    return qvel, qacc


def inverse_dynamics(agent: ProxyAgent, qpos: np.ndarray) -> InverseDynamicsResult:
    """Torques that make the proxy agent follow `qpos` (T, nq), sampled at the agent's rate."""
    qpos = agent.check_qpos(qpos)
    if qpos.ndim != 2 or qpos.shape[0] < 3:
        raise ValueError(f"qpos must be (T, nq) with T >= 3 frames, got shape {qpos.shape}")
    m = agent.model
    qvel, qacc = finite_differences(qpos, agent.dt)
    d = mujoco.MjData(m)
    torque = np.empty_like(qacc)
    for t in range(qacc.shape[0]):
        d.qpos[:] = qpos[t + 1]
        d.qvel[:] = qvel[t]
        d.qacc[:] = qacc[t]
        mujoco.mj_inverse(m, d)
        torque[t] = d.qfrc_inverse
    saturated = np.any(np.abs(torque) > agent.torque_limit * (1.0 + 1e-9), axis=1)
    return InverseDynamicsResult(qpos=qpos[1:], qvel=qvel, torque=torque, saturated=saturated)


def holding_torque(agent: ProxyAgent, q: np.ndarray) -> np.ndarray:
    """The torque (N·m) that holds pose q (nq,) still: exact inverse dynamics of the pose
    repeated, i.e. gravity and the passive springs balanced. It may exceed the agent's limits;
    a clipped one lets the pose sag."""
    return holding_torques(agent, np.asarray(q)[None])[0]


_scratch = threading.local()


def _scratch_data(m: mujoco.MjModel) -> mujoco.MjData:
    """An MjData of m for this thread, made once: making one costs about a millisecond, 60
    times the inverse dynamics of a pose (and the envs ask at every reset)."""
    cache = _scratch.__dict__.setdefault("data", {})
    if id(m) not in cache or cache[id(m)][0] is not m:
        cache[id(m)] = (m, mujoco.MjData(m))
    return cache[id(m)][1]


def holding_torques(agent: ProxyAgent, q: np.ndarray) -> np.ndarray:
    """`holding_torque` of each pose of q (N, nq), in one pass (N, nq)."""
    q = agent.check_qpos(np.atleast_2d(q))
    m = agent.model
    d = _scratch_data(m)
    out = np.empty_like(q)
    for i in range(len(q)):
        d.qpos[:] = q[i]
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        mujoco.mj_inverse(m, d)
        out[i] = d.qfrc_inverse
    return out
