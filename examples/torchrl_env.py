"""PUBA in TorchRL: the single env and the native vector env through TorchRL's `GymEnv` /
`GymWrapper`, checked with `check_env_specs`, then a short random rollout.

    pip install torchrl tensordict
    python examples/torchrl_env.py
"""

from __future__ import annotations

import gymnasium as gym
from torchrl.envs import GymEnv, GymWrapper
from torchrl.envs.utils import check_env_specs

import puba_env  # noqa: F401  (registers the envs)

for env_id in ("Puba-Reach-v0", "Puba-Track-v0"):
    single = GymEnv(env_id).auto_register_info_dict()  # info entries become specs too
    check_env_specs(single)
    data = single.rollout(120, break_when_any_done=False)  # two episodes and a bit
    print(f"{env_id} single: rollout {tuple(data.batch_size)}, info keys "
          f"{sorted(k for k in data.keys() if k.startswith('reward_'))}")

    native = gym.make_vec(env_id, num_envs=8, vectorization_mode="vector_entry_point",
                          autoreset_mode="disabled")  # TorchRL resets ended envs itself
    vec = GymWrapper(native)
    check_env_specs(vec)
    data = vec.rollout(120, break_when_any_done=False)
    print(f"{env_id} native vector: rollout {tuple(data.batch_size)}, "
          f"episodes ended {int(data['next', 'done'].sum())}")
print("TorchRL: check_env_specs passed for the single and the native vector envs")
