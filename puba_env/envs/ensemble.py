"""Several learned dynamics models behind one env: each episode runs on one of them.

A policy trained on one learned model finds the places where that model is wrong and steers
into them. Models fitted to different data are wrong in different places, so a policy that
must do well whichever of them it meets in an episode profits less from any one model's
holes (the idea of model-ensemble policy optimisation, ME-TRPO). Each env draws its model at
every reset from its own generator, so episodes and seeds stay reproducible; an episode
started with reset option `continue` keeps the model it was running on.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from puba_env.envs.backends import LearnedBackend, bone_projection


class EnsembleBackend:
    """Learned backends, one per model file; env b steps on model `member[b]`.

    Every member keeps its own hidden state for all envs, but only the envs assigned to it
    advance it. The bone projection (`bone_limits`) is applied once, after the step, as in
    `LearnedBackend`, and `bone_counts` counts over all members.
    """

    name = "learned"

    def __init__(self, model_paths: Sequence[str | Path], num_threads: int = 1,
                 bone_limits: bool = True,
                 keypoint_range: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        if len(model_paths) < 2:
            raise ValueError(f"an ensemble needs at least two model files, got "
                             f"{len(model_paths)}")
        self.members = [LearnedBackend(p, num_threads, bone_limits=False) for p in model_paths]
        first = self.members[0].model
        for p, m in zip(model_paths, self.members):
            if (m.model.num_keypoints, m.model.num_dofs) != (first.num_keypoints,
                                                             first.num_dofs):
                raise ValueError(f"ensemble model {p} has {m.model.num_keypoints} keypoints "
                                 f"and {m.model.num_dofs} DoFs, the first has "
                                 f"{first.num_keypoints} and {first.num_dofs}")
        self.num_members = len(self.members)
        self.reads_pose = any(m.reads_pose for m in self.members)
        self.member = np.zeros(0, dtype=np.int64)
        self._project, self.bone_counts = bone_projection(bone_limits, keypoint_range)

    def allocate(self, num_envs: int) -> None:
        for m in self.members:
            m.allocate(num_envs)
        self.member = np.zeros(num_envs, dtype=np.int64)

    def assign(self, idx: np.ndarray, members: np.ndarray) -> None:
        """Put envs `idx` on models `members` (indices into the model files), before a reset."""
        members = np.asarray(members, dtype=np.int64)
        if members.size and (members.min() < 0 or members.max() >= self.num_members):
            raise ValueError(f"ensemble members must be in 0..{self.num_members - 1}, got "
                             f"{members.tolist()}")
        self.member[idx] = members

    def reset(self, idx, x0, dx0, qpos0, qvel0):
        idx = np.asarray(idx, dtype=np.int64)
        x0 = np.asarray(x0, dtype=np.float64)
        dx0 = np.asarray(dx0, dtype=np.float64)
        for k, m in enumerate(self.members):
            sel = self.member[idx] == k
            if sel.any():
                m.reset(idx[sel], x0[sel], dx0[sel],
                        None if qpos0 is None else np.asarray(qpos0)[sel],
                        None if qvel0 is None else np.asarray(qvel0)[sel])
        return x0

    def step(self, x, torque):
        first = int(self.member[0])
        if (self.member == first).all():  # a single env, or all on one model: in place
            m = self.members[first]
            m.model.advance(m.h, torque, m._dx)
            x_new = x + m._dx.reshape(x.shape)
        else:
            x_new = np.array(x, dtype=np.float64)
            for k, m in enumerate(self.members):
                envs = np.flatnonzero(self.member == k)
                if not envs.size:
                    continue
                # The compiled step writes into contiguous buffers: gather, advance, scatter.
                h, dx = m.h[envs], m._dx[envs]
                m.model.advance(h, np.ascontiguousarray(torque[envs]), dx)
                m.h[envs], m._dx[envs] = h, dx
                x_new[envs] += dx.reshape(len(envs), *x.shape[1:])
        if self._project is not None:
            self._project(x_new)
        return x_new

    def state_buffers(self) -> dict[str, np.ndarray]:
        """The per-env arrays a pickled env carries (written back in place)."""
        out = {"member": self.member}
        out.update({f"h{k}": m.h for k, m in enumerate(self.members)})
        return out
