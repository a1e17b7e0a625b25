"""The on-disk dataset that trains the dynamics model: format, statistics and loading.

`puba-data generate` writes a directory of shards; the dynamics trainer, its evaluation and the
envs' start-pose pool read it through this module. One frame is one row:

| array       | shape        | dtype   | meaning                                                   |
|-------------|--------------|---------|-----------------------------------------------------------|
| `qpos`      | (N, 14)      | float64 | joint angles, rad                                         |
| `qvel`      | (N, 14)      | float64 | joint velocities, rad/s (backward differences)            |
| `action`    | (N, 14)      | float64 | torque, N·m, applied at this frame to reach the next one; |
|             |              |         | NaN on the last frame of an episode                       |
| `keypoints` | (N, 13, 2)   | float32 | x: canonical-image pixels                                 |
| `dx`        | (N, 13, 2)   | float32 | x_t − x_{t−1}, pixels                                     |
| `episode`   | (N,)         | int64   | episode id, unique in the dataset; frames are contiguous  |
| `source`    | (N,)         | uint8   | index into `SOURCES`                                      |
| `family`    | (N,)         | uint8   | index into `stats.json["families"]` (motion family)       |
| `split`     | (N,)         | uint8   | index into `SPLITS`; constant within an episode           |

Every (state, action, next state) triple is consistent with `puba_env.simulation.Simulator`.
`stats.json` holds per-DoF torque mean/std, the valid range of every keypoint coordinate, the
scale that maps dx into [-1, 1], counts and the generation settings.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

SOURCES: tuple[str, ...] = ("mocap", "noise", "reach", "passive", "ou", "bangbang", "push",
                            "policy", "rest", "white")
SPLITS: tuple[str, ...] = ("train", "val", "test")
ARRAYS: tuple[str, ...] = ("qpos", "qvel", "action", "keypoints", "dx", "episode", "source",
                           "family", "split")
STATS_FILE = "stats.json"
SHARD_PATTERN = "shard_{:05d}.npz"


class DatasetError(ValueError):
    """A dataset directory or file is missing, unreadable or inconsistent."""


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write `data` so that `path` either holds all of it or is left as it was (a temporary
    file in the same directory, synced, then renamed over it)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_npz_atomic(path: Path, **arrays: np.ndarray) -> None:
    """Write an .npz so that `path` either holds the whole file or does not exist."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj: dict) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    os.replace(tmp, path)


@dataclass
class Dataset:
    """All shards of a dataset directory, concatenated in memory."""

    root: Path
    arrays: dict[str, np.ndarray]
    stats: dict

    def __len__(self) -> int:
        return int(self.arrays["episode"].shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def mask(self, split: str | None = None, sources: tuple[str, ...] | None = None
             ) -> np.ndarray:
        """Boolean frame mask for a split and a set of sources (None: all)."""
        m = np.ones(len(self), dtype=bool)
        if split is not None:
            m &= self.arrays["split"] == SPLITS.index(split)
        if sources is not None:
            codes = [SOURCES.index(s) for s in sources]
            m &= np.isin(self.arrays["source"], codes)
        return m

    def window_starts(self, length: int, split: str | None = None,
                      sources: tuple[str, ...] | None = None, stride: int = 1) -> np.ndarray:
        """Start indices s of every window s..s+length (length actions, length+1 states)
        that lies inside one episode and inside the selected split and sources."""
        ep = self.arrays["episode"]
        n = len(self)
        if n <= length:
            return np.zeros(0, dtype=np.int64)
        start = np.arange(n - length)
        same = ep[start] == ep[start + length]
        ok = same & self.mask(split, sources)[start]
        idx = start[ok]
        if stride > 1:
            # Windows on a grid within each episode, as the paper's "every 50 steps".
            first = np.searchsorted(ep, ep[idx], side="left")
            idx = idx[(idx - first) % stride == 0]
        return idx

    def episodes(self, split: str | None = None) -> np.ndarray:
        ep = self.arrays["episode"]
        if split is None:
            return np.unique(ep)
        return np.unique(ep[self.arrays["split"] == SPLITS.index(split)])


def shard_paths(root: Path) -> list[Path]:
    return sorted(Path(root).glob("shard_*.npz"))


def load_shard_arrays(root: str | Path) -> dict[str, np.ndarray]:
    """Concatenate the arrays of every shard under `root`; errors name the shard."""
    root = Path(root)
    paths = shard_paths(root)
    if not paths:
        raise DatasetError(f"no shard_*.npz files in {root}")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ARRAYS}
    for p in paths:
        try:
            with np.load(p) as z:
                for k in ARRAYS:
                    parts[k].append(z[k])
        except KeyError as exc:
            raise DatasetError(f"{p} lacks array {exc}") from exc
        except Exception as exc:
            raise DatasetError(f"cannot read shard {p}: {exc}") from exc
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    n = arrays["episode"].shape[0]
    for k, a in arrays.items():
        if a.shape[0] != n:
            raise DatasetError(f"{root}: array {k} has {a.shape[0]} rows, expected {n}")
    return arrays


def link_datasets(dest: str | Path, sources: Sequence[str | Path],
                  extra_shards: Sequence[str | Path] = ()) -> Path:
    """A dataset folder of links to the shards of `sources`, then `extra_shards`, with the
    first source's normalisation statistics and the counts of them all: more data without
    copying it, scaled for a model as the first source is. Reruns replace the links."""
    dest = Path(dest)
    if not sources:
        raise DatasetError("no dataset to link")
    for src in sources:
        if not (Path(src) / STATS_FILE).is_file() or not shard_paths(src):
            raise DatasetError(f"{src} is not a dataset (no {STATS_FILE} and shards)")
    if dest.resolve() in {Path(s).resolve() for s in sources}:
        raise DatasetError(f"{dest} is one of the datasets it would link")
    shards = [p for src in sources for p in shard_paths(src)] + list(extra_shards)
    dest.mkdir(parents=True, exist_ok=True)
    for old in dest.glob("shard_*.npz"):
        old.unlink()
    for k, path in enumerate(shards):
        (dest / SHARD_PATTERN.format(k)).symlink_to(Path(path).resolve())
    stats = json.loads((Path(sources[0]) / STATS_FILE).read_text())
    stats["counts"] = compute_stats(load_shard_arrays(dest))["counts"]
    stats["linked_from"] = [str(Path(p).resolve()) for p in shards]
    write_json_atomic(dest / STATS_FILE, stats)
    return dest


def load_dataset(root: str | Path) -> Dataset:
    """Load every shard under `root` and its stats; errors name the file and the problem."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset directory {root} does not exist")
    stats_path = root / STATS_FILE
    if not stats_path.is_file():
        raise DatasetError(f"{stats_path} is missing: was `puba-data generate` run to the end?")
    try:
        stats = json.loads(stats_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"cannot read {stats_path}: {exc}") from exc
    return Dataset(root=root, arrays=load_shard_arrays(root), stats=stats)


def compute_stats(arrays: dict[str, np.ndarray]) -> dict:
    """Normalisation statistics from the training split (all frames if it is empty)."""
    train = arrays["split"] == SPLITS.index("train")
    if not train.any():
        train = np.ones_like(train)
    act = arrays["action"][train]
    act = act[np.all(np.isfinite(act), axis=1)]
    kp = arrays["keypoints"][train].astype(np.float64)
    dx = arrays["dx"][train].astype(np.float64)
    # dx scale: the largest per-step offset seen, with 10% headroom and a 1 px floor (fixed
    # keypoints never move), so normalised offsets of the data lie well inside [-1, 1].
    dx_scale = np.maximum(np.abs(dx).max(axis=0) * 1.1, 1.0)
    counts = {
        "frames": int(arrays["episode"].shape[0]),
        "episodes": int(np.unique(arrays["episode"]).size),
        "by_source": {s: int(np.sum(arrays["source"] == i)) for i, s in enumerate(SOURCES)},
        "by_split": {s: int(np.sum(arrays["split"] == i)) for i, s in enumerate(SPLITS)},
    }
    return {
        "torque_mean": act.mean(axis=0).tolist(),
        "torque_std": act.std(axis=0).tolist(),
        "keypoint_min": kp.min(axis=0).tolist(),
        "keypoint_max": kp.max(axis=0).tolist(),
        "dx_scale": dx_scale.tolist(),
        "counts": counts,
    }
