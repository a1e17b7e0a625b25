"""`Puba-Reach-v0` and `Puba-Track-v0`: the Gymnasium environments (one env each).

The classes here are thin: all state and arithmetic live in `puba_env.envs.core.PubaCore`
with B = 1, which the native vector env and the SB3 adapter share.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from puba_env.envs import validation as check
from puba_env.envs.core import DEFAULT_WEIGHTS, Push, PubaCore, RandomPush, make_config
from puba_env.envs.tasks import PREVIEW
from puba_env.pool import WRISTS
from puba_env.skeleton import NUM_KEYPOINTS

_COMMON_DOC = """
    ## Description

    A person in an image is an agent whose state is 2D and whose action is 3D (the method of
    "Physically Plausible Animation of Human Upper Body from a Single Image", WACV 2023). The
    state is 13 keypoints of the Human3.6M upper body in a canonical {width}x{height} image and
    their offsets from the previous step; the action is a torque on each of the 14 hinges of a
    MuJoCo proxy upper body (pelvis fixed). A learned dynamics model turns torques into the
    next keypoints, at 50 steps per second. The default (`dynamics="learned"`) is the paper's:
    a GRU over the 2D keypoint state, with no 3D pose reconstruction. Two other worlds take the
    same spaces: `dynamics="joint"`, our extension beyond the paper, a learned model of how the
    body's joint velocities change under torque, whose keypoints are the body's kinematics
    through the canonical camera (every bone one the body can project); and
    `dynamics="mujoco"`, the proxy body's own physics.

    ## Action space

    `Box(-1, 1, (14,), float32)`; entry i times the torque limit of DoF i is the torque in N·m.
    Out-of-range entries are clipped; NaN or infinite entries raise `ValueError` naming them.

    | index | DoF | torque limit (N·m) |
    |---|---|---|
    | 0 | waist_flex (bend forward) | 300 |
    | 1 | waist_lateral (bend to the person's left) | 300 |
    | 2 | waist_twist (turn to the person's left) | 100 |
    | 3 | neck_flex | 20 |
    | 4 | neck_lateral | 20 |
    | 5 | neck_yaw | 15 |
    | 6, 10 | l/r_shoulder_flex (arm forward) | 40 |
    | 7, 11 | l/r_shoulder_abd (arm sideways up) | 40 |
    | 8, 12 | l/r_shoulder_rot (internal rotation) | 20 |
    | 9, 13 | l/r_elbow (flexion) | 25 |

    ## Observation space

    `Box(low, high, ({obs_dim},), float32)` with finite bounds that every observation holds
    (keypoints stay in the image or the data's range, so offsets and wrist-to-target
    differences are bounded by its width); `env.unwrapped.observation_structure` names the
    slices. Keypoint order: hip, r_hip, l_hip, spine, thorax, nose, head, l_shoulder, l_elbow,
    l_wrist, r_shoulder, r_elbow, r_wrist.

    | index | meaning | unit |
    |---|---|---|
    | 0-25 | keypoints x, (u, v) per keypoint, (x − W/2) / (W/2) | canonical image half-widths |
    | 26-51 | offsets dx = x_t − x_(t−1), divided by the data's per-coordinate dx scale | ~[-1, 1] |
{goal_rows}

    ## Rewards

    r = w_task·r_task + w_upright·r_upright + w_ctrl·r_ctrl + w_alive·r_alive (the paper's
    terms), each weighted term returned in `info` and summing to the reward:

    | info key | term | default weight |
    |---|---|---|
    | `reward_task` | −(‖x_R − g_R‖ + ‖x_L − g_L‖), px, after the step | 0.005 |
    | `reward_upright` | −(max(0, v_neck − h_neck) + max(0, v_head − h_head)), px; h = default pose | 0.01 |
    | `reward_ctrl` | −‖a‖, a the normalised action | 0.02 |
    | `reward_alive` | 1 while every keypoint is in the image and neck and head are less than `fall_threshold_px` below the default pose, else 0 | 1.0 |

    ## Starting state

    A pose drawn from the shipped start-pose pool (mocap frames of the training data) with its
    offsets, and targets drawn independently from the same pool. `reset(options=...)` accepts
    `"keypoints"`: (13, 2) canonical pixels, at rest unless `"offsets"` (13, 2) px, the
    keypoints' motion in the last step, say how they are moving (a re-plan in mid-motion;
    MuJoCo lifts both to joint angles and velocities); `"qpos"` (14,) rad and `"qvel"`
    (14,) rad/s: the start's 3D pose (the keypoints default to its projection, the offsets to
    its motion over the last step; MuJoCo reads it, and so does the shipped model, whose
    torque embedding reads the torque that holds that pose still: given keypoints alone,
    MuJoCo lifts them by 2D IK and the shipped model reads no holding torque, while a model
    that needs the pose gets it lifted); `"targets"`: see below; `"pushes"`: a list of
    push dicts replacing the configured schedule for that episode; and `"continue"`: True
    starts the episode where the last one left the body, in its motion, with the dynamics'
    whole state kept (the learned model's hidden state, MuJoCo's bodies), so that chained
    episodes are one motion (a policy re-planning every 50 steps over a long animation); only
    the targets, the pushes and the step count start anew, and it cannot be given with
    `"keypoints"`, `"offsets"`, `"qpos"` or `"qvel"`. A fresh start from a pose in motion
    rebuilds the learned model's hidden state from the pose, so it is not the same motion.

    ## Episode end

    Terminated when r_alive = 0. Truncated by the `TimeLimit` of the registration,
    `max_episode_steps=50` (the paper's horizon); the env itself never truncates. Longer
    limits work: targets and pushes are defined for every step (a Track trajectory runs back
    along itself past its last point). Keypoints are
    clipped into the data's valid range after every step.

    ## Info

    `keypoints` (13, 2) px, `targets` (2, 2) px (right, left wrist, for the current step),
    `task_error_px` (mean wrist-to-target distance), `is_success`
    (`task_error_px < success_threshold_px`), `step`, the four reward terms, and
    `push_torque` (14,) N·m applied in the last step. All values are numpy (np.float64,
    np.bool_, np.int64 or arrays).

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | `dynamics` | "learned" | "learned": the paper's learned model over the 2D keypoint state (a GRU); "joint": our learned joint-space world (an extension beyond the paper); "mujoco": the proxy body's physics |
    | `model_path` | None | None: the shipped model of `dynamics` (`puba_env.dynamics.default_weights_path()` for "learned", `puba_env.dynamics.joint_inference.default_path()` for "joint"). "learned": a 2D checkpoint (`.pt`, read from its torch-free `.npz` mirror while that is current) or such a mirror; a list of several: an ensemble, each episode on one of them, drawn at reset from the env's seed (`env.unwrapped.core.backend.member`). "joint": a joint-space model (`*.joint.npz`, `puba-dynamics joint-train`). A file of the other kind is refused |
    | `pool_path` | None | start-pose pool file; None: the shipped pool |
    | `pool_split` | "train" | "train" or "test" part of the pool |
    | `w_task`, `w_upright`, `w_ctrl`, `w_alive` | 0.005, 0.01, 0.02, 1.0 | reward weights (a living step's reward stays positive) |
    | `success_threshold_px` | 10.0 | `is_success` threshold on `task_error_px` |
    | `fall_threshold_px` | 40.0 | how far neck or head may sink before the episode ends |
    | `pushes` | () | fixed pushes every episode: dicts `joint`, `torque` (N·m), `start`, `end` (steps) |
    | `random_push` | None | dict of `puba_env.envs.core.RandomPush` fields (prob, magnitude, duration, start, joints) |
    | `passive` | False | ignore the policy: zero policy torque (the paper's force control) |
    | `goal_obs` | False | Reach only: dict observation for HER — `observation` (keypoints and offsets, 52), `achieved_goal` (wrists, 4), `desired_goal` (targets, 4), all / (W/2) |
    | `render_mode` | None | "rgb_array": the canonical image with skeleton, targets, pushes |
    | `horizon` | 50 | steps the episode is laid out for: Track's user trajectories have `horizon` or `horizon + 1` points. Targets and pushes are defined past it too (a trajectory runs back along itself), so `gym.make(..., max_episode_steps=N)` works without it; vector envs take it from `max_episode_steps` |
    | `num_threads` | half the cores | BLAS threads of the learned model's batched step (from 6 envs on) or MuJoCo's simulation threads; the compiled step code is single-threaded |
    | `bone_limits` | True | project a 2D model's keypoints so that no 2D bone is longer than the body can project (`puba_env/data/bone_limits.json`, measured on the proxy body by `puba-data bones`), and a joint-space model's on starts given as keypoints the body cannot take exactly (carried along as an offset); False gives the raw model |

    ## Version history

    * v0: the only version; nothing has been released yet. The changes that led to it are
      in `CHANGELOG.md`. From the first release on, a change that can alter learning
      results bumps the version.
"""

_REACH_GOAL = """    | 52-55 | x_R − target_R, x_L − target_L (wrists minus targets), / (W/2) | half-widths |"""
_TRACK_GOAL = """    | 52-55 | wrists minus the trajectory point of the next step, / (W/2) | half-widths |
    | 56-75 | wrists minus the {preview} points after that (right, left; u, v), / (W/2) | half-widths |"""


class PubaEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    task_name = "reach"

    def __new__(cls, *args: Any, goal_obs: bool = False, **kwargs: Any):
        # Only the goal-dict variant has compute_reward: SB3 treats any env that has one as a
        # goal env and then insists on a Dict observation space.
        if goal_obs and not issubclass(cls, _GoalEnvMixin):
            if cls.task_name != "reach":
                # A goal that moves every step cannot be relabelled by HER.
                raise ValueError("goal_obs=True is for Puba-Reach-v0; Track's goal changes "
                                 "every step")
            cls = _goal_variant(cls)
        return super().__new__(cls)

    def __init__(self, dynamics: str = "learned", model_path: str | Path | None = None,
                 pool_path: str | Path | None = None, pool_split: str = "train",
                 w_task: float = DEFAULT_WEIGHTS.task, w_upright: float = DEFAULT_WEIGHTS.upright,
                 w_ctrl: float = DEFAULT_WEIGHTS.ctrl, w_alive: float = DEFAULT_WEIGHTS.alive, success_threshold_px: float = 10.0,
                 fall_threshold_px: float = 40.0, pushes: Sequence[Mapping[str, Any] | Push] = (),
                 random_push: Mapping[str, Any] | RandomPush | None = None,
                 passive: bool = False, goal_obs: bool = False,
                 render_mode: str | None = None, horizon: int = 50,
                 num_threads: int | None = None, bone_limits: bool = True) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.goal_obs = check.boolean("goal_obs", goal_obs)
        config = make_config(self.task_name, dynamics=dynamics, model_path=model_path,
                             pool_path=pool_path, pool_split=pool_split, horizon=horizon,
                             w_task=w_task, w_upright=w_upright, w_ctrl=w_ctrl, w_alive=w_alive,
                             success_threshold_px=success_threshold_px,
                             fall_threshold_px=fall_threshold_px, pushes=pushes,
                             random_push=random_push, passive=passive,
                             num_threads=num_threads, bone_limits=bone_limits)
        self._init_kwargs = dict(dynamics=dynamics, model_path=model_path, pool_path=pool_path,
                                 pool_split=pool_split, w_task=w_task, w_upright=w_upright,
                                 w_ctrl=w_ctrl, w_alive=w_alive,
                                 success_threshold_px=success_threshold_px,
                                 fall_threshold_px=fall_threshold_px, pushes=tuple(pushes),
                                 random_push=random_push, passive=passive, goal_obs=goal_obs,
                                 render_mode=render_mode, horizon=horizon,
                                 num_threads=num_threads, bone_limits=bone_limits)
        self.core = PubaCore(1, config)
        self.action_space = spaces.Box(-1.0, 1.0, (14,), np.float32)
        self.observation_structure = observation_structure(self.core.task.goal_dim)
        c = self.core
        flat = spaces.Box(c.obs_low, c.obs_high, dtype=np.float32)
        if self.goal_obs:
            lo, hi = c.keypoint_bounds_px
            w = list(WRISTS)
            g = spaces.Box(((lo[w] - c.half) / c.half).reshape(4).astype(np.float32),
                           ((hi[w] - c.half) / c.half).reshape(4).astype(np.float32),
                           dtype=np.float32)
            k = 4 * NUM_KEYPOINTS
            state = spaces.Box(c.obs_low[:k], c.obs_high[:k], dtype=np.float32)
            self.observation_space = spaces.Dict({"observation": state, "achieved_goal": g,
                                                  "desired_goal": g})
        else:
            self.observation_space = flat
        self._ready = False

    # Pickling rebuilds the env from its arguments and restores its per-episode state.
    def __getstate__(self) -> dict:
        c = self.core
        arrays = {k: getattr(c, k).copy() for k in _CORE_STATE}
        return {"kwargs": self._init_kwargs, "rng": c.rngs[0].bit_generator.state,
                "member_rng": c.member_rngs[0].bit_generator.state,
                "ready": self._ready, "arrays": arrays, "backend": _backend_state(c.backend),
                "paths": list(c._paths), "t_bound": c._t_bound, "legs": c._legs.copy()}

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state["kwargs"])
        c = self.core
        c.rngs[0].bit_generator.state = state["rng"]
        c.member_rngs[0].bit_generator.state = state["member_rng"]
        for k, v in state["arrays"].items():
            buf = getattr(c, k)
            if buf.shape == v.shape:
                buf[...] = v  # in place: the core's buffers keep their identity
            else:  # a schedule or trajectory that grew during the episode
                setattr(c, k, v.copy())
        _set_backend_state(c.backend, state["backend"])
        c._paths, c._t_bound = list(state["paths"]), int(state["t_bound"])
        c._legs[...] = state["legs"]
        c.refresh_targets(np.zeros(1, dtype=np.int64))
        self._ready = state["ready"]

    def _obs(self):
        flat = self.core.observations()[0]
        if not self.goal_obs:
            return flat
        c = self.core
        half = c.half
        ach = ((c.x[0][list(WRISTS)] - half) / half).reshape(4).astype(np.float32)
        des = ((c.targets[0] - half) / half).reshape(4).astype(np.float32)
        # The goal lives in desired_goal only, so that HER's relabelling changes all of it.
        return {"observation": flat[:4 * NUM_KEYPOINTS], "achieved_goal": ach,
                "desired_goal": des}

    def _info(self) -> dict[str, Any]:
        # Numpy values throughout (np.float64 is also a Python float): TorchRL and other
        # readers of info dicts ask each value for its dtype.
        c = self.core
        err = c.task_error[0]
        task, upright, ctrl, alive = c.terms[:, 0]
        return {"keypoints": c.x[0].astype(np.float32),
                "targets": c.target_now[0].astype(np.float32),
                "task_error_px": np.float64(err),
                "is_success": np.bool_(err < c.config.success_threshold_px),
                "step": np.int64(c.t[0]), "push_torque": c.last_push[0].copy(),
                "reward_task": np.float64(task), "reward_upright": np.float64(upright),
                "reward_ctrl": np.float64(ctrl), "reward_alive": np.float64(alive)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.core.seed(0, seed)
        self.core.reset([0], options=options)
        self._ready = True
        return self._obs(), self._info()

    def step(self, action):
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        reward, terminated = self.core.step(action)
        return self._obs(), float(reward[0]), bool(terminated[0]), False, self._info()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from puba_env.envs.render import render_core
        return render_core(self.core, 0)

    def close(self) -> None:
        sim = getattr(self.core.backend, "sim", None)
        if sim is not None:
            sim.close()


class _GoalEnvMixin:
    """The goal-dict variant. Its step reward is `compute_reward` of the step's own goals and
    info, so that HER's relabelled rewards and the env's agree exactly (the task term then
    comes from the float32 goals, within 1e-6 of the core's float64 one)."""

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        info["reward_task"] = np.float64(
            self._task_term(obs["achieved_goal"], obs["desired_goal"])[0])
        reward = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        return obs, reward, terminated, truncated, info

    def _task_term(self, achieved_goal, desired_goal) -> np.ndarray:
        ach = np.asarray(achieved_goal, dtype=np.float64).reshape(-1, 2, 2)
        des = np.asarray(desired_goal, dtype=np.float64).reshape(-1, 2, 2)
        d = ach - des
        dist = (np.hypot(d[:, 0, 0], d[:, 0, 1]) + np.hypot(d[:, 1, 0], d[:, 1, 1])) \
            * self.core.half
        return -self.core.config.weights.task * dist

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """Reward for (batches of) achieved and desired wrist goals, for HER relabelling.

        The task term is recomputed from the goals (normalised as in the observation); the
        other weighted terms are taken from `info` as they were when the step happened, and
        summed in the step's order.
        """
        task = self._task_term(achieved_goal, desired_goal)
        infos = [info] if isinstance(info, dict) else list(info)
        try:
            up, ctrl, alive = (np.array([i[k] for i in infos], dtype=np.float64)
                               for k in ("reward_upright", "reward_ctrl", "reward_alive"))
        except KeyError:
            raise ValueError(
                "compute_reward needs the step's info (reward_upright, reward_ctrl, "
                "reward_alive); with SB3's HerReplayBuffer pass "
                "replay_buffer_kwargs={'copy_info_dict': True}") from None
        out = ((task + up) + ctrl) + alive
        return out if np.ndim(achieved_goal) > 1 else float(out[0])


def _goal_variant(cls: type) -> type:
    return {PubaReachEnv: PubaReachGoalEnv}[cls]


def observation_structure(goal_dim: int) -> dict[str, slice]:
    k = 2 * NUM_KEYPOINTS
    s = {"keypoints": slice(0, k), "offsets": slice(k, 2 * k), "goal": slice(2 * k, 2 * k + 4)}
    if goal_dim > 4:
        s["preview"] = slice(2 * k + 4, 2 * k + goal_dim)
    return s


#: Per-episode arrays of the core that a pickled env must carry.
_CORE_STATE = ("x", "dx", "t", "targets", "push_torque", "external_torque", "last_push",
               "push_arrow", "task_error", "terms", "q_estimate")


def _backend_state(backend) -> dict:
    return {k: v.copy() for k, v in backend.state_buffers().items()}


def _set_backend_state(backend, state: dict) -> None:
    buffers = backend.state_buffers()
    if set(state) != set(buffers):
        raise ValueError(f"pickled {backend.name} state has {sorted(state)}, this env's has "
                         f"{sorted(buffers)}: pickled with another model or ensemble?")
    for k, v in state.items():
        buf = buffers[k]
        if buf.shape != v.shape or buf.dtype != v.dtype:
            raise ValueError(f"pickled {backend.name} state {k!r} is {v.dtype}{v.shape}, this "
                             f"env's is {buf.dtype}{buf.shape}: pickled with another model?")
        buf[...] = v  # in place: the compiled step writes into these buffers


class PubaReachEnv(PubaEnv):
    __doc__ = ("Puba-Reach-v0: move both wrists to two target points of the image.\n"
               + _COMMON_DOC.format(width=256, height=256, obs_dim=56, goal_rows=_REACH_GOAL))
    task_name = "reach"


class PubaTrackEnv(PubaEnv):
    __doc__ = ("Puba-Track-v0: follow one target point per step with each wrist.\n"
               + _COMMON_DOC.format(width=256, height=256, obs_dim=56 + 4 * PREVIEW,
                                    goal_rows=_TRACK_GOAL.format(preview=PREVIEW)))
    task_name = "track"


class PubaReachGoalEnv(_GoalEnvMixin, PubaReachEnv):
    """`Puba-Reach-v0` with `goal_obs=True`: dict observations and `compute_reward` for HER."""


