"""The envs' backend for a joint-space model (`puba_env.dynamics.joint_space`).

Its per-env state is the body's joint angles and velocities, as MuJoCo's is: a start drawn
from the pool brings its own, reset options `qpos` / `qvel` set them, and a start given only
as keypoints is lifted by 2D inverse kinematics with the rest pose as depth prior, as the
MuJoCo backend lifts it. The keypoints are the body's kinematics of the angles, plus the
start's offset from them (zero for the pool's starts, the fit's miss for keypoints the body
cannot take exactly), so the keypoints given at reset are where the episode starts.

The step is `puba_env.dynamics.joint_inference.JointSpaceModel`'s, compiled and torch-free;
the envs' `num_threads` sets the BLAS threads of large batches' products, as for the 2D
model. Its bones are the body's, but a start's offset is a fixed displacement of each
keypoint, which lengthens a bone as the body turns: with `bone_limits` the keypoints of
envs started with an offset are projected onto the bone lengths the body can project, as
the 2D model's are (`bone_counts` counts where that acted; never for the pool's starts).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.envs.backends import bone_projection, lift_start
from puba_env.jit import njit


@njit(error_model="numpy")
def _add_offsets(x, offset, offset_set):
    """x += offset for the envs started off the body (B, K, 2); whether there are any."""
    found = False
    for b in range(x.shape[0]):
        if offset_set[b]:
            found = True
            for k in range(x.shape[1]):
                x[b, k, 0] += offset[b, k, 0]
                x[b, k, 1] += offset[b, k, 1]
    return found


class JointSpaceBackend:
    name = "joint"
    reads_pose = True
    num_members = 1

    #: An offset below this (px) is rounding, not a start off the body: the pool stores its
    #: starts' keypoints in float32 (7e-6 px apart from their angles' kinematics), and a
    #: displacement this small cannot lengthen a bone visibly.
    OFFSET_TOL_PX = 1e-3

    def __init__(self, model_path: str | Path, num_threads: int = 1, bone_limits: bool = True,
                 keypoint_range: tuple[np.ndarray, np.ndarray] | None = None,
                 agent: ProxyAgent | None = None) -> None:
        """`agent`: the body to use, e.g. the env core's own (one MuJoCo model and its data,
        about 0.6 MB, fewer per env); None makes one."""
        from puba_env.dynamics.joint_inference import JointSpaceModel
        self.agent = agent if agent is not None else ProxyAgent()
        self.model = JointSpaceModel(model_path, self.agent, num_threads=num_threads)
        self._ik = None
        self._project, self.bone_counts = bone_projection(bone_limits, keypoint_range)

    def allocate(self, num_envs: int) -> None:
        self.qpos = np.tile(self.agent.rest_qpos(), (num_envs, 1))
        self.qvel = np.zeros_like(self.qpos)
        self.offset = np.zeros((num_envs, self.model.fk.num_keypoints, 2))
        self.offset_set = np.zeros(num_envs, dtype=bool)
        # The step's keypoints; the core copies them into its own state.
        self._x_new = np.empty((num_envs, self.model.fk.num_keypoints, 2))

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
            self.offset[idx] = x0 - self.model.keypoints(self.qpos[idx])
            self.offset_set[idx] = np.abs(self.offset[idx]).max(axis=(1, 2)) > \
                self.OFFSET_TOL_PX
        return x0

    def step(self, x, torque):
        self.model.step(self.qpos, self.qvel, torque)
        x_new = self.model.fk.into(self.qpos, self._x_new)  # its own buffers: no checks
        if _add_offsets(x_new, self.offset, self.offset_set) and self._project is not None:
            rows = np.flatnonzero(self.offset_set)
            x_new[rows] = self._project(x_new[rows])
        return x_new

    def state_buffers(self) -> dict[str, np.ndarray]:
        return {"qpos": self.qpos, "qvel": self.qvel, "offset": self.offset,
                "offset_set": self.offset_set}
