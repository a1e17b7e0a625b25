"""Smoke test of an installed (non-editable) PUBA: run from outside the source tree.

Checks that the package was imported from the installation, not from a checkout, makes both
envs (single and native vector), steps them, acts with the shipped policies (without
importing torch), and writes the demo videos.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np

import puba_env

root = Path(puba_env.__file__).resolve().parent.parent
if (root / "setup.cfg").exists():
    sys.exit(f"puba_env was imported from a source tree ({root}), not from the installation")
print("puba_env from", puba_env.__file__)

for env_id in ("Puba-Reach-v0", "Puba-Track-v0"):
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    for _ in range(60):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert np.isfinite(r) and env.observation_space.contains(obs)
        if term or trunc:
            obs, info = env.reset()
    venv = gym.make_vec(env_id, num_envs=8, vectorization_mode="vector_entry_point")
    obs, info = venv.reset(seed=0)
    for _ in range(60):
        obs, r, term, trunc, info = venv.step(venv.action_space.sample())
    assert obs.shape == (8, env.observation_space.shape[0]) and np.isfinite(r).all()
    print(env_id, "single and vector: ok")

from puba_agents import pretrained  # noqa: E402  (the shipped policies load from the wheel)

for env_id in ("Puba-Reach-v0", "Puba-Track-v0"):
    env = gym.make(env_id)
    action = pretrained(env_id).predict(env.reset(seed=0)[0])[0]
    assert env.action_space.contains(action)
# The shipped weights' torch-free mirrors came with the wheel and are current.
assert "torch" not in sys.modules, "the envs or the shipped policies imported torch"
print("envs and shipped policies ran without importing torch")

with tempfile.TemporaryDirectory() as tmp:
    subprocess.run(["puba-animate", "--demo", "--out", tmp], check=True)
    videos = sorted(p.name for p in Path(tmp).glob("*.mp4"))
    assert len(videos) == 4, videos
    print("puba-animate --demo wrote", ", ".join(videos))
print("installed smoke test passed")
