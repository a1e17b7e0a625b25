"""The project's own people for the photo benchmarks: the illustrated person and the two real
photos that ship with scikit-image, with the keypoints placed on them by hand (tests/data)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from puba_render.demo_person import demo_person
from puba_render.pose_io import parse_pose

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


def photos(size: int = 512) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """{name: (RGB photo, keypoints (13, 2) photo px with NaN for missing joints, confidence)}
    for "demo" (the illustrated person at ``size`` px), "astronaut" and "camera"."""
    from skimage import data

    photo, kp = demo_person(size)
    out = {"demo": (photo, kp, np.ones(len(kp)))}
    for name, img in (("astronaut", data.astronaut()),
                      ("camera", cv2.cvtColor(data.camera(), cv2.COLOR_GRAY2RGB))):
        kp, conf = parse_pose(json.loads((DATA / f"{name}_coco17.json").read_text()))
        out[name] = (img, kp, conf)
    return out
