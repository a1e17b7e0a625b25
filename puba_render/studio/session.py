"""One person being played with live: an `Animator` steered by a pointer, 50 steps a second.

The browser studio (`puba_render.studio.server`) gives every tab one `StudioSession`. A
session holds a `LiveAnimator` per panel (the chosen world, by default the joint-space learned
one; a second on MuJoCo physics when shown side by side) with a single endless reach segment
whose wrist targets follow the pointer. The
targets are written into the running episode at every step, so the policy re-plans at once
instead of at the next 50-step episode; a target out of reach becomes the nearest point
towards it, which `state()` reports (``reach_targets``) for the page's target ring. Left
alone, the person holds the photo's pose and is still (`puba_render.animator`). Everything
here is plain, thread-free Python; the server runs it in a worker thread.

**Takes.** A path drawn for a hand, or a chain of reach targets, is played as a take: one
`LiveAnimator` per panel with the plan `puba-animate` would run (a track segment of the paths
resampled to the policy step, `puba_render.take.resample_path`, then the chained reach
segments), from the photo's pose, smoothed as `puba-animate` smooths (each frame simulated
`SMOOTH_HALF` steps ahead). Its envs are the session's, kept from take to take, so a path
plays at once. The push torque of every pushed step is recorded, so the take's file
(`take_file`) replays exactly. The timeline shows any frame the take (or, live, the last
minute) holds.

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
import itertools
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_env.skeleton import KEYPOINT_NAMES
from puba_env.wrappers import ImageSpacePush
from puba_env.envs.backend_factory import DYNAMICS as WORLDS
from puba_env.envs.backend_factory import learned_dynamics
from puba_render.animator import (ANIMATION_POLICY, RELAX_MODES, SMOOTH_HALF, WRISTS, Animator, Segment,
                                  load_policy)
from puba_render.fit import fit_body
from puba_render.photo import PhotoAnimator
from puba_render.take import MAX_HAND_SPEED, MAX_TAKE_STEPS, SegmentSpec, Take, resample_path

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
#: The worlds a panel shows (`puba_env.envs.backend_factory.DYNAMICS`), the main panel's by
#: default (the joint-space world animates best), and the physics shown beside it.
DEFAULT_WORLD = "joint" if "joint" in WORLDS else WORLDS[0]
PHYSICS = "mujoco"
DYNAMICS = WORLDS
WORLD_NAMES = {"learned": "learned 2D model", "joint": "joint-space world", "mujoco": "MuJoCo physics"}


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
    """An `Animator` whose envs carry a `HeldPush` (idle until a push is held) and whose
    reach targets can move in the middle of an episode. ``env_cache`` (a dict the session
    keeps) lends it envs made for an earlier animator of the same dynamics, so a new take
    starts without making envs (tens of ms each); it then leaves them open on `close`."""

    def __init__(self, *args: Any, env_cache: dict | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._env_cache = env_cache

    def _env_for(self, task: str):
        if task not in self._envs:
            key = (self.dynamics, task)
            cache = self._env_cache
            if cache is not None and key in cache:
                self._envs[task] = cache[key]
            else:
                env = super()._env_for(task)
                self._envs[task] = HeldPush(env, "thorax", (0.0, 0.0), start=0, end=0)
                if cache is not None:
                    cache[key] = self._envs[task]
        return self._envs[task]

    @property
    def live_env(self) -> HeldPush:
        return self._env_for("reach")

    @property
    def push_envs(self) -> list[HeldPush]:
        """The envs a held push acts through (whichever task is running)."""
        self.live_env
        return list(self._envs.values())

    def _pushed(self, t: int) -> bool:
        return any(e.start < e.end for e in self._envs.values()) or super()._pushed(t)

    def close(self) -> None:
        if self._env_cache is None:
            super().close()
        else:
            self._envs.clear()  # the session's cache owns them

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
    """A person in a photo, steered live or playing a take; photo pixels throughout its
    interface.

    ``photo`` RGB uint8, ``keypoints`` (13, 2) photo px (NaN rows for missing joints),
    ``policy`` an object with ``predict`` for the Reach policy, or a dict of them by task
    ("reach", "track"; shared between sessions: they are stateless; a missing track policy is
    the shipped one), ``mask`` an optional person mask for the renderer, ``world`` the main
    panel's dynamics (one of `WORLDS`). With ``render=False`` the renderer is built only when a
    frame is asked for, so a session that is only stepped (tests, benchmarks) skips its set-up.

    Live, the person follows the handles and pushes (`set_target`, `start_push`, ...). A
    **take** is a plan played from the photo's pose: paths drawn for the hands (`draw_path`,
    tracked by the Track policy) and chained reach targets (`chain_target`), smoothed as
    `puba-animate` smooths them, answering pushes; `take_file()` keeps it. The **timeline**
    (`play`, `pause`, `restart`, `seek`) runs over the take's frames, or live over the last
    minute of frames.
    """

    def __init__(self, photo: np.ndarray, keypoints: np.ndarray, policy: Any,
                 confidence: np.ndarray | None = None, *, model_path: str | Path | None = None,
                 mask: np.ndarray | None = None, render: bool = True,
                 world: str = DEFAULT_WORLD) -> None:
        if world not in WORLDS:
            raise ValueError(f"world must be one of {', '.join(WORLDS)}, got {world!r}")
        self.photo = np.ascontiguousarray(photo)
        self.mask = mask
        self.height, self.width = self.photo.shape[:2]
        self.policies = dict(policy) if isinstance(policy, dict) else {"reach": policy}
        self.policies.setdefault("track", ANIMATION_POLICY)
        self.policy = self.policies["reach"]
        self.model_path = model_path
        self.input_keypoints = np.asarray(keypoints, np.float64).copy()
        self.confidence = confidence
        self.fit = fit_body(self.input_keypoints, confidence)
        self._renderer: PhotoAnimator | None = None
        self.world = world
        self.side_by_side = False
        self.let_go_mode = "arms"
        self.speed = 1.0
        self.recording: list[list[np.ndarray]] | None = None
        self.notice = ""  # a word for the page about the last command (a path refused, ...)
        self._envs: dict = {}  # (dynamics, task) -> env, lent to each new animator
        self.take: _Take | None = None
        self.animators: dict[str, LiveAnimator] = {}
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
    @property
    def worlds(self) -> list[str]:
        """The panels' dynamics: the main world, and physics beside it when side by side
        (the default learned world beside MuJoCo when MuJoCo is the main one)."""
        if not self.side_by_side:
            return [self.world]
        return [self.world, PHYSICS if self.world != PHYSICS else DEFAULT_WORLD]

    def _animator(self, dynamics: str, plan: list[Segment] | None = None) -> LiveAnimator:
        if plan is None:
            start = self.fit.photo_keypoints[list(WRISTS)].copy()
            plan = [Segment("reach", ENDLESS, start, "live")]
        self._load_policies()
        return LiveAnimator(None, self.fit.photo_keypoints, plan, policy=self.policies,
                            dynamics=dynamics,
                            # A model file runs the world it is of (a *.joint.npz the
                            # joint-space one); the other worlds run their shipped models.
                            model_path=self.model_path if self.model_path is not None
                            and dynamics == learned_dynamics(self.model_path) else None,
                            smooth=plan[0].label != "live", fit=self.fit, env_cache=self._envs)

    def _close_animators(self) -> None:
        for a in self.animators.values():
            a.close()
        if self.take is not None:
            for a in self.take.animators.values():
                a.close()

    def reset(self) -> None:
        """Back to the photo's pose, live, at rest, holding the wrists where they are (a take
        is dropped)."""
        self._close_animators()
        self.take = None
        self.animators = {d: self._animator(d) for d in self.worlds}
        self.push: Push | None = None
        self.steps = 0
        self.playing = True
        self.view: int | None = None  # the frame shown when scrubbed back; None: the newest
        self.history: deque = deque([[self._live_keypoints(d) for d in self.animators]],
                                    maxlen=MAX_TAKE_STEPS + 1)
        if self.recording is not None:
            self.recording = []

    def _load_policies(self) -> None:
        for task, spec in self.policies.items():
            if isinstance(spec, (str, Path)):  # loaded once per session, not once per take
                self.policies[task] = load_policy(task, spec)

    def warm(self) -> None:
        """Load the policies and make the Track envs of the panels shown now (and run one
        reset), so the first drawn path plays at once."""
        self._load_policies()
        for d, a in self.animators.items():
            env = a._env_for("track")
            env.reset(seed=0)

    def close(self) -> None:
        self._close_animators()
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    @property
    def main(self) -> LiveAnimator:
        """The main panel's animator: the take's while one plays."""
        return self._panels()[self.world]

    def _panels(self) -> dict[str, LiveAnimator]:
        return self.take.animators if self.take is not None else self.animators

    def _live_keypoints(self, dynamics: str) -> np.ndarray:
        a = self.animators[dynamics]
        return a.transfer(a.canonical_at(-1))

    def keypoints(self, dynamics: str | None = None) -> np.ndarray:
        """The person's keypoints (13, 2) photo px in the frame shown (the main panel's by
        default)."""
        d = self.world if dynamics is None else dynamics
        if self.take is not None:
            return self.take.animators[d].photo_keypoints(self.frame)
        if self.view is not None:
            return self.history[self.view - self._first_live][self.worlds.index(d)]
        return self._live_keypoints(d)

    # -- the timeline ---------------------------------------------------------------------
    @property
    def _first_live(self) -> int:
        return self.steps + 1 - len(self.history)

    @property
    def frame(self) -> int:
        """The frame shown: 0 is the photo (of the take, or of the live session's last reset)."""
        if self.view is not None:
            return self.view
        return self.take.shown if self.take is not None else self.steps

    def frame_range(self) -> tuple[int, int]:
        """The first and last frames the timeline holds (live: the last minute)."""
        if self.take is not None:
            return 0, self.take.shown
        return self._first_live, self.steps

    def play(self) -> None:
        self.playing = True
        if self.take is not None and self.view is None and self.take.shown >= self.take.total:
            self.restart()  # at the end: from the start again

    def pause(self) -> None:
        self.playing = False

    def seek(self, frame: int) -> None:
        """Show ``frame`` (clamped into the timeline), paused."""
        lo, hi = self.frame_range()
        f = int(min(max(int(frame), lo), hi))
        self.view = None if f == hi else f
        self.playing = False
        self.push = None

    def restart(self) -> None:
        """The take from its start again (simulated afresh: the pushes are yours to give
        again); live, back to the photo's pose."""
        if self.take is None:
            self.reset()
            return
        self._begin_take(self.take.paths, self.take.chain, self.take.strokes)

    def _to_newest(self) -> None:
        """An action on the person (a push, a handle): the timeline goes back to the newest
        frame and plays."""
        self.view = None
        self.playing = True

    # -- takes ----------------------------------------------------------------------------
    @property
    def shoulder_width(self) -> float:
        kp = self.fit.photo_keypoints
        return float(np.linalg.norm(kp[K["l_shoulder"]] - kp[K["r_shoulder"]]))

    def _reachable(self, targets: np.ndarray) -> np.ndarray:
        """Photo-px wrist targets (..., 2, 2) moved within reach of the photo's pose (as a
        Reach target is) and into the photo."""
        a = next(iter(self.animators.values()), None) or self.main
        fit = self.fit
        tg = a.to_photo_targets(a.reachable(a.to_canonical_targets(targets), fit.canonical))
        return np.clip(tg, 0.0, [self.width - 1.0, self.height - 1.0])

    def _chain_start(self) -> np.ndarray:
        """The wrists' targets (2, 2) where a new reach of the chain begins: the last one's."""
        if self.take is None:
            return self.fit.photo_keypoints[list(WRISTS)].copy()
        return self.take.trajectory[-1].copy()

    def draw_path(self, wrist: str, points) -> None:
        """A path drawn for the ``wrist`` ("r" or "l") hand: points (N, 3) photo px and ms
        (x, y, t). A new take plays it from the photo's pose, with the other hand's path if
        the take in play has one (else that hand holds). Off-photo points go to the nearest
        reachable ones; a path with no length changes nothing (ValueError)."""
        if wrist not in ("r", "l"):
            raise ValueError(f"wrist must be 'r' or 'l', got {wrist!r}")
        p = np.asarray(points, np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"a path is a list of [x, y, t] points, got shape {p.shape}")
        p = p.copy()
        # Far off the photo is as far as its border, for the arithmetic's sake (1e308 px).
        p[:, :2] = np.clip(p[:, :2], [-self.width, -self.height], [2.0 * self.width, 2.0 * self.height])
        w = 0 if wrist == "r" else 1
        start = self.fit.photo_keypoints[WRISTS[w]]
        path = resample_path(p, start=start, speed=self.speed,
                             max_speed_px=MAX_HAND_SPEED * self.shoulder_width)
        if path is None:
            self.notice = "that path has no length: press on a hand and draw"
            raise ValueError("a path with no length")
        paths = dict(self.take.paths) if self.take is not None else {}
        strokes = dict(self.take.strokes) if self.take is not None else {}
        paths[wrist], strokes[wrist] = path, p
        self.notice = ""
        self._begin_take(paths, [], strokes)

    def chain_target(self, wrist: str, point) -> None:
        """A reach target for the ``wrist`` hand after those already placed (shift-click): a
        take plays them in turn, one each second (at speed 1), the other hand holding."""
        if wrist not in ("r", "l"):
            raise ValueError(f"wrist must be 'r' or 'l', got {wrist!r}")
        p = self._clip(point)
        steps = max(1, int(round(FPS / self.speed)))
        take = self.take
        if take is not None and take.total + steps > MAX_TAKE_STEPS:
            self.notice = "a take lasts at most a minute"
            raise ValueError("the take is a minute long already")
        tg = self._chain_start()
        tg[0 if wrist == "r" else 1] = p
        tg = self._reachable(tg)
        if take is None:
            self._begin_take({}, [(tg, steps)])
            return
        take.chain.append((tg, steps))
        take.revision += 1
        take.trajectory = np.concatenate([take.trajectory, np.repeat(tg[None], steps, 0)])
        take.segments.append(SegmentSpec("reach", steps))
        for a in take.animators.values():
            a.extend([Segment("reach", steps, tg, label=f"reach {len(take.chain)}")])
        if take.shown >= take.total - steps and self.view is None:
            self.playing = True  # an ended take goes on with the new target
        self.notice = ""

    def _begin_take(self, paths: dict[str, np.ndarray], chain: list,
                    strokes: dict[str, np.ndarray] | None = None) -> None:
        """A take of ``paths`` (wrist -> (n + 1, 2) photo px), then the reach ``chain`` ((2, 2)
        targets, steps), played from the photo's pose."""
        start = self.fit.photo_keypoints[list(WRISTS)]
        segments: list[SegmentSpec] = []
        plan: list[Segment] = []
        parts: list[np.ndarray] = [start[None]]
        if paths:
            n = max(len(p) - 1 for p in paths.values())
            tg = np.repeat(start[None], n + 1, axis=0)
            for wrist, p in paths.items():
                w = 0 if wrist == "r" else 1
                tg[:len(p), w] = p
                tg[len(p):, w] = p[-1]
            tg = self._reachable(tg)
            tg[0] = start
            plan.append(Segment("track", n, tg, label="track"))
            segments.append(SegmentSpec("track", n))
            parts.append(tg[1:])
        for i, (tg, steps) in enumerate(chain):
            plan.append(Segment("reach", steps, tg, label=f"reach {i + 1}"))
            segments.append(SegmentSpec("reach", steps))
            parts.append(np.repeat(tg[None], steps, 0))
        self._close_animators()
        self.animators = {}
        animators = {d: self._animator(d, [Segment(s.kind, s.steps, s.targets, s.label) for s in plan])
                     for d in self.worlds}
        self.take = _Take(animators, dict(paths), list(chain), np.concatenate(parts), segments,
                          strokes=dict(strokes or {}))
        self.push = None
        self.view = None
        self.playing = True
        for a in animators.values():  # frame 0 (smoothed over the frames after it) is ready
            self._simulate(a, min(SMOOTH_HALF, a.total_steps))

    def _simulate(self, a: LiveAnimator, upto: int) -> None:
        """Simulate take animator ``a`` up to frame ``upto``, recording the pushes it met."""
        d = a.dynamics
        while a.steps_done < upto:
            self._apply_push(a, d)
            if not a.simulate_step():
                return
            if self.push is not None and d == self.world:
                self.take.pushes[a.steps_done - 1] = np.array(a._push[-1], np.float64)

    def leave_take(self) -> None:
        """Back to live from a take (the photo's pose)."""
        if self.take is not None:
            self.reset()

    def take_file(self) -> Take:
        """The take as its `--track` file holds it (`puba_render.take`): replayed by
        `puba-animate PHOTO --track FILE` to the same frames."""
        if self.take is None:
            raise ValueError("no take: draw a path or shift-click targets first")
        t = self.take
        return Take(self.input_keypoints, (self.width, self.height), t.trajectory, list(t.segments),
                    self.world, self.confidence, self.main.seed, dict(t.pushes),
                    list(self.main._agent.dof_names))

    def take_keypoints(self) -> np.ndarray:
        """The animated keypoints (frames, 13, 2) photo px: the take's (simulated to its end
        first, as `puba-animate --save-keypoints` writes them), or live the last minute."""
        if self.take is None:
            return np.asarray([poses[0] for poses in self.history])
        a = self.main
        self._simulate(a, a.total_steps)
        return np.asarray([a.photo_keypoints(t) for t in range(a.total_steps + 1)])

    # -- commands -------------------------------------------------------------------------
    def _clip(self, point) -> np.ndarray:
        p = np.asarray(point, np.float64).reshape(2)
        if not np.all(np.isfinite(p)):
            raise ValueError("point must be two finite numbers")
        return np.clip(p, [0.0, 0.0], [self.width - 1.0, self.height - 1.0])

    @property
    def passive(self) -> bool:
        return self.take is None and self.main.plan[0].kind == "passive"

    @property
    def targets(self) -> np.ndarray:
        """The wrists' targets (2, 2) photo px, as asked for: right, left (a take's: those of
        the frame shown)."""
        if self.take is not None:
            return self.take.trajectory[min(self.frame, len(self.take.trajectory) - 1)].copy()
        return self.main.plan[0].targets.copy()

    def reach_targets(self, dynamics: str | None = None) -> np.ndarray:
        """Where the wrists go for (2, 2) photo px: `targets` moved within the body's reach."""
        a = self._panels()[self.world if dynamics is None else dynamics]
        if self.take is not None:
            return self.targets
        tg = a.current_targets
        if tg is None:
            tg = a.reachable(a.to_canonical_targets(a.plan[0].targets))
        return a.to_photo_targets(tg)

    def preview(self) -> np.ndarray | None:
        """The wrist targets (6, 2, 2) photo px the Track policy sees in the frame shown (the
        next point and its preview), or None when it is not tracking."""
        if self.take is None:
            return None
        a = self.main
        pv = a.preview(self.frame)
        return None if pv is None else a.to_photo_targets(pv)

    def set_target(self, wrist: str, point) -> None:
        """Move the ``wrist`` ("r" or "l") handle to ``point``: the person reaches for it (or
        as far towards it as the arm goes). After a let-go the other hand holds where it has
        fallen to. A take in play gives way to the live person, from the photo's pose."""
        if wrist not in ("r", "l"):
            raise ValueError(f"wrist must be 'r' or 'l', got {wrist!r}")
        p = self._clip(point)
        self.leave_take()
        self._to_newest()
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
        self.leave_take()
        self._to_newest()
        for a in self.animators.values():
            a.plan[0].kind = "passive"
            a.plan[0].relax = self.let_go_mode

    def start_push(self, point) -> str:
        """Grab the torso or head keypoint nearest ``point``; its name."""
        p = self._clip(point)
        if self.view is not None:
            self._to_newest()
        self.playing = True
        kp = self.keypoints()
        name = min(PUSHABLE, key=lambda n: float(np.linalg.norm(kp[K[n]] - p)))
        grab = {d: self.keypoints(d)[K[name]].copy() for d in self._panels()}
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
        """Show MuJoCo physics next to the main world; both restart from the photo (a take
        plays again on both)."""
        if bool(on) != self.side_by_side:
            self.side_by_side = bool(on)
            self._rebuild()

    def set_world(self, world: str) -> None:
        """The main panel's dynamics (one of `WORLDS`); restarts from the photo (a take plays
        again in the new world)."""
        if world not in WORLDS:
            raise ValueError(f"world must be one of {', '.join(WORLDS)}, got {world!r}")
        if world != self.world:
            self.world = world
            self._rebuild()

    def set_speed(self, speed: float) -> None:
        """How fast paths play against how fast they were drawn, and one chained target each
        1/speed s: 0.25 to 4. A take in play plays again from its start at the new speed."""
        s = float(speed)
        if not np.isfinite(s) or not 0.25 <= s <= 4.0:
            raise ValueError(f"speed must lie between 0.25 and 4, got {speed}")
        old, self.speed = self.speed, s
        take = self.take
        if take is None or s == old:
            return
        paths = {w: resample_path(p, start=self.fit.photo_keypoints[WRISTS[0 if w == "r" else 1]],
                                  speed=s, max_speed_px=MAX_HAND_SPEED * self.shoulder_width)
                 for w, p in take.strokes.items()}
        chain = [(tg, max(1, int(round(FPS / s)))) for tg, _ in take.chain]
        self._begin_take({w: p for w, p in paths.items() if p is not None}, chain, take.strokes)

    def _rebuild(self) -> None:
        if self.take is not None:
            self._begin_take(self.take.paths, self.take.chain, self.take.strokes)
        else:
            self.reset()

    def start_recording(self) -> None:
        self.recording = []

    def stop_recording(self) -> list[list[np.ndarray]]:
        """The recorded keypoints: one list per step of (13, 2) photo px per panel."""
        rec, self.recording = self.recording or [], None
        return rec

    # -- stepping -------------------------------------------------------------------------
    def drag_point(self, dynamics: str | None = None) -> np.ndarray | None:
        """Where the held push pulls the grabbed keypoint to (photo px), or None."""
        if self.push is None:
            return None
        d = self.world if dynamics is None else dynamics
        a = self._panels()[d]
        v = self.push.vector
        longest = MAX_DRAG_PX / a.fit.mapping.scale_x
        big = float(np.abs(v).max())
        if big > 0.0:
            u = v / big  # (a drag of 1e308 px has a direction; its length overflows)
            if big * float(np.linalg.norm(u)) > longest:
                v = u / float(np.linalg.norm(u)) * longest
        grab = self.push.grab.get(d)
        if grab is None:  # a panel shown after the grab
            grab = self.keypoints(d)[K[self.push.keypoint]]
            self.push.grab[d] = grab.copy()
        return self._clip(grab + v)

    def push_force(self, dynamics: str | None = None) -> np.ndarray:
        """The held push's force (2,) N on its keypoint now (module docstring); zeros when
        there is none."""
        if self.push is None:
            return np.zeros(2)
        d = self.world if dynamics is None else dynamics
        a = self._panels()[d]
        k = K[self.push.keypoint]
        now = a.transfer(a.canonical_at(-1))[k]
        before = a.transfer(a.canonical_at(-2))[k] if a.steps_done > 0 else now
        s = a.fit.mapping.scale_x  # photo px to canonical px
        f = s * (PUSH_STIFFNESS * (self.drag_point(d) - now) - PUSH_DAMPING * (now - before))
        n = float(np.linalg.norm(f))
        if n > MAX_PUSH_N:
            f *= MAX_PUSH_N / n
        return f

    def _apply_push(self, a: LiveAnimator, dynamics: str | None = None) -> None:
        d = self.world if dynamics is None else dynamics
        envs = a.push_envs
        if self.push is None:
            for env in envs:
                env.start = env.end = 0
            return
        force = self.push_force(d)
        for env in envs:
            env.keypoint, env.force = self.push.keypoint, force
            env.start, env.end = 0, ENDLESS

    def step(self) -> bool:
        """One step (1/50 s) of the timeline: the next frame of every shown panel (simulated
        when it is the newest); False when nothing moved (paused, or a take at its end)."""
        if not self.playing:
            return False
        if self.view is not None:  # playing back through frames already made
            self.view += 1
            if self.view >= self.frame_range()[1]:
                self.view = None
            moved = True
        elif self.take is not None:
            t = self.take
            if t.shown >= t.total:
                self.playing = False
                return True  # (the page learns that the take has ended)
            t.shown += 1
            for a in t.animators.values():
                self._simulate(a, min(t.shown + SMOOTH_HALF, a.total_steps))
            moved = True
        else:
            for d, a in self.animators.items():
                self._apply_push(a, d)
                a.simulate_step()
                a.trim()
            self.steps += 1
            self.history.append([self._live_keypoints(d) for d in self.animators])
            moved = True
        if self.recording is not None and moved:
            self.recording.append([self.keypoints(d) for d in self.worlds])
            if len(self.recording) >= MAX_RECORD_STEPS:
                self.recording = self.recording[-MAX_RECORD_STEPS:]
        return moved

    def render(self) -> np.ndarray:
        """The frame shown: the main world's person, the other panel's next to it when shown."""
        return self.render_recorded([self.keypoints(d) for d in self.worlds])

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
        (the nearest reachable points: the page's target rings); ``worlds`` names the panels
        in order; ``timeline`` is the frame shown and the frames held; ``preview`` the points
        the Track policy sees."""
        lo, hi = self.frame_range()
        out: dict[str, Any] = {
            "step": self.steps, "width": self.width, "height": self.height,
            "mode": "take" if self.take is not None else ("passive" if self.passive else "reach"),
            "let_go_mode": self.let_go_mode,
            "side_by_side": self.side_by_side,
            "world": self.world, "worlds": self.worlds,
            "world_names": [WORLD_NAMES[d] for d in self.worlds],
            "speed": self.speed,
            "recording": self.recording is not None,
            "recorded_steps": 0 if self.recording is None else len(self.recording),
            "keypoint_names": list(KEYPOINT_NAMES),
            "targets": np.round(self.targets, 2).tolist(),
            "reach_targets": np.round(self.reach_targets(), 2).tolist(),
            "timeline": {"frame": self.frame, "first": lo, "last": hi, "playing": self.playing,
                         "total": self.take.total if self.take is not None else None},
            "take": None if self.take is None else self.take.summary(),
            "notice": self.notice,
            "panels": {},
        }
        pv = self.preview()
        out["preview"] = None if pv is None else np.round(pv, 1).tolist()
        for d in self.worlds:
            kp = self.keypoints(d)
            out["panels"][d] = {name: [round(float(x), 2), round(float(y), 2)]
                                for name, (x, y) in zip(KEYPOINT_NAMES, kp)}
        out["keypoints"] = out["panels"][self.world]
        if self.push is not None:
            at = self.keypoints()[K[self.push.keypoint]]
            out["push"] = {"keypoint": self.push.keypoint, "point": np.round(at, 2).tolist(),
                           "vector": np.round(self.push.vector, 2).tolist(),
                           "drag_point": np.round(self.drag_point(), 2).tolist()}
        else:
            out["push"] = None
        return out


@dataclass
class _Take:
    """A take in play: one animator per panel, what made it (the paths, wrist -> (n + 1, 2),
    and the chain of (targets, steps)), the wrist targets of every step, the segments, the
    frame shown, the push torques met (step -> (14,), the main world's) and the strokes as
    drawn (to re-time the paths when the speed changes)."""

    animators: dict[str, LiveAnimator]
    paths: dict[str, np.ndarray]
    chain: list
    trajectory: np.ndarray
    segments: list[SegmentSpec]
    shown: int = 0
    pushes: dict[int, np.ndarray] = field(default_factory=dict)
    version: int = field(default_factory=lambda: next(_TAKE_IDS))
    revision: int = 0  # bumped when the take grows (a chained target added while it plays)
    strokes: dict[str, np.ndarray] = field(default_factory=dict)  # as drawn: (N, 3) px, ms

    @property
    def total(self) -> int:
        return sum(s.steps for s in self.segments)

    def summary(self, full: bool = False) -> dict[str, Any]:
        """For the page: the take's id (changes when a new take begins), its length and, with
        ``full``, the paths and chained targets (photo px, the reachable points the hands go
        for; sent once per take, not with every frame)."""
        head = {"id": self.version, "revision": self.revision, "total": self.total,
                "pushed_steps": len(self.pushes),
                "segments": [[s.kind, s.steps] for s in self.segments]}
        if not full:
            return head
        starts = np.cumsum([0] + [s.steps for s in self.segments])
        paths = {}
        for i, seg in enumerate(self.segments):
            if seg.kind == "track":
                part = self.trajectory[starts[i]:starts[i + 1] + 1]
                for w, name in enumerate(("r", "l")):
                    if name in self.paths:
                        paths[name] = np.round(part[:, w], 1).tolist()
        chain = [np.round(self.trajectory[starts[i + 1]], 1).tolist()
                 for i, seg in enumerate(self.segments) if seg.kind == "reach"]
        return {**head, "paths": paths, "chain": chain}


_TAKE_IDS = itertools.count(1)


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


__all__ = ["StudioSession", "LiveAnimator", "demo_photo", "FPS", "PUSHABLE", "LET_GO_MODES", "WORLDS",
           "DEFAULT_WORLD", "WORLD_NAMES"]
