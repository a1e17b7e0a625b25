"""The proxy agent's forward kinematics and camera projection in torch, differentiable.

`ProxyAgent.keypoints` runs MuJoCo's own kinematics, env by env, and no gradient flows
through it. A model whose state is the body's joint angles is trained through the
projection of those angles to keypoints, so the same chain is written here once more as
tensor operations, built from the MuJoCo model itself (its body tree, hinge axes and anchors,
site offsets) and checked against MuJoCo in the tests.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from puba_env.agent import ProxyAgent


def _axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (B, 3, 3) about a unit axis (3,) by angles (B,) (Rodrigues)."""
    x, y, z = axis
    zero = torch.zeros((), dtype=axis.dtype)
    k = torch.stack([torch.stack([zero, -z, y]), torch.stack([z, zero, -x]),
                     torch.stack([-y, x, zero])])
    s, c = torch.sin(angle)[:, None, None], torch.cos(angle)[:, None, None]
    return torch.eye(3, dtype=angle.dtype) + s * k + (1 - c) * (k @ k)


class TorchKinematics(torch.nn.Module):
    """Joint angles (..., nq) rad to keypoints (..., 13, 2) in canonical-image pixels.

    Handles what the proxy agent's model holds: a tree of bodies with fixed offsets and
    orientations, hinge joints (several per body, applied in order about their anchors) and
    keypoint sites fixed to bodies.
    """

    def __init__(self, agent: ProxyAgent | None = None) -> None:
        super().__init__()
        agent = agent or ProxyAgent()
        m = agent.model
        if np.any(m.jnt_type != mujoco.mjtJoint.mjJNT_HINGE):
            raise ValueError("TorchKinematics handles hinge joints only")
        self.parents = [int(m.body_parentid[b]) for b in range(m.nbody)]
        self.joints = [list(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]))
                       for b in range(m.nbody)]
        self.qpos_index = [int(m.jnt_qposadr[j]) for j in range(m.njnt)]
        mats = np.zeros((m.nbody, 9))
        for b in range(m.nbody):
            mujoco.mju_quat2Mat(mats[b], m.body_quat[b])
        site_mats = np.zeros((len(agent.site_ids), 9))
        for i, s in enumerate(agent.site_ids):
            mujoco.mju_quat2Mat(site_mats[i], m.site_quat[s])
        f64 = dict(dtype=torch.float64)
        self.register_buffer("body_pos", torch.tensor(m.body_pos, **f64))
        self.register_buffer("body_mat", torch.tensor(mats.reshape(-1, 3, 3), **f64))
        self.register_buffer("axis", torch.tensor(m.jnt_axis, **f64))
        self.register_buffer("anchor", torch.tensor(m.jnt_pos, **f64))
        self.site_body = [int(m.site_bodyid[s]) for s in agent.site_ids]
        self.register_buffer("site_pos", torch.tensor(m.site_pos[agent.site_ids], **f64))
        cam = agent.camera
        self.register_buffer("cam_pos", torch.tensor(cam.position, **f64))
        self.register_buffer("cam_rot", torch.tensor(cam.rotation, **f64))
        self.focal, self.width, self.height = cam.focal_px, cam.width, cam.height
        self.nq = m.nq

    def landmarks(self, qpos: torch.Tensor) -> torch.Tensor:
        """World positions (..., 13, 3) m of the keypoint sites."""
        if qpos.shape[-1] != self.nq:
            raise ValueError(f"qpos must end with {self.nq} joint angles, got {tuple(qpos.shape)}")
        lead = qpos.shape[:-1]
        q = qpos.reshape(-1, self.nq)
        B, dt = q.shape[0], q.dtype
        rot = [torch.eye(3, dtype=dt).expand(B, 3, 3)]
        pos = [torch.zeros(B, 3, dtype=dt)]
        for b in range(1, len(self.parents)):
            p = self.parents[b]
            x = pos[p] + rot[p] @ self.body_pos[b].to(dt)
            r = rot[p] @ self.body_mat[b].to(dt)
            for j in self.joints[b]:
                # MuJoCo: rotate about the anchor, which stays where it is.
                anchor = x + r @ self.anchor[j].to(dt)
                r = r @ _axis_angle(self.axis[j].to(dt), q[:, self.qpos_index[j]])
                x = anchor - r @ self.anchor[j].to(dt)
            rot.append(r)
            pos.append(x)
        sites = [pos[b] + rot[b] @ self.site_pos[i].to(dt) for i, b in enumerate(self.site_body)]
        return torch.stack(sites, dim=1).reshape(lead + (len(sites), 3))

    def forward(self, qpos: torch.Tensor) -> torch.Tensor:
        pc = (self.landmarks(qpos) - self.cam_pos.to(qpos.dtype)) @ self.cam_rot.to(qpos.dtype)
        depth = -pc[..., 2]
        u = 0.5 * self.width + self.focal * pc[..., 0] / depth
        v = 0.5 * self.height - self.focal * pc[..., 1] / depth
        return torch.stack([u, v], dim=-1)
