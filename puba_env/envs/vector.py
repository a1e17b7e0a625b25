"""Native vector envs: N PUBA envs in one batched core, one batched model call per step.

`gym.make_vec("Puba-Reach-v0", num_envs=N, vectorization_mode="vector_entry_point")` returns
these. Env i seeded with `seed + i` equals a single env seeded with `seed + i`, step for step.
Autoreset follows Gymnasium's NEXT_STEP mode by default: the step after an episode ends resets
that env and returns its first observation with reward 0 and both flags False.
`autoreset_mode="same_step"` resets in the step that ends the episode (the last observation
and info then come in `info["final_obs"]` / `info["final_info"]`), and `"disabled"` leaves
resets to the caller (`reset(options={"reset_mask": mask})`), as TorchRL wants. `make_vec`
refuses wrappers here, so pushes and passive mode are constructor arguments of the core.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
try:
    from gymnasium.vector import AutoresetMode, VectorEnv
except ImportError as exc:  # gymnasium 0.29 has the single env's API but not this one
    raise ImportError(f"PUBA's native vector env needs gymnasium >= 1.1 (this is "
                      f"{gym.__version__}); the single env works with 0.29.1 too") from exc

from puba_env.envs import validation as check
from puba_env.envs.core import PubaCore, make_config, resolve_horizon
from puba_env.envs.single import PubaReachEnv, PubaTrackEnv, observation_structure


class PubaVectorEnv(VectorEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50,
                "autoreset_mode": AutoresetMode.NEXT_STEP}
    task_name = "reach"
    single_env_class: type = PubaReachEnv

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = 50,
                 render_mode: str | None = None, horizon: int | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any) -> None:
        """`env_kwargs` are those of the single env (see its docstring), except `goal_obs`.

        `max_episode_steps` (from the registration or `make_vec`) is also the horizon; a
        `horizon` that differs from it is refused.
        """
        modes = {m.value.lower(): m for m in AutoresetMode}
        key = autoreset_mode.value if isinstance(autoreset_mode, AutoresetMode) \
            else str(autoreset_mode)
        mode = modes.get(key.lower().replace("_", ""))
        if mode is None:
            raise ValueError(f"autoreset_mode must be an AutoresetMode or one of 'next_step', "
                             f"'same_step', 'disabled', got {autoreset_mode!r}")
        #: As on Gymnasium's own vector envs (TorchRL reads the attribute); metadata too.
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        horizon = resolve_horizon(horizon, max_episode_steps)
        self.max_episode_steps = None if max_episode_steps is None else horizon
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if env_kwargs.get("goal_obs"):
            raise ValueError("goal_obs=True is for the single env (SB3's HER takes one env)")
        env_kwargs.pop("goal_obs", None)
        config = make_config(self.task_name, horizon=horizon, **env_kwargs)
        self.core = PubaCore(num_envs, config)
        self.num_envs = num_envs = self.core.num_envs
        self.render_mode = render_mode
        self.single_action_space = spaces.Box(-1.0, 1.0, (14,), np.float32)
        self.single_observation_space = spaces.Box(self.core.obs_low, self.core.obs_high,
                                                   dtype=np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              num_envs)
        self.observation_structure = observation_structure(self.core.task.goal_dim)
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._started = False

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None):
        super().reset(seed=seed if isinstance(seed, int) else None)
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            if isinstance(seed, (str, bytes)) or not hasattr(seed, "__len__"):
                raise TypeError(f"seed must be an int, a list of {n} ints/None, or None, got "
                                f"{type(seed).__name__}")
            if len(seed) != n:
                raise ValueError(f"got {len(seed)} seeds for {n} envs")
            seeds = [None if s is None else check.integer(f"seed[{i}]", s)
                     for i, s in enumerate(seed)]
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict, got {type(options).__name__}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        idx = np.arange(n) if mask is None else self._mask_indices(mask)
        self.core.reset(idx, seeds=[seeds[i] for i in idx], options=options)
        self._needs_reset[idx] = False
        self._started = True
        return self.core.observations(), self._infos()

    def _mask_indices(self, mask: Any) -> np.ndarray:
        """Indices of a boolean reset mask of length num_envs; anything else is refused."""
        m = np.asarray(mask)
        if m.dtype != np.bool_:
            raise TypeError(f"options['reset_mask'] must be a boolean array of length "
                            f"{self.num_envs} (True: reset that env), got dtype {m.dtype}; for "
                            f"indices use np.isin(np.arange(num_envs), indices)")
        if m.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got "
                             f"{m.shape}")
        return np.flatnonzero(m)

    def _infos(self, present: np.ndarray | None = None) -> dict[str, Any]:
        info = self.core.infos()
        mask = np.ones(self.num_envs, dtype=bool) if present is None else present
        out: dict[str, Any] = {}
        for k, v in info.items():
            out[k] = v
            out["_" + k] = mask.copy()
        return out

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        core = self.core
        mode = self.autoreset_mode
        resetting = np.nonzero(self._needs_reset)[0] if mode == AutoresetMode.NEXT_STEP \
            else np.zeros(0, dtype=np.int64)
        # All envs step (one batched call); the ones that ended last step are reset after,
        # which overwrites whatever that step did to them.
        rewards, terminated = core.step(actions)
        truncated = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = (core.t >= self.max_episode_steps) & ~terminated
        if resetting.size:
            core.reset(resetting)
            rewards[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
        done = terminated | truncated
        self._needs_reset = done
        if mode == AutoresetMode.SAME_STEP and done.any():
            ended = np.flatnonzero(done)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i, row in zip(ended, core.observations(ended)):
                final_obs[i] = row
            final_info = self._infos(done)
            core.reset(ended)
            infos = self._infos()
            infos.update(final_obs=final_obs, _final_obs=done.copy(), final_info=final_info,
                         _final_info=done.copy())
            return core.observations(), rewards, terminated, truncated, infos
        return core.observations(), rewards, terminated, truncated, self._infos()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from puba_env.envs.render import render_core
        return tuple(render_core(self.core, b) for b in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        sim = getattr(self.core.backend, "sim", None)
        if sim is not None:
            sim.close()


class PubaReachVectorEnv(PubaVectorEnv):
    """Native vector version of `Puba-Reach-v0` (see `PubaReachEnv` for the spaces)."""

    task_name = "reach"
    single_env_class = PubaReachEnv


class PubaTrackVectorEnv(PubaVectorEnv):
    """Native vector version of `Puba-Track-v0` (see `PubaTrackEnv` for the spaces)."""

    task_name = "track"
    single_env_class = PubaTrackEnv
