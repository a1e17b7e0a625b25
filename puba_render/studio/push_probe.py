"""The studio's pushes, stepped without a clock: how far the person is pushed and whether it
comes back, on each panel.

A push held in the browser and let go is what users do most with the studio, and the
learned model's answer to it is where it has been furthest from physics. `push_and_let_go`
replays the browser test's push on a `StudioSession` with the learned and MuJoCo panels side
by side, and `drag` any drag of any pushable keypoint on any photo, so the tests,
`benchmarks/studio_push.py` and anyone trying a new model measure the same thing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX
from puba_render.probes import shoulder_width
from puba_render.studio.session import FPS, StudioSession, demo_photo

#: The push of the browser test: 80 photo px to the right from the thorax, built up over
#: 4 steps and held for 0.8 s, then let go and watched for 2 s (steps at the studio's FPS).
PUSH_PX = 80.0
HOLD_STEPS = int(0.8 * FPS)
AFTER_STEPS = 2 * FPS
SETTLE_STEPS = 15


def push_and_let_go(policy: Any, model_path: str | Path | None = None, size: int = 512
                    ) -> dict[str, tuple[float, np.ndarray]]:
    """The push on the built-in person, both panels: per dynamics (the studio's world, "mujoco") the
    push's peak thorax offset (photo px) and the thorax offsets of the `AFTER_STEPS` steps
    after the release, from where the thorax stood before the push."""
    img, pts = demo_photo(size)
    s = StudioSession(img, pts, policy, model_path=model_path, render=False)
    try:
        s.set_side_by_side(True)
        th = KEYPOINT_INDEX["thorax"]
        for _ in range(SETTLE_STEPS):
            s.step()
        rest = {d: s.keypoints(d)[th].copy() for d in s.animators}
        off: dict[str, list[float]] = {d: [] for d in s.animators}
        s.start_push(rest[s.world])
        for i in range(HOLD_STEPS + AFTER_STEPS):
            if i < HOLD_STEPS:
                s.drag_push([PUSH_PX * min(1.0, (i + 1) / 4), 0.0])
            elif i == HOLD_STEPS:
                s.end_push()
            s.step()
            for d in s.animators:
                off[d].append(float(np.linalg.norm(s.keypoints(d)[th] - rest[d])))
    finally:
        s.close()
    return {d: (max(o[:HOLD_STEPS]), np.asarray(o[HOLD_STEPS:])) for d, o in off.items()}


def recovers(peak: float, after: np.ndarray) -> bool:
    """Back within half the push's reach in a second, and still within a quarter of it over
    the last 10 steps (a person that comes back and drifts off again does not)."""
    return bool(after[:FPS].min() < 0.5 * peak and after[-10:].max() < 0.25 * peak)


@dataclass
class Drag:
    """One panel's answer to a drag of ``d`` photo px: the pushed keypoint's distance from its
    place before the push at every step (``offsets``, photo px; the release after
    ``hold_steps``), the largest while held (``peak``), how long after the release it took to
    come back within ``BACK_SHARE`` shoulder widths and stay there (``back_s``, inf if it did
    not), whether the pushed keypoint stayed in the photo, the neck's largest stretch (nose to
    thorax over its length at rest), how far (shoulder widths) the wrists moved against their
    shoulders in the trunk's frame (the arms' posture: a trunk that leans carries the arms
    with it) and how far they were from where they started at the end."""

    d: float
    offsets: np.ndarray
    hold_steps: int
    peak: float
    back_s: float
    in_frame: bool
    neck_stretch: float
    arm_shift: float
    wrists_end: float

    @property
    def ratio(self) -> float:
        return self.peak / self.d


#: "Back": within this share of a shoulder width of where the pushed keypoint was.
BACK_SHARE = 0.1


def drag(photo: np.ndarray, keypoints: np.ndarray, policy: Any, keypoint: str, vector,
         confidence: np.ndarray | None = None, hold_steps: int = HOLD_STEPS,
         after_steps: int = AFTER_STEPS, model_path: str | Path | None = None,
         settle_steps: int = 5) -> dict[str, Drag]:
    """Grab ``keypoint`` of the person in ``photo`` (its fitted keypoints, photo px) and drag
    it by ``vector`` (photo px; built up over 4 steps) for ``hold_steps``, then let go and
    watch ``after_steps``: per panel (the studio's world, "mujoco") a `Drag`."""
    k = KEYPOINT_INDEX[keypoint]
    vec = np.asarray(vector, np.float64).reshape(2)
    s = StudioSession(photo, keypoints, policy, confidence, model_path=model_path, render=False)
    try:
        s.set_side_by_side(True)
        for _ in range(settle_steps):
            s.step()
        rest = {d: s.keypoints(d).copy() for d in s.animators}
        s.start_push(rest[s.world][k])
        if s.push.keypoint != keypoint:
            raise ValueError(f"{keypoint!r} is not a keypoint a push grabs ({s.push.keypoint!r} "
                             f"is nearest)")
        arms = [(KEYPOINT_INDEX["r_wrist"], KEYPOINT_INDEX["r_shoulder"]),
                (KEYPOINT_INDEX["l_wrist"], KEYPOINT_INDEX["l_shoulder"])]
        nose, thorax, spine = (KEYPOINT_INDEX[n] for n in ("nose", "thorax", "spine"))
        seen: dict[str, list[np.ndarray]] = {d: [] for d in s.animators}
        for i in range(hold_steps + after_steps):
            if i < hold_steps:
                s.drag_push(vec * min(1.0, (i + 1) / 4))
            elif i == hold_steps:
                s.end_push()
            s.step()
            for d in s.animators:
                seen[d].append(s.keypoints(d))
        width = shoulder_width(s.fit)
        out = {}
        for d, xs in seen.items():
            xs = np.asarray(xs)
            r = rest[d]
            off = np.linalg.norm(xs[:, k] - r[k], axis=1)
            after = off[hold_steps:]
            out_of = np.nonzero(after > BACK_SHARE * width)[0]
            back = 0.0 if out_of.size == 0 else ((out_of[-1] + 1) / FPS
                                                 if out_of[-1] + 1 < len(after) else np.inf)
            neck0 = np.linalg.norm(r[nose] - r[thorax])
            # The trunk's turn in the image (spine to thorax), to see the arms in its frame.
            trunk = xs[:, thorax] - xs[:, spine]
            turn = np.arctan2(trunk[:, 1], trunk[:, 0]) - np.arctan2(*(r[thorax] - r[spine])[::-1])
            c, sn = np.cos(-turn), np.sin(-turn)
            shift = 0.0
            for w, sh in arms:
                v = xs[:, w] - xs[:, sh]
                v = np.stack([c * v[:, 0] - sn * v[:, 1], sn * v[:, 0] + c * v[:, 1]], axis=1)
                shift = max(shift, float(np.linalg.norm(v - (r[w] - r[sh]), axis=1).max()))
            wr = [w for w, _ in arms]
            out[d] = Drag(d=float(np.linalg.norm(vec)), offsets=off, hold_steps=hold_steps,
                          peak=float(off[:hold_steps].max()), back_s=float(back),
                          in_frame=bool(np.all((xs[:, k] >= 0) & (xs[:, k] <= [s.width - 1, s.height - 1]))),
                          neck_stretch=float((np.linalg.norm(xs[:, nose] - xs[:, thorax], axis=1)
                                              / neck0).max()),
                          arm_shift=shift / width,
                          wrists_end=float(np.linalg.norm(xs[-1, wr] - r[wr], axis=1).max()) / width)
    finally:
        s.close()
    return out


__all__ = ["push_and_let_go", "recovers", "drag", "Drag", "BACK_SHARE", "PUSH_PX",
           "HOLD_STEPS", "AFTER_STEPS"]
