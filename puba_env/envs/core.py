"""The batched core behind every PUBA env front-end.

One object holds, for B envs at once, the dynamics backend's state, the keypoints, the targets,
the step counters, the push schedules and one random generator per env. `reset(idx, ...)` and
`step(actions)` work on arrays; the Gymnasium env (B = 1), the native vector env and the SB3
adapter are thin layers over it, so all three compute exactly the same thing. The per-step
arithmetic itself is in the compiled `kernels` module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.envs import kernels
from puba_env.envs import validation as check
from puba_env.envs.backend_factory import DYNAMICS, make_backend
from puba_env.envs.tasks import back_and_forth, check_points, make_task
from puba_env.pool import WRISTS, load_pool
from puba_env.skeleton import HEAD, NECK, NUM_KEYPOINTS

NUM_DOFS = 14

#: The paper's perturbation: an impulse torque on the waist from t = 20 to t = 30, a lateral
#: bend towards the person's right (image left: "pushed to the left"). With zero policy torque,
#: 150 N·m moves the thorax by 33 px at t = 30 on MuJoCo (where the waist reaches its 35°
#: range limit) and by 18 px at t = 30 (34 px at most) on the shipped learned model
#: (benchmarks/push_displacement.py, 64 test episodes).
PAPER_PUSH: dict[str, Any] = {"joint": "waist_lateral", "torque": -150.0, "start": 20, "end": 30}


@dataclass(frozen=True)
class Push:
    """An impulse: torques (N·m) on named DoFs from step `start` (inclusive) to `end`."""

    torques: Mapping[str, float]
    start: int
    end: int

    @staticmethod
    def parse(spec: "Push | Mapping[str, Any]") -> "Push":
        """A checked Push from a Push or a dict (`joint` + `torque`, or `joints`: {name:
        torque}; `start`, `end` step indices, end exclusive). Joint names are checked by
        the core, which knows the agent."""
        if isinstance(spec, Push):
            spec = {"joints": dict(spec.torques), "start": spec.start, "end": spec.end}
        if not isinstance(spec, Mapping):
            raise TypeError(f"a push must be a dict (joint, torque, start, end) or a Push, got "
                            f"{type(spec).__name__} {spec!r}")
        spec = dict(spec)
        if "joints" in spec:
            joints = spec.pop("joints")
            if "joint" in spec or "torque" in spec:
                raise ValueError("a push takes either 'joint' and 'torque' or a 'joints' dict")
            if not isinstance(joints, Mapping) or not joints:
                raise ValueError(f"push 'joints' must be a non-empty dict of joint name -> "
                                 f"torque (N·m), got {joints!r}")
            torques = {_joint_name(k): check.real("push torque on " + str(k), t)
                       for k, t in joints.items()}
        elif "joint" in spec:
            joint = _joint_name(spec.pop("joint"))
            if "torque" not in spec:
                raise ValueError(f"the push on {joint!r} has no 'torque' (N·m)")
            torques = {joint: check.real(f"push torque on {joint}", spec.pop("torque"))}
        else:
            raise ValueError(f"a push needs 'joint' and 'torque' or a 'joints' dict: {spec}")
        for key in ("start", "end"):
            if key not in spec:
                raise ValueError(f"a push needs '{key}' (a step index)")
        start = check.integer("push start", spec.pop("start"), lo=0)
        end = check.integer("push end", spec.pop("end"))
        if end <= start:
            raise ValueError(f"push end ({end}) must be after its start ({start}): the push "
                             f"acts on steps start .. end - 1")
        if spec:
            raise ValueError(f"unknown push keys {sorted(spec)}; known: joint, torque, joints, "
                             f"start, end")
        return Push(torques=torques, start=start, end=end)


def _joint_name(name: Any) -> str:
    if not isinstance(name, str):
        raise TypeError(f"a push's joint must be a DoF name (str), got {type(name).__name__}")
    return name


@dataclass(frozen=True)
class RandomPush:
    """Random pushes for robust training: each episode gets one with probability `prob`."""

    prob: float = 0.5
    magnitude: tuple[float, float] = (50.0, 200.0)  # N·m, sign drawn at random
    duration: tuple[int, int] = (5, 15)  # steps
    start: tuple[int, int] = (5, 35)  # first step, drawn uniformly
    joints: tuple[str, ...] = ("waist_lateral", "waist_twist", "waist_flex")

    @staticmethod
    def parse(spec: "RandomPush | Mapping[str, Any] | None") -> "RandomPush | None":
        """A checked RandomPush from a RandomPush, a dict of its fields, or None."""
        if spec is None:
            return None
        if isinstance(spec, RandomPush):
            spec = {k: getattr(spec, k) for k in RandomPush.__dataclass_fields__}
        fields = ", ".join(RandomPush.__dataclass_fields__)
        if not isinstance(spec, Mapping):
            raise TypeError(f"random_push must be a dict of {fields}, got "
                            f"{type(spec).__name__}")
        unknown = set(spec) - set(RandomPush.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown random_push keys {sorted(unknown)}; known: "
                             f"{', '.join(RandomPush.__dataclass_fields__)}")
        d = RandomPush()
        joints = spec.get("joints", d.joints)
        if isinstance(joints, str) or not hasattr(joints, "__len__") or len(joints) == 0:
            raise ValueError(f"random_push joints must be a non-empty list of DoF names, got "
                             f"{joints!r}")
        return RandomPush(
            prob=check.real("random_push prob", spec.get("prob", d.prob), 0.0, 1.0),
            magnitude=check.interval("random_push magnitude",
                                     spec.get("magnitude", d.magnitude), "real", lo=0.0),
            duration=check.interval("random_push duration", spec.get("duration", d.duration),
                                    "int", lo=1),
            start=check.interval("random_push start", spec.get("start", d.start), "int", lo=0),
            joints=tuple(_joint_name(j) for j in joints))


@dataclass(frozen=True)
class RewardWeights:
    """Default weights keep a living step's reward positive for any wrist error the image
    allows (2 × 100 px costs 1.0), so ending an episode early never pays."""

    task: float = 0.005  # per pixel of wrist error (sum over both wrists)
    upright: float = 0.01  # per pixel that the neck or head sags below the default pose
    ctrl: float = 0.02  # per unit of ‖a‖, a the normalised action
    alive: float = 1.0


DEFAULT_WEIGHTS = RewardWeights()


@dataclass
class CoreConfig:
    task: str = "reach"
    dynamics: str = "learned"
    model_path: str | Path | None = None
    pool_path: str | Path | None = None
    pool_split: str = "train"
    horizon: int = 50
    weights: RewardWeights = field(default_factory=RewardWeights)
    success_threshold_px: float = 10.0
    fall_threshold_px: float = 40.0
    pushes: Sequence[Push] = ()
    random_push: RandomPush | None = None
    passive: bool = False
    num_threads: int | None = None
    #: Project the learned model's keypoints onto the bone lengths the body can project.
    bone_limits: bool = True


#: Largest per-step keypoint offset a reset may start with (canonical px): a quarter of the
#: image in 20 ms; the training data's fastest steps move about 30.
MAX_START_OFFSET_PX = 64.0
#: Joint speeds a reset option 'qvel' may give, rad/s (people's fastest arm motion is ~20).
MAX_START_QVEL = 50.0

DEFAULT_HORIZON = 50  # the paper's episode length, and the registered max_episode_steps

#: What `reset(options=...)` reads. 'continue': True starts the episode where the env's body
#: is, in its motion, with the dynamics' whole state kept (MuJoCo's bodies, the learned model's
#: hidden state): episodes chained so are one long motion, as a re-plan needs.
RESET_OPTIONS = ("keypoints", "offsets", "targets", "pushes", "qpos", "qvel", "continue")


def resolve_horizon(horizon: Any, max_episode_steps: Any) -> int:
    """The horizon of a vector env or the SB3 adapter: `max_episode_steps`, unless `horizon`
    is given too, in which case the two must agree."""
    if max_episode_steps is not None:
        max_episode_steps = check.integer("max_episode_steps", max_episode_steps, lo=1)
    if horizon is None:
        return max_episode_steps if max_episode_steps is not None else DEFAULT_HORIZON
    horizon = check.integer("horizon", horizon, lo=1)
    if max_episode_steps is not None and horizon != max_episode_steps:
        raise ValueError(f"horizon={horizon} differs from max_episode_steps={max_episode_steps}; "
                         f"give max_episode_steps alone (the horizon follows it)")
    return horizon


def make_config(task: str, *, w_task: float = DEFAULT_WEIGHTS.task,
                w_upright: float = DEFAULT_WEIGHTS.upright, w_ctrl: float = DEFAULT_WEIGHTS.ctrl,
                w_alive: float = DEFAULT_WEIGHTS.alive, pushes: Sequence[Any] = (),
                **kwargs: Any) -> CoreConfig:
    """A checked CoreConfig from the env constructors' flat keyword arguments.

    Every argument is checked here (type, finiteness, range), so that a bad one fails with
    its name instead of as a NaN reward or an episode that ends at once.
    """
    unknown = set(kwargs) - set(CoreConfig.__dataclass_fields__)
    if unknown:
        raise TypeError(f"unknown PUBA env arguments: {', '.join(sorted(unknown))}")
    weights = RewardWeights(*(check.real(name, w, lo=0.0) for name, w in (
        ("w_task", w_task), ("w_upright", w_upright), ("w_ctrl", w_ctrl), ("w_alive", w_alive))))
    if isinstance(pushes, (Mapping, str, bytes)) or not isinstance(pushes, Sequence):
        raise TypeError(f"pushes must be a list of push dicts (joint, torque, start, end), got "
                        f"{type(pushes).__name__} {pushes!r}")
    c = CoreConfig(task=task, weights=weights, pushes=tuple(Push.parse(p) for p in pushes),
                   **kwargs)
    check.choice("dynamics", c.dynamics, DYNAMICS)
    c.model_path = check.model_paths("model_path", c.model_path)
    c.pool_path = check.optional_path("pool_path", c.pool_path)
    check.choice("pool_split", c.pool_split, ("train", "test"))
    c.horizon = check.integer("horizon", c.horizon, lo=1)
    c.success_threshold_px = check.real("success_threshold_px", c.success_threshold_px,
                                        lo=0.0, lo_open=True)
    c.fall_threshold_px = check.real("fall_threshold_px", c.fall_threshold_px, lo=0.0,
                                     lo_open=True)
    c.random_push = RandomPush.parse(c.random_push)
    c.passive = check.boolean("passive", c.passive)
    c.bone_limits = check.boolean("bone_limits", c.bone_limits)
    if c.num_threads is not None:
        c.num_threads = check.integer("num_threads", c.num_threads, lo=1)
    return c


class PubaCore:
    """B PUBA envs stepped together. Arrays are float64 inside, float32 in observations."""

    def __init__(self, num_envs: int, config: CoreConfig) -> None:
        self.num_envs = B = check.integer("num_envs", num_envs, lo=1)
        self.config = config
        self.agent = ProxyAgent()
        self.dof_names = self.agent.dof_names
        self.torque_limit = self.agent.torque_limit.astype(np.float64)
        self.pool = load_pool(config.pool_path)
        self.part = self.pool.part(config.pool_split)
        self.width, self.height = self.pool.image_size
        self.half = 0.5 * self.width
        self.kp_min = self.pool.keypoint_min.astype(np.float64)
        self.kp_max = self.pool.keypoint_max.astype(np.float64)
        self.dx_scale = self.pool.dx_scale.astype(np.float64)
        self.task = make_task(config.task, config.horizon)
        from puba_env.dynamics.inference import default_num_threads
        self.num_threads = config.num_threads or default_num_threads()
        self.backend = make_backend(config.dynamics, config.model_path,
                                    min(self.num_threads, B), bone_limits=config.bone_limits,
                                    keypoint_range=(self.kp_min, self.kp_max),
                                    agent=self.agent)
        self.backend.allocate(B)
        rest = self.agent.keypoints(self.agent.rest_qpos())
        self.h_neck, self.h_head = float(rest[NECK, 1]), float(rest[HEAD, 1])
        self.rest_span = float(rest[:, 1].max() - rest[:, 1].min())  # px, top to bottom
        self.pushes = tuple(Push.parse(p) for p in config.pushes)
        for p in self.pushes:
            self._push_vector(p)  # check joint names now, not at the first reset
        self.random_push = RandomPush.parse(config.random_push)
        if self.random_push is not None:
            for j in self.random_push.joints:
                self._dof(j)
        self.passive = bool(config.passive)
        self.rngs = [np.random.default_rng() for _ in range(B)]
        # An ensemble's model is drawn from a generator of its own, so that the start poses,
        # targets and pushes of a seed are those of the same seed on one model.
        self.member_rngs = [np.random.default_rng() for _ in range(B)]
        self.x = np.zeros((B, NUM_KEYPOINTS, 2))
        self.dx = np.zeros((B, NUM_KEYPOINTS, 2))
        self.t = np.zeros(B, dtype=np.int64)
        self.started = np.zeros(B, dtype=bool)  # whether env b has a body state to go on from
        self.targets = np.zeros((B,) + self.task.target_shape)
        self._paths: list[np.ndarray | None] = [None] * B  # per-step tasks: each env's path
        self._legs = np.zeros(B, dtype=np.int64)  # steps per leg of each back-and-forth path
        self._t_bound = 0
        # Push torque per env and step; grows when a push lasts beyond it, and steps past its
        # end get none (an episode may run longer than the horizon).
        self.push_torque = np.zeros((B, config.horizon + 1, NUM_DOFS))
        self.external_torque = np.zeros((B, NUM_DOFS))  # one-step torques from wrappers
        self.last_push = np.zeros((B, NUM_DOFS))  # push + external torque of the last step
        self.push_arrow = np.full((B, 4), np.nan)  # (u, v, du, dv) of an image-space push
        self.q_estimate = np.tile(self.agent.rest_qpos(), (B, 1))  # see joint_angles()
        self._ik = None
        self.obs_dim = 4 * NUM_KEYPOINTS + self.task.goal_dim
        self.obs_low, self.obs_high = self._observation_bounds()
        self.task_error = np.zeros(B)  # mean wrist-to-target distance, px
        self.target_now = np.zeros((B, 2, 2))  # the targets the current state is scored on
        #: The last step's weighted reward terms, rows in the order of `kernels.TERMS`.
        self.terms = np.zeros((len(kernels.TERMS), B))
        self._all = np.arange(B)
        # Step scratch, so that a step allocates only what it hands out.
        self._a = np.zeros((B, NUM_DOFS))
        self._torque = np.zeros((B, NUM_DOFS))
        self._reward = np.zeros(B)
        self._terminated = np.zeros(B, dtype=bool)
        w = config.weights
        values = {"width": self.width, "height": self.height,
                  "fall_neck": self.h_neck + config.fall_threshold_px,
                  "fall_head": self.h_head + config.fall_threshold_px,
                  "h_neck": self.h_neck, "h_head": self.h_head, "w_task": w.task,
                  "w_upright": w.upright, "w_ctrl": w.ctrl, "w_alive": w.alive}
        # Fixed at construction: the reward weights are constructor arguments.
        self._params = np.array([float(values[k]) for k in kernels.PARAMS])

    def _observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (float32) that every observation holds.

        Keypoints stay in the image or in the data's range (whichever is wider): a user's start
        pose must lie in the image, and every step clips into the data's range. So offsets are
        at most that range's width, and so is a wrist's distance to a target (targets lie in
        the image, sampled ones in the wrists' data range). Rounding to float32 is monotonic,
        so the bounds, computed with the observation's own arithmetic, hold exactly.
        """
        size = np.array([self.width, self.height], dtype=np.float64)
        lo = np.minimum(0.0, self.kp_min)
        hi = np.maximum(size, self.kp_max)
        span = hi - lo
        half = self.half
        w = list(WRISTS)
        goal = np.tile((span[w] / half).reshape(-1), self.task.n_goal)
        low = np.concatenate([((lo - half) / half).reshape(-1),
                              (-span / self.dx_scale).reshape(-1), -goal])
        high = np.concatenate([((hi - half) / half).reshape(-1),
                               (span / self.dx_scale).reshape(-1), goal])
        self.keypoint_bounds_px = (lo, hi)
        return low.astype(np.float32), high.astype(np.float32)

    # -- pushes ---------------------------------------------------------------------------
    def _dof(self, name: str) -> int:
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise ValueError(f"unknown joint {name!r} in a push; DoFs: "
                             f"{', '.join(self.dof_names)}") from None

    def _push_vector(self, push: Push) -> np.ndarray:
        vec = np.zeros(NUM_DOFS)
        for name, tau in push.torques.items():
            vec[self._dof(name)] += tau
        return vec

    def add_push(self, b: int, push: Push | Mapping[str, Any]) -> None:
        """Add a push to env b's schedule for its current episode."""
        push = Push.parse(push)
        vec = self._push_vector(push)
        if push.end > self.push_torque.shape[1]:
            grown = np.zeros((self.num_envs, push.end, NUM_DOFS))
            grown[:, :self.push_torque.shape[1]] = self.push_torque
            self.push_torque = grown
        self.push_torque[b, push.start:push.end] += vec

    def set_pushes(self, b: int, pushes: Sequence[Push | Mapping[str, Any]]) -> None:
        """Replace env b's push schedule for the rest of its episode."""
        self.push_torque[b] = 0.0
        for p in pushes:
            self.add_push(b, p)

    def sample_random_push(self, b: int, rp: RandomPush) -> Push | None:
        """Draw one push from env b's generator (None with probability 1 - prob)."""
        rng = self.rngs[b]
        if rng.random() >= rp.prob:
            return None
        start = int(rng.integers(rp.start[0], rp.start[1] + 1))
        dur = int(rng.integers(rp.duration[0], rp.duration[1] + 1))
        mag = float(rng.uniform(*rp.magnitude)) * (1 if rng.random() < 0.5 else -1)
        joint = rp.joints[int(rng.integers(len(rp.joints)))]
        return Push({joint: mag}, start, start + dur)

    def _sample_pushes(self, b: int) -> list[Push]:
        pushes = list(self.pushes)
        if self.random_push is not None:
            p = self.sample_random_push(b, self.random_push)
            if p is not None:
                pushes.append(p)
        return pushes

    # -- reset ----------------------------------------------------------------------------
    def seed(self, b: int, seed: int | None) -> None:
        self.rngs[b] = np.random.default_rng(seed)
        self.member_rngs[b] = np.random.default_rng(None if seed is None else [seed, 1])

    def _check_options(self, options: Any) -> tuple:
        """(start keypoints or None, their offsets or None, targets or None, pushes or None,
        start joint angles or None, start joint velocities or None) of reset options, all
        checked before any env state changes."""
        if options is None:
            options = {}
        if not isinstance(options, Mapping):
            raise TypeError(f"reset options must be a dict, got {type(options).__name__}")
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; "
                             f"known: {', '.join(RESET_OPTIONS)}")
        qpos0, qvel0 = self._check_pose_options(options)
        kp = options.get("keypoints")
        if kp is None and qpos0 is not None:
            kp = self.agent.keypoints(qpos0)
        x0 = None
        if kp is not None:
            x0 = self._check_points(kp, (NUM_KEYPOINTS, 2), "reset option 'keypoints' "
                                    "(canonical-image pixels)")
            span = float(x0[:, 1].max() - x0[:, 1].min())
            if span < 0.25 * self.rest_span:
                raise ValueError(
                    f"reset option 'keypoints' is not a body pose: its points span only "
                    f"{span:.1f} px from top to bottom (the rest pose spans "
                    f"{self.rest_span:.0f} px); are they in canonical-image pixels?")
        dx0 = None
        if options.get("offsets") is not None:
            if x0 is None:
                raise ValueError("reset option 'offsets' needs 'keypoints' (the pose they "
                                 "move from)")
            dx0 = check_points(options["offsets"], (NUM_KEYPOINTS, 2),
                               "reset option 'offsets' (canonical pixels per step)")
            fastest = float(np.abs(dx0).max())
            if fastest > MAX_START_OFFSET_PX:
                raise ValueError(f"reset option 'offsets' moves a keypoint {fastest:.1f} px in "
                                 f"one step; at most {MAX_START_OFFSET_PX:.0f} px (the "
                                 f"fastest steps of the training data move about 30)")
        targets = options.get("targets")
        if targets is not None:  # shapes, values and the image; Track's start comes later
            self.task.validate(targets, np.full((NUM_KEYPOINTS, 2), 0.5 * self.width),
                               (self.width, self.height))
        pushes = None
        if "pushes" in options:
            given = options["pushes"] if options["pushes"] is not None else ()
            if isinstance(given, (Mapping, str, bytes)) or not isinstance(given, Sequence):
                raise TypeError(f"reset option 'pushes' must be a list of push dicts, got "
                                f"{type(given).__name__}")
            pushes = [Push.parse(p) for p in given]
            for p in pushes:
                self._push_vector(p)
        if qpos0 is not None:
            if dx0 is not None and options.get("qvel") is None:
                raise ValueError("reset options 'offsets' and 'qpos' need 'qvel' too (the "
                                 "joint velocities of that motion)")
            if dx0 is None and np.any(qvel0 != 0):
                # The keypoints' motion over the last step, as the data measures it.
                prev = self.agent.clip_qpos(qpos0 - qvel0 * self.agent.dt)
                dx0 = self.agent.keypoints(qpos0) - self.agent.keypoints(prev)
        return x0, dx0, targets, pushes, qpos0, qvel0

    def _check_pose_options(self, options: Mapping[str, Any]
                            ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Reset options 'qpos' (14,) rad and 'qvel' (14,) rad/s, checked."""
        q = options.get("qpos")
        if q is None:
            if options.get("qvel") is not None:
                raise ValueError("reset option 'qvel' needs 'qpos' (the pose it moves from)")
            return None, None
        D = self.agent.num_dofs
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (D,) or not np.all(np.isfinite(q)):
            raise ValueError(f"reset option 'qpos' must be {D} finite joint angles in rad "
                             f"({', '.join(self.dof_names)}), got shape {q.shape}")
        tol = 1e-6
        out = np.nonzero((q < self.agent.lower - tol) | (q > self.agent.upper + tol))[0]
        if out.size:
            i = int(out[0])
            raise ValueError(f"reset option 'qpos': {self.dof_names[i]} = {q[i]:.3f} rad lies "
                             f"outside its range [{self.agent.lower[i]:.3f}, "
                             f"{self.agent.upper[i]:.3f}]")
        v = options.get("qvel")
        v = np.zeros(D) if v is None else np.asarray(v, dtype=np.float64)
        if v.shape != (D,) or not np.all(np.isfinite(v)):
            raise ValueError(f"reset option 'qvel' must be {D} finite joint velocities in "
                             f"rad/s, got shape {v.shape}")
        if float(np.abs(v).max()) > MAX_START_QVEL:
            raise ValueError(f"reset option 'qvel' reaches {float(np.abs(v).max()):.1f} rad/s; "
                             f"at most {MAX_START_QVEL:.0f}")
        return q, v

    def _check_points(self, arr: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
        return check_points(arr, shape, what, (self.width, self.height))

    def _check_continue(self, options: Mapping[str, Any] | None, idx: np.ndarray) -> bool:
        """Whether reset option 'continue' asks envs idx to go on from their body's state."""
        if not options or options.get("continue") is None:
            return False
        go_on = options["continue"]
        if not isinstance(go_on, (bool, np.bool_)):
            raise TypeError(f"reset option 'continue' must be True or False, got "
                            f"{type(go_on).__name__}")
        if not go_on:
            return False
        clash = sorted(k for k in ("keypoints", "offsets", "qpos", "qvel")
                       if options.get(k) is not None)
        if clash:
            raise ValueError(f"reset option 'continue' goes on from the body's own state; it "
                             f"cannot be given with {', '.join(clash)}")
        never = idx[~self.started[idx]]
        if never.size:
            raise ValueError(f"reset option 'continue' needs an episode to go on from; env "
                             f"{int(never[0])} has not been reset yet")
        return True

    def reset(self, idx: Sequence[int], seeds: Sequence[int | None] | None = None,
              options: Mapping[str, Any] | None = None) -> None:
        """Start new episodes in envs `idx` (draws from each env's own generator)."""
        idx = np.asarray(idx, dtype=np.int64)
        x_user, dx_user, user_targets, user_pushes, q_user, qd_user = \
            self._check_options(options)
        go_on = self._check_continue(options, idx)
        part = self.part
        # Each env draws from its own generator in a fixed order (start pose, targets, push),
        # so the loops go env by env; the array work is done once for all of them.
        ks = np.empty(idx.size, dtype=np.int64)
        for i, b in enumerate(idx.tolist()):
            if seeds is not None and seeds[i] is not None:
                self.seed(b, seeds[i])
            ks[i] = self.rngs[b].integers(part.keypoints.shape[0])
        K = self.backend.num_members
        if K > 1 and not go_on:
            self.backend.assign(idx, [int(self.member_rngs[b].integers(K)) for b in idx.tolist()])
        if go_on:
            # The backend's state (MuJoCo's bodies, the learned model's hidden state) and the
            # joint-angle estimate stay as they are: the body does not notice the new episode.
            x0, dx0 = self.x[idx].copy(), self.dx[idx].copy()
        elif x_user is not None:
            x0 = np.repeat(x_user[None], idx.size, axis=0)
            dx0 = np.zeros_like(x0) if dx_user is None else np.repeat(dx_user[None], idx.size, 0)
            if q_user is None:
                x0 = self.backend.reset(idx, x0, dx0, None, None)
                self.q_estimate[idx] = self.agent.rest_qpos()
            else:
                x0 = self.backend.reset(idx, x0, dx0, np.repeat(q_user[None], idx.size, 0),
                                        np.repeat(qd_user[None], idx.size, 0))
                self.q_estimate[idx] = q_user
        else:
            x0 = part.keypoints[ks].astype(np.float64)
            dx0 = part.dx[ks].astype(np.float64)
            qpos0 = part.qpos[ks].astype(np.float64)
            x0 = self.backend.reset(idx, x0, dx0, qpos0, part.qvel[ks].astype(np.float64))
            self.q_estimate[idx] = qpos0
        self.push_torque[idx] = 0.0
        wrist_min, wrist_max = self.kp_min[list(WRISTS)], self.kp_max[list(WRISTS)]
        for i, b in enumerate(idx.tolist()):
            if user_targets is not None:
                path = self.task.validate(user_targets, x0[i], (self.width, self.height))
            else:
                # Sampled targets stay where the wrists can go, as keypoints do (the
                # ufuncs, not np.clip: its dispatch costs more than these few points).
                path = np.minimum(np.maximum(self.task.sample(self.rngs[b], part, x0[i]),
                                             wrist_min), wrist_max)
            self._set_targets(b, path)
            for push in (user_pushes if user_pushes is not None else self._sample_pushes(b)):
                self.add_push(b, push)
        self.x[idx], self.dx[idx] = x0, dx0
        self.started[idx] = True
        self.t[idx] = 0
        self.external_torque[idx] = 0.0
        self.last_push[idx] = 0.0
        self.push_arrow[idx] = np.nan
        self.terms[:, idx] = 0.0
        self.refresh_targets(idx)

    def _set_targets(self, b: int, path: np.ndarray) -> None:
        if not self.task.per_step:
            self.targets[b] = path
            return
        self._paths[b] = path
        self._legs[b] = path.shape[0] - 1
        self.targets[b] = back_and_forth(path, self.targets.shape[1])

    def _ensure_target_rows(self) -> None:
        """Per-step targets for every step the envs can reach next (scored and previewed):
        when an episode runs past the horizon, the trajectories extend back and forth."""
        need = int(self.t.max()) + 2 + self.task.n_goal
        self._t_bound = need - 2 - self.task.n_goal
        if need <= self.targets.shape[1]:
            return
        n = max(need, 2 * self.targets.shape[1])
        grown = np.zeros((self.num_envs, n) + self.targets.shape[2:])
        for b, path in enumerate(self._paths):
            if path is not None:
                grown[b] = back_and_forth(path, n)
        self.targets = grown

    def joint_angles(self, b: int) -> np.ndarray:
        """The proxy agent's joint angles for env b's current keypoints.

        Exact on the MuJoCo backend. The learned model has no 3D state, so this fits them by
        2D inverse kinematics, warm-started from and pulled towards the last estimate (which
        starts at the pool pose's true angles), so that depth stays plausible.
        """
        qpos = getattr(self.backend, "qpos", None)
        if qpos is not None:
            return qpos[b].copy()
        if self._ik is None:
            from puba_env.ik import InverseKinematics
            self._ik = InverseKinematics(self.agent, prior_weight=1e-4, restarts=0)
        q = self._ik.solve_2d(self.x[b], q_init=self.q_estimate[b],
                              q_prior=self.q_estimate[b]).qpos
        self.q_estimate[b] = q
        return q

    def body_state(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles and velocities of env b now, for a reset that goes on from here (reset
        options `qpos`, `qvel`): exact on MuJoCo; on the learned model `joint_angles` and the
        pose one step earlier, fitted from them (velocities clipped to what a reset takes)."""
        qvel = getattr(self.backend, "qvel", None)
        if qvel is not None:
            return self.agent.clip_qpos(self.backend.qpos[b]), \
                np.clip(qvel[b], -MAX_START_QVEL, MAX_START_QVEL)
        q = self.joint_angles(b)
        prev = self._ik.solve_2d(self.x[b] - self.dx[b], q_init=q, q_prior=q).qpos
        return q, np.clip((q - prev) / self.agent.dt, -MAX_START_QVEL, MAX_START_QVEL)

    def refresh_targets(self, idx: np.ndarray) -> None:
        """Recompute envs idx's current targets and task error from x, t and targets."""
        kernels.update_targets(self.x, self._target_points(), self.t, idx, self.target_now,
                               self.task_error, kernels.LAYOUT)

    # -- step -----------------------------------------------------------------------------
    def _target_points(self) -> np.ndarray:
        """The targets as (B, n_t, 2, 2) points, the layout of the compiled step."""
        return self.targets.reshape(self.num_envs, -1, 2, 2)

    def check_actions(self, actions) -> np.ndarray:
        """Actions as a (B, 14) float array; non-finite entries raise, naming them."""
        a = np.asarray(actions)
        if a.dtype not in (np.float32, np.float64) or not a.dtype.isnative:
            a = a.astype(np.float64)
        if a.shape != (self.num_envs, NUM_DOFS):
            want = (NUM_DOFS,) if self.num_envs == 1 else (self.num_envs, NUM_DOFS)
            if not (self.num_envs == 1 and a.shape == (NUM_DOFS,)):
                raise ValueError(f"actions must have shape {want}, got {a.shape}")
            a = a.reshape(1, NUM_DOFS)
        if kernels.first_nonfinite(a) >= 0:
            bad = np.argwhere(~np.isfinite(a))
            where = [f"{self.dof_names[j]} (index {j})" if self.num_envs == 1
                     else f"env {i} {self.dof_names[j]} (index {j})" for i, j in bad[:6]]
            raise ValueError(f"non-finite action entries: {', '.join(where)}")
        return a

    def step(self, actions) -> tuple[np.ndarray, np.ndarray]:
        """Advance all envs one step; returns (reward, terminated), fresh arrays."""
        a = self.check_actions(actions)
        if self.task.per_step:
            # _t_bound bounds max(t) from above without a pass over t at every step.
            if self._t_bound + 2 + self.task.n_goal > self.targets.shape[1]:
                self._ensure_target_rows()
            self._t_bound += 1
        kernels.prepare_torque(a, self.passive, self.torque_limit, self.push_torque, self.t,
                               self.external_torque, self._a, self._torque, self.last_push)
        x_new = self.backend.step(self.x, self._torque)
        kernels.score_step(self.x, self.dx, x_new, self._target_points(), self.t, self._a,
                           self._params, self.kp_min, self.kp_max, self.terms, self._reward,
                           self._terminated, self.target_now, self.task_error, kernels.LAYOUT)
        return self._reward.copy(), self._terminated.copy()

    # -- views ----------------------------------------------------------------------------
    @property
    def applied_torque(self) -> np.ndarray:
        """The last step's torques (B, 14) in N·m: the policy's plus pushes (the simulator
        saturates them at the torque limits)."""
        return self._torque

    def observations(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        rows = self._all[idx].reshape(-1)  # slices, indices or masks, bounds-checked
        obs = np.empty((rows.size, self.obs_dim), dtype=np.float32)
        kernels.write_observations(self.x, self.dx, self._target_points(), self.t, rows,
                                   self.half, self.dx_scale, self.task.n_goal, self._legs, obs,
                                   kernels.LAYOUT)
        return obs

    def infos(self, idx: np.ndarray | slice = slice(None)) -> dict[str, np.ndarray]:
        err = self.task_error[idx]
        info = {"keypoints": self.x[idx].astype(np.float32),
                "targets": self.target_now[idx].astype(np.float32),
                "task_error_px": err.copy(), "is_success": err < self.config.success_threshold_px,
                "step": self.t[idx].copy(), "push_torque": self.last_push[idx].copy()}
        for name, row in zip(kernels.TERMS, self.terms):
            info[name] = row[idx].copy()
        return info
