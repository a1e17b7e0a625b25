"""The envs' dynamics backend by name: the learned model (a joint-space model, a 2D GRU or an
ensemble of 2D models) or MuJoCo physics. The backends themselves live in `backends`,
`joint_backend` and `ensemble`; only this factory knows all three.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.envs.backends import Backend, LearnedBackend, MujocoBackend


def make_backend(dynamics: str,
                 model_path: str | Path | Sequence[str | Path] | None = None,
                 num_threads: int = 1, bone_limits: bool = True,
                 keypoint_range: tuple[np.ndarray, np.ndarray] | None = None,
                 agent: ProxyAgent | None = None) -> Backend:
    """The backend by name; `model_path`: one model file, or a list of several 2D models
    for an ensemble (`puba_env.envs.ensemble`); a joint-space model (`*.joint.npz`,
    `puba_env.envs.joint_backend`; None: the shipped one) runs the joints' learned
    dynamics, a 2D checkpoint the GRU over keypoints; `num_threads`: BLAS threads of the
    learned model's batched products, or MuJoCo's simulation threads; `bone_limits` and
    `keypoint_range`: see `LearnedBackend`; `agent`: a body the joint-space backend may
    share (the env core's), instead of making its own."""
    if dynamics == "learned":
        from puba_env.dynamics.config import is_joint_space_file
        if isinstance(model_path, (list, tuple)):
            if any(is_joint_space_file(p) for p in model_path):
                raise ValueError("an ensemble takes 2D models only, not joint-space models "
                                 "(*.joint.npz)")
            from puba_env.envs.ensemble import EnsembleBackend
            return EnsembleBackend(model_path, num_threads, bone_limits=bone_limits,
                                   keypoint_range=keypoint_range)
        if model_path is None or is_joint_space_file(model_path):
            from puba_env.dynamics.joint_inference import default_path
            from puba_env.envs.joint_backend import JointSpaceBackend
            return JointSpaceBackend(model_path or default_path(), num_threads,
                                     bone_limits=bone_limits, keypoint_range=keypoint_range,
                                     agent=agent)
        return LearnedBackend(model_path, num_threads, bone_limits=bone_limits,
                              keypoint_range=keypoint_range)
    if dynamics == "mujoco":
        if model_path is not None:
            raise ValueError("model_path is for dynamics='learned'; the mujoco backend has none")
        return MujocoBackend(num_threads=num_threads)
    raise ValueError(f"dynamics must be 'learned' or 'mujoco', got {dynamics!r}")
