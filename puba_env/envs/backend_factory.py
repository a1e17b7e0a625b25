"""The envs' dynamics backend by name: the paper's learned 2D model (a GRU, or an ensemble of
2D models), our learned joint-space world, or MuJoCo physics. The backends themselves live in
`backends`, `joint_backend` and `ensemble`; only this factory knows all three.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.envs.backends import Backend, LearnedBackend, MujocoBackend


#: The envs' `dynamics=` choices: the paper's learned model over the 2D keypoint state (a GRU,
#: the default), our learned joint-space world, and the proxy body's MuJoCo physics.
DYNAMICS = ("learned", "joint", "mujoco")


def make_backend(dynamics: str,
                 model_path: str | Path | Sequence[str | Path] | None = None,
                 num_threads: int = 1, bone_limits: bool = True,
                 keypoint_range: tuple[np.ndarray, np.ndarray] | None = None,
                 agent: ProxyAgent | None = None) -> Backend:
    """The backend by name (one of `DYNAMICS`).

    `model_path`: for "learned", a 2D checkpoint (None: the shipped GRU) or a list of several
    for an ensemble (`puba_env.envs.ensemble`); for "joint", a joint-space model file
    (`*.joint.npz`, `puba_env.envs.joint_backend`; None: the shipped one); MuJoCo takes none.
    `num_threads`: BLAS threads of the learned models' batched products, or MuJoCo's
    simulation threads; `bone_limits` and `keypoint_range`: see `LearnedBackend`; `agent`: a
    body the joint-space backend may share (the env core's), instead of making its own."""
    from puba_env.dynamics.config import is_joint_space_file
    if dynamics == "learned":
        paths = list(model_path) if isinstance(model_path, (list, tuple)) else [model_path]
        joint = [str(p) for p in paths if p is not None and is_joint_space_file(p)]
        if joint:
            raise ValueError(f"{joint[0]} is a joint-space model: it goes with "
                             f"dynamics='joint'; dynamics='learned' takes the 2D models")
        if isinstance(model_path, (list, tuple)):
            from puba_env.envs.ensemble import EnsembleBackend
            return EnsembleBackend(model_path, num_threads, bone_limits=bone_limits,
                                   keypoint_range=keypoint_range)
        return LearnedBackend(model_path, num_threads, bone_limits=bone_limits,
                              keypoint_range=keypoint_range)
    if dynamics == "joint":
        if isinstance(model_path, (list, tuple)):
            raise ValueError("dynamics='joint' takes one joint-space model file, not a list "
                             "(ensembles are of 2D models, dynamics='learned')")
        if model_path is not None and not is_joint_space_file(model_path):
            raise ValueError(f"{model_path} is not a joint-space model (*.joint.npz): a 2D "
                             f"checkpoint goes with dynamics='learned'")
        from puba_env.dynamics.joint_inference import default_path
        from puba_env.envs.joint_backend import JointSpaceBackend
        return JointSpaceBackend(model_path or default_path(), num_threads,
                                 bone_limits=bone_limits, keypoint_range=keypoint_range,
                                 agent=agent)
    if dynamics == "mujoco":
        if model_path is not None:
            raise ValueError("model_path is for the learned dynamics ('learned', 'joint'); "
                             "the mujoco backend has none")
        return MujocoBackend(num_threads=num_threads)
    raise ValueError(f"dynamics must be one of {', '.join(map(repr, DYNAMICS))}, "
                     f"got {dynamics!r}")


def learned_dynamics(model_path: str | Path | Sequence[str | Path] | None) -> str:
    """The `dynamics=` name of a learned model file: "joint" for a joint-space model
    (`*.joint.npz`), "learned" for a 2D checkpoint, a list of them or None (the shipped GRU).

    For the tools that take a model file and compare it with MuJoCo (`puba-eval`, the gap
    report, `puba-aggregate`): the file says which learned world it is."""
    from puba_env.dynamics.config import is_joint_space_file
    if model_path is not None and not isinstance(model_path, (list, tuple)) \
            and is_joint_space_file(model_path):
        return "joint"
    return "learned"


def resolve_dynamics(dynamics: str, model_path: str | Path | Sequence[str | Path] | None
                     ) -> tuple[str, str | Path | Sequence[str | Path] | None]:
    """A tool's (dynamics, model_path) as the envs take them: "learned" given a joint-space
    file becomes "joint", and MuJoCo drops the model file."""
    if dynamics not in DYNAMICS:
        raise ValueError(f"dynamics must be one of {', '.join(map(repr, DYNAMICS))}, "
                         f"got {dynamics!r}")
    if dynamics == "mujoco":
        return dynamics, None
    if dynamics == "learned":
        return learned_dynamics(model_path), model_path
    return dynamics, model_path
