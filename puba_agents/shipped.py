"""The policies shipped inside the package (SB3 MLP policies), loaded by env id.

`pretrained("Puba-Reach-v0")` (the paper's PPO) and `pretrained(..., method="distilled")`
(ours) are what the examples, `puba-eval --policy pretrained[:METHOD]` and the renderer use; it returns a `NormalizedPolicy`, which takes raw env observations. The files
are PUBA's pickle-free policy format (`puba_agents.policy`), so loading them runs no code.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from puba_agents.policy import POLICY_SUFFIX, STATS_SUFFIX, NormalizedPolicy
from puba_env import ENV_TASKS as _NAMES  # the shipped files are named by task


#: The shipped policies of each env, by how they were made: "ppo", the paper's method
#: (Stable-Baselines3 PPO trained against the paper's 2D GRU, the envs' default dynamics), and
#: "distilled", our students of a 3D IK + PD teacher on MuJoCo physics. Each has its folder
#: under `pretrained_dir()`, holding the same file names.
METHODS = ("ppo", "distilled")
#: `pretrained()`'s method: the paper's.
DEFAULT_METHOD = "ppo"


def pretrained_dir(method: str | None = None) -> Path:
    """The shipped policies' folder; with `method`, that method's own."""
    root = Path(str(resources.files("puba_agents") / "pretrained"))
    return root if method is None else root / check_method(method)


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got "
                         f"{method!r}")
    return method


def short_name(env_id: str) -> str:
    """"reach" / "track": the file-name prefix of env_id's shipped policy."""
    env_id = env_id.split(":")[-1]
    if env_id not in _NAMES:
        raise ValueError(f"no shipped policy for {env_id!r}; known: {', '.join(_NAMES)}")
    return _NAMES[env_id]


def file_names(env_id: str) -> tuple[str, str]:
    """(policy weights, observation statistics) file names of env_id's shipped policy."""
    name = short_name(env_id)
    return f"{name}{POLICY_SUFFIX}", f"{name}{STATS_SUFFIX}"


def pretrained(env_id: str, directory: str | Path | None = None,
               method: str = DEFAULT_METHOD) -> NormalizedPolicy:
    """The shipped policy for `env_id` ("Puba-Reach-v0" or "Puba-Track-v0").

    `method` (one of `METHODS`): "ppo" (default), the paper's method, trained with PPO
    against the 2D GRU; "distilled", a student taught on MuJoCo physics by a 3D controller
    (`puba-distill`), which scores best on MuJoCo and on the joint-space world (docs:
    benchmarks, Table 2). `predict(obs, deterministic=True)` takes raw observations,
    (obs_dim,) or (n, obs_dim). `directory` reads the same files from elsewhere (as
    `puba-train --export DIR` writes them) instead of the method's folder.
    """
    policy_name, stats_name = file_names(env_id)
    d = Path(directory) if directory is not None else pretrained_dir(method)
    policy, stats = d / policy_name, d / stats_name
    if not policy.exists():
        raise FileNotFoundError(f"no policy {policy}; train one with `puba-train --env "
                                f"{env_id} --export {d}` or convert an SB3 run with "
                                f"`puba-export-policy RUN --env {env_id} --out {d} "
                                f"--trust-pickle`")
    if not stats.exists():
        raise FileNotFoundError(f"{policy} has no observation statistics {stats} beside it")
    return NormalizedPolicy.load_safe(policy, stats, env_id=env_id.split(":")[-1])
