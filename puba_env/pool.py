"""The start-pose pool: where the envs draw their first states, reach targets and trajectories.

As in the paper, each episode starts from a pose of the dynamics model's training data and gets
targets drawn independently from the same data. Shipping the whole dataset with the envs would
cost hundreds of MB, so `puba-data pool` samples a small pool from it (a few MB, shipped as
`puba_env/data/start_pool.npz`), with separate train and test parts so that policies can be
evaluated on poses they never started from.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from puba_env.dataset import SOURCES, SPLITS, Dataset, DatasetError
from puba_env.skeleton import L_WRIST, R_WRIST

TRACK_LENGTH = 51  # the start point plus one target per step of a 50-step episode
WRISTS = (R_WRIST, L_WRIST)


def default_pool_path() -> Path:
    return Path(str(resources.files("puba_env") / "data" / "start_pool.npz"))


@dataclass(frozen=True)
class PoolPart:
    """Arrays of one split of the pool (float32)."""

    keypoints: np.ndarray  # (N, 13, 2) start keypoints, px
    dx: np.ndarray  # (N, 13, 2) start offsets, px
    qpos: np.ndarray  # (N, 14) the same start states for the MuJoCo backend, rad
    qvel: np.ndarray  # (N, 14) rad/s
    reach_targets: np.ndarray  # (M, 2, 2) right and left wrist targets, px
    track_offsets: np.ndarray  # (K, 51, 2, 2) wrist paths relative to their first point, px


@dataclass(frozen=True)
class StartPool:
    train: PoolPart
    test: PoolPart
    keypoint_min: np.ndarray  # (13, 2): the data's valid keypoint range, px
    keypoint_max: np.ndarray
    dx_scale: np.ndarray  # (13, 2)
    image_size: tuple[int, int]

    def part(self, name: str) -> PoolPart:
        if name not in ("train", "test"):
            raise ValueError(f"pool split must be 'train' or 'test', got {name!r}")
        return self.train if name == "train" else self.test


def build_pool(ds: Dataset, n_starts: int = 4096, n_targets: int = 4096, n_tracks: int = 1024,
               seed: int = 0, families: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """Sample the pool arrays from a dataset (train part from train, test from test).

    `families` restricts the start poses, targets and trajectories to those motion families
    (e.g. the paper's, so that the tasks stay the benchmark's whatever else the data
    covers); the keypoint range and offset scale always come from the whole dataset, which
    is what the model was trained on.
    """
    rng = np.random.default_rng(seed)
    out: dict[str, np.ndarray] = {}
    mocap = ds["source"] == SOURCES.index("mocap")
    act_ok = np.all(np.isfinite(ds["action"]), axis=1)
    in_fam = np.ones(len(ds), dtype=bool)
    if families is not None:
        names = list(ds.stats.get("families", []))
        unknown = [f for f in families if f not in names]
        if unknown:
            raise DatasetError(f"{ds.root}: unknown motion families {unknown}; the dataset has "
                               f"{', '.join(names)}")
        in_fam = np.isin(ds["family"], [names.index(f) for f in families])
    for split, scale in (("train", 1.0), ("test", 0.25)):
        in_split = ds["split"] == SPLITS.index(split)
        starts = np.nonzero(mocap & in_split & act_ok & in_fam)[0]
        anyf = np.nonzero(in_split & in_fam & np.isin(ds["source"], [
            SOURCES.index("mocap"), SOURCES.index("reach")]))[0]
        windows = ds.window_starts(TRACK_LENGTH - 1, split=split, sources=("mocap",))
        windows = windows[in_fam[windows]]  # a family is constant within an episode
        if starts.size == 0 or windows.size == 0:
            raise DatasetError(f"{ds.root}: the {split} split has no mocap episodes long "
                               f"enough for a pool")
        s = rng.choice(starts, size=int(n_starts * scale), replace=starts.size < n_starts)
        t = rng.choice(anyf, size=int(n_targets * scale), replace=anyf.size < n_targets)
        w = rng.choice(windows, size=int(n_tracks * scale), replace=windows.size < n_tracks)
        out[f"{split}_keypoints"] = ds["keypoints"][s].astype(np.float32)
        out[f"{split}_dx"] = ds["dx"][s].astype(np.float32)
        out[f"{split}_qpos"] = ds["qpos"][s].astype(np.float32)
        out[f"{split}_qvel"] = ds["qvel"][s].astype(np.float32)
        out[f"{split}_reach_targets"] = ds["keypoints"][t][:, WRISTS].astype(np.float32)
        paths = ds["keypoints"][w[:, None] + np.arange(TRACK_LENGTH)][:, :, WRISTS]
        out[f"{split}_track_offsets"] = (paths - paths[:, :1]).astype(np.float32)
    out["keypoint_min"] = np.asarray(ds.stats["keypoint_min"], np.float32)
    out["keypoint_max"] = np.asarray(ds.stats["keypoint_max"], np.float32)
    out["dx_scale"] = np.asarray(ds.stats["dx_scale"], np.float32)
    out["image_size"] = np.asarray(ds.stats.get("image_size", [256, 256]), np.int64)
    return out


def load_pool(path: str | Path | None = None) -> StartPool:
    """Load a pool file (default: the shipped one); errors name the file and the problem.

    Every caller in a process gets the same pool of read-only arrays for one file
    (`puba_env.shared`): the envs only draw from it."""
    from puba_env.shared import shared
    return shared(read_pool, Path(path) if path is not None else default_pool_path())


def read_pool(path: str | Path) -> StartPool:
    """A pool file's contents, read afresh (`load_pool` shares them)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"start-pose pool {path} not found; make one with "
                                f"`puba-data pool --data DIR --out {path}`")
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:
        raise ValueError(f"cannot read start-pose pool {path}: {exc}") from exc
    try:
        parts = {sp: PoolPart(**{f: arrays[f"{sp}_{f}"] for f in PoolPart.__dataclass_fields__})
                 for sp in ("train", "test")}
        pool = StartPool(train=parts["train"], test=parts["test"],
                         keypoint_min=arrays["keypoint_min"], keypoint_max=arrays["keypoint_max"],
                         dx_scale=arrays["dx_scale"],
                         image_size=tuple(int(v) for v in arrays["image_size"]))
    except KeyError as exc:
        raise ValueError(f"start-pose pool {path} lacks array {exc}") from exc
    if pool.train.keypoints.shape[1:] != (13, 2):
        raise ValueError(f"start-pose pool {path}: keypoints have shape "
                         f"{pool.train.keypoints.shape[1:]}, expected (13, 2)")
    return pool
