"""One object that animates a person in a photo, one frame at a time.

`Animator` holds everything a frame needs: the photo, the proxy body fitted to it
(`puba_render.fit`), a goal-conditioned policy, the dynamics (any model the envs load), the
bone-by-bone transfer to the photo's own skeleton (`puba_render.transfer`) and the renderer.
A plan is a chain of segments (reach targets, a track, or passive: let go), each as long as
the user wants; the policy re-plans every `replan_steps` steps (its training horizon) by
restarting an episode from the pose reached and its motion (a new segment starts at rest).
Pushes are scheduled in global steps. `step()` advances one frame; `frames()` yields them with
the paper's window-11 smoothing, whose window shrinks symmetrically at the start so that
frame 0 is the photo. `puba-animate` and any other front end (a browser studio) drive this
same object.

What drives the body:

- **Reach and track**: the policy, towards wrist targets moved within the body's reach
  (`puba_render.reach`: a target out of reach becomes the nearest point towards it).
- **Holding still.** A reach whose targets lie at the wrists of a body at rest (within
  `HOLD_TOL_PX`), or one that has got as close to its targets as it gets (`REACHED_PX`,
  `RELAPSE_PX`), holds the pose: the Reach policy, left to hold, drifts (a third of a
  shoulder width in 10 s on a portrait), so a posture controller (`puba_render.posture`)
  keeps every joint there instead, and while nothing
  pushes the body and it is at rest, the dynamics are not stepped at all. A body at rest that
  nothing acts on does not move, so its frames are the photo's own pose exactly; a push (or a
  target moved) starts the dynamics again from that pose at rest, and once the body has come
  back and settled it is still again (put back exactly on its held pose when within
  `SNAP_PHOTO_PX`).
- **Letting go** (``relax``): "arms" (the default) relaxes the arms (zero torque on the
  shoulders and elbows) while the posture controller keeps the waist and neck where they
  were, as a living person lets the arms drop and keeps the head up; "all" puts zero torque
  on every joint (a ragdoll: the trunk slumps onto its passive springs, the head drops).
  Either way the released joints' torques fade out over `RELAX_STEPS` (0.2 s, as muscles
  take a moment to relax), from whatever they were, so the body does not jolt; once it has
  settled and nothing pushes it, it is still.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import gymnasium as gym
import numpy as np

from puba_env import ENV_IDS  # importing puba_env registers the envs
from puba_env.agent import shared_agent
from puba_env.dynamics.inference import BlasThreads
from puba_env.envs.core import Push
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_env.skeleton import L_WRIST, NUM_KEYPOINTS, R_WRIST
from puba_render.fit import BodyFit, fit_body
from puba_render.photo import PhotoAnimator
from puba_render.posture import RELAX_MODES, Posture
from puba_render.reach import arm_lengths, clamp_targets
from puba_render.transfer import BoneTransfer

WRISTS = (R_WRIST, L_WRIST)
REPLAN_STEPS = 50
SMOOTH_HALF = 5  # the paper's window of 11 frames
#: Hold modes: "still" (posture feedback, and no dynamics while at rest with nothing acting)
#: or "posture" (posture feedback only, the dynamics always stepped: to measure it alone).
HOLD_MODES = ("still", "posture")
#: Targets this close (canonical px, ~2 cm) to the wrists of a body at rest ask it to stay.
HOLD_TOL_PX = 2.0
#: A reach is done, and holds the pose it reached, when both wrists are this close
#: (canonical px, ~13 cm) to their targets and have come no closer than `STALL_PX` over the
#: last `SETTLE_STEPS` steps: the hand has got as close as it gets. (The Reach policy gets
#: there; left to hold a raised arm it may let it drop.)
REACHED_PX = 15.0
STALL_PX = 0.5
#: A reach that has halved its distance to the targets and then falls back by this much
#: (canonical px) from its closest approach has gone as far as it can: the body returns to
#: the pose of that approach and holds it (the policy fails to hold some targets, overhead).
RELAPSE_PX = 3.0
#: Share of the arm's length a target may lie from its shoulder (a straight arm is at the
#: end of its range, where a reach never quite arrives).
REACH_SHARE = 0.9
#: A body whose keypoints all move less than this per step (canonical px, 2.5 px/s) ...
REST_SPEED_PX = 0.05
#: ... for this many steps in a row has settled ...
SETTLE_STEPS = 10
#: ... and a held body that settles away from its held pose is still after this many (2 s).
LONG_SETTLE_STEPS = 100
#: Letting go fades the released joints' torques to zero over this many steps (0.2 s).
RELAX_STEPS = 10
#: A held body that settles this close (photo px, every keypoint) to its held pose is put
#: back exactly on it.
SNAP_PHOTO_PX = 1.0
#: The posture feedback integrates its error (the learned model's bias) only while nothing
#: pushes the body and every joint is this close (rad) to its posture: a push is not a bias.
INTEGRAL_ZONE = 0.05


@dataclass
class Segment:
    """A part of the plan: ``kind`` "reach" (``targets`` (2, 2) photo px: right, left wrist),
    "track" (``targets`` (steps or steps + 1, 2, 2) photo px) or "passive" (let go; ``relax``
    "arms" or "all", see the module docstring), for ``steps``."""

    kind: str
    steps: int
    targets: np.ndarray | None = None
    label: str = ""
    relax: str = "arms"

    def __post_init__(self) -> None:
        if self.kind not in ("reach", "track", "passive"):
            raise ValueError(f"segment kind must be reach, track or passive, got {self.kind!r}")
        if int(self.steps) < 1:
            raise ValueError(f"a segment needs at least one step, got {self.steps}")
        if self.relax not in RELAX_MODES:
            raise ValueError(f"relax must be one of {', '.join(RELAX_MODES)}, got {self.relax!r}")
        self.steps = int(self.steps)
        if self.targets is not None:
            self.targets = np.asarray(self.targets, np.float64)
            want = (2, 2) if self.kind == "reach" else None
            if want is not None and self.targets.shape != want:
                raise ValueError(f"reach targets must have shape (2, 2), got {self.targets.shape}")
            if self.kind == "track" and (self.targets.ndim != 3 or self.targets.shape[1:] != (2, 2)
                                         or len(self.targets) not in (self.steps, self.steps + 1)):
                raise ValueError(f"a track of {self.steps} steps has shape ({self.steps}(+1), 2, 2), "
                                 f"got {self.targets.shape}")
            if not np.all(np.isfinite(self.targets)):
                raise ValueError("segment targets contain NaN or infinite values")
        self.label = self.label or self.kind


@dataclass
class Frame:
    """One animated frame: ``index`` (0 = the photo), the image, the person's keypoints in
    photo pixels and in the canonical image, and what drove it."""

    index: int
    image: np.ndarray
    photo_keypoints: np.ndarray
    canonical: np.ndarray
    segment: Segment
    push_torque: np.ndarray = field(default_factory=lambda: np.zeros(14))


@dataclass
class _Hold:
    """A pose held: canonical keypoints, joint angles, and the targets it holds for (as asked
    for, before they were moved within reach of the body as it was then)."""

    x: np.ndarray
    q: np.ndarray
    asked: np.ndarray
    targets: np.ndarray


#: The shipped policies photos are animated with: the distilled students, which hold their
#: scores on MuJoCo and on the joint-space world (the paper's PPO, trained on the 2D GRU,
#: exploits that model's errors; docs: benchmarks, Table 2).
ANIMATION_POLICY = "pretrained:distilled"


def load_policy(task: str, policy: str | Path = ANIMATION_POLICY, trust: bool = False) -> Any:
    """A policy with SB3's `predict(obs, deterministic=True)`: "pretrained" (the shipped PPO
    for the task), "pretrained:METHOD" (`puba_agents.shipped.METHODS`), a `policy.pt`, a
    `puba-train` run folder or, with `trust=True`, a PPO .zip."""
    from puba_agents.evaluate import load_policy as load
    if not str(policy).startswith("pretrained") and not Path(policy).exists():
        raise FileNotFoundError(f"policy {policy}: no such file or directory")
    return load(str(policy), ENV_IDS[task], trust)


def animation_dynamics(dynamics: str | None, model_path: str | Path | None) -> str:
    """The world a photo is animated in: `dynamics` if given, else the joint-space world
    ("joint"), unless `model_path` is a 2D model ("learned"). The joint-space world holds
    a pose still and keeps every bone one the body can project; the paper's 2D GRU drifts
    (a pose held 10 s: 84 px against MuJoCo's 27 px on the shipped models)."""
    from puba_env.envs.backend_factory import learned_dynamics
    if dynamics is not None:
        return dynamics
    return "joint" if model_path is None else learned_dynamics(model_path)


class Animator:
    """Photo + fitted body + policy + dynamics + renderer, stepped one frame at a time.

    ``keypoints`` (13, 2) photo pixels, NaN rows (or ``confidence`` below ``min_confidence``)
    for missing joints, which the fitted body fills. ``plan``: `Segment`s played in order.
    ``pushes``: `Push`es with global step numbers. ``policy``: a `load_policy` name or path
    (None: `ANIMATION_POLICY`), an object with ``predict`` (used for every policy-driven
    segment), or a dict of either by task ("reach", "track"); ``model_path`` picks the
    dynamics file; ``dynamics`` "learned" (the paper's 2D GRU), "joint" or "mujoco" (None:
    `animation_dynamics`). ``renderer``: a ready
    `PhotoAnimator` for the fitted keypoints (else one is built, with the person ``mask``
    if given, in the background). ``photo=None`` simulates
    only (`simulate`, no frames); with `BodyFit.identity` as ``fit`` the keypoints are then
    canonical ones, used as the start as they are. ``hold``: one of `HOLD_MODES`.
    """

    def __init__(self, photo: np.ndarray | None, keypoints: np.ndarray, plan: Sequence[Segment],
                 *, confidence: np.ndarray | None = None, min_confidence: float = 0.3,
                 pushes: Sequence[Push] = (), policy: Any = None,
                 model_path: str | Path | None = None, dynamics: str | None = None,
                 replan_steps: int = REPLAN_STEPS, seed: int = 0, smooth: bool = True,
                 fit: BodyFit | None = None, renderer: PhotoAnimator | None = None,
                 trust_pickle: bool = False, hold: str = "still", mask: np.ndarray | None = None) -> None:
        self.photo = None if photo is None else np.asarray(photo)
        self.plan = list(plan)
        if not self.plan:
            raise ValueError("the plan needs at least one segment")
        if hold not in HOLD_MODES:
            raise ValueError(f"hold must be one of {', '.join(HOLD_MODES)}, got {hold!r}")
        self.hold = hold
        self.fit = fit if fit is not None else fit_body(keypoints, confidence, min_confidence)
        self.transfer = BoneTransfer(self.fit.photo_keypoints, self.fit.canonical)
        self._renderer = renderer
        self._renderer_job: Future | None = None
        if renderer is None and self.photo is not None:
            # The photo's set-up (mask, plate, meshes: about a second) runs in a thread while
            # the dynamics start: OpenCV frees the GIL, so the first frame comes sooner.
            pool = ThreadPoolExecutor(1)
            self._renderer_job = pool.submit(PhotoAnimator.for_fit, self.photo, self.fit, confidence, mask)
            pool.shutdown(wait=False)
        self.pushes = list(pushes)
        self.policy_spec = ANIMATION_POLICY if policy is None else policy
        self.trust_pickle = bool(trust_pickle)
        self.model_path = model_path
        self.dynamics = animation_dynamics(dynamics, model_path)
        self.replan_steps = int(replan_steps)
        if self.replan_steps < 1:
            raise ValueError("replan_steps must be positive")
        self.seed = int(seed)
        self.smooth = bool(smooth)
        self.total_steps = sum(s.steps for s in self.plan)
        self._envs: dict[str, Any] = {}
        self._policies: dict[str, Any] = {}
        # Canonical keypoints simulated so far (index 0 = the fitted start) and what drove them.
        self._canonical = [self.fit.canonical.copy()]
        self._segment_of = [0]
        self._push = [np.zeros(14)]
        self._error = [np.nan]  # mean wrist-to-target distance after each step, canonical px
        self._targets: list[np.ndarray] = []  # the canonical targets of each episode, in order
        self._episode_starts: list[int] = []  # the global step each of those episodes began at
        self._seg_index = 0
        self._seg_step = 0  # steps done in the current segment
        self._episode_step = 0
        self._obs = None
        self._env = None
        self._last_env = None  # the env whose episode ran last (kept past its truncation)
        self._emitted = 0
        agent = shared_agent()
        self._agent = agent
        self._posture = Posture(agent)
        straight = agent.rest_qpos()
        straight[[agent.dof_index("r_elbow"), agent.dof_index("l_elbow")]] = 0.0
        self.arm_reach = REACH_SHARE * arm_lengths(agent.keypoints(straight))  # canonical px
        # The body at rest, with no dynamics running: (keypoints, joint angles); the photo's
        # fitted pose to begin with.
        self._rest: tuple[np.ndarray, np.ndarray] | None = (self.fit.canonical.copy(),
                                                             self.fit.qpos.copy())
        self._hold: _Hold | None = None
        self._slow = 0  # steps in a row the body has moved less than REST_SPEED_PX
        self._approach: list[float] = []  # a reach's wrist errors, step by step, same targets
        self._best: tuple[float, np.ndarray, np.ndarray | None] | None = None  # its closest
        self._mode: tuple | None = None  # (segment index, kind, relax) of the last step
        self._last_action = self._posture.holding(self.fit.qpos)
        self._release_from = self._last_action.copy()
        self._release_step = RELAX_STEPS
        self._ref_q = self.fit.qpos.copy()  # the posture the trunk keeps while let go
        self._integral = np.zeros(len(self.fit.qpos))  # of the posture error, rad·s
        self._pushed_now = False
        self._now_targets: np.ndarray | None = None  # the wrists' canonical targets now
        self._box: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def renderer(self) -> PhotoAnimator | None:
        """The photo's renderer (None without a photo); waits for its set-up if need be."""
        if self._renderer is None and self._renderer_job is not None:
            job, self._renderer_job = self._renderer_job, None
            self._renderer = job.result()
        return self._renderer

    # -- set-up helpers ------------------------------------------------------------------
    def _arm_ratio(self) -> np.ndarray:
        """Per wrist, canonical px of target offset per photo px (see `to_canonical_targets`)."""
        s = self.fit.mapping.scale_x
        out = np.empty(2)
        for w, (sh, el, wr) in enumerate(((K["r_shoulder"], K["r_elbow"], K["r_wrist"]),
                                          (K["l_shoulder"], K["l_elbow"], K["l_wrist"]))):
            arm = lambda k: (np.linalg.norm(k[el] - k[sh]) + np.linalg.norm(k[wr] - k[el]))  # noqa: E731
            photo_arm = s * arm(self.fit.photo_keypoints)
            ratio = float(np.clip(arm(self.fit.canonical) / photo_arm, 0.5, 2.0)) if photo_arm > 1e-6 else 1.0
            out[w] = ratio * s
        return out

    def to_canonical_targets(self, photo_points: np.ndarray) -> np.ndarray:
        """Wrist targets (..., 2, 2) in photo px (right, left) to canonical px.

        Each target keeps its offset from where its wrist starts, scaled by how much shorter or
        longer the proxy's arm is than the photo's (at the photo's scale): the photo's arm
        turns by the proxy's angles, so the proxy must reach proportionally for the photo's
        own wrist to land on the target. (Not yet moved within reach: `reachable`.)
        """
        pts = np.asarray(photo_points, np.float64)
        k = self._arm_ratio()
        start_c, start_p = self.fit.canonical[list(WRISTS)], self.fit.photo_keypoints[list(WRISTS)]
        return start_c + k[:, None] * (pts - start_p)

    def to_photo_targets(self, canonical_points: np.ndarray) -> np.ndarray:
        """The inverse of `to_canonical_targets`: canonical wrist targets (..., 2, 2) to photo px."""
        pts = np.asarray(canonical_points, np.float64)
        k = self._arm_ratio()
        start_c, start_p = self.fit.canonical[list(WRISTS)], self.fit.photo_keypoints[list(WRISTS)]
        return start_p + (pts - start_c) / k[:, None]

    def _target_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Per wrist (2, 2) low and high canonical px a target may take: inside the canonical
        image and the wrists' range in the training data."""
        if self._box is None:
            core = self._env_for("reach").unwrapped.core
            size = np.array([core.width, core.height], np.float64) - 1e-3
            wr = list(WRISTS)
            lo = np.maximum(core.kp_min[wr], 0.0)
            hi = np.minimum(core.kp_max[wr], size)
            self._box = (np.minimum(lo, hi), np.maximum(lo, hi))
        return self._box

    def reachable(self, canonical_targets: np.ndarray, keypoints: np.ndarray | None = None
                  ) -> np.ndarray:
        """Canonical wrist targets (..., 2, 2) moved within reach of the body at ``keypoints``
        (default: where it is now), `puba_render.reach.clamp_targets`."""
        x = self._canonical[-1] if keypoints is None else np.asarray(keypoints, np.float64)
        return clamp_targets(canonical_targets, x, self.arm_reach, *self._target_box())

    @property
    def current_targets(self) -> np.ndarray | None:
        """The canonical targets (2, 2) the wrists went for in the last step (reachable ones),
        or None when no reach or track has run yet."""
        return None if self._now_targets is None else self._now_targets.copy()

    def policy_for(self, task: str) -> Any:
        if task not in self._policies:
            spec = self.policy_spec
            if isinstance(spec, Mapping):  # one per task (a studio shares loaded ones)
                spec = spec[task]
            self._policies[task] = (load_policy(task, spec, self.trust_pickle)
                                    if isinstance(spec, (str, Path)) else spec)
        return self._policies[task]

    def _env_for(self, task: str):
        if task not in self._envs:
            kw: dict[str, Any] = {"horizon": self.replan_steps, "dynamics": self.dynamics}
            if self.model_path is not None:
                kw["model_path"] = str(self.model_path)
            self._envs[task] = gym.make(ENV_IDS[task], max_episode_steps=self.replan_steps, **kw)
        return self._envs[task]

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    # -- simulation ----------------------------------------------------------------------
    def _local_pushes(self, t0: int) -> list[Push]:
        out = []
        for p in self.pushes:
            if p.end > t0 and p.start < t0 + self.replan_steps:
                out.append(Push(p.torques, max(0, p.start - t0), p.end - t0))
        return out

    def _pushed(self, t: int) -> bool:
        """Whether a push acts in the step from frame t to t + 1."""
        return any(p.start <= t < p.end for p in self.pushes)

    def _asked_targets(self, seg: Segment, x: np.ndarray) -> np.ndarray:
        """The reach segment's targets, canonical px, as asked for (wherever they are)."""
        return self.to_canonical_targets(seg.targets) if seg.targets is not None else x[list(WRISTS)]

    def _reach_targets(self, seg: Segment, x: np.ndarray) -> np.ndarray:
        """The reach segment's targets, canonical px, within reach of the body at x."""
        return self.reachable(self._asked_targets(seg, x), x)

    def _begin_episode(self) -> None:
        seg = self.plan[self._seg_index]
        task = "reach" if seg.kind == "passive" else seg.kind
        env = self._env_for(task)
        core = env.unwrapped.core
        # The envs start only inside the canonical image; a body that left it re-plans from
        # the nearest pose inside.
        x = np.clip(self._canonical[-1], 0.0, np.array([core.width, core.height]) - 1e-3)
        n = min(self.replan_steps, seg.steps - self._seg_step)
        if seg.kind == "track":
            tr = seg.targets
            if tr is None:
                tr = np.repeat(self.fit.photo_keypoints[list(WRISTS)][None], seg.steps + 1, axis=0)
            elif len(tr) == seg.steps:
                tr = np.concatenate([tr[:1], tr])
            part = tr[self._seg_step:self._seg_step + n + 1]
            part = np.concatenate([part, np.repeat(part[-1:], self.replan_steps + 1 - len(part), 0)])
            targets = self.reachable(self.to_canonical_targets(part), x)
            targets[0] = x[list(WRISTS)]
        elif seg.kind == "reach":
            targets = self._now_targets if self._now_targets is not None else \
                self._reach_targets(seg, x)
        else:
            targets = x[list(WRISTS)].copy()
        t0 = len(self._canonical) - 1
        options = {"keypoints": x, "targets": targets, "pushes": self._local_pushes(t0)}
        if self._rest is not None:
            # The body is at rest (the photo's start, a new segment, or after being still):
            # the dynamics start there, with the body's own joint angles.
            options["qpos"] = self._rest[1]
            self._slow = 0
        elif self._seg_step > 0 and self._can_continue(env, x):
            # A re-plan within a segment is the policy's business, not the body's: the
            # dynamics go on from their own state. Restarting the learned model from the pose
            # reached (its hidden state rebuilt from keypoints, offsets and the holding
            # torque) gives every re-plan a small jolt, and a held pose slumped by 30 px in
            # 8 s of such re-plans.
            options = {"continue": True, "targets": targets, "pushes": options["pushes"]}
        else:
            # The body left the image and was clipped back in (or another env ran): carry the
            # motion on from the clipped pose.
            options["offsets"] = self._canonical[-1] - self._canonical[-2]
        try:
            self._obs, info = env.reset(seed=self.seed + t0, options=options)
        except ValueError as exc:
            raise RuntimeError(f"cannot continue the animation at step {t0}: {exc}") from None
        if t0 == 0:
            self._error[0] = float(np.asarray(info["task_error_px"]).reshape(-1)[0])
        self._targets.append(np.asarray(targets, np.float64)[:n + 1] if seg.kind == "track"
                             else np.asarray(targets, np.float64))
        self._episode_starts.append(t0)
        self._env = self._last_env = env
        self._episode_step = 0
        self._rest = None

    def _can_continue(self, env, x: np.ndarray) -> bool:
        """Whether the running episode of `env` is where the animation stands (the same env
        ran last and its body was not clipped back into the image)."""
        return self._last_env is env and np.allclose(env.unwrapped.core.x[0], x)

    def _body_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles and velocities of the body now (exact on MuJoCo and the joint-space
        model; fitted from the keypoints on a 2D model)."""
        if self._rest is not None:
            return self._rest[1].copy(), np.zeros_like(self._rest[1])
        env = self._env if self._env is not None else self._last_env
        return env.unwrapped.core.body_state(0)

    def _switch(self, seg: Segment, new_segment: bool) -> None:
        """What changes when a segment begins, or (in a live session) when its kind does."""
        if new_segment and self._rest is None:
            # A new segment restarts the dynamics at rest from the pose reached.
            q, _ = self._body_state()
            self._rest = (self._canonical[-1].copy(), q)
            self._env = None
        if self._rest is not None:
            self._last_action = self._posture.holding(self._rest[1])
        self._hold = None
        self._slow = 0
        self._approach, self._best = [], None
        self._integral[:] = 0.0
        if seg.kind == "passive":
            self._release_from = self._last_action.copy()
            self._release_step = 0
            self._ref_q = self._body_state()[0]

    def _update_hold(self, seg: Segment, x: np.ndarray, pushed: bool) -> np.ndarray:
        """Enter or leave the hold of a reach; the targets the wrists go for now."""
        asked = self._asked_targets(seg, x)
        h = self._hold
        if h is not None and np.abs(asked - h.asked).max() > HOLD_TOL_PX:
            self._hold = h = None  # asked to go somewhere else
        if h is not None:
            # A pushed body's shoulders move: the held targets stay where they were.
            return h.targets
        targets = self.reachable(asked, x)
        if self._now_targets is None or np.abs(targets - self._now_targets).max() > HOLD_TOL_PX \
                or pushed:
            self._approach, self._best = [], None  # a new approach
        err = float(np.linalg.norm(x[list(WRISTS)] - targets, axis=1).max())
        a = self._approach
        a.append(err)
        if len(a) > SETTLE_STEPS + 2:  # the first error and the last few are all it needs
            del a[1:-(SETTLE_STEPS + 1)]
        if pushed:
            return targets
        if (self._rest is not None and err <= HOLD_TOL_PX) or (
                len(a) > SETTLE_STEPS and err <= REACHED_PX and a[-SETTLE_STEPS - 1] - err <= STALL_PX):
            self._hold = _Hold(x.copy(), self._body_state()[0], asked.copy(), targets.copy())
            self._integral[:] = 0.0
        elif self._best is not None and self._best[0] <= 0.5 * a[0] and err > self._best[0] + RELAPSE_PX:
            _, bx, bq = self._best
            if bq is None:
                bq = self._fit_pose(bx)
            self._hold = _Hold(bx.copy(), bq, asked.copy(), targets.copy())
            self._integral[:] = 0.0
        elif self._best is None or err < self._best[0]:
            self._best = (err, x.copy(), self._exact_pose())
        return targets

    def _exact_pose(self) -> np.ndarray | None:
        """The body's joint angles now where the dynamics keep them (MuJoCo, the joint-space
        model), else None."""
        if self._rest is not None:
            return self._rest[1].copy()
        env = self._env if self._env is not None else self._last_env
        if env is None or getattr(env.unwrapped.core.backend, "qvel", None) is None:
            return None
        return env.unwrapped.core.body_state(0)[0]

    def _fit_pose(self, x: np.ndarray) -> np.ndarray:
        """Joint angles of keypoints x, fitted by 2D IK from the body's present ones."""
        from puba_render.fit import _solver
        q = self._body_state()[0]
        return self._agent.clip_qpos(_solver()[1].solve_2d(x, q_init=q, q_prior=q).qpos)

    def _is_still(self, seg: Segment, pushed: bool) -> bool:
        """Whether the body stays as it is this step: it is at rest, nothing pushes it, and
        what drives it asks for no motion."""
        if pushed or self.hold != "still":
            return False
        at_rest = self._rest is not None or self._slow >= SETTLE_STEPS
        if seg.kind == "reach":
            h = self._hold
            if h is None or not at_rest:
                return False
            # A held body stops where it holds, once back: a slow creep back is still coming
            # back (the posture feedback's last, integral, part is slow), unless it lasts.
            return (self._rest is not None or self._slow >= LONG_SETTLE_STEPS
                    or self._near_hold(self._canonical[-1]))
        if seg.kind == "passive":
            return self._release_step >= RELAX_STEPS and at_rest
        return False

    def _near_hold(self, x: np.ndarray) -> bool:
        """Whether keypoints x lie within `SNAP_PHOTO_PX` of the held pose's."""
        h = self._hold
        return h is not None and np.abs(x - h.x).max() <= SNAP_PHOTO_PX * self.fit.mapping.scale_x

    def _stay(self, seg: Segment) -> None:
        """One step of a body that stays where it is: the dynamics are not stepped."""
        if self._rest is None:
            x = self._canonical[-1]
            h = self._hold
            if self._near_hold(x):
                self._rest = (h.x.copy(), h.q.copy())  # back exactly on the held pose
            else:
                self._rest = (x.copy(), self._body_state()[0])
            self._env = None  # moving again starts the dynamics at rest from here
            self._last_action = self._posture.holding(self._rest[1])
        x = self._rest[0]
        self._canonical.append(x.copy())
        self._segment_of.append(self._seg_index)
        self._push.append(np.zeros(14))
        if seg.kind == "reach" and self._now_targets is not None:
            err = float(np.linalg.norm(x[list(WRISTS)] - self._now_targets, axis=1).mean())
        else:
            err = self._error[-1]
        self._error.append(err)
        if len(self._error) == 2 and np.isnan(self._error[0]):
            self._error[0] = err

    def _action(self, seg: Segment) -> np.ndarray:
        if seg.kind == "track" or (seg.kind == "reach" and self._hold is None):
            # One observation: BLAS threads would only wait on each other (a 1024-wide
            # policy takes 8 ms a step with two busy cores' threads, 0.2 ms on one).
            with BlasThreads(1):
                action, _ = self.policy_for(seg.kind).predict(self._obs, deterministic=True)
            return np.asarray(action, np.float64).reshape(-1)
        q, qvel = self._body_state()
        ref = self._hold.q if seg.kind == "reach" else self._ref_q
        if not self._pushed_now and np.abs(ref - q).max() < INTEGRAL_ZONE:
            self._integral += (ref - q) * self._agent.dt
        if seg.kind == "reach":  # holding the pose
            return self._posture.action(q, qvel, ref, integral=self._integral)
        # Let go: the released joints' torques fade from what they were to zero.
        k = min(1.0, (self._release_step + 1) / RELAX_STEPS)
        w = 0.5 * (1.0 + np.cos(np.pi * k))
        released = np.zeros(len(q))
        if seg.relax == "arms":
            trunk = self._posture.trunk
            released[trunk] = self._posture.action(q, qvel, ref, trunk, self._integral)[trunk]
        return w * self._release_from + (1.0 - w) * released

    def _advance(self, seg: Segment) -> None:
        """One step of the dynamics."""
        if self._env is None or self._episode_step >= self.replan_steps:
            self._begin_episode()
        if seg.kind == "reach" and self._now_targets is not None:
            core = self._env.unwrapped.core
            if not np.array_equal(core.targets[0], self._now_targets):
                core.targets[0] = self._now_targets
                core.refresh_targets(np.zeros(1, dtype=np.int64))
                self._obs = self._env.unwrapped._obs()
        action = self._action(seg)
        self._obs, _, terminated, truncated, info = self._env.step(action.astype(np.float32))
        self._last_action = action
        self._episode_step += 1
        x_new = np.asarray(info["keypoints"], np.float64).reshape(NUM_KEYPOINTS, 2)
        speed = float(np.abs(x_new - self._canonical[-1]).max())
        self._canonical.append(x_new)
        self._segment_of.append(self._seg_index)
        self._push.append(np.asarray(info["push_torque"], np.float64).reshape(-1))
        self._error.append(float(np.asarray(info["task_error_px"]).reshape(-1)[0]))
        if seg.kind == "passive" and self._release_step < RELAX_STEPS:
            self._slow = 0  # still letting go
        else:
            self._slow = self._slow + 1 if speed < REST_SPEED_PX else 0
        if seg.kind == "passive":
            self._release_step += 1
        # A fall ends an env's episode ("terminated"), not an animation: the person goes on
        # moving until the horizon, when the policy re-plans from wherever they are.
        if truncated:
            self._env = None

    def simulate_step(self) -> bool:
        """Advance the dynamics one step; False once the plan is done."""
        if self._seg_index >= len(self.plan):
            return False
        seg = self.plan[self._seg_index]
        mode = (self._seg_index, seg.kind, seg.relax)
        if mode != self._mode:
            self._switch(seg, new_segment=self._mode is None or self._mode[0] != self._seg_index)
            self._mode = mode
        t = len(self._canonical) - 1
        x = self._canonical[-1]
        pushed = self._pushed_now = self._pushed(t)
        if pushed:
            self._slow = 0  # a pushed body has not settled, however slowly it moves
        if seg.kind == "reach":
            self._now_targets = self._update_hold(seg, x, pushed)
        if self._is_still(seg, pushed):
            self._stay(seg)
        else:
            self._advance(seg)
        self._seg_step += 1
        if self._seg_step >= seg.steps:
            self._seg_index += 1
            self._seg_step = 0
            self._env = None  # a new segment restarts the dynamics at rest from the pose reached
        return True

    def simulate(self) -> np.ndarray:
        """Run the whole plan; the canonical keypoints (T + 1, 13, 2)."""
        while self.simulate_step():
            pass
        return np.asarray(self._canonical)

    @property
    def canonical(self) -> np.ndarray:
        """Canonical keypoints simulated so far, (steps done + 1, 13, 2)."""
        return np.asarray(self._canonical)

    @property
    def steps_done(self) -> int:
        """Steps simulated so far (without copying what they made, as `canonical` does)."""
        return len(self._canonical) - 1

    def canonical_at(self, t: int) -> np.ndarray:
        """Canonical keypoints (13, 2) of simulated frame t (negative: from the newest)."""
        return self._canonical[t]

    @property
    def push_torque(self) -> np.ndarray:
        """The push torque (N·m) of the step leading to each simulated frame, (T + 1, 14)."""
        return np.asarray(self._push)

    @property
    def task_error_px(self) -> np.ndarray:
        """Mean wrist-to-target distance (canonical px) at each simulated frame."""
        return np.asarray(self._error)

    @property
    def episode_targets(self) -> list[np.ndarray]:
        """The canonical targets each episode (re-plan) was given, in order."""
        return list(self._targets)

    def extend(self, segments: Sequence[Segment]) -> None:
        """Play ``segments`` after the plan's (a chain of targets growing while it plays); the
        frames to come are those of the longer plan from the start."""
        self.plan.extend(segments)
        self.total_steps = sum(s.steps for s in self.plan)

    def preview(self, t: int, count: int = 6) -> np.ndarray | None:
        """The canonical wrist targets (count, 2, 2) a tracking policy sees in frame t's state
        (the next point, then the preview), or None where frame t is not tracking."""
        if not 0 <= t < len(self._segment_of) or self.plan[min(self._segment_of[t], len(self.plan) - 1)].kind != "track":
            return None
        i = int(np.searchsorted(self._episode_starts, t, side="right")) - 1
        if i < 0:
            return None
        tg = self._targets[i]
        k = np.minimum(np.arange(t - self._episode_starts[i] + 1, t - self._episode_starts[i] + 1 + count),
                       len(tg) - 1)
        return tg[k] if tg.ndim == 3 else None

    # -- frames --------------------------------------------------------------------------
    def smoothed(self, t: int) -> np.ndarray:
        """Canonical keypoints of frame t, averaged over a symmetric window of up to 11
        frames (smaller near the ends, so the first and last frames are exact)."""
        seq = self._canonical
        last = self.total_steps
        h = min(SMOOTH_HALF, t, last - t) if self.smooth else 0
        h = min(h, len(seq) - 1 - t)
        return np.mean(seq[t - h:t + h + 1], axis=0)

    def photo_keypoints(self, t: int) -> np.ndarray:
        return self.transfer(self.smoothed(t))

    def step(self) -> Frame | None:
        """The next frame (simulating as far ahead as its smoothing needs), or None at the end."""
        if self.renderer is None:
            raise RuntimeError("this Animator has no photo: use simulate()")
        t = self._emitted
        if t > self.total_steps:
            return None
        while len(self._canonical) - 1 < min(t + SMOOTH_HALF, self.total_steps):
            self.simulate_step()
        kp = self.photo_keypoints(t)
        frame = Frame(index=t, image=self.renderer.render(kp), photo_keypoints=kp,
                      canonical=self.smoothed(t), segment=self.plan[min(self._segment_of[t], len(self.plan) - 1)],
                      push_torque=self._push[t])
        self._emitted += 1
        return frame

    def frames(self) -> Iterator[Frame]:
        """Every frame of the plan, 0 to total_steps."""
        while True:
            f = self.step()
            if f is None:
                return
            yield f
