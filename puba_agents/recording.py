"""A policy's closed loops on MuJoCo physics, recorded with what a model needs to replay
them, and the pushes the agents' tools collect under.

`record` runs a policy on the body (deterministic, plus recorded exploration noise) and keeps,
per step, the observation it saw, the noise and the pushes (`ClosedLoops`), for
`puba_agents.closed_loop` to fit a model to and `puba_agents.gap` to measure. `COLLECT_PUSH`
is the random push of data collection, `ReleasePush` the studio's kind of push, held and let
go, and `ReleasePushes` applies one to every episode on MuJoCo.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Sequence

import numpy as np

#: Pushes while collecting: the waist (as the paper's perturbation) and the neck (head pushes).
COLLECT_PUSH = {"prob": 0.5, "magnitude": [50.0, 300.0], "duration": [3, 15], "start": [2, 40],
                "joints": ["waist_lateral", "waist_twist", "waist_flex", "neck_flex",
                           "neck_lateral", "neck_yaw"]}

#: Recording conditions, cycled over a policy's episodes: (exploration noise in action
#: units, random waist / neck pushes on).
CONDITIONS: tuple[tuple[float, bool], ...] = ((0.0, False), (0.1, False), (0.0, True),
                                              (0.1, True))


@dataclass(frozen=True)
class ReleasePush:
    """Pushes of the kind a user gives in the studio, then let go: a force in the image
    plane on one torso or head keypoint, drawn per episode, held over [start, start +
    duration) and then released, in episodes long enough to see the body recover."""

    keypoints: tuple[str, ...] = ("spine", "thorax", "l_shoulder", "r_shoulder", "nose", "head")
    force_n: tuple[float, float] = (100.0, 600.0)  # the studio's pushes reach 600 N
    start: tuple[int, int] = (5, 30)
    duration: tuple[int, int] = (5, 50)
    horizon: int = 150

    @classmethod
    def within(cls, horizon: int) -> "ReleasePush":
        """The default pushes, started and released early enough in episodes of `horizon`
        steps that at least 30 % of each is recovery."""
        return cls(start=(5, max(5, min(30, horizon // 5))),
                   duration=(5, max(5, min(50, horizon // 2))), horizon=int(horizon))

    def draw(self, rng: np.random.Generator, n: int) -> tuple[list[str], np.ndarray, np.ndarray,
                                                             np.ndarray]:
        """Per episode: the keypoint, the force (n, 2) N, the first and the end step."""
        names = [self.keypoints[i] for i in rng.integers(len(self.keypoints), size=n)]
        angle = rng.uniform(0.0, 2.0 * np.pi, n)
        force = rng.uniform(*self.force_n, n)[:, None] * np.stack([np.cos(angle),
                                                                    np.sin(angle)], 1)
        start = rng.integers(self.start[0], self.start[1] + 1, n)
        return names, force, start, start + rng.integers(self.duration[0],
                                                         self.duration[1] + 1, n)



class ReleasePushes:
    """Wraps a controller (`act(obs, core)`) on MuJoCo: every env's episode gets a
    `ReleasePush`, applied each step as one-step torques through its body's Jacobian (the
    core's `external_torque`, so a controller called after sees them); `torques` keeps
    them, (B, 14) N·m per step."""

    def __init__(self, controller, release: ReleasePush, seed: int) -> None:
        self.controller, self.release = controller, release
        self.name = getattr(controller, "name", "controller")
        self.rng = np.random.default_rng([seed, 11])
        self._drawn: tuple | None = None
        self._data = None
        self.torques: list[np.ndarray] = []

    def act(self, obs: np.ndarray, core) -> np.ndarray:
        import mujoco
        from puba_env.wrappers import force_torques
        if core.backend.name != "mujoco":
            raise ValueError("ReleasePushes computes its torques from MuJoCo's bodies")
        if self._drawn is None:
            self._drawn = self.release.draw(self.rng, core.num_envs)
            self._data = mujoco.MjData(core.agent.model)
        names, force, start, end = self._drawn
        for b in np.nonzero((start <= core.t) & (core.t < end))[0]:
            core.external_torque[b] = force_torques(core.agent, core.backend.qpos[b], names[b],
                                                    force[b], self._data)
        self.torques.append(core.external_torque.copy())
        return self.controller.act(obs, core)

@dataclass
class ClosedLoops:
    """N closed-loop episodes of T steps of one policy on MuJoCo, with what the model needs
    to replay them."""

    env_id: str
    policy: str
    obs: np.ndarray  # (N, T, obs_dim) float32, the observation before each step
    x: np.ndarray  # (N, T+1, 13, 2) px
    dx: np.ndarray  # (N, T, 13, 2) px, the offset each observation holds
    qpos0: np.ndarray  # (N, 14) the start pose (the model reads its holding torque)
    qvel0: np.ndarray  # (N, 14)
    noise: np.ndarray  # (N, T, 14) added to the policy's action before clipping
    push: np.ndarray  # (N, T, 14) N·m added to the torque
    half: float  # the observation's keypoint scale (half the image)
    dx_scale: np.ndarray  # (13, 2) the observation's offset scale
    n_goal: int
    torque_limit: np.ndarray  # (14,)
    kp_min: np.ndarray  # (13, 2) the envs' keypoint box
    kp_max: np.ndarray

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def save(self, path: str | Path) -> Path:
        from puba_env.dataset import write_npz_atomic
        path = Path(path)
        write_npz_atomic(path, **{f.name: np.asarray(getattr(self, f.name))
                                  for f in fields(self)})
        return path

    @classmethod
    def load(cls, path: str | Path) -> "ClosedLoops":
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        scalars = {"env_id": str, "policy": str, "half": float, "n_goal": int}
        return cls(**{k: (scalars[k](d[k]) if k in scalars else d[k]) for k in d})

    @staticmethod
    def concat(parts: Sequence["ClosedLoops"]) -> "ClosedLoops":
        first = parts[0]
        per_episode = ("obs", "x", "dx", "qpos0", "qvel0", "noise", "push")
        return ClosedLoops(**{**asdict(first), **{k: np.concatenate([getattr(p, k) for p in parts])
                                                 for k in per_episode}})


class _Recorder:
    """The policy acting (deterministic, plus recorded Gaussian noise), recording what it saw."""

    name = "recorder"

    def __init__(self, policy, noise: float, seed: int) -> None:
        self.policy, self.sigma = policy, float(noise)
        self.rng = np.random.default_rng(seed)
        self.obs: list[np.ndarray] = []
        self.noise: list[np.ndarray] = []
        self.push: list[np.ndarray] = []
        self.core = None

    def act(self, obs: np.ndarray, core) -> np.ndarray:
        self.core = core
        n = np.arange(obs.shape[0])
        rows = core.push_torque.shape[1]
        self.push.append(core.push_torque[n, np.minimum(core.t, rows - 1)]
                         * (core.t < rows)[:, None] + core.external_torque)
        self.obs.append(np.asarray(obs, dtype=np.float32).copy())
        a = np.asarray(self.policy.predict(obs, deterministic=True)[0], dtype=np.float64)
        e = self.sigma * self.rng.normal(size=a.shape)
        self.noise.append(e)
        return np.clip(a + e, -1.0, 1.0)


def record(env_id: str, policy, spec: str, episodes: int, seed: int, noise: float = 0.0,
           push: bool = False, pool_split: str = "train",
           release: ReleasePush | None = None, hold_horizon: int | None = None
           ) -> ClosedLoops:
    """The policy's closed loops on MuJoCo (episodes seeded `seed ..`); episodes that end in
    a fall are left out (the envs stop them, so there is nothing to compare after it).

    With `release`, every episode gets such a push and lasts `release.horizon` steps; half
    of them start at rest, as the studio's person does (Reach then holds the wrists where
    they are in every other one), and all are kept, as an animation goes on after a fall.
    With `hold_horizon` (and no `release`), every episode starts at rest and lasts that
    many steps, Reach holding the wrists where they are in every other one: the studio's
    idle person and the start of a photo's animation; all are kept likewise.
    """
    if release is not None and hold_horizon is not None:
        raise ValueError("record takes release pushes or holds from rest, not both")
    from puba_agents.rollouts import run
    from puba_env.skeleton import NUM_KEYPOINTS as K
    rec = _Recorder(policy, noise, seed)
    kw: dict[str, Any] = {"random_push": COLLECT_PUSH} if push else {}
    rest_share = 0.0
    if release is not None:
        kw["horizon"], rest_share = release.horizon, 0.5
    elif hold_horizon is not None:
        kw["horizon"], rest_share = int(hold_horizon), 1.0
    r = run(env_id, rec if release is None else ReleasePushes(rec, release, seed), episodes,
            seed=seed, dynamics="mujoco", pool_split=pool_split, env_kwargs=kw or None,
            rest_share=rest_share)
    core = rec.core
    keep_all = release is not None or hold_horizon is not None
    keep = np.ones(len(r.alive), dtype=bool) if keep_all else r.alive[:, -1]
    obs = np.stack(rec.obs, 1)[keep]
    dx = obs[:, :, 2 * K:4 * K].astype(np.float64).reshape(obs.shape[:2] + (K, 2)) \
        * core.dx_scale
    return ClosedLoops(env_id, spec, obs, r.keypoints[keep], dx, r.qpos[keep, 0],
                       r.qvel[keep, 0], np.stack(rec.noise, 1)[keep],
                       np.stack(rec.push, 1)[keep], float(core.half),
                       np.asarray(core.dx_scale, dtype=np.float64), int(core.task.n_goal),
                       np.asarray(core.torque_limit, dtype=np.float64),
                       np.asarray(core.kp_min, dtype=np.float64),
                       np.asarray(core.kp_max, dtype=np.float64))


def record_mix(env_id: str, policy, spec: str, episodes: int, seed: int) -> ClosedLoops:
    """`episodes` closed loops spread evenly over `CONDITIONS`."""
    n = max(1, episodes // len(CONDITIONS))
    return ClosedLoops.concat([record(env_id, policy, spec, n, seed + 10_000 * k, noise, push)
                               for k, (noise, push) in enumerate(CONDITIONS)])
