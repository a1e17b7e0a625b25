"""Canonical keypoint rollouts from the policies and the envs: reach, track, push, go limp.

`run_task` is the canonical-space front end of `puba_render.animator.Animator` (which does the
stepping for photos as well): from canonical start keypoints, a goal-conditioned policy drives
the dynamics towards wrist targets or along trajectories, pushes are added to its torque, and
from `passive_from` on the person is let go (the arms relax, the trunk and neck keep their
posture: `puba_render.animator`). `parse_push` reads the command line's push specification.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from puba_env.envs.core import Push
from puba_render.animator import ANIMATION_POLICY, ENV_IDS, WRISTS, Animator, Segment, load_policy

__all__ = ["Rollout", "load_policy", "parse_push", "run_task", "ENV_IDS"]


@dataclass
class Rollout:
    """A canonical keypoint sequence and what drove it."""

    keypoints: np.ndarray  # (T + 1, 13, 2) canonical px, index 0 = start
    targets: np.ndarray  # (2, 2) reach targets or (T + 1, 2, 2) trajectory, canonical px
    task: str
    push_torque: np.ndarray  # (T + 1, 14) N·m applied in the step leading to each frame
    task_error_px: np.ndarray  # (T + 1,)
    passive_from: int | None = None
    labels: list[str] = field(default_factory=list)


def parse_push(spec: str) -> Push:
    """`"joint=waist_lateral,start=20,end=30,torque=150"` → Push (torque in N·m, steps)."""
    fields: dict[str, str] = {}
    for part in spec.split(","):
        if "=" not in part:
            raise ValueError(f"--push {spec!r}: expected key=value pairs separated by commas")
        k, v = part.split("=", 1)
        fields[k.strip()] = v.strip()
    unknown = set(fields) - {"joint", "start", "end", "torque"}
    missing = {"joint", "start", "end", "torque"} - set(fields)
    if unknown or missing:
        raise ValueError(f"--push {spec!r}: needs joint, start, end, torque"
                         + (f"; unknown {sorted(unknown)}" if unknown else ""))
    try:
        push = Push({fields["joint"]: float(fields["torque"])}, int(fields["start"]),
                    int(fields["end"]))
    except ValueError as exc:
        raise ValueError(f"--push {spec!r}: {exc}") from None
    if not np.isfinite(push.torques[fields["joint"]]):
        raise ValueError(f"--push {spec!r}: torque must be finite")
    if push.start < 0 or push.end < push.start:
        raise ValueError(f"--push {spec!r}: needs 0 <= start <= end")
    return push


def run_task(start: np.ndarray, task: str, targets: np.ndarray | None = None,
             steps: int = 50, pushes: Sequence[Push] = (), passive_from: int | None = None,
             policy: Any = None, model_path: str | Path | None = None, seed: int = 0
             ) -> Rollout:
    """Roll out `steps` steps from canonical keypoints `start` (13, 2).

    `targets`: Reach (2, 2) wrist targets, Track (steps or steps + 1, 2, 2) trajectory, both in
    canonical pixels (None: keep the wrists where they start). From step `passive_from` on the
    person is let go: the arms relax (zero torque, faded in over 0.2 s) while the trunk and
    neck keep their posture. Letting go after a controlled phase restarts the
    dynamics from the pose reached, at rest: a held arm is released with no velocity, and the
    learned model's memory of the control phase would otherwise damp the fall
    (`benchmarks/let_go_fall.py`). Episodes longer than the policies' 50-step horizon are
    re-planned every 50 steps. `policy` defaults to the shipped one for the task.
    """
    from puba_render.fit import identity_fit
    if task not in ENV_IDS:
        raise ValueError(f"task must be 'reach' or 'track', got {task!r}")
    steps = int(steps)
    tr = None if targets is None else np.asarray(targets, np.float64)
    if task == "track" and tr is not None and len(tr) == steps:
        tr = np.concatenate([np.asarray(start, np.float64)[list(WRISTS)][None], tr])
    cut = steps if passive_from is None or passive_from >= steps else max(0, int(passive_from))
    plan = []
    if cut > 0:
        plan.append(Segment(task, cut, None if tr is None else (tr[:cut + 1] if task == "track" else tr)))
    if cut < steps:
        plan.append(Segment("passive", steps - cut))
    anim = Animator(None, start, plan, fit=identity_fit(start), pushes=pushes,
                    policy=ANIMATION_POLICY if policy is None else policy, model_path=model_path,
                    seed=seed, smooth=False)
    try:
        kps = anim.simulate()
    finally:
        anim.close()
    if task == "reach":
        full = tr if tr is not None else np.asarray(start, np.float64)[list(WRISTS)]
    else:
        full = tr if tr is not None else np.repeat(kps[:1, list(WRISTS)], steps + 1, axis=0)
        if len(full) < steps + 1:
            full = np.concatenate([full, np.repeat(full[-1:], steps + 1 - len(full), 0)])
    return Rollout(keypoints=kps, targets=full, task=task, push_torque=anim.push_torque,
                   task_error_px=anim.task_error_px, passive_from=passive_from)
