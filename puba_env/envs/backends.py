"""Dynamics backends of the envs: the learned model (default) or MuJoCo ground-truth physics.

Both expose the same batched interface over the 2D state, so a policy trained on the learned
model can be evaluated on the physics of the proxy agent it was learned from, with the same
start states and targets.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from puba_env.agent import FPS, ProxyAgent

if TYPE_CHECKING:
    from puba_env.bones import BoneProjection


class Backend(Protocol):
    """Batched dynamics over B envs: keypoints in, keypoints out, torques in N·m."""

    name: str
    #: Whether the start's 3D pose (reset options `qpos`, `qvel`) changes what it does.
    reads_pose: bool

    def allocate(self, num_envs: int) -> None: ...

    def reset(self, idx: np.ndarray, x0: np.ndarray, dx0: np.ndarray,
              qpos0: np.ndarray | None, qvel0: np.ndarray | None) -> np.ndarray:
        """Start envs `idx`; returns their actual start keypoints (n, 13, 2)."""

    def step(self, x: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """Next keypoints (B, 13, 2) of all envs from keypoints x and torques (B, 14); the
        array may be a buffer the backend reuses, valid until its next step."""

    def state_buffers(self) -> dict[str, np.ndarray]:
        """The per-env arrays a pickled env carries (written back in place)."""


def lift_start(ik, x0: np.ndarray, dx0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles and velocities (n, 14) of start states given only as keypoints (n, 13, 2)
    and offsets: 2D inverse kinematics with the rest pose as depth prior; a start in motion
    gets its velocities from the pose one step earlier, lifted from the same solution."""
    x0, dx0 = np.asarray(x0, dtype=np.float64), np.asarray(dx0, dtype=np.float64)
    D = ik.agent.num_dofs
    if len(x0) == 0:
        return np.zeros((0, D)), np.zeros((0, D))
    # Envs reset with the same user pose (a vector env's reset options) are solved once.
    flat = np.concatenate([x0.reshape(len(x0), -1), dx0.reshape(len(dx0), -1)], axis=1)
    uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
    K2 = x0[0].size
    qpos0, qvel0 = np.zeros((len(uniq), D)), np.zeros((len(uniq), D))
    for i, row in enumerate(uniq):
        k, d = row[:K2].reshape(x0.shape[1:]), row[K2:].reshape(x0.shape[1:])
        qpos0[i] = ik.solve_2d(k).qpos
        if np.any(d != 0):
            prev = ik.solve_2d(k - d, q_init=qpos0[i], q_prior=qpos0[i], restarts=0).qpos
            qvel0[i] = (qpos0[i] - prev) * FPS
    inverse = inverse.reshape(-1)
    return qpos0[inverse], qvel0[inverse]


def bone_projection(bone_limits: bool, keypoint_range: tuple[np.ndarray, np.ndarray] | None
                    ) -> tuple["BoneProjection | None", np.ndarray]:
    """The learned backends' projection onto the bone lengths the body can project (None
    without `bone_limits`) and its counts (all zeros without), per bone and in the last
    entry per env-step with any bone shortened. The envs clip keypoints into
    `keypoint_range` after the step; projecting inside it keeps that clipping from
    lengthening a bone again."""
    from puba_env.bones import BONES, BoneProjection, load_bone_limits
    if not bone_limits:
        return None, np.zeros(len(BONES) + 1, dtype=np.int64)
    project = BoneProjection(load_bone_limits(), *(keypoint_range or (None, None)))
    return project, project.counts


class LearnedBackend:
    """The GRU dynamics model: the hidden state is the only per-env memory.

    With `bone_limits` (the default) its keypoints are projected onto the bone lengths the
    body can project (`puba_env.bones`); `bone_counts` counts, per bone, the env-steps where
    the projection had to shorten it, and in its last entry the env-steps with any bone
    shortened.

    A model that reads the 3D start (`pose_input`, or `hold_input`: the start pose's holding
    torque) gets the start pool's joint angles and velocities, or those of reset option
    `qpos`. A start given only as keypoints starts a `pose_optional` model from the
    keypoints alone, as it was trained to; other such models get the pose lifted by
    `lift_start`, as the MuJoCo backend lifts it. The keypoints stay as given.
    """

    name = "learned"
    #: Whether the start's 3D pose (reset options `qpos`, `qvel`) changes what the backend does.
    reads_pose: bool = False
    num_members = 1

    def __init__(self, model_path: str | Path | None = None, num_threads: int = 1,
                 bone_limits: bool = True,
                 keypoint_range: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        from puba_env.dynamics.inference import DynamicsModel
        self.model = DynamicsModel.shared(model_path, num_threads=num_threads)
        self.reads_pose = self.model.reads_pose
        self.h: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._ik = None  # made on the first start given only as keypoints
        self._project, self.bone_counts = bone_projection(bone_limits, keypoint_range)

    def allocate(self, num_envs: int) -> None:
        m = self.model
        self.h = np.zeros((num_envs,) + m.hidden_shape, dtype=m.dtype)
        self._dx = np.zeros((num_envs, 2 * m.num_keypoints), dtype=m.dtype)

    def reset(self, idx, x0, dx0, qpos0, qvel0):
        if self.model.needs_pose and qpos0 is None:
            if self._ik is None:
                from puba_env.ik import InverseKinematics
                self._ik = InverseKinematics(ProxyAgent())
            qpos0, qvel0 = lift_start(self._ik, x0, dx0)
        self.h[idx] = self.model.initial_hidden(x0, dx0, qpos0, qvel0)
        return np.asarray(x0, dtype=np.float64)

    def step(self, x, torque):
        # In place on the env's own buffers: the model's checked `step` would copy them.
        self.model.advance(self.h, torque, self._dx)
        x_new = x + self._dx.reshape(x.shape)
        if self._project is not None:
            self._project(x_new)
        return x_new

    def state_buffers(self) -> dict[str, np.ndarray]:
        return {"h": self.h}


class MujocoBackend:
    """The proxy agent simulated by MuJoCo and projected through the canonical camera.

    A start pose given only as keypoints (e.g. from a photo) is lifted to joint angles by 2D
    inverse kinematics with the rest pose as depth prior; its start keypoints are then those of
    the fitted pose (within about a pixel of the request for poses the agent can take). Where
    the fitted pose misses a keypoint by more than `MISS_WARN_PX` (keypoints the body cannot
    take: off its fixed pelvis, or bones longer than its own) a warning says by how much; the
    env's info["keypoints"] holds where the body starts.
    """

    MISS_WARN_PX = 5.0

    name = "mujoco"
    reads_pose = True
    num_members = 1

    def __init__(self, agent: ProxyAgent | None = None, num_threads: int = 1) -> None:
        from puba_env.ik import InverseKinematics
        from puba_env.simulation import Simulator
        self.agent = agent if agent is not None else ProxyAgent()
        self.sim = Simulator(self.agent, nthread=num_threads)
        self.ik = InverseKinematics(self.agent)
        self.qpos: np.ndarray | None = None
        self.qvel: np.ndarray | None = None

    def allocate(self, num_envs: int) -> None:
        self.qpos = np.tile(self.agent.rest_qpos(), (num_envs, 1))
        self.qvel = np.zeros_like(self.qpos)

    def reset(self, idx, x0, dx0, qpos0, qvel0):
        lifted = qpos0 is None
        if lifted:
            qpos0, qvel0 = lift_start(self.ik, x0, dx0)
        self.qpos[idx] = qpos0
        self.qvel[idx] = qvel0
        start = self.agent.keypoints(self.qpos[idx])
        if lifted and len(start):
            miss = np.linalg.norm(start - np.asarray(x0, dtype=np.float64), axis=-1)
            i, k = np.unravel_index(int(np.argmax(miss)), miss.shape)
            if miss[i, k] > self.MISS_WARN_PX:
                import warnings
                from puba_env.skeleton import KEYPOINT_NAMES
                warnings.warn(
                    f"dynamics='mujoco': the body cannot take the start keypoints given: the "
                    f"nearest pose it can take misses {KEYPOINT_NAMES[k]} by {miss[i, k]:.1f} "
                    f"px (mean {miss[i].mean():.1f} px over the keypoints); it starts there "
                    f"(info['keypoints']). Its pelvis is fixed at "
                    f"{np.round(self.agent.keypoints(self.agent.rest_qpos())[0], 1).tolist()} "
                    f"px.", RuntimeWarning, stacklevel=2)
        return start

    def step(self, x, torque):
        self.qpos, self.qvel = self.sim.step(self.qpos, self.qvel, torque)
        return self.agent.keypoints(self.qpos)

    def state_buffers(self) -> dict[str, np.ndarray]:
        return {"qpos": self.qpos, "qvel": self.qvel}
