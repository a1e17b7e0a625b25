"""PUBA's environment package: the proxy agent, its physics, data, dynamics model and envs."""

__version__ = "0.1.0"

from gymnasium.envs.registration import register, registry

#: The registered env ids and their tasks: the one place a version bump changes them.
ENV_TASKS: dict[str, str] = {"Puba-Reach-v0": "reach", "Puba-Track-v0": "track"}
#: The same, task to env id.
ENV_IDS: dict[str, str] = {task: env_id for env_id, task in ENV_TASKS.items()}

for _env_id, _task in ENV_TASKS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point=f"puba_env.envs.single:Puba{_task.title()}Env",
            vector_entry_point=f"puba_env.envs.vector:Puba{_task.title()}VectorEnv",
            max_episode_steps=50,
        )
