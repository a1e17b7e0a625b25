"""The PPO policies shipped inside the package, loaded by env id.

`pretrained("Puba-Reach-v0")` is what the renderer, the examples and `puba-eval --policy
pretrained` use; it returns a `NormalizedPolicy`, which takes raw env observations.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from puba_agents.policy import NormalizedPolicy

_NAMES = {"Puba-Reach-v0": "reach", "Puba-Track-v0": "track"}


def pretrained_dir() -> Path:
    return Path(str(resources.files("puba_agents") / "pretrained"))


def file_names(env_id: str) -> tuple[str, str]:
    """(model zip, VecNormalize pickle) file names of env_id's shipped policy."""
    env_id = env_id.split(":")[-1]
    if env_id not in _NAMES:
        raise ValueError(f"no shipped policy for {env_id!r}; known: {', '.join(_NAMES)}")
    name = _NAMES[env_id]
    return f"{name}_ppo.zip", f"{name}_vecnormalize.pkl"


def pretrained(env_id: str, directory: str | Path | None = None) -> NormalizedPolicy:
    """The shipped PPO policy for `env_id` ("Puba-Reach-v0" or "Puba-Track-v0").

    The policy was trained on the shipped learned dynamics model; `predict(obs,
    deterministic=True)` takes raw observations, (obs_dim,) or (n, obs_dim).
    """
    model_name, vn_name = file_names(env_id)
    d = Path(directory) if directory is not None else pretrained_dir()
    model, vn = d / model_name, d / vn_name
    if not model.exists():
        raise FileNotFoundError(f"the shipped policy {model} is missing; train one with "
                                f"`puba-train --env {env_id} --export {d}`")
    return NormalizedPolicy.load(model, vn if vn.exists() else None,
                                 env_id=env_id.split(":")[-1])
