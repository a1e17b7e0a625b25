"""PUBA's environment package: the proxy agent, its physics, data, dynamics model and envs."""

__version__ = "0.1.0"

from gymnasium.envs.registration import register, registry

for _env_id, _task in (("Puba-Reach-v6", "Reach"), ("Puba-Track-v6", "Track")):
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point=f"puba_env.envs.single:Puba{_task}Env",
            vector_entry_point=f"puba_env.envs.vector:Puba{_task}VectorEnv",
            max_episode_steps=50,
        )
