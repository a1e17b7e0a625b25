"""Retargeting of mocap clips onto the proxy agent, ready for its inverse kinematics.

A mocap subject has other bone lengths, walks around and faces anywhere, while the agent's
pelvis is fixed and faces the camera. Retargeting keeps what the agent can reproduce, the
direction of every bone, and replaces the rest: 50 FPS, the agent's bone lengths, the agent's
pelvis position, and a heading that makes the first frame face the camera (-y).
"""

from __future__ import annotations

import numpy as np

from puba_env.agent import FPS, ProxyAgent
from puba_env.mocap.clip import MocapClip, MocapError, resample
from puba_env.skeleton import FIXED_KEYPOINTS, KEYPOINT_INDEX, NUM_KEYPOINTS, PARENTS


def facing_yaw(points: np.ndarray) -> float:
    """Heading of one pose (13, 3), z up: the angle about z of the person's left (+x at 0).

    The hip line defines it (the pelvis is what the agent keeps fixed); the shoulder line is
    the fallback when the hips are stacked vertically. Raises ValueError if both are.
    """
    ki = KEYPOINT_INDEX
    for a, b in (("l_hip", "r_hip"), ("l_shoulder", "r_shoulder")):
        left = points[ki[a], :2] - points[ki[b], :2]
        if np.linalg.norm(left) > 1e-6:
            return float(np.arctan2(left[1], left[0]))
    raise ValueError("neither the hip nor the shoulder line is horizontal enough")


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def retarget_to_agent(clip: MocapClip, agent: ProxyAgent) -> np.ndarray:
    """Landmark targets (T', 13, 3) in the agent's world frame at 50 FPS, metres.

    The clip is resampled, its pelvis translation removed and its heading turned so that the
    first frame faces -y (person's left +x). Walking the tree from the pelvis, each bone
    keeps its direction and gets the agent's rest-pose length. The pelvis and hips are the
    agent's fixed ones: pelvis rotation in the clip shows only through the bone directions of
    the upper body (as waist motion), which is all a fixed-pelvis agent can do.
    """
    pos = resample(clip.positions, clip.fps, FPS)
    try:
        yaw = facing_yaw(pos[0])
    except ValueError as exc:
        raise MocapError(f"{clip.source}: {clip.name}: cannot find the facing: {exc}") from None
    rel = (pos - pos[:, :1]) @ _rot_z(-yaw).T
    rest = agent.landmarks(agent.rest_qpos())
    out = np.empty((pos.shape[0], NUM_KEYPOINTS, 3))
    out[:, 0] = rest[0]
    for c in range(1, NUM_KEYPOINTS):
        p = PARENTS[c]
        if c in FIXED_KEYPOINTS:
            out[:, c] = rest[c]
            continue
        bone = rest[c] - rest[p]
        length = float(np.linalg.norm(bone))
        d = rel[:, c] - rel[:, p]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        # A zero-length bone in the clip has no direction: borrow the agent's rest one.
        dirs = np.where(n > 1e-9, d / np.maximum(n, 1e-12), bone / length)
        out[:, c] = out[:, p] + length * dirs
    return out
