"""An SB3 `VecEnv` over the batched core, so PPO trains on one batched model call per step.

Stable-Baselines3 does not accept Gymnasium vector envs. This adapter speaks SB3's protocol
directly: `reset()` returns observations only, episodes reset in the same step they end, and
`infos[i]["terminal_observation"]` and `infos[i]["TimeLimit.truncated"]` carry the end.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from puba_env.envs import validation as check
from puba_env.envs.core import PubaCore, make_config, resolve_horizon

_INFO_KEYS = ("task_error_px", "is_success", "reward_task", "reward_upright", "reward_ctrl",
              "reward_alive")


class PubaSB3VecEnv(VecEnv):
    """`PubaSB3VecEnv("Puba-Reach-v0", num_envs=64, seed=0, **env_kwargs)`."""

    def __init__(self, env_id: str = "Puba-Reach-v0", num_envs: int = 16, seed: int | None = None,
                 max_episode_steps: int = 50, **env_kwargs: Any) -> None:
        """`max_episode_steps` is also the horizon (a different `horizon` is refused);
        `env_kwargs` are the single env's arguments, except `goal_obs` and `render_mode`."""
        from puba_env import ENV_TASKS as tasks
        env_id = str(env_id).split(":")[-1]
        if env_id not in tasks:
            raise ValueError(f"unknown PUBA env id {env_id!r}; known: {', '.join(tasks)}")
        if max_episode_steps is None:
            raise ValueError("max_episode_steps must be a number of steps: SB3 needs episodes "
                             "that end")
        horizon = resolve_horizon(env_kwargs.pop("horizon", None), max_episode_steps)
        if seed is not None:
            seed = check.integer("seed", seed)
        config = make_config(tasks[env_id], horizon=horizon, **env_kwargs)
        self.core = PubaCore(num_envs, config)
        num_envs = self.core.num_envs
        self.env_id = env_id
        self.max_episode_steps = horizon
        obs_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, (14,), np.float32)
        super().__init__(num_envs, obs_space, act_space)
        self._seed = seed
        self._actions: np.ndarray | None = None
        self._episode_return = np.zeros(num_envs)
        self._started = False

    def reset(self) -> np.ndarray:
        n = self.num_envs
        seeds = [None] * n if self._seed is None else [self._seed + i for i in range(n)]
        self._seed = None  # later resets continue each env's own stream
        self.core.reset(np.arange(n), seeds=seeds)
        self._episode_return[:] = 0.0
        self._started = True
        return self.core.observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if not self._started:
            raise RuntimeError("call reset() before step(): the envs have no state yet")
        core = self.core
        rewards, terminated = core.step(self._actions)
        truncated = (core.t >= self.max_episode_steps) & ~terminated
        dones = terminated | truncated
        self._episode_return += rewards
        obs = core.observations()
        info_arrays = core.infos()
        infos: list[dict[str, Any]] = [
            {k: (bool(info_arrays[k][i]) if k == "is_success" else float(info_arrays[k][i]))
             for k in _INFO_KEYS} for i in range(self.num_envs)]
        done_idx = np.nonzero(dones)[0]
        if done_idx.size:
            for i in done_idx:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i])
                infos[i]["episode"] = {"r": float(self._episode_return[i]),
                                       "l": int(core.t[i])}
            self._episode_return[done_idx] = 0.0
            core.reset(done_idx)
            obs[done_idx] = core.observations(done_idx)
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        sim = getattr(self.core.backend, "sim", None)
        if sim is not None:
            sim.close()

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self, attr_name, getattr(self.core, attr_name, None))
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        fn = getattr(self, method_name)
        return [fn(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        from puba_env.envs.render import render_core
        return [render_core(self.core, b) for b in range(self.num_envs)]
