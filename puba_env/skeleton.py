"""The 2D keypoint skeleton shared by every part of PUBA.

The state of the agent is a set of image keypoints: the Human3.6M upper-body subset. This module
fixes their order, names, drawing edges and the index maps to the common 17-joint formats, so
the data pipeline, the dynamics model, the envs and the renderer all agree on what index 7 is.
"""

from __future__ import annotations

import numpy as np

#: Keypoint names in state order. The pelvis and the two hips never move (the pelvis is fixed
#: to the world) but are kept so that drawings show the whole upper body.
KEYPOINT_NAMES: tuple[str, ...] = (
    "hip",
    "r_hip",
    "l_hip",
    "spine",
    "thorax",
    "nose",
    "head",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
)
NUM_KEYPOINTS: int = len(KEYPOINT_NAMES)
KEYPOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(KEYPOINT_NAMES)}

#: Parent of each keypoint in the kinematic tree (-1 for the root).
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 3, 4, 5, 4, 7, 8, 4, 10, 11)

#: Bones for drawing, as (parent, child) index pairs.
EDGES: tuple[tuple[int, int], ...] = tuple((p, c) for c, p in enumerate(PARENTS) if p >= 0)

#: Which side each keypoint belongs to: "l", "r" or "c" (centre), for left/right colouring.
SIDES: tuple[str, ...] = tuple(
    name[0] if name[:2] in ("l_", "r_") else "c" for name in KEYPOINT_NAMES
)

#: Keypoints whose positions never change (pelvis fixed to the world).
FIXED_KEYPOINTS: tuple[int, ...] = (0, 1, 2)

R_WRIST: int = KEYPOINT_INDEX["r_wrist"]
L_WRIST: int = KEYPOINT_INDEX["l_wrist"]
NECK: int = KEYPOINT_INDEX["nose"]  # H36M calls joint 9 "Neck/Nose"
HEAD: int = KEYPOINT_INDEX["head"]

#: Index of each of our keypoints in the Human3.6M 17-joint order
#: (0 Hip, 1 RHip, 4 LHip, 7 Spine, 8 Thorax, 9 Neck/Nose, 10 Head, 11-13 left arm, 14-16 right arm).
H36M17_INDEX: tuple[int, ...] = (0, 1, 4, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16)

#: Human3.6M 17-joint parents, for loaders that receive the full skeleton.
H36M17_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15)

#: COCO-17 index of each keypoint that COCO has directly (-1: derived, see `from_coco17`).
COCO17_INDEX: tuple[int, ...] = (-1, 12, 11, -1, -1, 0, -1, 5, 7, 9, 6, 8, 10)

_COCO_EYES_EARS = (1, 2, 3, 4)


def from_h36m17(points: np.ndarray) -> np.ndarray:
    """Select our keypoints from Human3.6M-17 points of shape (..., 17, D)."""
    points = np.asarray(points)
    if points.shape[-2] != 17:
        raise ValueError(f"expected 17 Human3.6M joints on axis -2, got shape {points.shape}")
    return points[..., H36M17_INDEX, :]


def from_coco17(points: np.ndarray) -> np.ndarray:
    """Convert COCO-17 2D keypoints of shape (..., 17, 2) to ours, shape (..., 13, 2).

    COCO has no pelvis, spine, thorax or head top: the pelvis is the mid-hip, the thorax the
    mid-shoulder, the spine the midpoint of those two, and the head top is placed above the
    eye/ear centre, along the torso axis, by 0.18 torso lengths (the Human3.6M proportion of
    the face-centre-to-head distance, about 88 mm, to the pelvis-to-thorax length, 491 mm).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-2:] != (17, 2):
        raise ValueError(f"expected COCO-17 points of shape (..., 17, 2), got {points.shape}")
    out = np.empty(points.shape[:-2] + (NUM_KEYPOINTS, 2))
    for ours, coco in enumerate(COCO17_INDEX):
        if coco >= 0:
            out[..., ours, :] = points[..., coco, :]
    hip = 0.5 * (points[..., 11, :] + points[..., 12, :])
    thorax = 0.5 * (points[..., 5, :] + points[..., 6, :])
    out[..., KEYPOINT_INDEX["hip"], :] = hip
    out[..., KEYPOINT_INDEX["thorax"], :] = thorax
    out[..., KEYPOINT_INDEX["spine"], :] = 0.5 * (hip + thorax)
    face = points[..., _COCO_EYES_EARS, :].mean(axis=-2)
    up = thorax - hip
    up_len = np.linalg.norm(up, axis=-1, keepdims=True)
    up_dir = up / np.maximum(up_len, 1e-9)
    out[..., KEYPOINT_INDEX["head"], :] = face + 0.18 * up_len * up_dir
    return out
