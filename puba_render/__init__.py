"""PUBA's renderer: keypoint rollouts to skeleton and photo-animation video.

Modules: `draw` (skeletons, targets, trajectories, pushes, grids), `smoothing` (the paper's
window-11 moving average without lag), `video` (MP4/GIF writing and reading), `photo`
(`PhotoAnimator`: rigid per-bone cut-outs over an inpainted, smoothly warped base), `mapping`
(the 4-DoF photo <-> canonical map, retargeting), `pose_io` (keypoint files), `detect`
(optional MediaPipe detector), `demo_person` (a self-drawn person), `rollout_video`
(`render_rollout`, which combines them) and `cli` (``puba-animate``).
"""

from puba_render.mapping import PoseMapping, retarget
from puba_render.photo import PhotoAnimator
from puba_render.pose_io import PoseFileError, load_keypoints, save_keypoints
from puba_render.rollout_video import PushMarker, render_rollout
from puba_render.smoothing import moving_average, smooth_keypoints
from puba_render.video import read_video, write_video

__all__ = [
    "PhotoAnimator", "PoseMapping", "PoseFileError", "PushMarker", "load_keypoints",
    "moving_average", "read_video", "render_rollout", "retarget", "save_keypoints",
    "smooth_keypoints", "write_video",
]
