"""Make a PUBA env, step it with random torques, and save the rollout as a video.

    python examples/env_basics.py [--dynamics learned|mujoco] [--out rollout.mp4]
"""

import argparse

import gymnasium as gym
import numpy as np

import puba_env  # noqa: F401  (registers Puba-Reach-v0 and Puba-Track-v0)
from puba_render.video import write_video

parser = argparse.ArgumentParser()
parser.add_argument("--dynamics", default="learned", choices=["learned", "mujoco"],
                    help="the env's world (default learned)")
parser.add_argument("-o", "--out", default="rollout.mp4", help="video to write (default rollout.mp4)")
args = parser.parse_args()

env = gym.make("Puba-Reach-v0", dynamics=args.dynamics, render_mode="rgb_array")
obs, info = env.reset(seed=0)
frames = [env.render()]
rng = np.random.default_rng(0)
total = 0.0
for t in range(50):
    action = 0.3 * rng.standard_normal(14).astype(np.float32)  # small random torques
    obs, reward, terminated, truncated, info = env.step(action)
    total += reward
    frames.append(env.render())
    if terminated or truncated:
        break
print(f"{t + 1} steps, return {total:.2f}, final wrist error {info['task_error_px']:.1f} px")
print("reward terms of the last step: " + ", ".join(
    f"{k} {info[k]:+.3f}" for k in ("reward_task", "reward_upright", "reward_ctrl", "reward_alive")))
print(f"video: {write_video(frames, args.out, fps=50)}")
