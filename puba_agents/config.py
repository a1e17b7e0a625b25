"""Hyperparameter files in RL-Zoo3's YAML format, read without depending on RL-Zoo3.

Keeping the zoo's layout (one top-level key per env id; `n_envs`, `n_timesteps`, `policy`,
`normalize`, `policy_kwargs` as a Python expression string, `lin_` schedules) means a config
written here also runs under `rl_zoo3.train`, and zoo users read it without a manual.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Sequence

import yaml

#: PPO constructor arguments a config may set directly.
PPO_KEYS = ("n_steps", "batch_size", "gamma", "learning_rate", "ent_coef", "clip_range",
            "n_epochs", "gae_lambda", "max_grad_norm", "vf_coef", "target_kl", "use_sde",
            "sde_sample_freq", "normalize_advantage", "clip_range_vf")


def default_config_path() -> Path:
    return Path(str(resources.files("puba_agents") / "configs" / "ppo.yml"))


@dataclass
class TrainSpec:
    """One env's section of a config file, parsed."""

    env_id: str
    n_envs: int = 64
    n_timesteps: int = 1_000_000
    policy: str = "MlpPolicy"
    ppo_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    norm_kwargs: dict[str, Any] | None = field(default_factory=dict)  # None: no VecNormalize
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)


def linear_schedule(initial: float) -> Callable[[float], float]:
    """RL-Zoo's `lin_<value>`: decays linearly from `initial` to 0 over training."""
    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial
    return schedule


def _schedule(value: Any) -> Any:
    if isinstance(value, str) and value.startswith("lin_"):
        return linear_schedule(float(value[4:]))
    return value


def _expression(text: str, what: str) -> dict[str, Any]:
    import torch.nn as nn
    # The zoo stores these as Python source; only dict/list literals and torch.nn names are
    # let in, so a config file cannot run arbitrary code.
    try:
        value = eval(text, {"__builtins__": {}}, {"dict": dict, "nn": nn, "list": list,
                                                  "True": True, "False": False, "None": None})
    except Exception as exc:
        raise ValueError(f"cannot parse {what} {text!r}: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"{what} must evaluate to a dict, got {type(value).__name__}")
    return value


def load_config(path: str | Path | None, env_id: str) -> TrainSpec:
    """The section for `env_id` of the config file at `path` (default: the shipped ppo.yml)."""
    path = Path(path) if path is not None else default_config_path()
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read config {path}: {exc}") from None
    env_id = env_id.split(":")[-1]
    if not isinstance(data, dict) or env_id not in data:
        known = ", ".join(data) if isinstance(data, dict) else "none"
        raise ValueError(f"{path} has no section for {env_id!r} (sections: {known})")
    sec = copy.deepcopy(data[env_id])
    raw = copy.deepcopy(sec)
    spec = TrainSpec(env_id=env_id, raw=raw)
    spec.n_envs = int(sec.pop("n_envs", spec.n_envs))
    spec.n_timesteps = int(float(sec.pop("n_timesteps", spec.n_timesteps)))
    spec.policy = sec.pop("policy", spec.policy)
    pk = sec.pop("policy_kwargs", None)
    if pk is not None:
        spec.policy_kwargs = _expression(pk, "policy_kwargs") if isinstance(pk, str) else dict(pk)
    norm = sec.pop("normalize", True)
    if norm is False:
        spec.norm_kwargs = None
    elif isinstance(norm, str):
        spec.norm_kwargs = _expression(norm, "normalize")
    elif isinstance(norm, dict):
        spec.norm_kwargs = dict(norm)
    spec.env_kwargs = dict(sec.pop("env_kwargs", None) or {})
    for key in PPO_KEYS:
        if key in sec:
            spec.ppo_kwargs[key] = _schedule(sec.pop(key))
    if sec:
        raise ValueError(f"{path} [{env_id}]: unknown keys {sorted(sec)}")
    return spec


def parse_env_kwargs(items: Sequence[str]) -> dict[str, Any]:
    """`--env-kwarg KEY=VALUE` options (VALUE in YAML, so lists and mappings work) as a dict."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--env-kwarg expects KEY=VALUE (YAML value), got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = yaml.safe_load(v)
        except yaml.YAMLError as exc:
            raise ValueError(f"--env-kwarg {k}: not a YAML value ({exc})") from None
    return out
