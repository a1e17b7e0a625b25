"""One person being played with live: an `Animator` steered by a pointer, 50 steps a second.

The browser studio (`puba_render.studio.server`) gives every tab one `StudioSession`. A
session holds a `LiveAnimator` (the learned model; a second one on MuJoCo physics when shown
side by side) with a single endless reach segment whose wrist targets follow the pointer. The
targets are written into the running episode at every step, so the policy re-plans at once
instead of at the next 50-step episode. A push is `puba_env.wrappers.ImageSpacePush` on the
animator's env: the drag vector, as a force on the grabbed keypoint, turned into joint torques
through the proxy body. Everything here is plain, thread-free Python; the server runs it in a
worker thread.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_env.skeleton import KEYPOINT_NAMES
from puba_env.wrappers import ImageSpacePush
from puba_render.animator import WRISTS, Animator, Segment
from puba_render.fit import fit_body
from puba_render.photo import PhotoAnimator

FPS = 50
ENDLESS = 10**12  # steps of the one live segment: it never ends by itself
#: Newtons per canonical pixel of push drag, and the largest push force. A drag across the
#: chest (about 60 canonical px) pushes with 480 N, enough to bend the trunk visibly
#: against the policy, which holds the wrists where they are.
PUSH_GAIN = 8.0
MAX_PUSH_N = 600.0
#: Keypoints a push can grab: the torso and head (the wrists have handles of their own).
PUSHABLE = ("hip", "r_hip", "l_hip", "spine", "thorax", "l_shoulder", "r_shoulder", "nose", "head")
MAX_RECORD_STEPS = 60 * FPS  # a recording stops by itself after a minute
DYNAMICS = ("learned", "mujoco")


class HeldPush(ImageSpacePush):
    """`ImageSpacePush` for a push held for many steps: the torques per newton along u and v
    are kept, and one of the two is refreshed every `REFRESH_STEPS` steps.

    On the learned model the pose behind the Jacobian comes from 2D inverse kinematics, 9-37
    ms a call on 2 cores: at every step of 50 a second that alone would use a core. The
    torques are linear in the force, so the wrapper's own `torques()` for the two unit forces
    gives them for any force until the pose has moved on; refreshing them in turn keeps each
    step to at most one such call.
    """

    REFRESH_STEPS = 5  # each unit force's torques are at most 10 steps (0.2 s) old

    def __init__(self, env, keypoint: str, force, start: int = 0, end: int = 0) -> None:
        super().__init__(env, keypoint, force, start, end)
        self._basis: np.ndarray | None = None  # (2, 14): torques of 1 N along u, along v
        self._basis_key: str | None = None
        self._age = 0
        self._next = 0  # which unit force is refreshed next

    def _unit_torques(self, axis: int) -> np.ndarray:
        force = self.force
        self.force = np.eye(2)[axis]
        try:
            return super().torques()
        finally:
            self.force = force

    def torques(self) -> np.ndarray:
        if self._basis is None or self._basis_key != self.keypoint:
            self._basis = np.stack([self._unit_torques(0), self._unit_torques(1)])
            self._basis_key, self._age = self.keypoint, 0
        elif self._age >= self.REFRESH_STEPS:
            self._basis[self._next] = self._unit_torques(self._next)
            self._next, self._age = 1 - self._next, 0
        self._age += 1
        return self.force @ self._basis

    def reset(self, **kwargs):
        self._basis = None  # a new episode starts from another pose
        return super().reset(**kwargs)


class LiveAnimator(Animator):
    """An `Animator` whose env carries a `HeldPush` (idle until a push is held) and whose
    reach targets can move in the middle of an episode."""

    def _env_for(self, task: str):
        if task not in self._envs:
            env = super()._env_for(task)
            self._envs[task] = HeldPush(env, "thorax", (0.0, 0.0), start=0, end=0)
        return self._envs[task]

    @property
    def live_env(self) -> HeldPush:
        return self._env_for("reach")

    def retarget(self) -> None:
        """Give the running episode the plan's current photo-pixel targets: the next action
        already aims at them."""
        env = self._env
        if env is None:  # the next step starts an episode, from the plan's targets
            return
        core = env.unwrapped.core
        tg = self.to_canonical_targets(self.plan[0].targets)
        core.targets[0] = np.clip(tg, 0.0, np.array([core.width, core.height]) - 1e-3)
        core.refresh_targets(np.zeros(1, dtype=np.int64))
        self._obs = env.unwrapped._obs()

    def trim(self, keep: int = 16) -> None:
        """Forget all but the last ``keep`` simulated frames (a live session never ends)."""
        drop = len(self._canonical) - keep
        if drop > 0:
            for seq in (self._canonical, self._segment_of, self._push, self._error):
                del seq[:drop]
            self._emitted = max(0, self._emitted - drop)


@dataclass
class Push:
    """A held push: the keypoint grabbed and the drag vector in photo pixels."""

    keypoint: str
    vector: np.ndarray


class StudioSession:
    """A person in a photo, steered live; photo pixels throughout its interface.

    ``photo`` RGB uint8, ``keypoints`` (13, 2) photo px (NaN rows for missing joints),
    ``policy`` an object with ``predict`` (shared between sessions: it is stateless).
    """

    def __init__(self, photo: np.ndarray, keypoints: np.ndarray, policy: Any,
                 confidence: np.ndarray | None = None, *, model_path: str | Path | None = None) -> None:
        self.photo = np.ascontiguousarray(photo)
        self.height, self.width = self.photo.shape[:2]
        self.policy = policy
        self.model_path = model_path
        self.fit = fit_body(np.asarray(keypoints, np.float64), confidence)
        self.renderer = PhotoAnimator(self.photo, self.fit.photo_keypoints, textured=self.fit.given)
        self.side_by_side = False
        self.recording: list[list[np.ndarray]] | None = None
        self.reset()

    # -- set-up ---------------------------------------------------------------------------
    def _animator(self, dynamics: str) -> LiveAnimator:
        start = self.fit.photo_keypoints[list(WRISTS)].copy()
        return LiveAnimator(self.photo, self.fit.photo_keypoints, [Segment("reach", ENDLESS, start, "live")],
                            policy=self.policy, dynamics=dynamics,
                            model_path=self.model_path if dynamics == "learned" else None,
                            smooth=False, fit=self.fit, renderer=self.renderer)

    def reset(self) -> None:
        """Back to the photo's pose, at rest, holding the wrists where they are."""
        for a in getattr(self, "animators", {}).values():
            a.close()
        names = DYNAMICS if self.side_by_side else DYNAMICS[:1]
        self.animators: dict[str, LiveAnimator] = {d: self._animator(d) for d in names}
        self.push: Push | None = None
        self.steps = 0
        if self.recording is not None:
            self.recording = []

    def close(self) -> None:
        for a in self.animators.values():
            a.close()

    @property
    def main(self) -> LiveAnimator:
        return self.animators["learned"]

    def keypoints(self, dynamics: str = "learned") -> np.ndarray:
        """The person's current keypoints (13, 2), photo px."""
        a = self.animators[dynamics]
        return a.transfer(a.canonical[-1])

    # -- commands -------------------------------------------------------------------------
    def _clip(self, point) -> np.ndarray:
        p = np.asarray(point, np.float64).reshape(2)
        if not np.all(np.isfinite(p)):
            raise ValueError("point must be two finite numbers")
        return np.clip(p, [0.0, 0.0], [self.width - 1.0, self.height - 1.0])

    @property
    def passive(self) -> bool:
        return self.main.plan[0].kind == "passive"

    @property
    def targets(self) -> np.ndarray:
        """The wrists' targets (2, 2) photo px: right, left."""
        return self.main.plan[0].targets.copy()

    def set_target(self, wrist: str, point) -> None:
        """Move the ``wrist`` ("r" or "l") handle to ``point``: the person reaches for it. After
        a let-go the other hand holds where it has fallen to."""
        if wrist not in ("r", "l"):
            raise ValueError(f"wrist must be 'r' or 'l', got {wrist!r}")
        p = self._clip(point)
        for name, a in self.animators.items():
            seg = a.plan[0]
            if seg.kind == "passive":
                kp = self.keypoints(name)
                seg.targets = np.stack([kp[w] for w in WRISTS])
                seg.kind = "reach"
            seg.targets[0 if wrist == "r" else 1] = p
            a.retarget()

    def let_go(self) -> None:
        """Zero torque from now on: the person goes limp until a handle is dragged again."""
        for a in self.animators.values():
            a.plan[0].kind = "passive"

    def start_push(self, point) -> str:
        """Grab the torso or head keypoint nearest ``point``; its name."""
        p = self._clip(point)
        kp = self.keypoints()
        name = min(PUSHABLE, key=lambda n: float(np.linalg.norm(kp[K[n]] - p)))
        self.push = Push(name, np.zeros(2))
        return name

    def drag_push(self, vector) -> None:
        """The held push's drag vector (photo px; force along it, growing with its length)."""
        if self.push is None:
            return
        v = np.asarray(vector, np.float64).reshape(2)
        if not np.all(np.isfinite(v)):
            raise ValueError("push vector must be two finite numbers")
        self.push.vector = v

    def end_push(self) -> None:
        self.push = None

    def set_side_by_side(self, on: bool) -> None:
        """Show MuJoCo physics next to the learned model; both restart from the photo."""
        if bool(on) != self.side_by_side:
            self.side_by_side = bool(on)
            self.reset()

    def start_recording(self) -> None:
        self.recording = []

    def stop_recording(self) -> list[list[np.ndarray]]:
        """The recorded keypoints: one list per step of (13, 2) photo px per panel."""
        rec, self.recording = self.recording or [], None
        return rec

    # -- stepping -------------------------------------------------------------------------
    def _apply_push(self, a: LiveAnimator) -> None:
        env = a.live_env
        if self.push is None:
            env.start = env.end = 0
            return
        s = a.fit.mapping.scale_x  # photo px to canonical px
        f = PUSH_GAIN * s * self.push.vector
        n = float(np.linalg.norm(f))
        if n > MAX_PUSH_N:
            f *= MAX_PUSH_N / n
        env.keypoint, env.force = self.push.keypoint, f
        env.start, env.end = 0, ENDLESS

    def step(self) -> None:
        """One step (1/50 s) of every shown dynamics."""
        for a in self.animators.values():
            self._apply_push(a)
            a.simulate_step()
            a.trim()
        self.steps += 1
        if self.recording is not None:
            self.recording.append([self.keypoints(d) for d in self.animators])
            if len(self.recording) >= MAX_RECORD_STEPS:
                self.recording = self.recording[-MAX_RECORD_STEPS:]

    def render(self) -> np.ndarray:
        """The current frame: the learned model's person, MuJoCo's next to it when shown."""
        return self.render_recorded([self.keypoints(d) for d in self.animators])

    def render_recorded(self, poses: list[np.ndarray]) -> np.ndarray:
        """The frame of one pose per panel (clean: no handles or arrows)."""
        if len(poses) == 1:
            return self.renderer.render(poses[0])
        # The second panel renders on another thread: OpenCV's warps release the GIL.
        other = _panel_pool().submit(self.renderer.render, poses[1])
        first = self.renderer.render(poses[0])
        return np.concatenate([first, other.result()], axis=1)

    def state(self) -> dict[str, Any]:
        """What the page draws over the frame and tests read: photo px, rounded."""
        out: dict[str, Any] = {
            "step": self.steps, "width": self.width, "height": self.height,
            "mode": "passive" if self.passive else "reach",
            "side_by_side": self.side_by_side,
            "recording": self.recording is not None,
            "recorded_steps": 0 if self.recording is None else len(self.recording),
            "keypoint_names": list(KEYPOINT_NAMES),
            "targets": np.round(self.targets, 2).tolist(),
            "panels": {},
        }
        for d in self.animators:
            kp = self.keypoints(d)
            out["panels"][d] = {name: [round(float(x), 2), round(float(y), 2)]
                                for name, (x, y) in zip(KEYPOINT_NAMES, kp)}
        out["keypoints"] = out["panels"]["learned"]
        if self.push is not None:
            at = self.keypoints()[K[self.push.keypoint]]
            out["push"] = {"keypoint": self.push.keypoint, "point": np.round(at, 2).tolist(),
                           "vector": np.round(self.push.vector, 2).tolist()}
        else:
            out["push"] = None
        return out


_POOL: ThreadPoolExecutor | None = None


def _panel_pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="puba-studio-panel")
    return _POOL


def demo_photo(size: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """The built-in illustrated person at ``size`` px and its keypoints."""
    from puba_render.demo_person import demo_person
    return demo_person(size)


__all__ = ["StudioSession", "LiveAnimator", "demo_photo", "FPS", "PUSHABLE"]
