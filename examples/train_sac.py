"""Train SAC from Stable-Baselines3 on a PUBA env made with `gym.make` (off-policy example).

PUBA's shipped agents use PPO (`puba-train`); the envs are plain Gymnasium envs, so any
library works on them. This is the shortest useful SAC run. The default budget is tiny so
the script finishes in well under a minute and does not learn yet; learning takes hundreds of
thousands of steps (`--timesteps 300000`; SAC takes a gradient step per env step, so that is
an hour or more on a small CPU).

    python examples/train_sac.py [--env Puba-Reach-v0] [--timesteps 2000] [--out runs/sac_reach]
"""

import argparse

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC

import puba_env  # noqa: F401  (registers Puba-Reach-v0 and Puba-Track-v0)

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--env", default="Puba-Reach-v0", help="Puba-Reach-v0 (default) or Puba-Track-v0")
parser.add_argument("--timesteps", type=int, default=2000, help="env steps of training (default 2000)")
parser.add_argument("-o", "--out", default=None, help="where to save the model (optional)")
parser.add_argument("--model-path", default=None, help="dynamics checkpoint (default: shipped)")
args = parser.parse_args()
# Small networks: one thread is fastest, and several oversubscribe a small CPU badly.
torch.set_num_threads(1)

env = gym.make(args.env, model_path=args.model_path)
model = SAC("MlpPolicy", env, learning_starts=min(1000, args.timesteps // 2), verbose=0, seed=0)
model.learn(total_timesteps=args.timesteps)
if args.out:
    model.save(args.out)

# A few test episodes: the mean wrist error (px) at the end of each.
test_env = gym.make(args.env, model_path=args.model_path, pool_split="test")
errors = []
for seed in range(5):
    obs, info = test_env.reset(seed=seed)
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = test_env.step(action)
        done = terminated or truncated
    errors.append(info["task_error_px"])
print(f"SAC {args.timesteps} steps on {args.env}: final wrist error {np.mean(errors):.1f} px "
      f"over 5 test episodes")
