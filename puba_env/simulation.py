"""Forward simulation of the proxy agent under joint torques, batched.

This is the ground-truth physics behind PUBA's 2D states: the data pipeline simulates torque
sequences with it, and the `mujoco` dynamics backend of the envs steps it. Batches run on
MuJoCo's threaded `rollout`. After every 20 ms step the joint angles are projected back into the
joint ranges (and the velocity that points out of the range is removed): MuJoCo's limits are
soft and one step at this rate can overshoot them by tens of degrees under full torque, while a
human joint never leaves its range of motion.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
from mujoco import rollout

from puba_env.agent import ProxyAgent


class Simulator:
    """Steps batches of proxy-agent states under torques given in N·m.

    Torques beyond a DoF's limit saturate at the limit (the motor's `ctrlrange`); non-finite
    torques raise `ValueError`.
    """

    def __init__(self, agent: ProxyAgent, nthread: int | None = None) -> None:
        self.agent = agent
        m = agent.model
        self._nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        if self._nstate != 1 + m.nq + m.nv:
            raise ValueError("the proxy agent must have no actuator, mocap or plugin state")
        self.nthread = max(1, nthread if nthread is not None else min(4, os.cpu_count() or 1))
        self._datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        self._pool: rollout.Rollout | None = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __del__(self) -> None:  # the pool owns threads
        try:
            self.close()
        except Exception:
            pass

    def __getstate__(self) -> dict:
        # MjData and the thread pool do not pickle; rebuild them on load.
        return {"agent": self.agent, "nthread": self.nthread}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["agent"], state["nthread"])

    def _check(self, qpos: np.ndarray, qvel: np.ndarray, torque: np.ndarray):
        n = self.agent.num_dofs
        qpos = np.asarray(qpos, dtype=np.float64)
        qvel = np.asarray(qvel, dtype=np.float64)
        torque = np.asarray(torque, dtype=np.float64)
        for name, arr in (("qpos", qpos), ("qvel", qvel), ("torque", torque)):
            if arr.shape[-1:] != (n,):
                raise ValueError(f"{name} must end with {n} DoFs, got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(arr))[:5].tolist()
                raise ValueError(f"{name} has non-finite entries at {bad}")
        return qpos, qvel, torque

    def step(self, qpos: np.ndarray, qvel: np.ndarray, torque: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """One 20 ms step for a batch: (B, nq) arrays in, next (qpos, qvel) out."""
        qpos, qvel, torque = self._check(qpos, qvel, torque)
        single = qpos.ndim == 1
        nq, nv = self._advance(np.atleast_2d(qpos), np.atleast_2d(qvel), np.atleast_2d(torque))
        return (nq[0], nv[0]) if single else (nq, nv)

    def _advance(self, qpos: np.ndarray, qvel: np.ndarray, torque: np.ndarray):
        """One step of checked (B, nq) arrays: saturate, simulate, project into the ranges."""
        ctrl = np.clip(torque / self.agent.torque_limit, -1.0, 1.0)
        return self._project_to_range(*self._rollout_step(qpos, qvel, ctrl))

    def simulate(self, qpos0: np.ndarray, qvel0: np.ndarray, torques: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Simulate torque sequences (B, T, nq) from states (B, nq).

        Returns qpos and qvel of shape (B, T + 1, nq), index 0 being the start state.
        Unbatched input (nq,), (T, nq) gives unbatched output (T + 1, nq).
        """
        single = np.ndim(qpos0) == 1
        qpos0, qvel0 = np.atleast_2d(qpos0), np.atleast_2d(qvel0)
        qpos0, qvel0, torques = self._check(qpos0, qvel0, torques)
        if single:
            torques = torques[None]
        if torques.ndim != 3 or torques.shape[0] != qpos0.shape[0]:
            raise ValueError(f"torques must be (B, T, nq) with B={qpos0.shape[0]}, "
                             f"got {torques.shape}")
        B, T, _ = torques.shape
        qs = np.empty((B, T + 1, self.agent.num_dofs))
        vs = np.empty_like(qs)
        qs[:, 0], vs[:, 0] = qpos0, qvel0
        for t in range(T):
            # Inputs were checked once above; the loop needs no per-step checks.
            qs[:, t + 1], vs[:, t + 1] = self._advance(qs[:, t], vs[:, t], torques[:, t])
        return (qs[0], vs[0]) if single else (qs, vs)

    def _rollout_step(self, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray):
        m = self.agent.model
        B = qpos.shape[0]
        state0 = np.zeros((B, self._nstate))
        state0[:, 1:1 + m.nq] = qpos
        state0[:, 1 + m.nq:] = qvel
        if self._pool is None:
            self._pool = rollout.Rollout(nthread=self.nthread)
        out, _ = self._pool.rollout(m, self._datas, state0, ctrl[:, None, :], nstep=1)
        return out[:, 0, 1:1 + m.nq].copy(), out[:, 0, 1 + m.nq:].copy()

    def _project_to_range(self, qpos: np.ndarray, qvel: np.ndarray):
        lo, hi = self.agent.lower, self.agent.upper
        above, below = qpos > hi, qpos < lo
        qpos = np.clip(qpos, lo, hi)
        qvel = np.where(above, np.minimum(qvel, 0.0), qvel)
        qvel = np.where(below, np.maximum(qvel, 0.0), qvel)
        return qpos, qvel
