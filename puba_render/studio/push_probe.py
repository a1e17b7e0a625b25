"""The studio's push let go, stepped without a clock: how far the person is pushed and
whether it comes back, on each panel.

A push held in the browser and let go is what users do most with the studio, and the
learned model's answer to it is where it has been furthest from physics. This replays the
browser test's push on a `StudioSession` with the learned and MuJoCo panels side by side,
so the test, `benchmarks/studio_push.py` and anyone trying a new model measure the same
thing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX
from puba_render.studio.session import FPS, StudioSession, demo_photo

#: The push of the browser test: 80 photo px to the right from the thorax, built up over
#: 4 steps and held for 0.8 s, then let go and watched for 2 s (steps at the studio's FPS).
PUSH_PX = 80.0
HOLD_STEPS = int(0.8 * FPS)
AFTER_STEPS = 2 * FPS
SETTLE_STEPS = 15


def push_and_let_go(policy: Any, model_path: str | Path | None = None, size: int = 512
                    ) -> dict[str, tuple[float, np.ndarray]]:
    """The push on the built-in person, both panels: per dynamics ("learned", "mujoco") the
    push's peak thorax offset (photo px) and the thorax offsets of the `AFTER_STEPS` steps
    after the release, from where the thorax stood before the push."""
    img, pts = demo_photo(size)
    s = StudioSession(img, pts, policy, model_path=model_path)
    try:
        s.set_side_by_side(True)
        th = KEYPOINT_INDEX["thorax"]
        for _ in range(SETTLE_STEPS):
            s.step()
        rest = {d: s.keypoints(d)[th].copy() for d in s.animators}
        off: dict[str, list[float]] = {d: [] for d in s.animators}
        s.start_push(rest["learned"])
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


__all__ = ["push_and_let_go", "recovers", "PUSH_PX", "HOLD_STEPS", "AFTER_STEPS"]
