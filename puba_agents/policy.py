"""A trained PPO policy that takes raw PUBA observations, and its safe file format.

PPO in PUBA trains behind SB3's `VecNormalize`, so the network expects normalised
observations. Callers of a shipped policy (evaluation, the renderer, a user's script) hold raw
env observations; `NormalizedPolicy` keeps the policy and the saved observation statistics
together and applies them itself, so `predict` works like SB3's on the env's own output.

Files. SB3's model zip and VecNormalize's `.pkl` are pickles: loading one can run any code its
author put in it, and pickled numpy arrays do not always read under another numpy version.
PUBA therefore stores a policy as two files that hold plain data only:

* `<name>_policy.pt`: a `torch.save` dict of tensors, numbers and strings, read with
  `torch.load(weights_only=True)`: the format marker, the network's architecture (the
  JSON-safe arguments of SB3's `ActorCriticPolicy`), the spaces' bounds and the state dict;
* `<name>_obs_stats.npz`: the observation mean and variance, `clip_obs` and `epsilon`, read
  with `numpy.load(allow_pickle=False)`.

`save` also writes `<name>_policy.npz`, the policy file's torch-free mirror
(`puba_env.npz_mirror`); `load_safe` reads that instead while it mirrors the `.pt` byte for
byte, so that acting needs no torch at all.

Loading an SB3 zip or a VecNormalize pickle needs `trust=True` (`--trust-pickle` on the
command lines); `puba-export-policy` converts such a run to the safe format once.

A policy read from the safe files acts deterministically in numpy (`MlpActor`), so that the
renderer and the studio start without importing Stable-Baselines3 or building its policy
(together about a second); SB3's policy is built the first time something needs it (sampled
actions, training, saving).
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any, Callable

import numpy as np

from puba_env.npz_mirror import read_fresh, write_mirror

FORMAT = "puba-policy"
VERSION = 1
POLICY_SUFFIX = "_policy.pt"
STATS_SUFFIX = "_obs_stats.npz"

#: Activations a safe policy file may name (SB3's MlpPolicy accepts any torch.nn module class).
_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Identity")
#: `ActorCriticPolicy` arguments stored in a safe file; all are plain JSON-like values.
_ARCH_KEYS = ("net_arch", "log_std_init", "ortho_init", "use_sde", "full_std", "use_expln",
              "squash_output", "share_features_extractor", "normalize_images")


#: numpy forms of the activations, for acting without SB3 (GELU is left to SB3's policy).
_NP_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "Tanh": np.tanh,
    "ReLU": lambda x: np.maximum(x, 0.0),
    "ELU": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "LeakyReLU": lambda x: np.where(x > 0, x, 0.01 * x),
    "SiLU": lambda x: x / (1.0 + np.exp(-x)),
    "Sigmoid": lambda x: 1.0 / (1.0 + np.exp(-x)),
    "Identity": lambda x: x,
}


class MlpActor:
    """The deterministic action of SB3's MLP `ActorCriticPolicy` (flattened observation,
    the actor's layers, `action_net`, clipped to the action bounds), in float32 numpy."""

    def __init__(self, state_dict: dict[str, Any], activation: str, obs_dim: int,
                 low: np.ndarray, high: np.ndarray) -> None:
        sd = {k: np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v,
                            dtype=np.float32) for k, v in state_dict.items()}
        prefix = "mlp_extractor.policy_net."
        idx = sorted({int(k[len(prefix):].split(".")[0]) for k in sd if k.startswith(prefix)})
        try:
            self.layers = [(sd[f"{prefix}{i}.weight"].T.copy(), sd[f"{prefix}{i}.bias"])
                           for i in idx]
            self.layers.append((sd["action_net.weight"].T.copy(), sd["action_net.bias"]))
        except KeyError as exc:
            raise ValueError(f"not an MLP actor-critic state dict (no {exc})") from None
        for (w0, _), (w1, _) in zip(self.layers, self.layers[1:]):
            if w0.shape[1] != w1.shape[0]:
                raise ValueError(f"layer sizes do not chain: {w0.shape} then {w1.shape}")
        if self.layers[0][0].shape[0] != obs_dim:
            raise ValueError(f"the actor takes {self.layers[0][0].shape[0]} observations, the "
                             f"space has {obs_dim}")
        if self.layers[-1][0].shape[1] != len(low):
            raise ValueError(f"the actor outputs {self.layers[-1][0].shape[1]} actions, the "
                             f"action space has {len(low)}")
        self.activation = _NP_ACTIVATIONS[activation]
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, dtype=np.float32)
        for w, b in self.layers[:-1]:
            h = self.activation(h @ w + b)
        w, b = self.layers[-1]
        return np.clip(h @ w + b, self.low, self.high)


class UntrustedFileError(ValueError):
    """A file whose loading would unpickle Python objects, asked for without `trust=True`."""


def pickle_refusal(path: Path, what: str) -> UntrustedFileError:
    return UntrustedFileError(
        f"{path} is {what}: loading it unpickles Python objects, which can run any code the "
        f"file's author put in it. Load it only if you made it or trust its source, with "
        f"trust=True (--trust-pickle on the command line), or convert it once to PUBA's "
        f"pickle-free format: puba-export-policy {path} --env ENV_ID --out DIR --trust-pickle")


class NormalizedPolicy:
    """SB3 actor-critic policy plus the VecNormalize observation statistics it was trained with.

    `predict(obs, deterministic=True)` accepts one raw observation (obs_dim,) or a batch
    (n, obs_dim) and returns `(actions, None)` like SB3's `predict`.
    """

    def __init__(self, policy, obs_mean: np.ndarray | None, obs_var: np.ndarray | None,
                 clip_obs: float = 10.0, epsilon: float = 1e-8, env_id: str | None = None,
                 path: Path | None = None, *, actor: MlpActor | None = None,
                 spaces: tuple[Any, Any] | None = None,
                 build: Callable[[], Any] | None = None) -> None:
        """`policy`: SB3's policy, or None with `build` (makes it when first needed),
        `spaces` (observation, action) and usually `actor` (deterministic actions)."""
        if policy is None and (build is None or spaces is None):
            raise ValueError("a NormalizedPolicy without an SB3 policy needs build and spaces")
        self._policy = policy
        if policy is not None:
            policy.set_training_mode(False)
        self._build, self._spaces, self._actor = build, spaces, actor
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64)
        self.obs_var = None if obs_var is None else np.asarray(obs_var, dtype=np.float64)
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.env_id = env_id
        self.path = path

    @property
    def policy(self):
        """SB3's `ActorCriticPolicy` (built from the safe file's weights on first use)."""
        if self._policy is None:
            self._policy = self._build()
            self._policy.set_training_mode(False)
        return self._policy

    @property
    def observation_space(self):
        return self._spaces[0] if self._policy is None else self._policy.observation_space

    @property
    def action_space(self):
        return self._spaces[1] if self._policy is None else self._policy.action_space

    # -- loading ------------------------------------------------------------------------------
    @classmethod
    def load(cls, model_path: str | Path, vecnormalize_path: str | Path | None = None,
             env_id: str | None = None, *, trust: bool = False) -> "NormalizedPolicy":
        """From a safe `*_policy.pt` (its `*_obs_stats.npz` found next to it unless given),
        or, with `trust=True` only, from an SB3 PPO zip and its VecNormalize pickle."""
        model_path = Path(model_path)
        if not model_path.is_file():
            raise FileNotFoundError(f"no policy file {model_path}")
        if model_path.suffix == ".pt":
            stats = Path(vecnormalize_path) if vecnormalize_path is not None \
                else stats_path_for(model_path)
            return cls.load_safe(model_path, stats if stats.exists() else None, env_id=env_id)
        if not trust:
            raise pickle_refusal(model_path, "a Stable-Baselines3 model zip")
        return cls.load_sb3(model_path, vecnormalize_path, env_id=env_id)

    @classmethod
    def load_sb3(cls, model_path: str | Path, vecnormalize_path: str | Path | None = None,
                 env_id: str | None = None) -> "NormalizedPolicy":
        """From an SB3 PPO zip and (optionally) its VecNormalize pickle. Both are unpickled:
        call this for files you trust only."""
        from stable_baselines3 import PPO
        model_path = Path(model_path)
        model = PPO.load(str(model_path), device="cpu")
        mean = var = None
        clip, eps = 10.0, 1e-8
        if vecnormalize_path is not None:
            with open(vecnormalize_path, "rb") as fh:
                # A VecNormalize pickle holds its statistics without the wrapped env, so it
                # can be read without building one.
                vn = pickle.load(fh)
            if getattr(vn, "norm_obs", True):
                mean, var = vn.obs_rms.mean, vn.obs_rms.var
            clip, eps = float(vn.clip_obs), float(vn.epsilon)
        return cls(model.policy, mean, var, clip, eps, env_id=env_id, path=model_path)

    @classmethod
    def load_safe(cls, policy_path: str | Path, stats_path: str | Path | None = None,
                  env_id: str | None = None) -> "NormalizedPolicy":
        """From PUBA's pickle-free files (see the module docstring); no code can run."""
        from gymnasium import spaces
        policy_path = Path(policy_path)
        # The torch-free mirror beside the file, while it mirrors these bytes: loading torch
        # is most of a policy's start-up.
        payload = read_fresh(policy_path)
        if payload is None:
            import torch
            try:
                payload = torch.load(policy_path, map_location="cpu", weights_only=True)
            except Exception as exc:
                raise ValueError(f"cannot read policy file {policy_path}: not a PUBA policy "
                                 f"file or corrupt ({type(exc).__name__}: {exc})") from exc
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise ValueError(f"{policy_path} is not a PUBA policy file (no {FORMAT!r} marker)")
        if int(payload.get("version", -1)) > VERSION:
            raise ValueError(f"{policy_path} has policy format version {payload['version']}; "
                             f"this PUBA reads versions up to {VERSION}")
        arch = dict(payload["arch"])
        act = arch.pop("activation_fn", "Tanh")
        if act not in _ACTIVATIONS:
            raise ValueError(f"{policy_path}: unsupported activation {act!r}")
        obs_space = spaces.Box(_numpy(payload["obs_low"]), _numpy(payload["obs_high"]),
                               dtype=np.float32)
        act_space = spaces.Box(_numpy(payload["act_low"]), _numpy(payload["act_high"]),
                               dtype=np.float32)
        state = payload["state_dict"]

        def build():
            import torch
            from stable_baselines3.common.policies import ActorCriticPolicy
            # The weights are overwritten right away and the policy only acts, so skip the
            # orthogonal initialisation and the optimiser (building torch's first optimiser
            # imports its compiler stack, about a second).
            policy = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0,
                                       activation_fn=getattr(torch.nn, act),
                                       optimizer_class=_NoOptimizer,
                                       **{**arch, "ortho_init": False})
            try:
                policy.load_state_dict({k: torch.from_numpy(np.array(v))
                                        if isinstance(v, np.ndarray) else v
                                        for k, v in state.items()})
            except RuntimeError as exc:
                raise ValueError(f"{policy_path}: weights do not fit the stored architecture "
                                 f"({exc})") from exc
            return policy

        actor = None
        if act in _NP_ACTIVATIONS and not arch.get("use_sde") \
                and not arch.get("squash_output"):
            try:
                actor = MlpActor(state, act, obs_space.shape[0], act_space.low, act_space.high)
            except ValueError as exc:
                raise ValueError(f"{policy_path}: weights do not fit the stored architecture "
                                 f"({exc})") from exc
        mean = var = None
        clip, eps = 10.0, 1e-8
        if stats_path is not None:
            mean, var, clip, eps = load_obs_stats(stats_path, obs_space.shape[0])
        return cls(None if actor is not None else build(), mean, var, clip, eps,
                   env_id=env_id or payload.get("env_id"), path=policy_path, actor=actor,
                   spaces=(obs_space, act_space), build=build)

    @classmethod
    def from_model(cls, model, vec_normalize=None) -> "NormalizedPolicy":
        """From a live PPO model and its VecNormalize wrapper (None: no normalisation)."""
        if vec_normalize is None or not vec_normalize.norm_obs:
            return cls(model.policy, None, None)
        rms = vec_normalize.obs_rms
        return cls(model.policy, rms.mean.copy(), rms.var.copy(), vec_normalize.clip_obs,
                   vec_normalize.epsilon)

    # -- saving -------------------------------------------------------------------------------
    def save(self, directory: str | Path, name: str | None = None) -> tuple[Path, Path | None]:
        """Write `<name>_policy.pt` and `<name>_obs_stats.npz` into `directory` (atomically;
        without a name `policy.pt` and `obs_stats.npz`, as in a `puba-train` run folder).

        Returns the two paths (the second None when the policy has no statistics).
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        import torch
        pol = self.policy
        params = pol._get_constructor_parameters()
        from stable_baselines3.common.torch_layers import FlattenExtractor
        if params.get("features_extractor_class", FlattenExtractor) is not FlattenExtractor:
            raise ValueError("only MLP policies (FlattenExtractor) can be saved in the safe format")
        act = params["activation_fn"].__name__
        if act not in _ACTIVATIONS:
            raise ValueError(f"activation {act} is not one the safe format supports "
                             f"({', '.join(_ACTIVATIONS)})")
        arch: dict[str, Any] = {k: params[k] for k in _ARCH_KEYS
                                if params.get(k) is not None}
        arch["share_features_extractor"] = bool(getattr(pol, "share_features_extractor", True))
        arch["activation_fn"] = act
        arch["net_arch"] = _plain(arch.get("net_arch"))
        obs, act_space = pol.observation_space, pol.action_space
        payload = {
            "format": FORMAT, "version": VERSION, "env_id": self.env_id, "arch": arch,
            "obs_low": torch.as_tensor(obs.low, dtype=torch.float32),
            "obs_high": torch.as_tensor(obs.high, dtype=torch.float32),
            "act_low": torch.as_tensor(act_space.low, dtype=torch.float32),
            "act_high": torch.as_tensor(act_space.high, dtype=torch.float32),
            "state_dict": {k: v.detach().cpu().clone() for k, v in pol.state_dict().items()},
        }
        buf = io.BytesIO()
        torch.save(payload, buf)
        policy_name = f"{name}{POLICY_SUFFIX}" if name else "policy.pt"
        policy_file = _write_atomic(directory / policy_name, buf.getvalue())
        write_mirror(policy_file, payload)
        stats_file = None
        if self.obs_mean is not None:
            buf = io.BytesIO()
            np.savez(buf, mean=self.obs_mean, var=self.obs_var,
                     clip_obs=np.float64(self.clip_obs), epsilon=np.float64(self.epsilon))
            stats_file = _write_atomic(stats_path_for(directory / policy_name), buf.getvalue())
        return policy_file, stats_file

    # -- acting -------------------------------------------------------------------------------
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
        dim = self.observation_space.shape[0]
        if obs.shape[-1:] != (dim,) or obs.ndim not in (1, 2):
            raise ValueError(f"observation must have shape ({dim},) or (n, {dim}), "
                             f"got {obs.shape}")
        if deterministic and self._actor is not None:
            return self._actor(self.normalize(obs)), None
        import torch
        with torch.no_grad():
            actions, _ = self.policy.predict(self.normalize(obs), deterministic=deterministic)
        return actions, None

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return self.predict(observation, deterministic=True)[0]

    def __repr__(self) -> str:
        where = f" from {self.path}" if self.path is not None else ""
        return f"NormalizedPolicy({self.env_id or 'PUBA'}{where})"


def stats_path_for(policy_path: Path) -> Path:
    """`X_policy.pt` -> `X_obs_stats.npz` (`policy.pt` -> `obs_stats.npz`)."""
    name = policy_path.name
    stem = name[:-len(POLICY_SUFFIX)] if name.endswith(POLICY_SUFFIX) else policy_path.stem
    return policy_path.with_name(f"{stem}{STATS_SUFFIX}" if stem != "policy"
                                 else "obs_stats.npz")


def load_obs_stats(path: str | Path, dim: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(mean, var, clip_obs, epsilon) from a `*_obs_stats.npz`, checked against `dim`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            mean, var = z["mean"].astype(np.float64), z["var"].astype(np.float64)
            clip, eps = float(z["clip_obs"]), float(z["epsilon"])
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"cannot read observation statistics {path}: {exc}") from exc
    if mean.shape != (dim,) or var.shape != (dim,):
        raise ValueError(f"{path}: statistics of shape {mean.shape}/{var.shape}, the policy "
                         f"takes {dim} observations")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)):
        raise ValueError(f"{path}: non-finite or negative statistics")
    return mean, var, clip, eps


class _NoOptimizer:
    """Stands in for the optimiser of a policy loaded for acting only."""

    def __init__(self, params: Any, lr: float = 0.0, **kwargs: Any) -> None:
        pass


def _numpy(v: Any) -> np.ndarray:
    """A tensor (read with torch) or an array (from the mirror) as numpy."""
    return v.numpy() if hasattr(v, "numpy") else np.asarray(v)


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _write_atomic(path: Path, data: bytes) -> Path:
    from puba_env.dataset import write_bytes_atomic
    return write_bytes_atomic(path, data)
