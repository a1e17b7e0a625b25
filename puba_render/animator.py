"""One object that animates a person in a photo, one frame at a time.

`Animator` holds everything a frame needs: the photo, the proxy body fitted to it
(`puba_render.fit`), a goal-conditioned policy, the dynamics (any model the envs load), the
bone-by-bone transfer to the photo's own skeleton (`puba_render.transfer`) and the renderer.
A plan is a chain of segments (reach targets, a track, or passive: zero torque), each as long
as the user wants; the policy re-plans every `replan_steps` steps (its training horizon) by
restarting an episode from the pose reached and its motion (a new segment starts at rest).
Pushes are scheduled in global steps. `step()` advances one frame; `frames()` yields them with
the paper's window-11 smoothing, whose window shrinks symmetrically at the start so that
frame 0 is the photo. `puba-animate` and any other
front end (a browser studio) drive this same object.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import gymnasium as gym
import numpy as np

from puba_env import ENV_IDS  # importing puba_env registers the envs
from puba_env.envs.core import Push
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_env.skeleton import L_WRIST, NUM_KEYPOINTS, R_WRIST
from puba_render.fit import BodyFit, fit_body
from puba_render.photo import PhotoAnimator
from puba_render.transfer import BoneTransfer

WRISTS = (R_WRIST, L_WRIST)
REPLAN_STEPS = 50
SMOOTH_HALF = 5  # the paper's window of 11 frames


@dataclass
class Segment:
    """A part of the plan: ``kind`` "reach" (``targets`` (2, 2) photo px: right, left wrist),
    "track" (``targets`` (steps or steps + 1, 2, 2) photo px) or "passive", for ``steps``."""

    kind: str
    steps: int
    targets: np.ndarray | None = None
    label: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("reach", "track", "passive"):
            raise ValueError(f"segment kind must be reach, track or passive, got {self.kind!r}")
        if int(self.steps) < 1:
            raise ValueError(f"a segment needs at least one step, got {self.steps}")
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


def load_policy(task: str, policy: str | Path = "pretrained", trust: bool = False) -> Any:
    """A policy with SB3's `predict(obs, deterministic=True)`: "pretrained" (the shipped one for
    the task), a `policy.pt`, a `puba-train` run folder or, with `trust=True`, a PPO .zip."""
    from puba_agents.evaluate import load_policy as load
    if str(policy) != "pretrained" and not Path(policy).exists():
        raise FileNotFoundError(f"policy {policy}: no such file or directory")
    return load(str(policy), ENV_IDS[task], trust)


class Animator:
    """Photo + fitted body + policy + dynamics + renderer, stepped one frame at a time.

    ``keypoints`` (13, 2) photo pixels, NaN rows (or ``confidence`` below ``min_confidence``)
    for missing joints, which the fitted body fills. ``plan``: `Segment`s played in order.
    ``pushes``: `Push`es with global step numbers. ``policy``: "pretrained", a path, or an
    object with ``predict`` (used for every policy-driven segment); ``model_path`` picks the
    dynamics checkpoint; ``dynamics`` "learned" or "mujoco". ``renderer``: a ready
    `PhotoAnimator` for the fitted keypoints (else one is built). ``photo=None`` simulates
    only (`simulate`, no frames); with `BodyFit.identity` as ``fit`` the keypoints are then
    canonical ones, used as the start as they are.
    """

    def __init__(self, photo: np.ndarray | None, keypoints: np.ndarray, plan: Sequence[Segment],
                 *, confidence: np.ndarray | None = None, min_confidence: float = 0.3,
                 pushes: Sequence[Push] = (), policy: Any = "pretrained",
                 model_path: str | Path | None = None, dynamics: str = "learned",
                 replan_steps: int = REPLAN_STEPS, seed: int = 0, smooth: bool = True,
                 fit: BodyFit | None = None, renderer: PhotoAnimator | None = None,
                 trust_pickle: bool = False) -> None:
        self.photo = None if photo is None else np.asarray(photo)
        self.plan = list(plan)
        if not self.plan:
            raise ValueError("the plan needs at least one segment")
        self.fit = fit if fit is not None else fit_body(keypoints, confidence, min_confidence)
        self.transfer = BoneTransfer(self.fit.photo_keypoints, self.fit.canonical)
        if renderer is None and self.photo is not None:
            renderer = PhotoAnimator(self.photo, self.fit.photo_keypoints, textured=self.fit.given,
                                     layer_depth=self._layer_depth())
        self.renderer = renderer
        self.pushes = list(pushes)
        self.policy_spec = policy
        self.trust_pickle = bool(trust_pickle)
        self.model_path = model_path
        self.dynamics = dynamics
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
        self._seg_index = 0
        self._seg_step = 0  # steps done in the current segment
        self._episode_step = 0
        self._obs = None
        self._env = None
        self._last_env = None  # the env whose episode ran last (kept past its truncation)
        self._emitted = 0

    # -- set-up helpers ------------------------------------------------------------------
    def _layer_depth(self) -> dict[str, float]:
        """Camera distance of each arm and of the head in the fitted pose: the renderer draws
        the nearest last."""
        d = self.fit.depth
        out = {side: float(np.mean(d[[K[f"{side}_elbow"], K[f"{side}_wrist"]]])) for side in "lr"}
        out["head"] = float(np.mean(d[[K["nose"], K["head"]]]))
        return out

    def to_canonical_targets(self, photo_points: np.ndarray) -> np.ndarray:
        """Wrist targets (..., 2, 2) in photo px (right, left) to canonical px.

        Each target keeps its offset from where its wrist starts, scaled by how much shorter or
        longer the proxy's arm is than the photo's (at the photo's scale): the photo's arm
        turns by the proxy's angles, so the proxy must reach proportionally for the photo's
        own wrist to land on the target.
        """
        pts = np.asarray(photo_points, np.float64)
        s = self.fit.mapping.scale_x
        out = np.empty_like(pts)
        for w, (sh, el, wr) in enumerate(((K["r_shoulder"], K["r_elbow"], K["r_wrist"]),
                                          (K["l_shoulder"], K["l_elbow"], K["l_wrist"]))):
            arm = lambda k: (np.linalg.norm(k[el] - k[sh]) + np.linalg.norm(k[wr] - k[el]))  # noqa: E731
            photo_arm = s * arm(self.fit.photo_keypoints)
            ratio = float(np.clip(arm(self.fit.canonical) / photo_arm, 0.5, 2.0)) if photo_arm > 1e-6 else 1.0
            out[..., w, :] = self.fit.canonical[wr] + ratio * s * (pts[..., w, :] - self.fit.photo_keypoints[wr])
        return out

    def policy_for(self, task: str) -> Any:
        if task not in self._policies:
            spec = self.policy_spec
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
            targets = self.to_canonical_targets(part)
            targets[0] = x[list(WRISTS)]
        elif seg.targets is not None:
            targets = self.to_canonical_targets(seg.targets)
        else:
            targets = x[list(WRISTS)].copy()
        t0 = len(self._canonical) - 1
        options = {"keypoints": x, "targets": targets, "pushes": self._local_pushes(t0)}
        if self._seg_step > 0 and self._can_continue(env, x):
            # A re-plan within a segment is the policy's business, not the body's: the
            # dynamics go on from their own state. Restarting the learned model from the pose
            # reached (its hidden state rebuilt from keypoints, offsets and the holding
            # torque) gives every re-plan a small jolt, and a held pose slumped by 30 px in
            # 8 s of such re-plans.
            options = {"continue": True, "targets": targets, "pushes": options["pushes"]}
        elif self._seg_step > 0:
            # The body left the image and was clipped back in (or another env ran): carry the
            # motion on from the clipped pose.
            options["offsets"] = self._canonical[-1] - self._canonical[-2]
        elif t0 == 0:
            # The photo's own start: the fitted body, not a fresh lift of its keypoints.
            options["qpos"] = self.fit.qpos
        try:
            self._obs, info = env.reset(seed=self.seed + t0, options=options)
        except ValueError as exc:
            raise RuntimeError(f"cannot continue the animation at step {t0}: {exc}") from None
        if t0 == 0:
            self._error[0] = float(np.asarray(info["task_error_px"]).reshape(-1)[0])
        self._targets.append(np.asarray(targets, np.float64)[:n + 1] if seg.kind == "track"
                             else np.asarray(targets, np.float64))
        self._env = self._last_env = env
        self._episode_step = 0

    def _can_continue(self, env, x: np.ndarray) -> bool:
        """Whether the running episode of `env` is where the animation stands (the same env
        ran last and its body was not clipped back into the image)."""
        return self._last_env is env and np.allclose(env.unwrapped.core.x[0], x)

    def simulate_step(self) -> bool:
        """Advance the dynamics one step; False once the plan is done."""
        if self._seg_index >= len(self.plan):
            return False
        seg = self.plan[self._seg_index]
        if self._env is None or self._episode_step >= self.replan_steps:
            self._begin_episode()
        if seg.kind == "passive":
            action = np.zeros(14, np.float32)
        else:
            action, _ = self.policy_for(seg.kind).predict(self._obs, deterministic=True)
        self._obs, _, terminated, truncated, info = self._env.step(action)
        self._episode_step += 1
        self._canonical.append(np.asarray(info["keypoints"], np.float64).reshape(NUM_KEYPOINTS, 2))
        self._segment_of.append(self._seg_index)
        self._push.append(np.asarray(info["push_torque"], np.float64).reshape(-1))
        self._error.append(float(np.asarray(info["task_error_px"]).reshape(-1)[0]))
        self._seg_step += 1
        # A fall ends an env's episode ("terminated"), not an animation: the person goes on
        # moving until the horizon, when the policy re-plans from wherever they are.
        if truncated:
            self._env = None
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
