"""How believable an animated photo is, in numbers: ghosts, a still background, sharpness,
agreement with a ground truth, seams.

`benchmarks/photo_quality.py` prints these figures for the project's own photos and the
tests assert them; both build the same scripted motions here, so a figure in the docs and a
test's threshold measure the same thing.
"""

from __future__ import annotations

import cv2
import numpy as np

from puba_env.skeleton import EDGES, KEYPOINT_INDEX, NUM_KEYPOINTS
from puba_render.segment import BodyGeometry, segment_distance

_K = KEYPOINT_INDEX
MARKER = (255, 0, 255)


def rotate(p: np.ndarray, centre: np.ndarray, angle: float) -> np.ndarray:
    """``p`` turned about ``centre`` by ``angle`` rad (image axes: positive turns +x to +y)."""
    c, s = np.cos(angle), np.sin(angle)
    d = np.asarray(p, np.float64) - centre
    return centre + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])


def reach_up_and_out(start: np.ndarray, steps: int = 100, raise_right: float = 2.3,
                     raise_left: float = 1.3, bend: float = 0.5) -> np.ndarray:
    """A scripted reach (steps + 1, 13, 2) from pose ``start``: the right arm rises up and out
    by ``raise_right`` rad about its shoulder, the left out by ``raise_left``, both elbows
    bend by ``bend`` rad; eased in and out, bone lengths kept. The right arm's side is taken
    from the pose (its shoulder lies on the image's left for a person facing the camera)."""
    start = np.asarray(start, np.float64)
    if start.shape != (NUM_KEYPOINTS, 2):
        raise ValueError(f"start must have shape ({NUM_KEYPOINTS}, 2), got {start.shape}")
    out = np.repeat(start[None], steps + 1, axis=0)
    facing = 1.0 if start[_K["r_shoulder"], 0] < start[_K["l_shoulder"], 0] else -1.0
    for t in range(steps + 1):
        e = t / steps
        e = e * e * (3 - 2 * e)
        for side, ang in (("r", raise_right * facing), ("l", -raise_left * facing)):
            sh, el, wr = (_K[f"{side}_{j}"] for j in ("shoulder", "elbow", "wrist"))
            out[t, el] = rotate(start[el], start[sh], e * ang)
            w = rotate(start[wr], start[sh], e * ang)
            out[t, wr] = rotate(w, out[t, el], e * bend * np.sign(ang))
    return out


def bone_distance(keypoints: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Distance (H, W) of every pixel to the nearest bone of the skeleton ``keypoints``."""
    H, W = shape
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    kp = np.asarray(keypoints, np.float64)
    return np.min([segment_distance(xs, ys, kp[a], kp[b]) for a, b in EDGES], axis=0)


def grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY).astype(np.int16)


def background_change(frame: np.ndarray, photo: np.ndarray, far: np.ndarray, levels: int = 8) -> float:
    """The share of the pixels of ``far`` (bool: far from the person) whose grey value in
    ``frame`` differs from the photo's by more than ``levels``."""
    if not far.any():
        return 0.0
    return float((np.abs(grey(frame) - grey(photo))[far] > levels).mean())


def far_from_bones(rest: np.ndarray, pose: np.ndarray, shape: tuple[int, int], fraction: float = 0.5) -> np.ndarray:
    """Pixels farther than ``fraction`` shoulder widths from every bone, in both poses."""
    s = BodyGeometry.of(rest).scale
    return (bone_distance(rest, shape) > fraction * s) & (bone_distance(pose, shape) > fraction * s)


def marker(img: np.ndarray, colour: tuple[int, int, int] = MARKER, tol: int = 60) -> np.ndarray:
    """Pixels (bool) within ``tol`` of the marker colour in every channel."""
    return np.all(np.abs(img.astype(np.int16) - np.array(colour, np.int16)) <= tol, axis=2)


def ghost_and_solid(frame: np.ndarray, truth: np.ndarray, area: int) -> tuple[float, float]:
    """For a frame of a person with marker-coloured arms and the ground truth at its pose:
    the marker left outside the arms' new place (over ``area``, the arms' area in the photo)
    and the share of the new place's inside that is marker."""
    place = marker(truth)
    grown = cv2.dilate(place.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    inner = cv2.erode(place.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    got = marker(frame)
    return float((got & ~grown).sum() / area), float(got[inner].mean())


def psnr(a: np.ndarray, b: np.ndarray, box: tuple[int, int, int, int]) -> float:
    """PSNR (dB) of two images in ``box`` (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = box
    d = a[y0:y1, x0:x1].astype(np.float64) - b[y0:y1, x0:x1].astype(np.float64)
    mse = float(np.mean(d * d))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


def share_off(a: np.ndarray, b: np.ndarray, box: tuple[int, int, int, int], levels: int = 40) -> float:
    """The share of the pixels in ``box`` whose grey values differ by more than ``levels``."""
    x0, y0, x1, y1 = box
    return float((np.abs(grey(a[y0:y1, x0:x1]) - grey(b[y0:y1, x0:x1])) > levels).mean())


def laplacian_variance(img: np.ndarray, region: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image inside ``region`` (bool), a sharpness."""
    lap = cv2.Laplacian(cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY).astype(np.float64), cv2.CV_64F)
    inner = cv2.erode(region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    return float(lap[inner].var()) if inner.sum() > 10 else float("nan")


def limb_region(keypoints: np.ndarray, a: str, b: str, radius: float, shape: tuple[int, int],
                extension: float = 0.0) -> np.ndarray:
    """A capsule (bool) of ``radius`` px around the bone a -> b (extended past b)."""
    H, W = shape
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    p, q = keypoints[_K[a]], keypoints[_K[b]]
    return segment_distance(xs, ys, p, q + extension * (q - p)) <= radius


def box_around(masks: list[np.ndarray], pad: int) -> tuple[int, int, int, int]:
    """The bounding box (x0, y0, x1, y1) of the union of ``masks``, grown by ``pad`` px."""
    m = np.logical_or.reduce(masks)
    ys, xs = np.nonzero(m)
    H, W = m.shape
    return (max(int(xs.min()) - pad, 0), max(int(ys.min()) - pad, 0),
            min(int(xs.max()) + pad + 1, W), min(int(ys.max()) + pad + 1, H))


def forearm_sharpness(anim, frame: np.ndarray, pose: np.ndarray, side: str) -> float:
    """The Laplacian variance of the ``side`` ("r" or "l") forearm in ``frame`` (rendered by
    ``anim``, a `puba_render.photo.PhotoAnimator`, in pose ``pose``) over its value in the
    photo: the forearm's own pixels (its part label), carried by the forearm's bone map;
    NaN once less than 80 % of them stay inside the photo."""
    from puba_render.photo import Bone
    from puba_render.segment import PART_LABEL

    region = anim.segmentation.labels == PART_LABEL[f"{side}_forearm"]
    bone = Bone(f"{side}_forearm", _K[f"{side}_elbow"], _K[f"{side}_wrist"])
    A = anim.bone_matrix(bone, pose)
    # Like for like: only the forearm pixels whose new place is still inside the photo.
    ys, xs = np.nonzero(region)
    to = np.stack([xs, ys, np.ones_like(xs)], 1) @ A.T
    keep = (to[:, 0] >= 0) & (to[:, 0] <= anim.width - 1) & (to[:, 1] >= 0) & (to[:, 1] <= anim.height - 1)
    if len(keep) == 0 or keep.mean() < 0.8:
        return float("nan")  # the forearm left the photo
    region = np.zeros_like(region)
    region[ys[keep], xs[keep]] = True
    moved = cv2.warpAffine(region.astype(np.uint8), A, (anim.width, anim.height), flags=cv2.INTER_NEAREST) > 0
    return laplacian_variance(frame, moved) / laplacian_variance(anim.photo, region)


def reach_sharpness(anim, seq: np.ndarray, side: str, frames: list[np.ndarray] | None = None) -> float:
    """`forearm_sharpness` at the end of the pose sequence ``seq`` (or, if the forearm has
    left the photo by then, at the last frame, in steps of 5 back, where it had not);
    ``frames`` are the rendered frames if there are any (else they are rendered)."""
    for t in range(len(seq) - 1, 0, -5):
        frame = anim.render(seq[t]) if frames is None else frames[t]
        v = forearm_sharpness(anim, frame, seq[t], side)
        if np.isfinite(v):
            return v
    return float("nan")


def _disc(shape: tuple[int, int], keypoints: np.ndarray, r: float) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    for q in keypoints:
        cv2.circle(m, (int(round(q[0])), int(round(q[1]))), int(round(r)), 1, -1)
    return m > 0


def illustrated_ground_truth(size: int = 512, steps: int = 100) -> tuple[list[float], list[float]]:
    """The illustrated person (`puba_render.demo_person`) animated from its photo through
    `reach_up_and_out` and compared with the person redrawn at every animated pose, in the
    box around both poses' keypoints (grown by 0.3 shoulder widths): per frame, the PSNR
    (dB) and the share of pixels off by more than 40 grey levels."""
    from puba_render.demo_person import demo_person
    from puba_render.photo import PhotoAnimator

    photo, kp = demo_person(size)
    anim = PhotoAnimator(photo, kp)
    s = BodyGeometry.of(kp).scale
    p, off = [], []
    for pose in reach_up_and_out(kp, steps):
        frame = anim.render(pose)
        truth, _ = demo_person(size, pose * 256.0 / size)
        box = box_around([_disc(photo.shape[:2], q, 0.3 * s) for q in (kp, pose)], 0)
        p.append(psnr(frame, truth, box))
        off.append(share_off(frame, truth, box))
    return p, off
