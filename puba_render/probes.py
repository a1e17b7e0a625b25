"""How the animated person holds still, lets go and reaches out of reach, measured the same
way by the tests and by `benchmarks/rest_starts.py`, `benchmarks/let_go_fall.py` and
`benchmarks/reach_anywhere.py`.

Every run simulates only (no photo is rendered) from a `BodyFit` of a photo, and returns the
person's keypoints in photo pixels, frame 0 being the photo's own. Distances are in
shoulder widths (`shoulder_width`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.animator import WRISTS, Animator, Segment
from puba_render.fit import BodyFit

FPS = 50
HEAD = (K["nose"], K["head"])


def shoulder_width(fit: BodyFit) -> float:
    """The person's shoulder width in photo px: the photo's own, for a person facing the
    camera; the proxy body's at the photo's scale for one seen from the side (whose shoulders
    lie less than half that apart in the photo)."""
    from puba_env.agent import shared_agent
    agent = shared_agent()
    rest = agent.keypoints(agent.rest_qpos())
    body = float(np.linalg.norm(rest[K["l_shoulder"]] - rest[K["r_shoulder"]])) / fit.mapping.scale_x
    photo = float(np.linalg.norm(fit.photo_keypoints[K["l_shoulder"]] - fit.photo_keypoints[K["r_shoulder"]]))
    return photo if photo >= 0.5 * body else body


def run(fit: BodyFit, plan: list[Segment], policy: Any, dynamics: str | None = None,
        **kw: Any) -> tuple[Animator, np.ndarray]:
    """The animator that ran ``plan`` from the photo's fitted pose, and the person's keypoints
    (T + 1, 13, 2) in photo px, unsmoothed."""
    anim = Animator(None, fit.photo_keypoints, plan, policy=policy, fit=fit, dynamics=dynamics,
                    smooth=False, **kw)
    try:
        canon = anim.simulate()
    finally:
        anim.close()
    return anim, anim.transfer.sequence(canon)


def hold(fit: BodyFit, policy: Any, dynamics: str | None = None, seconds: float = 10.0,
         hold_mode: str = "still") -> np.ndarray:
    """Keypoints (photo px) of a reach whose targets are the wrists' start: holding still."""
    steps = int(round(seconds * FPS))
    start = fit.photo_keypoints[list(WRISTS)].copy()
    return run(fit, [Segment("reach", steps, start)], policy, dynamics, hold=hold_mode)[1]


def let_go(fit: BodyFit, dynamics: str | None = None, relax: str = "arms",
           seconds: float = 3.0) -> np.ndarray:
    """Keypoints (photo px) of the photo's person let go (no policy is asked)."""
    steps = int(round(seconds * FPS))
    return run(fit, [Segment("passive", steps, relax=relax)], None, dynamics)[1]


def reach(fit: BodyFit, targets: np.ndarray, policy: Any, dynamics: str | None = None,
          seconds: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A reach for wrist ``targets`` (2, 2) photo px, reachable or not: the keypoints (photo
    px), the targets the wrists went for at the end (the nearest reachable ones, photo px),
    and how far (canonical px) each of the proxy body's wrists ended from its own."""
    steps = int(round(seconds * FPS))
    anim, traj = run(fit, [Segment("reach", steps, np.asarray(targets, np.float64))], policy,
                     dynamics)
    miss = np.linalg.norm(anim.canonical[-1][list(WRISTS)] - anim.current_targets, axis=1)
    return traj, anim.to_photo_targets(anim.current_targets), miss


def largest_motion(traj: np.ndarray, keypoints: tuple[int, ...] | None = None) -> float:
    """The largest distance (photo px) of any keypoint (of ``keypoints``) from frame 0."""
    d = np.linalg.norm(np.asarray(traj) - np.asarray(traj)[:1], axis=2)
    return float((d if keypoints is None else d[:, list(keypoints)]).max())


def first_step(traj: np.ndarray) -> float:
    """The largest keypoint motion (photo px) of the first step."""
    return float(np.linalg.norm(traj[1] - traj[0], axis=1).max())


def pointing_error_deg(traj: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Per arm (right, left): the angle (degrees) at the last frame between the shoulder-to-
    wrist direction and the shoulder-to-target one: how far off the arm points."""
    x = np.asarray(traj)[-1]
    out = []
    for w, (s, wr) in enumerate(((K["r_shoulder"], K["r_wrist"]), (K["l_shoulder"], K["l_wrist"]))):
        u, v = x[wr] - x[s], np.asarray(targets, np.float64)[w] - x[s]
        c = np.dot(u, v) / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-9)
        out.append(float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))))
    return np.array(out)


__all__ = ["shoulder_width", "run", "hold", "let_go", "reach", "largest_motion", "first_step",
           "pointing_error_deg", "HEAD", "FPS"]
