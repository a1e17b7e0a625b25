"""Real motion capture for PUBA: BVH and Human3.6M loaders and retargeting onto the agent.

The training-data pipeline needs mocap in one shape, whatever the source: `MocapClip`
(13 keypoints, metres, z up). The loaders produce it, `retarget_to_agent` turns it into
landmark targets for `puba_env.ik.InverseKinematics.solve_sequence`.
"""

from puba_env.mocap.bvh import (JOINT_MAPS, BvhFile, BvhJoint, forward_kinematics, load_bvh,
                                load_mocap_dir, normalize_joint_name, read_bvh)
from puba_env.mocap.clip import MocapClip, MocapError, resample
from puba_env.mocap.h36m import (DEFAULT_ACTIONS, H36M32_TO_17, H36M_FPS, action_class,
                                 load_h36m_npz)
from puba_env.mocap.retarget import facing_yaw, retarget_to_agent

__all__ = [
    "BvhFile", "BvhJoint", "DEFAULT_ACTIONS", "H36M32_TO_17", "H36M_FPS", "JOINT_MAPS",
    "MocapClip", "MocapError", "action_class", "facing_yaw", "forward_kinematics",
    "load_bvh", "load_h36m_npz", "load_mocap_dir", "normalize_joint_name", "read_bvh",
    "resample", "retarget_to_agent",
]
