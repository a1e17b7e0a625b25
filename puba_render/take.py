"""A take: a plan played from the photo's pose, the pushes it met, and the file that keeps it.

The studio makes takes from paths drawn on the photo (the Track policy follows them) and from
chained reach targets; `puba-animate PHOTO --track FILE` replays the file exactly. The file is
the `--track` format (JSON, wrist targets (T + 1, 2, 2) photo px under ``"trajectory"``: step,
right/left wrist, x/y) that is also a puba-13 keypoint file (the photo's keypoints, so no
``--keypoints`` is needed), plus an optional ``"take"`` object that says how the steps split into
segments, which dynamics ran, and the push torques of every pushed step. A reader that knows
only the trajectory tracks it as one path.

`resample_path` turns a pointer stroke (points with times) into one target per policy step
(50 a second): as fast as it was drawn, scaled by a speed factor, and never faster than a hand
moves (`MAX_HAND_SPEED`), so a flick becomes a quick but followable path.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from puba_env.envs.core import Push
from puba_env.skeleton import KEYPOINT_NAMES, NUM_KEYPOINTS
from puba_render.pose_io import PUBA_FORMAT

FPS = 50
#: A take (and so a path) lasts at most a minute: what the studio's timeline keeps.
MAX_TAKE_STEPS = 60 * FPS
#: Points a drawn stroke may hold (a minute of pointer events at 80 a second, and some).
MAX_PATH_POINTS = 6000
#: A stroke whose points all lie within this many photo px of its first is no path: a click.
MIN_PATH_PX = 2.0
#: The fastest a drawn path moves a wrist: shoulder widths per second (about 2 m/s, a brisk
#: wave); faster drawing is slowed to it, so the hand can follow.
MAX_HAND_SPEED = 5.0
TAKE_VERSION = 1


def resample_path(points: np.ndarray, start: np.ndarray | None = None, speed: float = 1.0,
                  max_speed_px: float | None = None,
                  max_steps: int = MAX_TAKE_STEPS) -> np.ndarray | None:
    """A stroke's points (N, 3) photo px and milliseconds (x, y, t), or (N, 2) without times
    (then drawn at ``max_speed_px`` / 2), to one point per policy step (n + 1, 2), starting at
    ``start`` (the hand) when given; None for a stroke with no length (all its points within
    `MIN_PATH_PX` of its first).

    ``speed`` scales the drawn speed (2: twice as fast); ``max_speed_px`` (photo px per second)
    caps it; times that go backwards are taken as no time at all. At most ``max_steps`` steps:
    a longer stroke is cut there."""
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or len(p) < 1:
        raise ValueError(f"a path is a list of [x, y, t] points, got shape {p.shape}")
    if len(p) > MAX_PATH_POINTS:
        raise ValueError(f"a path holds at most {MAX_PATH_POINTS} points, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise ValueError("a path's points must be finite numbers")
    if not np.isfinite(speed) or speed <= 0:
        raise ValueError(f"speed must be positive, got {speed}")
    xy = p[:, :2]
    if p.shape[1] == 3:
        t = np.maximum.accumulate(p[:, 2] - p[0, 2]) / 1000.0 / speed
    else:
        if max_speed_px is None:
            raise ValueError("a path without times needs max_speed_px")
        t = np.zeros(len(p))  # each piece then takes what the speed cap allows
    if np.abs(xy - xy[0]).max() < MIN_PATH_PX:  # a click, wherever it was: no path
        return None
    if start is not None:
        xy = np.concatenate([np.asarray(start, np.float64).reshape(1, 2), xy])
        t = np.concatenate([[0.0], t])
    dt = np.diff(t)
    if max_speed_px is not None:
        length = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        cap = max_speed_px if p.shape[1] == 3 else 0.5 * max_speed_px
        dt = np.maximum(dt, length / cap)
    clock = np.concatenate([[0.0], np.cumsum(dt)])
    whole = max(1, round(clock[-1] * FPS))
    if whole <= max_steps:  # the stroke stretched (or shrunk) by under half a step to whole steps
        n, when = whole, np.linspace(0.0, clock[-1], whole + 1)
    else:  # cut at max_steps
        n, when = max_steps, np.arange(max_steps + 1) / FPS
    if clock[-1] <= 0.0:  # all at one instant (no times and no cap): evenly spread
        clock = np.linspace(0.0, 1.0, len(xy))
        when = np.linspace(0.0, 1.0, n + 1)
    # np.interp wants increasing times: points drawn at one instant keep the last of them.
    keep = np.concatenate([np.diff(clock) > 0, [True]])
    c, q = clock[keep], xy[keep]
    if len(c) == 1:
        c, q = np.r_[0.0, c], np.r_[xy[:1], q]
    out = np.stack([np.interp(when, c, q[:, 0]), np.interp(when, c, q[:, 1])], axis=1)
    out[0] = xy[0]
    return out


@dataclass
class SegmentSpec:
    """One segment of a take: ``kind`` "track" or "reach", for ``steps`` steps."""

    kind: str
    steps: int


@dataclass
class Take:
    """What a take's file holds (photo px): the person's keypoints (13, 2; NaN rows missing)
    and confidence, the photo's size, the wrist targets (T + 1, 2, 2), the segments, the
    dynamics and seed, and the push torques (N·m per DoF) of the pushed steps."""

    keypoints: np.ndarray
    image_size: tuple[int, int]
    trajectory: np.ndarray
    segments: list[SegmentSpec]
    dynamics: str
    confidence: np.ndarray | None = None
    seed: int = 0
    pushes: dict[int, np.ndarray] = field(default_factory=dict)
    dofs: Sequence[str] = ()

    @property
    def steps(self) -> int:
        return sum(s.steps for s in self.segments)

    def to_json(self) -> dict[str, Any]:
        kp = [None if not np.all(np.isfinite(r)) else [float(r[0]), float(r[1])] for r in self.keypoints]
        data: dict[str, Any] = {
            "format": PUBA_FORMAT, "names": list(KEYPOINT_NAMES),
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "keypoints": kp, "fps": FPS,
            # Full precision: the replay must aim at the very targets the take aimed at.
            "trajectory": np.asarray(self.trajectory, np.float64).tolist(),
            "take": {"version": TAKE_VERSION, "dynamics": self.dynamics, "seed": int(self.seed),
                     "segments": [{"kind": s.kind, "steps": int(s.steps)} for s in self.segments],
                     "dofs": list(self.dofs),
                     "pushes": [{"start": int(t), "torques": np.asarray(v, np.float64).tolist()}
                                for t, v in sorted(self.pushes.items())]},
        }
        if self.confidence is not None:
            data["confidence"] = [float(c) for c in self.confidence]
        return data

    def plan(self) -> list:
        """The `puba_render.animator.Segment`s this take plays."""
        from puba_render.animator import Segment
        out, a = [], 0
        for i, s in enumerate(self.segments):
            if s.kind == "track":
                out.append(Segment("track", s.steps, self.trajectory[a:a + s.steps + 1], label="track"))
            else:
                out.append(Segment("reach", s.steps, self.trajectory[a + s.steps],
                                   label="reach" if i == 0 else f"reach {i + 1}"))
            a += s.steps
        return out

    def push_list(self) -> list[Push]:
        """The pushes, one per pushed step, as the envs take them."""
        out = []
        for t, v in sorted(self.pushes.items()):
            torques = {name: float(tau) for name, tau in zip(self.dofs, v) if tau != 0.0}
            # A held push of zero torque still counts as pushed (the body is not left to settle).
            out.append(Push(torques or {self.dofs[0]: 0.0}, int(t), int(t) + 1))
        return out


def read_take(data: Any, where: str = "the trajectory file") -> Take | None:
    """The take in a parsed `--track` JSON (None when it holds only a trajectory); ValueError
    naming what is wrong."""
    if not isinstance(data, dict) or "take" not in data:
        return None
    info = data["take"]
    if not isinstance(info, dict):
        raise ValueError(f"{where}: 'take' must be an object")
    traj = np.asarray(data.get("trajectory"), np.float64)
    try:
        segs = [SegmentSpec(str(s["kind"]), int(s["steps"])) for s in info.get("segments", [])]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{where}: take segments are {{'kind': 'track'|'reach', 'steps': n}}") from None
    if not segs or any(s.kind not in ("track", "reach") or s.steps < 1 for s in segs):
        raise ValueError(f"{where}: a take needs segments of kind track or reach, of at least one step")
    total = sum(s.steps for s in segs)
    if traj.ndim != 3 or traj.shape[1:] != (2, 2) or len(traj) != total + 1:
        raise ValueError(f"{where}: a take of {total} steps has a trajectory of shape ({total + 1}, 2, 2), "
                         f"got {traj.shape}")
    dofs = [str(d) for d in info.get("dofs", [])]
    pushes: dict[int, np.ndarray] = {}
    for p in info.get("pushes", []):
        try:
            t, v = int(p["start"]), np.asarray(p["torques"], np.float64)
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{where}: take pushes are {{'start': step, 'torques': [...]}}") from None
        if not 0 <= t < total or v.shape != (len(dofs),) or not np.all(np.isfinite(v)):
            raise ValueError(f"{where}: a push at step {t} needs {len(dofs)} finite torques within "
                             f"the take's {total} steps")
        pushes[t] = v
    kp = np.asarray([[np.nan, np.nan] if r is None else r for r in data.get("keypoints", [])], np.float64)
    size = data.get("image_size") or (0, 0)
    conf = data.get("confidence")
    return Take(kp.reshape(-1, 2) if kp.size else np.full((NUM_KEYPOINTS, 2), np.nan),
                (int(size[0]), int(size[1])), traj, segs, str(info.get("dynamics", "")),
                None if conf is None else np.asarray(conf, np.float64), int(info.get("seed", 0)),
                pushes, dofs)


def save_take(path: str | Path, take: Take) -> Path:
    """Write a take's `--track` file (atomically)."""
    import os
    path = Path(path)
    tmp = path.with_name(f".{path.name}.part")
    try:
        tmp.write_text(json.dumps(take.to_json()) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


__all__ = ["Take", "SegmentSpec", "resample_path", "read_take", "save_take", "MAX_TAKE_STEPS",
           "MAX_PATH_POINTS", "MAX_HAND_SPEED", "MIN_PATH_PX"]
