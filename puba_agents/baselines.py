"""Baselines that PUBA's policies are compared with.

* `ZeroTorque`: no control at all; gravity, the passive joint springs and pushes act.
* `RandomTorque`: uniform random actions, a floor any learned policy must clear.
* `Sim3DBaseline`: the paper's "3D simulation" baseline (Section 4.1, Table 2), rebuilt on
  PUBA's proxy agent. The paper lifts the photo to a 3D pose (HMR + IK), fixes the depth of
  the 2D targets at the initial depth of the wrists, solves IK for the targets and replays
  the result; with a push, the humanoid is simulated and a PD controller tracks the IK motion.
  Here: the start keypoints are lifted by 2D IK from the rest-pose prior (the 3D pose is not
  known from one image), the wrist targets of every step are solved by 2D IK with the wrist
  depths fixed at their initial values (warm-started along the trajectory), and a PD
  controller with gravity and spring compensation tracks that reference in MuJoCo, pushes
  added to its torque under the same torque limits as the policies. Its keypoints are the
  simulated agent's projected landmarks.

The first two act through the env's core like a policy (`act(obs, core)`); the 3D baseline
has its own dynamics and produces keypoint trajectories directly.
"""

from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from puba_agents.sampling import SeededSampler
from puba_env.agent import ProxyAgent
from puba_env.ik import InverseKinematics
from puba_env.pool import WRISTS
from puba_env.simulation import Simulator
from puba_env.skeleton import NUM_KEYPOINTS


class ZeroTorque:
    """Zero policy torque."""

    name = "zero"

    def act(self, obs: np.ndarray, core=None) -> np.ndarray:
        return np.zeros((np.atleast_2d(obs).shape[0], 14), np.float32)


class RandomTorque:
    """Uniform random actions in [-1, 1], from a seeded generator."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, core=None) -> np.ndarray:
        return self.rng.uniform(-1, 1, (np.atleast_2d(obs).shape[0], 14)).astype(np.float32)


class PolicyController:
    """Adapts anything with SB3's `predict` (e.g. `NormalizedPolicy`) to `act(obs, core)`."""

    name = "ppo"

    def __init__(self, policy, deterministic: bool = True, name: str = "ppo",
                 seed: int | Sequence[int] = 0) -> None:
        """`seed`: the stream of the stochastic actions (`deterministic=False`), which are
        drawn apart from torch's global generator (`puba_agents.sampling`)."""
        self.policy = policy
        self.deterministic = deterministic
        self.name = name
        self._sampler = None if deterministic else SeededSampler(seed)

    def act(self, obs: np.ndarray, core=None) -> np.ndarray:
        if self._sampler is not None:
            return self._sampler.sample(self.policy, obs)
        return np.asarray(self.policy.predict(obs, deterministic=True)[0])


class Sim3DBaseline:
    """IK reference + PD tracking in MuJoCo, from the start keypoints alone.

    PD gains are set per DoF from the joint-space inertia at the current pose,
    Kp = ω² M_ii and Kd = 2ζω M_ii (a natural frequency ω in rad/s and damping ratio ζ on
    every DoF); `omega=24` gave the lowest wrist error of 4, 8, 12, 16, 24, 32, 40, 48 rad/s on
    40 Track episodes (seeds 1000.., not the evaluation seeds), with and without the push.
    The torque is Kp (q_ref − q) − Kd q̇ + gravity/Coriolis (`qfrc_bias`) + the passive
    spring's force, clipped to the torque limits.
    """

    name = "sim3d"

    def __init__(self, agent: ProxyAgent | None = None, omega: float = 24.0,
                 zeta: float = 1.0, wrist_weight: float = 1.0, body_weight: float = 0.05,
                 prior_weight: float = 1e-4, lift_restarts: int = 8) -> None:
        self.agent = agent if agent is not None else ProxyAgent()
        self.omega, self.zeta = float(omega), float(zeta)
        self.ik = InverseKinematics(self.agent, prior_weight=prior_weight, restarts=0)
        self.lift_restarts = int(lift_restarts)
        # The wrists carry the task; a small weight on the other keypoints at their lifted
        # positions keeps the trunk where the image shows it unless reaching needs it to move.
        w = np.full(NUM_KEYPOINTS, float(body_weight))
        w[list(WRISTS)] = float(wrist_weight)
        self.weights = w
        self.sim = Simulator(self.agent, nthread=1)
        self._data = mujoco.MjData(self.agent.model)
        self._M = np.zeros((self.agent.num_dofs, self.agent.num_dofs))

    def close(self) -> None:
        self.sim.close()

    # -- the three stages -------------------------------------------------------------------
    def lift(self, x0: np.ndarray) -> np.ndarray:
        """Joint angles (N, nq) fitted to start keypoints (N, 13, 2) from the rest prior."""
        return np.stack([self.ik.solve_2d(k, restarts=self.lift_restarts).qpos
                         for k in np.asarray(x0, dtype=np.float64)])

    def reference(self, q0: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """IK reference (N, T+1, nq) for wrist targets (N, T+1, 2, 2) px, index 0 = q0."""
        a = self.agent
        N, T1 = targets.shape[:2]
        ref = np.empty((N, T1, a.num_dofs))
        for i in range(N):
            q = q0[i]
            kp0 = a.keypoints(q)
            depth = np.full(NUM_KEYPOINTS, np.nan)
            depth[list(WRISTS)] = a.camera.depth(a.landmarks(q)[list(WRISTS)])
            ref[i, 0] = q
            goal = kp0.copy()
            for t in range(1, T1):
                goal[list(WRISTS)] = targets[i, t]
                q = self.ik.solve_2d(goal, q_init=q, q_prior=q, weights=self.weights,
                                     depths=depth, restarts=0).qpos
                ref[i, t] = q
        return ref

    def _pd(self, q: np.ndarray, v: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        m, d = self.agent.model, self._data
        out = np.empty_like(q)
        w2, c = self.omega ** 2, 2.0 * self.zeta * self.omega
        for i in range(q.shape[0]):
            d.qpos[:], d.qvel[:] = q[i], v[i]
            mujoco.mj_forward(m, d)
            mujoco.mj_fullM(m, d, self._M)
            mii = np.diag(self._M)
            out[i] = (mii * (w2 * (q_ref[i] - q[i]) - c * v[i]) + d.qfrc_bias
                      - d.qfrc_spring)
        return np.clip(out, -self.agent.torque_limit, self.agent.torque_limit)

    def track(self, q0: np.ndarray, ref: np.ndarray, push_torque: np.ndarray | None = None
              ) -> np.ndarray:
        """Simulate PD tracking of `ref` from rest velocity; returns keypoints (N, T+1, 13, 2).

        `push_torque` (N, >=T, nq) N·m is added to the controller's torque at each step.
        """
        N, T1, nq = ref.shape
        q, v = q0.copy(), np.zeros_like(q0)
        kps = np.empty((N, T1, NUM_KEYPOINTS, 2))
        kps[:, 0] = self.agent.keypoints(q)
        for t in range(T1 - 1):
            tau = self._pd(q, v, ref[:, t + 1])
            if push_torque is not None:
                tau = tau + push_torque[:, t]
            q, v = self.sim.step(q, v, tau)
            kps[:, t + 1] = self.agent.keypoints(q)
        return kps

    def rollout(self, x0: np.ndarray, targets: np.ndarray,
                push_torques: dict[str, np.ndarray | None], q0: np.ndarray | None = None
                ) -> dict[str, np.ndarray]:
        """Keypoint trajectories per push condition; the lift and IK reference are shared."""
        q0 = self.lift(x0) if q0 is None else np.asarray(q0, dtype=np.float64)
        ref = self.reference(q0, targets)
        return {name: self.track(q0, ref, p) for name, p in push_torques.items()}
