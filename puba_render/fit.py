"""Fit the proxy body to a photo's keypoints, so that animation starts in the model's world.

The dynamics model and the policies only know poses the single proxy body can take. A photo's
keypoints mapped into the canonical image keep the photo's proportions (a long neck, narrow
shoulders seen from the side, hips below the frame), and the model "corrects" them in its first
step. So the photo is explained instead by a pose of the proxy body: a uniform scale and a
translation take photo pixels to canonical pixels, and 2D inverse kinematics (the solver the
MuJoCo backend uses at reset, with the rest pose as depth prior) finds the joint angles whose
projection matches the mapped keypoints. The two are refined in turn. Missing or low-confidence
joints get no weight, so a portrait cropped above the hips is fitted from its torso, head and
arms, and the hips the fit implies (outside the frame) fill them in. The dynamics then start
from the fitted pose's own canonical keypoints, which the model knows.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, KEYPOINT_NAMES, NUM_KEYPOINTS, PARENTS
from puba_render.mapping import PoseMapping

_K = KEYPOINT_INDEX
#: Joints that fix the photo-to-canonical scale best: they barely depend on the arm pose.
_TORSO = tuple(_K[n] for n in ("hip", "r_hip", "l_hip", "spine", "thorax", "nose", "head",
                               "l_shoulder", "r_shoulder"))
_FIXED = (0, 1, 2)  # the pelvis and hips never move: the IK has nothing to fit there


@dataclass(frozen=True)
class BodyFit:
    """The proxy body fitted to a photo.

    ``photo_keypoints`` are the photo's keypoints with every missing joint filled from the
    fitted body (attached to its parent as the fitted body's bone is, scaled to the photo);
    ``given`` says which joints the photo had. ``canonical`` are the fitted pose's keypoints in
    the canonical image (the dynamics' start), ``qpos`` its joint angles, ``mapping`` the uniform
    scale and translation from photo to canonical pixels, ``residual_px`` the mean distance, in
    canonical pixels, between the mapped photo joints and the fitted ones.
    """

    photo_keypoints: np.ndarray  # (13, 2) photo px
    given: np.ndarray  # (13,) bool
    canonical: np.ndarray  # (13, 2) canonical px
    qpos: np.ndarray  # (14,) rad
    mapping: PoseMapping
    residual_px: float
    depth: np.ndarray  # (13,) metres from the camera of the fitted pose's keypoints


def identity_fit(canonical: np.ndarray) -> BodyFit:
    """A `BodyFit` that takes canonical keypoints (13, 2) as they are (identity map), for
    simulating from a canonical start; its joint angles are the keypoints lifted by 2D IK,
    as the envs lift a start given only as keypoints."""
    kp = np.asarray(canonical, np.float64)
    if kp.shape != (NUM_KEYPOINTS, 2) or not np.all(np.isfinite(kp)):
        raise ValueError(f"canonical keypoints must be finite with shape ({NUM_KEYPOINTS}, 2)")
    agent, ik = _solver()
    q = ik.solve_2d(kp).qpos
    return BodyFit(photo_keypoints=kp.copy(), given=np.ones(NUM_KEYPOINTS, bool), canonical=kp.copy(),
                   qpos=q, mapping=PoseMapping.identity(), residual_px=0.0,
                   depth=agent.camera.depth(agent.landmarks(q)))


@lru_cache(maxsize=1)
def _solver():
    from puba_env.agent import ProxyAgent
    from puba_env.ik import InverseKinematics
    agent = ProxyAgent()
    return agent, InverseKinematics(agent)


def _uniform_fit(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> PoseMapping:
    """Least-squares dst ≈ s * src + t with one scale s for both axes."""
    wsum = w.sum()
    ms = (w[:, None] * src).sum(0) / wsum
    md = (w[:, None] * dst).sum(0) / wsum
    cs, cd = src - ms, dst - md
    var = float((w[:, None] * cs ** 2).sum())
    if var <= 1e-9:
        raise ValueError("the photo's keypoints all coincide; cannot fit a body to them")
    s = float((w[:, None] * cs * cd).sum()) / var
    if s <= 0:
        raise ValueError("the photo's pose looks upside down or mirrored relative to the body "
                         "(are left and right swapped?)")
    t = md - s * ms
    return PoseMapping(s, s, float(t[0]), float(t[1]))


def fit_body(keypoints: np.ndarray, confidence: np.ndarray | None = None,
             min_confidence: float = 0.3, iterations: int = 4, restarts: int = 8,
             depth_weight: float = 0.3) -> BodyFit:
    """Fit the proxy body to photo keypoints (13, 2); NaN rows or ``confidence`` (13,) below
    ``min_confidence`` mark missing joints. Needs the thorax or both shoulders, and at least
    four usable joints in all.

    Besides the rest pose as joint-angle prior, ``depth_weight`` pulls the torso's and head's
    depths towards their rest depths (0 turns it off): without it, a frontal portrait whose
    shoulders look narrower than the proxy's is explained by twisting the waist by 40 degrees,
    a pose that then falls sideways. At 0.3 the astronaut portrait of scikit-image is fitted
    untwisted (residual 1.9 px instead of 0.7) while a profile keeps its twist.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape != (NUM_KEYPOINTS, 2):
        raise ValueError(f"keypoints must have shape ({NUM_KEYPOINTS}, 2), got {kp.shape}")
    conf = np.ones(NUM_KEYPOINTS) if confidence is None else np.asarray(confidence, np.float64)
    if conf.shape != (NUM_KEYPOINTS,):
        raise ValueError(f"confidence must have shape ({NUM_KEYPOINTS},), got {conf.shape}")
    given = np.all(np.isfinite(kp), axis=1) & (np.nan_to_num(conf, nan=0.0) >= min_confidence)
    if not (given[_K["thorax"]] or (given[_K["l_shoulder"]] and given[_K["r_shoulder"]])):
        raise ValueError("the photo's keypoints need the thorax or both shoulders")
    if given.sum() < 4:
        missing = [KEYPOINT_NAMES[i] for i in range(NUM_KEYPOINTS) if not given[i]]
        raise ValueError(f"too few usable keypoints to fit a body (missing: {', '.join(missing)})")
    w = np.where(given, np.clip(np.nan_to_num(conf), 0.0, 1.0), 0.0)
    w = np.where(given, np.maximum(w, 0.05), 0.0)
    src = np.where(given[:, None], kp, 0.0)

    agent, ik = _solver()
    q = agent.rest_qpos()
    rest = agent.keypoints(q)
    torso_w = w.copy()
    torso_w[[i for i in range(NUM_KEYPOINTS) if i not in _TORSO]] = 0.0
    mapping = _uniform_fit(src, rest, torso_w if np.count_nonzero(torso_w) >= 2 else w)
    ik_w = w.copy()
    ik_w[list(_FIXED)] = 0.0
    # Photos are mostly taken from the front, as the canonical camera sees the body: the torso's
    # rest depths (shoulders level with each other) are a soft prior against twisting it.
    depth_prior = np.full(NUM_KEYPOINTS, np.nan)
    torso_depth = agent.camera.depth(agent.landmarks(agent.rest_qpos()))
    for n in ("thorax", "l_shoulder", "r_shoulder", "nose", "head"):
        depth_prior[_K[n]] = torso_depth[_K[n]]
    for it in range(max(1, int(iterations))):
        target = np.where(given[:, None], mapping.to_canonical(src), np.nan)
        q = ik.solve_2d(target, q_init=q, q_prior=agent.rest_qpos(), weights=ik_w,
                        depths=depth_prior if depth_weight > 0 else None,
                        depth_weight=depth_weight, restarts=restarts if it == 0 else 0).qpos
        fitted = agent.keypoints(q)
        mapping = _uniform_fit(src, fitted, w)
    fitted = agent.keypoints(q)
    mapped = mapping.to_canonical(src)
    residual = float(np.sum(np.linalg.norm(mapped - fitted, axis=1) * w) / w.sum())

    filled = kp.copy()
    s = mapping.scale_x
    for c in _tree_order():
        if given[c]:
            continue
        p = PARENTS[c]
        if p < 0 or not np.all(np.isfinite(filled[p])):
            filled[c] = mapping.to_photo(fitted[c])
        else:
            filled[c] = filled[p] + (fitted[c] - fitted[p]) / s
    if not given[_K["hip"]] and given[_K["r_hip"]] and given[_K["l_hip"]]:
        filled[_K["hip"]] = 0.5 * (kp[_K["r_hip"]] + kp[_K["l_hip"]])
    depth = agent.camera.depth(agent.landmarks(q))
    return BodyFit(photo_keypoints=filled, given=given, canonical=fitted, qpos=q,
                   mapping=mapping, residual_px=residual, depth=depth)


@lru_cache(maxsize=1)
def _tree_order() -> tuple[int, ...]:
    """Keypoints ordered so that every parent comes before its children."""
    order: list[int] = []
    pending = list(range(NUM_KEYPOINTS))
    while pending:
        for i in list(pending):
            if PARENTS[i] < 0 or PARENTS[i] in order:
                order.append(i)
                pending.remove(i)
    return tuple(order)


def tree_order() -> tuple[int, ...]:
    """Keypoint indices, parents before children (the root first)."""
    return _tree_order()
