"""Record a Minari dataset of the shipped Reach policy acting in `Puba-Reach-v0`.

    pip install "minari[hdf5,create]"   # HDF5 storage (h5py) and collection (jax)
    python examples/minari_dataset.py --episodes 100

Minari's `DataCollector` wraps the env and records every step; the dataset goes under
MINARI_DATASETS_PATH (default ~/.minari/datasets) as `puba/reach-expert-v0`, and is loaded
back to show what it holds.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import minari
import numpy as np

import puba_agents
import puba_env  # noqa: F401  (registers the envs)

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--episodes", type=int, default=100, help="episodes to record")
parser.add_argument("--dataset-id", default="puba/reach-expert-v0",
                    help="the Minari dataset id to write")
args = parser.parse_args()

env = minari.DataCollector(gym.make("Puba-Reach-v0"), record_infos=True)
policy = puba_agents.pretrained("Puba-Reach-v0")
for episode in range(args.episodes):
    obs, _ = env.reset(seed=episode)
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(policy.predict(obs)[0])
        done = terminated or truncated
if args.dataset_id in minari.list_local_datasets():
    minari.delete_dataset(args.dataset_id)
dataset = env.create_dataset(dataset_id=args.dataset_id, algorithm_name="puba_agents.pretrained (taught by puba-distill)",
                             author="PUBA examples", code_permalink=None)
dataset = minari.load_dataset(args.dataset_id)
final_errors = [ep.infos["task_error_px"][-1] for ep in dataset.iterate_episodes()]
print(f"{args.dataset_id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps; "
      f"median final wrist error {np.median(final_errors):.1f} px")
