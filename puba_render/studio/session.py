"""One person being played with live: an `Animator` steered by a pointer, 50 steps a second.

The browser studio (`puba_render.studio.server`) gives every tab one `StudioSession`. A
session holds a `LiveAnimator` (the learned model; a second one on MuJoCo physics when shown
side by side) with a single endless reach segment whose wrist targets follow the pointer. The
targets are written into the running episode at every step, so the policy re-plans at once
instead of at the next 50-step episode; a target out of reach becomes the nearest point
towards it, which `state()` reports (``reach_targets``) for the page's target ring. Left
alone, the person holds the photo's pose and is still (`puba_render.animator`). Everything
here is plain, thread-free Python; the server runs it in a worker thread.

**Pushes.** The user grabs the torso or head keypoint nearest the pointer and drags: the
drag point is the grabbed keypoint's place at the grab plus the drag vector (at most
`MAX_DRAG_PX` canonical px long, and inside the photo). The push is a damped spring from the
keypoint to the drag point,

    F = s * (PUSH_STIFFNESS * gap - PUSH_DAMPING * speed)      (newtons, |F| <= MAX_PUSH_N)

with ``gap`` the vector from the keypoint's current place to the drag point and ``speed`` the
keypoint's motion over the last step, both in photo px where the user sees them (the animated
person's keypoints) and ``s`` the photo's scale (photo px to canonical px). The force acts
on the keypoint (`puba_env.wrappers.ImageSpacePush`: torques through the proxy body's
Jacobian), so the pushed point follows the drag and stops short of the drag point by what
the body's posture hold takes (it resists with about 10 N per canonical px at the thorax and
3 at the head: a force proportional to the drag alone threw the neck, on its own an order of
magnitude softer than the waist, to its limit), or where the body's joints end. The damping keeps it from overshooting.
Sideways drags of a quarter to a whole shoulder width move the thorax by 0.62-0.83 times the
drag and the head by 0.56-0.95 times on the built-in person, the astronaut and the camera man,
on both dynamics, and on release the person comes back (within a tenth of a shoulder width
0.12-0.50 s after it) to the pose it held (`benchmarks/studio_push.py`).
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
from puba_render.animator import RELAX_MODES, WRISTS, Animator, Segment
from puba_render.fit import fit_body
from puba_render.photo import PhotoAnimator

FPS = 50
ENDLESS = 10**12  # steps of the one live segment: it never ends by itself
#: The push spring (module docstring): newtons per canonical px of gap between the pushed
#: keypoint and the drag point, newtons per canonical px per step of the keypoint's speed,
#: the largest force, and the longest drag (canonical px; a shoulder width is 35).
PUSH_STIFFNESS = 50.0
PUSH_DAMPING = 160.0
MAX_PUSH_N = 600.0
MAX_DRAG_PX = 48.0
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

    def _pushed(self, t: int) -> bool:
        env = self.live_env
        return env.start < env.end or super()._pushed(t)

    def retarget(self) -> None:
        """Give the running episode the plan's current photo-pixel targets (within reach):
        the next action already aims at them."""
        env = self._env
        if env is None or self.plan[0].kind != "reach":
            return  # the next step starts an episode, from the plan's targets
        core = env.unwrapped.core
        core.targets[0] = self._reach_targets(self.plan[0], core.x[0])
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
    """A held push: the keypoint grabbed, where it was at the grab in each panel (photo px),
    and the drag vector in photo pixels."""

    keypoint: str
    grab: dict[str, np.ndarray]
    vector: np.ndarray


#: What the studio's let-go relaxes (`puba_render.posture.RELAX_MODES`).
LET_GO_MODES = RELAX_MODES


class StudioSession:
    """A person in a photo, steered live; photo pixels throughout its interface.

    ``photo`` RGB uint8, ``keypoints`` (13, 2) photo px (NaN rows for missing joints),
    ``policy`` an object with ``predict`` (shared between sessions: it is stateless),
    ``mask`` an optional person mask for the renderer. With ``render=False`` the renderer is
    built only when a frame is asked for, so a session that is only stepped (tests,
    benchmarks) skips its set-up.
    """

    def __init__(self, photo: np.ndarray, keypoints: np.ndarray, policy: Any,
                 confidence: np.ndarray | None = None, *, model_path: str | Path | None = None,
                 mask: np.ndarray | None = None, render: bool = True) -> None:
        self.photo = np.ascontiguousarray(photo)
        self.mask = mask
        self.height, self.width = self.photo.shape[:2]
        self.policy = policy
        self.model_path = model_path
        self.confidence = confidence
        self.fit = fit_body(np.asarray(keypoints, np.float64), confidence)
        self._renderer: PhotoAnimator | None = None
        self.side_by_side = False
        self.let_go_mode = "arms"
        self.recording: list[list[np.ndarray]] | None = None
        if render:  # the photo's set-up (mask, clean plate, meshes) happens now
            self._renderer = self._make_renderer()
        self.reset()

    def _make_renderer(self) -> PhotoAnimator:
        return PhotoAnimator.for_fit(self.photo, self.fit, self.confidence, self.mask)

    @property
    def renderer(self) -> PhotoAnimator:
        if self._renderer is None:
            self._renderer = self._make_renderer()
        return self._renderer

    # -- set-up ---------------------------------------------------------------------------
    def _animator(self, dynamics: str) -> LiveAnimator:
        start = self.fit.photo_keypoints[list(WRISTS)].copy()
        return LiveAnimator(None, self.fit.photo_keypoints, [Segment("reach", ENDLESS, start, "live")],
                            policy=self.policy, dynamics=dynamics,
                            model_path=self.model_path if dynamics == "learned" else None,
                            smooth=False, fit=self.fit)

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
        """The wrists' targets (2, 2) photo px, as asked for: right, left."""
        return self.main.plan[0].targets.copy()

    def reach_targets(self, dynamics: str = "learned") -> np.ndarray:
        """Where the wrists go for (2, 2) photo px: `targets` moved within the body's reach."""
        a = self.animators[dynamics]
        tg = a.current_targets
        if tg is None:
            tg = a.reachable(a.to_canonical_targets(a.plan[0].targets))
        return a.to_photo_targets(tg)

    def set_target(self, wrist: str, point) -> None:
        """Move the ``wrist`` ("r" or "l") handle to ``point``: the person reaches for it (or
        as far towards it as the arm goes). After a let-go the other hand holds where it has
        fallen to."""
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

    def set_let_go_mode(self, mode: str) -> None:
        """What `let_go` relaxes from now on: "arms" (the arms drop, the trunk and head keep
        their posture) or "all" (zero torque on every joint: a ragdoll)."""
        if mode not in LET_GO_MODES:
            raise ValueError(f"let-go mode must be one of {', '.join(LET_GO_MODES)}, got {mode!r}")
        self.let_go_mode = mode

    def let_go(self, mode: str | None = None) -> None:
        """Let go until a handle is dragged again: ``mode`` (default `let_go_mode`) "arms"
        relaxes the arms while the trunk and neck keep their posture; "all" puts zero torque
        on every joint. The released joints' torques fade out over 0.2 s."""
        if mode is not None:
            self.set_let_go_mode(mode)
        for a in self.animators.values():
            a.plan[0].kind = "passive"
            a.plan[0].relax = self.let_go_mode

    def start_push(self, point) -> str:
        """Grab the torso or head keypoint nearest ``point``; its name."""
        p = self._clip(point)
        kp = self.keypoints()
        name = min(PUSHABLE, key=lambda n: float(np.linalg.norm(kp[K[n]] - p)))
        grab = {d: self.keypoints(d)[K[name]].copy() for d in self.animators}
        self.push = Push(name, grab, np.zeros(2))
        return name

    def drag_push(self, vector) -> None:
        """The held push's drag vector (photo px from where the push was grabbed)."""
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
    def drag_point(self, dynamics: str = "learned") -> np.ndarray | None:
        """Where the held push pulls the grabbed keypoint to (photo px), or None."""
        if self.push is None:
            return None
        a = self.animators[dynamics]
        v = self.push.vector
        longest = MAX_DRAG_PX / a.fit.mapping.scale_x
        big = float(np.abs(v).max())
        if big > 0.0:
            u = v / big  # (a drag of 1e308 px has a direction; its length overflows)
            if big * float(np.linalg.norm(u)) > longest:
                v = u / float(np.linalg.norm(u)) * longest
        grab = self.push.grab.get(dynamics)
        if grab is None:  # a panel shown after the grab
            grab = self.keypoints(dynamics)[K[self.push.keypoint]]
            self.push.grab[dynamics] = grab.copy()
        return self._clip(grab + v)

    def push_force(self, dynamics: str = "learned") -> np.ndarray:
        """The held push's force (2,) N on its keypoint now (module docstring); zeros when
        there is none."""
        if self.push is None:
            return np.zeros(2)
        a = self.animators[dynamics]
        k = K[self.push.keypoint]
        seq = a.canonical
        now = a.transfer(seq[-1])[k]
        before = a.transfer(seq[-2])[k] if len(seq) > 1 else now
        s = a.fit.mapping.scale_x  # photo px to canonical px
        f = s * (PUSH_STIFFNESS * (self.drag_point(dynamics) - now) - PUSH_DAMPING * (now - before))
        n = float(np.linalg.norm(f))
        if n > MAX_PUSH_N:
            f *= MAX_PUSH_N / n
        return f

    def _apply_push(self, a: LiveAnimator, dynamics: str = "learned") -> None:
        env = a.live_env
        if self.push is None:
            env.start = env.end = 0
            return
        env.keypoint, env.force = self.push.keypoint, self.push_force(dynamics)
        env.start, env.end = 0, ENDLESS

    def step(self) -> None:
        """One step (1/50 s) of every shown dynamics."""
        for d, a in self.animators.items():
            self._apply_push(a, d)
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
        renderer = self.renderer
        other = _panel_pool().submit(renderer.render, poses[1])
        first = renderer.render(poses[0])
        return np.concatenate([first, other.result()], axis=1)

    def state(self) -> dict[str, Any]:
        """What the page draws over the frame and tests read: photo px, rounded.
        ``targets`` are the handles' points as asked for, ``reach_targets`` where the hands go
        (the nearest reachable points: the page's target rings)."""
        out: dict[str, Any] = {
            "step": self.steps, "width": self.width, "height": self.height,
            "mode": "passive" if self.passive else "reach",
            "let_go_mode": self.let_go_mode,
            "side_by_side": self.side_by_side,
            "recording": self.recording is not None,
            "recorded_steps": 0 if self.recording is None else len(self.recording),
            "keypoint_names": list(KEYPOINT_NAMES),
            "targets": np.round(self.targets, 2).tolist(),
            "reach_targets": np.round(self.reach_targets(), 2).tolist(),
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
                           "vector": np.round(self.push.vector, 2).tolist(),
                           "drag_point": np.round(self.drag_point(), 2).tolist()}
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


__all__ = ["StudioSession", "LiveAnimator", "demo_photo", "FPS", "PUSHABLE", "LET_GO_MODES"]
