"""The envs' backend for a joint-space model (`puba_env.dynamics.joint_space`).

Its per-env state is the body's joint angles and velocities, as MuJoCo's is: a start drawn
from the pool brings its own, reset options `qpos` / `qvel` set them, and a start given only
as keypoints is lifted by 2D inverse kinematics with the rest pose as depth prior, as the
MuJoCo backend lifts it. The keypoints are the body's kinematics of the angles, plus the
start's offset from them (zero for the pool's starts, the fit's miss for keypoints the body
cannot take exactly), so the keypoints given at reset are where the episode starts.

The step runs in torch on the process's torch threads (`torch.set_num_threads`): the envs'
`num_threads` does not apply, nor does `bone_limits` (its bones are the body's).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.envs.backends import lift_start


class JointSpaceBackend:
    name = "learned"
    reads_pose = True
    num_members = 1

    def __init__(self, model_path: str | Path) -> None:
        import torch

        from puba_env.bones import BONES
        from puba_env.dynamics.joint_space import load
        from puba_env.kinematics import TorchKinematics
        self._torch = torch
        self.agent = ProxyAgent()
        self.model = load(model_path, self.agent)
        self.fk = TorchKinematics(self.agent)
        self._ik = None
        # Its bones are the body's: nothing to project (kept for the envs' bone report).
        self.bone_counts = np.zeros(len(BONES) + 1, dtype=np.int64)

    def allocate(self, num_envs: int) -> None:
        self.qpos = np.tile(self.agent.rest_qpos(), (num_envs, 1))
        self.qvel = np.zeros_like(self.qpos)
        self.offset = np.zeros((num_envs,) + self.agent.keypoints(self.qpos[:1]).shape[1:])

    def _keypoints(self, qpos: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            return self.fk(self._torch.as_tensor(qpos, dtype=self._torch.float64)).numpy()

    def reset(self, idx, x0, dx0, qpos0, qvel0):
        x0 = np.asarray(x0, dtype=np.float64)
        if qpos0 is None:
            if self._ik is None:
                from puba_env.ik import InverseKinematics
                self._ik = InverseKinematics(self.agent)
            qpos0, qvel0 = lift_start(self._ik, x0, dx0)
        self.qpos[idx] = self.agent.clip_qpos(qpos0)
        self.qvel[idx] = qvel0
        if len(idx):
            self.offset[idx] = x0 - self._keypoints(self.qpos[idx])
        return x0

    def step(self, x, torque):
        torch = self._torch
        with torch.no_grad():
            q, qd = self.model(torch.as_tensor(self.qpos), torch.as_tensor(self.qvel),
                               torch.as_tensor(np.asarray(torque, dtype=np.float64)))
            self.qpos[...], self.qvel[...] = q.numpy(), qd.numpy()
            return self.fk(q).numpy() + self.offset

    def state_buffers(self) -> dict[str, np.ndarray]:
        return {"qpos": self.qpos, "qvel": self.qvel, "offset": self.offset}
