"""A tiny dataset in the exact on-disk format of `puba_env.dataset`, simulated in seconds.

It exists for tests, benchmarks and smoke runs of `puba-dynamics` when the real dataset (made
by `puba-data generate`) is not at hand. Episodes start from random in-range poses and are
driven by smooth random torques (sums of a few sinusoids around a gravity-like bias) through
`puba_env.simulation.Simulator`; keypoints come from `ProxyAgent.keypoints`. The motions are
not human-like; only the format and the physics are real.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from puba_env.agent import FPS, ProxyAgent
from puba_env.dataset import (SHARD_PATTERN, SOURCES, STATS_FILE, compute_stats,
                              write_json_atomic, write_npz_atomic)
from puba_env.simulation import Simulator


def make_toy_dataset(root: str | Path, episodes: int = 24, length: int = 110, seed: int = 0,
                     agent: ProxyAgent | None = None, shards: int = 2) -> Path:
    """Write `episodes` episodes of `length` frames to `root` and return it.

    Sources cycle over mocap / noise / passive (passive: zero torque), splits over
    train (4 of 6), val and test, so every split holds every source once there are 18 or
    more episodes.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    agent = agent or ProxyAgent()
    sim = Simulator(agent, nthread=1)
    rng = np.random.default_rng(seed)
    D = agent.num_dofs
    lo, hi = agent.lower, agent.upper
    q0 = lo + (hi - lo) * rng.uniform(0.25, 0.75, (episodes, D))
    v0 = rng.normal(0.0, 0.3, (episodes, D))
    t = np.arange(length - 1) / FPS
    freq = rng.uniform(0.3, 1.5, (episodes, 3, D))
    phase = rng.uniform(0, 2 * np.pi, (episodes, 3, D))
    amp = rng.uniform(0.02, 0.15, (episodes, 3, D)) * agent.torque_limit
    torque = np.sum(amp[:, :, None] * np.sin(2 * np.pi * freq[:, :, None] * t[None, None, :, None]
                                             + phase[:, :, None]), axis=1)
    source_cycle = ("mocap", "noise", "passive")
    src = np.array([SOURCES.index(source_cycle[(e // 6) % 3]) for e in range(episodes)])
    split_cycle = (0, 0, 0, 0, 1, 2)
    split = np.array([split_cycle[e % 6] for e in range(episodes)])
    torque[src == SOURCES.index("passive")] = 0.0
    qs, vs = sim.simulate(q0, v0, torque)
    sim.close()
    kp = agent.keypoints(qs)
    # dx_0 from the backward difference implied by the start velocity, like later frames.
    kp_prev = agent.keypoints(agent.clip_qpos(qs[:, 0] - vs[:, 0] / FPS))
    dx = np.concatenate([kp[:, :1] - kp_prev[:, None], np.diff(kp, axis=1)], axis=1)
    action = np.concatenate([torque, np.full((episodes, 1, D), np.nan)], axis=1)
    rows = episodes * length
    arrays = {
        "qpos": qs.reshape(rows, D),
        "qvel": vs.reshape(rows, D),
        "action": action.reshape(rows, D),
        "keypoints": kp.reshape(rows, -1, 2).astype(np.float32),
        "dx": dx.reshape(rows, -1, 2).astype(np.float32),
        "episode": np.repeat(np.arange(episodes, dtype=np.int64), length),
        "source": np.repeat(src, length).astype(np.uint8),
        "family": np.zeros(rows, dtype=np.uint8),
        "split": np.repeat(split, length).astype(np.uint8),
    }
    stats = compute_stats(arrays)
    stats["families"] = ["toy"]
    stats["generator"] = {"name": "puba_env.dynamics.toydata", "seed": seed,
                          "episodes": episodes, "length": length}
    bounds = np.linspace(0, episodes, shards + 1).astype(int) * length
    for i in range(shards):
        part = {k: v[bounds[i]:bounds[i + 1]] for k, v in arrays.items()}
        write_npz_atomic(root / SHARD_PATTERN.format(i), **part)
    write_json_atomic(root / STATS_FILE, stats)
    return root


__all__ = ["make_toy_dataset"]
