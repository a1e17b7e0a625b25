"""A person PUBA draws itself, so photo animation can be shown and tested without any download.

`demo_person` paints a simple illustrated figure (gradient backdrop, trousers, shirt, neck,
head with hair and a face, sleeved arms with hands) around a set of 13 keypoints, by default
the proxy agent's rest pose in the canonical 256x256 image. Arm widths stay inside the capsules
`puba_render.photo.PhotoAnimator` cuts out, so the figure animates cleanly. `demo_motion` is a
scripted keypoint sequence (a wave) for showing and timing the renderer without a policy.
"""

from __future__ import annotations

import cv2
import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS

_K = KEYPOINT_INDEX
_SHIFT = 4
_ONE = 1 << _SHIFT

SKIN = (236, 188, 160)
SKIN_SHADE = (214, 160, 132)
SHIRT = (54, 110, 180)
SHIRT_SHADE = (40, 86, 146)
TROUSERS = (58, 58, 72)
HAIR = (70, 46, 34)


def rest_keypoints() -> np.ndarray:
    """The proxy agent's rest pose in the canonical image, (13, 2) pixels."""
    from puba_env.agent import ProxyAgent

    agent = ProxyAgent()
    return agent.keypoints(agent.rest_qpos())


def _pt(p: np.ndarray) -> tuple[int, int]:
    return int(round(float(p[0]) * _ONE)), int(round(float(p[1]) * _ONE))


def _poly(img: np.ndarray, pts: np.ndarray, color: tuple[int, int, int]) -> None:
    fixed = np.round(np.asarray(pts) * _ONE).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(img, [fixed], color, cv2.LINE_AA, _SHIFT)


def _limb(img: np.ndarray, a: np.ndarray, b: np.ndarray, half_width: float, color: tuple[int, int, int]) -> None:
    cv2.line(img, _pt(a), _pt(b), color, max(1, int(round(2 * half_width))), cv2.LINE_AA, _SHIFT)


def _ellipse(img, centre, axes, angle, color, thickness=-1, start=0, end=360) -> None:
    ax = (int(round(axes[0] * _ONE)), int(round(axes[1] * _ONE)))
    cv2.ellipse(img, _pt(centre), ax, float(angle), start, end, color, thickness, cv2.LINE_AA, _SHIFT)


def demo_person(size: int = 256, keypoints: np.ndarray | None = None,
                arm_colour: tuple[int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An illustrated person: (image (size, size, 3) uint8 RGB, keypoints (13, 2) in its pixels).

    ``keypoints`` are given in the canonical 256x256 space (default: the rest pose) and scaled
    by size / 256 with the picture. ``arm_colour`` paints sleeves, forearms and hands in one
    flat colour (a marker, to find every arm pixel in a rendered frame).
    """
    size = int(size)
    if size < 32:
        raise ValueError(f"size must be at least 32 px, got {size}")
    kp256 = rest_keypoints() if keypoints is None else np.asarray(keypoints, dtype=np.float64)
    if kp256.shape != (NUM_KEYPOINTS, 2) or not np.all(np.isfinite(kp256)):
        raise ValueError(f"keypoints must be finite with shape ({NUM_KEYPOINTS}, 2)")
    kp = kp256 * (size / 256.0)
    P = {name: kp[i] for name, i in _K.items()}

    # Backdrop: a soft vertical gradient, a lighter halo behind the person, a floor band.
    v = np.linspace(0.0, 1.0, size, dtype=np.float32)[:, None, None]
    top, bottom = np.array([196, 214, 232], np.float32), np.array([236, 226, 206], np.float32)
    img = (1 - v) * top + v * bottom
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    centre = P["spine"]
    halo = np.exp(-(((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * (0.35 * size) ** 2)))
    img = img + 18.0 * halo[..., None]
    img = np.clip(np.broadcast_to(img, (size, size, 3)), 0, 255).astype(np.uint8).copy()

    shoulder_w = float(np.linalg.norm(P["l_shoulder"] - P["r_shoulder"]))
    up = P["thorax"] - P["hip"]
    up = up / max(float(np.linalg.norm(up)), 1e-9)
    side = np.array([-up[1], up[0]])  # towards the person's left (image right) for a front view
    if side @ (P["l_shoulder"] - P["r_shoulder"]) < 0:
        side = -side

    # Trousers from the hips down to the bottom edge.
    hip_w = float(np.linalg.norm(P["l_hip"] - P["r_hip"]))
    lh = P["l_hip"] + side * 0.25 * hip_w
    rh = P["r_hip"] - side * 0.25 * hip_w
    _poly(img, np.array([rh + up * 4 * size / 256, lh + up * 4 * size / 256,
                         [lh[0] + 0.15 * hip_w, size + 2], [rh[0] - 0.15 * hip_w, size + 2]]), TROUSERS)

    # Shirt: shoulders to hips, slightly tapered, with a darker flank for shape.
    ls = P["l_shoulder"] + side * 0.12 * shoulder_w + up * 0.06 * shoulder_w
    rs = P["r_shoulder"] - side * 0.12 * shoulder_w + up * 0.06 * shoulder_w
    lw = P["l_hip"] + side * 0.22 * hip_w - up * 0.05 * shoulder_w
    rw = P["r_hip"] - side * 0.22 * hip_w - up * 0.05 * shoulder_w
    neck_l = P["thorax"] + side * 0.16 * shoulder_w + up * 0.08 * shoulder_w
    neck_r = P["thorax"] - side * 0.16 * shoulder_w + up * 0.08 * shoulder_w
    _poly(img, np.array([rs, neck_r, neck_l, ls, lw, rw]), SHIRT_SHADE)
    inner = 0.1 * shoulder_w
    _poly(img, np.array([rs + side * inner, neck_r, neck_l, ls - side * inner, lw - side * inner, rw + side * inner]), SHIRT)

    # Neck and head.
    _limb(img, P["thorax"], P["nose"], 0.11 * shoulder_w, SKIN_SHADE)
    head_len = float(np.linalg.norm(P["head"] - P["nose"]))
    hc = P["nose"] + 0.6 * (P["head"] - P["nose"])
    angle = float(np.degrees(np.arctan2(up[0], -up[1])))
    ax = (0.29 * shoulder_w, max(0.38 * shoulder_w, 1.0 * head_len))
    _ellipse(img, hc, ax, angle, SKIN)
    _ellipse(img, hc + up * 0.25 * ax[1], (ax[0] * 1.05, ax[1] * 0.85), angle, HAIR, -1, 180, 360)
    eye_y = hc + up * 0.08 * ax[1]
    for s in (-1, 1):
        _ellipse(img, eye_y + side * s * 0.38 * ax[0], (0.09 * ax[0], 0.11 * ax[0]), angle, (40, 30, 30))
    _ellipse(img, hc - up * 0.4 * ax[1], (0.3 * ax[0], 0.14 * ax[0]), angle, (170, 80, 80), max(1, size // 256), 0, 180)

    # Arms: sleeves over the upper arms, bare forearms, hands past the wrists. Half-widths stay
    # inside PhotoAnimator's default capsules (0.19 S and 0.15 S).
    sleeve, sleeve_shade = (SHIRT, SHIRT_SHADE) if arm_colour is None else (arm_colour, arm_colour)
    skin, skin_shade = (SKIN, SKIN_SHADE) if arm_colour is None else (arm_colour, arm_colour)
    for s in ("l", "r"):
        sh, el, wr = P[f"{s}_shoulder"], P[f"{s}_elbow"], P[f"{s}_wrist"]
        _limb(img, sh, el, 0.15 * shoulder_w, sleeve_shade)
        _limb(img, sh, sh + 0.85 * (el - sh), 0.13 * shoulder_w, sleeve)
        _limb(img, el, wr, 0.105 * shoulder_w, skin_shade)
        _limb(img, el, wr, 0.08 * shoulder_w, skin)
        d = wr - el
        d = d / max(float(np.linalg.norm(d)), 1e-9)
        hand = wr + d * 0.14 * shoulder_w
        hang = float(np.degrees(np.arctan2(d[1], d[0])))
        _ellipse(img, hand, (0.19 * shoulder_w, 0.11 * shoulder_w), hang, skin_shade)
        _ellipse(img, hand, (0.16 * shoulder_w, 0.085 * shoulder_w), hang, skin)
    return img, kp


def _rotate(p: np.ndarray, centre: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    d = p - centre
    return centre + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])


def demo_motion(start: np.ndarray, steps: int = 50) -> np.ndarray:
    """A scripted (T, 13, 2) sequence from pose ``start`` back to it: the right arm rises and
    waves, the left forearm bends, the torso sways and the head tilts. Any pixel space."""
    start = np.asarray(start, dtype=np.float64)
    if start.shape != (NUM_KEYPOINTS, 2):
        raise ValueError(f"start must have shape ({NUM_KEYPOINTS}, 2), got {start.shape}")
    steps = int(steps)
    if steps < 2:
        raise ValueError("steps must be at least 2")
    seq = np.repeat(start[None], steps, axis=0).copy()
    scale = float(np.linalg.norm(start[_K["l_shoulder"]] - start[_K["r_shoulder"]]))
    moving = ("thorax", "nose", "head", "l_shoulder", "r_shoulder", "l_elbow", "l_wrist", "r_elbow", "r_wrist")
    for t in range(steps):
        ph = t / (steps - 1)
        k = seq[t]
        sway = np.array([0.12 * scale * np.sin(2 * np.pi * ph), 0.0])
        k[_K["spine"]] += 0.5 * sway
        for name in moving:
            k[_K[name]] += sway
        for name in ("nose", "head"):
            k[_K[name]] = _rotate(k[_K[name]], k[_K["thorax"]], 0.15 * np.sin(2 * np.pi * ph))
        raise_angle = 2.2 * np.sin(np.pi * ph)
        for name in ("r_elbow", "r_wrist"):
            k[_K[name]] = _rotate(k[_K[name]], k[_K["r_shoulder"]], raise_angle)
        wave = 0.6 * np.sin(6 * np.pi * ph) * np.sin(np.pi * ph)
        k[_K["r_wrist"]] = _rotate(k[_K["r_wrist"]], k[_K["r_elbow"]], wave)
        k[_K["l_wrist"]] = _rotate(k[_K["l_wrist"]], k[_K["l_elbow"]], 1.5 * np.sin(np.pi * ph))
    return seq
