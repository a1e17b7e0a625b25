"""A trained PPO policy that takes raw PUBA observations.

PPO in PUBA trains behind SB3's `VecNormalize`, so the network expects normalised
observations. Callers of a shipped policy (evaluation, the renderer, a user's script) hold raw
env observations; `NormalizedPolicy` keeps the policy and the saved observation statistics
together and applies them itself, so `predict` works like SB3's on the env's own output.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch


class NormalizedPolicy:
    """SB3 actor-critic policy plus the VecNormalize observation statistics it was trained with.

    `predict(obs, deterministic=True)` accepts one raw observation (obs_dim,) or a batch
    (n, obs_dim) and returns `(actions, None)` like SB3's `predict`.
    """

    def __init__(self, policy, obs_mean: np.ndarray | None, obs_var: np.ndarray | None,
                 clip_obs: float = 10.0, epsilon: float = 1e-8, env_id: str | None = None,
                 path: Path | None = None) -> None:
        self.policy = policy
        self.policy.set_training_mode(False)
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64)
        self.obs_var = None if obs_var is None else np.asarray(obs_var, dtype=np.float64)
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.env_id = env_id
        self.path = path

    @property
    def observation_space(self):
        return self.policy.observation_space

    @property
    def action_space(self):
        return self.policy.action_space

    @classmethod
    def load(cls, model_path: str | Path, vecnormalize_path: str | Path | None = None,
             env_id: str | None = None) -> "NormalizedPolicy":
        """From an SB3 PPO zip and (optionally) the VecNormalize pickle saved with it."""
        from stable_baselines3 import PPO
        model_path = Path(model_path)
        if not model_path.exists():
            raise FileNotFoundError(f"no policy file {model_path}")
        model = PPO.load(str(model_path), device="cpu")
        mean = var = None
        clip, eps = 10.0, 1e-8
        if vecnormalize_path is not None:
            vecnormalize_path = Path(vecnormalize_path)
            with open(vecnormalize_path, "rb") as fh:
                # A VecNormalize pickle holds its statistics without the wrapped env, so it
                # can be read without building one.
                vn = pickle.load(fh)
            if getattr(vn, "norm_obs", True):
                mean, var = vn.obs_rms.mean, vn.obs_rms.var
            clip, eps = float(vn.clip_obs), float(vn.epsilon)
        return cls(model.policy, mean, var, clip, eps, env_id=env_id, path=model_path)

    @classmethod
    def from_model(cls, model, vec_normalize=None) -> "NormalizedPolicy":
        """From a live PPO model and its VecNormalize wrapper (None: no normalisation)."""
        if vec_normalize is None or not vec_normalize.norm_obs:
            return cls(model.policy, None, None)
        rms = vec_normalize.obs_rms
        return cls(model.policy, rms.mean.copy(), rms.var.copy(), vec_normalize.clip_obs,
                   vec_normalize.epsilon)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the network sees it (VecNormalize's formula)."""
        obs = np.asarray(obs, dtype=np.float64)
        if self.obs_mean is None:
            return obs.astype(np.float32)
        out = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(out, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        obs = np.asarray(observation)
        dim = self.policy.observation_space.shape[0]
        if obs.shape[-1:] != (dim,) or obs.ndim not in (1, 2):
            raise ValueError(f"observation must have shape ({dim},) or (n, {dim}), "
                             f"got {obs.shape}")
        with torch.no_grad():
            actions, _ = self.policy.predict(self.normalize(obs), deterministic=deterministic)
        return actions, None

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return self.predict(observation, deterministic=True)[0]

    def __repr__(self) -> str:
        where = f" from {self.path}" if self.path is not None else ""
        return f"NormalizedPolicy({self.env_id or 'PUBA'}{where})"
