"""The native vector env: 256 PUBA envs stepped by one batched model call per step.

    python examples/vector_env.py
"""

import time

import gymnasium as gym

import puba_env  # noqa: F401

envs = gym.make_vec("Puba-Track-v0", num_envs=256, vectorization_mode="vector_entry_point",
                    random_push={"prob": 0.5, "magnitude": [50, 150]})
obs, info = envs.reset(seed=0)
t0 = time.perf_counter()
for _ in range(200):
    obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
elapsed = time.perf_counter() - t0
print(f"obs {obs.shape}, mean wrist error {info['task_error_px'].mean():.1f} px, "
      f"{256 * 200 / elapsed:.0f} env-steps/s")
