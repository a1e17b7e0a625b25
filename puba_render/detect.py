"""Optional 2D pose detection on a photo, through MediaPipe's bundled pose model.

Keypoint files are the default input (`puba_render.pose_io`). For users who have no keypoints,
``mediapipe==0.10.21`` is the one release whose wheel ships a pose model (``mp.solutions.pose``),
so it works offline; newer releases download models at run time. MediaPipe pins dependencies
that clash with the rest of the stack, so it is never a requirement: it is imported only when
`detect_keypoints` is called, and its absence is reported with the install steps.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from puba_env.skeleton import from_coco17

INSTALL_HINT = (
    "pose detection needs mediapipe 0.10.21, from the optional detect extra. Install it with\n"
    "  python -m puba_render.install_detector\n"
    'or by hand: pip install -e ".[detect]" && pip install --no-deps mediapipe==0.10.21\n'
    "or give the keypoints in a JSON file instead (COCO-17, OpenPose BODY_25 or puba-13)."
)

#: MediaPipe Pose landmark index of each COCO-17 joint.
MEDIAPIPE_TO_COCO17: tuple[int, ...] = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)


class DetectorUnavailableError(ImportError):
    """MediaPipe is not installed (or does not import); the message says how to install it."""


class NoPersonDetectedError(RuntimeError):
    """The detector found no person in the image."""


def _import_mediapipe():
    try:
        return importlib.import_module("mediapipe")
    except ImportError as e:
        raise DetectorUnavailableError(f"{INSTALL_HINT}\n(import error: {e})") from e


def detector_available() -> bool:
    """True when MediaPipe imports, without raising."""
    try:
        _import_mediapipe()
    except DetectorUnavailableError:
        return False
    return True


def _landmarks(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe's COCO-17 points (17, 2) in pixels and their visibilities (17,) for the most
    prominent person in an RGB uint8 image."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an RGB uint8 image (H, W, 3), got {img.dtype} {img.shape}")
    mp = _import_mediapipe()
    h, w = img.shape[:2]
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
        result = pose.process(np.ascontiguousarray(img))
    if result.pose_landmarks is None:
        raise NoPersonDetectedError("no person was detected in the image")
    lms = result.pose_landmarks.landmark
    coco = np.array([[lms[i].x * w, lms[i].y * h] for i in MEDIAPIPE_TO_COCO17])
    vis = np.array([lms[i].visibility for i in MEDIAPIPE_TO_COCO17])
    return coco, vis


def detect_pose(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(keypoints (13, 2) in pixels, confidence (13,)) of the most prominent person, from
    MediaPipe's landmark visibilities; nothing is refused here: the caller decides which
    joints are too uncertain (`puba_render.fit.fit_body` fills them from the fitted body)."""
    coco, vis = _landmarks(image)
    from puba_render.pose_io import _coco_to_ours_partial
    # The "path" only names the source in an error message.
    return _coco_to_ours_partial(coco, vis, 0.0, Path("<the pose detector>"))


def detect_keypoints(image: np.ndarray, min_visibility: float = 0.3) -> np.ndarray:
    """The 13 keypoints (13, 2), in pixels, of the most prominent person in an RGB uint8 image.

    Raises DetectorUnavailableError without MediaPipe and NoPersonDetectedError when nobody is
    found or an upper-body joint is not visible enough (visibility < ``min_visibility``).
    """
    coco, vis = _landmarks(image)
    needed = (0, 5, 6, 7, 8, 9, 10, 11, 12)
    weak = [i for i in needed if vis[i] < min_visibility]
    if weak:
        from puba_render.pose_io import COCO17_NAMES

        names = ", ".join(COCO17_NAMES[i] for i in weak)
        raise NoPersonDetectedError(f"these joints are not visible enough: {names}")
    return from_coco17(coco)
