"""The tasks of the PUBA envs: what the wrists should do, and how far from it they are.

A task owns its targets: sampling them from the start-pose pool, validating user input, and
their layout. Reach holds both wrists at fixed points; Track follows one point per step per
wrist (the paper's two tasks). Both store points as (n_t, 2, 2) px per env, one point for
Reach and one per step for Track, so the compiled step (`kernels.py`) scores and observes
both the same way.
"""

from __future__ import annotations

import numpy as np

from puba_env.pool import TRACK_LENGTH, WRISTS, PoolPart

PREVIEW = 5  # Track: how many further trajectory points the observation shows


class Task:
    name: str
    #: How many target points the observation shows (the next one, then the preview).
    n_goal: int

    def __init__(self, horizon: int) -> None:
        self.horizon = int(horizon)

    def sample(self, rng: np.random.Generator, part: PoolPart, x0: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def validate(self, targets, x0: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @property
    def goal_dim(self) -> int:
        return 4 * self.n_goal

    def targets_at(self, targets: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Wrist targets (B, 2, 2) px that the state after step t should meet."""
        points = targets.reshape(targets.shape[0], -1, 2, 2)
        return points[np.arange(points.shape[0]), np.minimum(t, points.shape[1] - 1)]

    @property
    def target_shape(self) -> tuple[int, ...]:
        raise NotImplementedError


def _check_points(arr, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not numeric ({exc})") from None
    if a.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: contains NaN or infinite values at "
                         f"{np.argwhere(~np.isfinite(a))[:4].tolist()}")
    return a


class ReachTask(Task):
    """Move the right and left wrists to two fixed points (px)."""

    name = "reach"
    n_goal = 1

    @property
    def target_shape(self):
        return (2, 2)

    def sample(self, rng, part, x0):
        return part.reach_targets[rng.integers(part.reach_targets.shape[0])].astype(np.float64)

    def validate(self, targets, x0):
        return _check_points(targets, (2, 2), "reset option 'targets' for Reach "
                                              "(rows: right wrist, left wrist; columns: u, v px)")


class TrackTask(Task):
    """Follow one target point per step with each wrist; the trajectory starts at the wrists.

    Sampled trajectories are wrist paths of mocap clips, moved so that they start where the
    wrists start. A user trajectory has `horizon + 1` points per wrist (index 0 is the start;
    it is not required to coincide with the wrists) or `horizon` points (steps 1..horizon, the
    start then being the current wrists).
    """

    name = "track"
    n_goal = 1 + PREVIEW

    @property
    def target_shape(self):
        return (self.horizon + 1, 2, 2)

    def _fit_length(self, path: np.ndarray) -> np.ndarray:
        n = self.horizon + 1
        if path.shape[0] >= n:
            return path[:n]
        # Longer horizons than the pool's clips: hold the last point.
        return np.concatenate([path, np.repeat(path[-1:], n - path.shape[0], axis=0)])

    def sample(self, rng, part, x0):
        off = part.track_offsets[rng.integers(part.track_offsets.shape[0])].astype(np.float64)
        return self._fit_length(off + x0[list(WRISTS)][None])

    def validate(self, targets, x0):
        a = np.asarray(targets, dtype=np.float64) if not isinstance(targets, np.ndarray) \
            else targets.astype(np.float64)
        what = (f"reset option 'targets' for Track (one point per step per wrist: shape "
                f"({self.horizon}, 2, 2) or ({self.horizon + 1}, 2, 2), px)")
        if a.ndim == 3 and a.shape[0] == self.horizon:
            a = np.concatenate([x0[list(WRISTS)][None], _check_points(a, a.shape, what)])
        return _check_points(a, (self.horizon + 1, 2, 2), what)


def make_task(name: str, horizon: int) -> Task:
    if name == "reach":
        return ReachTask(horizon)
    if name == "track":
        return TrackTask(horizon)
    raise ValueError(f"task must be 'reach' or 'track', got {name!r}")


__all__ = ["Task", "ReachTask", "TrackTask", "make_task", "PREVIEW", "TRACK_LENGTH"]
