"""The training-data pipeline: motions → inverse dynamics → torques, augmentation, 2D states.

This follows the paper's "Training data" paragraph. Joint trajectories (procedural motions, or
a user's mocap retargeted by inverse kinematics) are turned into torques by exact inverse
dynamics, then augmented: (a) the mocap torques plus Gaussian noise of half their per-DoF std,
simulated in short windows that restart from data states; (b) minimum-jerk reaches to random
wrist targets inside the range of motion, solved by inverse kinematics; (c) passive segments with
zero or tiny torque, where gravity alone moves the person. Every stored transition is checked
against one simulator step, and episodes are cut where a transition does not replay (a torque
beyond its limit, a joint resting on its limit).

Work is split into shards that depend only on (seed, shard index), so a run is deterministic,
and an interrupted run resumes by skipping the shards already on disk.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from puba_env import mocap
from puba_env.agent import FPS, ProxyAgent
from puba_env.dataset import (SHARD_PATTERN, SOURCES, SPLITS, STATS_FILE, DatasetError,
                              compute_stats, load_shard_arrays, shard_paths, write_json_atomic)
from puba_env.datagen.motions import (FAMILIES, PAPER_FAMILIES, MotionLibrary,
                                      minimum_jerk_profile)
from puba_env.datagen.sizes import check_counts, check_disk_space
from puba_env.ik import InverseKinematics
from puba_env.inverse_dynamics import holding_torque, inverse_dynamics
from puba_env.mocap.report import (REPORT_FILE, SHARD_REPORT_PATTERN, ClipReport, clip_table,
                                   dataset_reports, ik_table, write_reports)
from puba_env.simulation import Simulator
from puba_env.skeleton import KEYPOINT_NAMES, L_WRIST, R_WRIST

CONFIG_FILE = "config.json"
FORMAT_VERSION = 1
#: Family codes: the procedural families, then real mocap, then windows that start from
#: random states spread over the joint ranges, then policies' own rollouts.
DATA_FAMILIES: tuple[str, ...] = FAMILIES + ("bvh", "h36m", "spread", "policy")

#: Frames of each source per shard, as fractions. "paper" is the paper's mix (141k mocap,
#: 330k augmented); "coverage" (the default) adds smooth random torques over the whole torque
#: range, held bang-bang torques and impulse pushes, which is where policies and users drive
#: the model and where the paper's mix leaves it guessing.
MIXES: dict[str, dict[str, float]] = {
    "paper": {"mocap": 0.3, "noise": 0.4, "reach": 0.2, "passive": 0.1},
    "coverage": {"mocap": 0.28, "noise": 0.2, "reach": 0.1, "passive": 0.08, "ou": 0.2,
                 "bangbang": 0.08, "push": 0.06},
    # Starts at rest, which is how a photo or the studio starts an episode and how a held
    # pose looks at every re-plan, but which the other mixes visit in only ~2 % of windows.
    # Meant to be added to a coverage dataset for fine-tuning, not used alone.
    "rest": {"mocap": 0.3, "rest": 0.7},
    # Torques drawn afresh every step, as PPO's Gaussian exploration and the jerky policies
    # it trains drive the envs (an action's sign flips in 19-38 % of their steps, against
    # 2.6-5.3 % for the shipped policies), where the other sources change torques smoothly
    # or, in "noise", by per-step noise of half the library torques' std.
    # Meant to be added to a coverage dataset for fine-tuning, as "rest" is.
    "white": {"mocap": 0.3, "white": 0.7},
}
#: Joints that impulse pushes act on (the paper pushes the waist; the neck takes head pushes).
PUSH_JOINTS: tuple[str, ...] = ("waist_flex", "waist_lateral", "waist_twist", "neck_flex",
                                "neck_lateral", "neck_yaw")


@dataclass
class GenerateConfig:
    frames: int
    seed: int = 0
    frames_per_shard: int = 20000
    window: int = 60  # augmentation windows: 60 steps, longer than the 50-step training windows
    noise_scale: float = 0.5  # noise std as a fraction of the mocap torque std (the paper)
    bvh_files: list[str] = field(default_factory=list)
    h36m_file: str | None = None
    #: Source proportions and motion library: "coverage" or the paper's "paper".
    mix: str = "coverage"
    joint_map: dict[str, str] | None = None  # keypoint -> BVH joint name, over the detection
    version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        for name in ("frames_per_shard", "window"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if int(self.frames) < 0:
            raise ValueError(f"frames must be >= 0, got {self.frames}")
        if int(self.frames) == 0 and not (self.bvh_files or self.h36m_file):
            raise ValueError("frames 0 (no procedural motion) needs mocap: give BVH files or "
                             "a Human3.6M file")
        if self.mix not in MIXES:
            raise ValueError(f"mix must be one of {', '.join(MIXES)}, got {self.mix!r}")
        check_counts(int(self.frames), int(self.frames_per_shard))

    @property
    def source_mix(self) -> dict[str, float]:
        return MIXES[self.mix]

    @property
    def families(self) -> tuple[str, ...]:
        return PAPER_FAMILIES if self.mix == "paper" else FAMILIES

    @property
    def fast_prob(self) -> float:
        """Share of clips played faster than their key-pose timing (coverage mix only)."""
        return 0.0 if self.mix == "paper" else 0.25

    @property
    def procedural_shards(self) -> int:
        if self.frames == 0:  # a dataset of the user's own clips only
            return 0
        return max(1, -(-self.frames // self.frames_per_shard))


class Episode:
    """Frames of one episode before they are written: states, actions, labels."""

    def __init__(self, qpos: np.ndarray, qvel: np.ndarray, action: np.ndarray, source: str,
                 family: int, split: int) -> None:
        self.qpos, self.qvel, self.action = qpos, qvel, action
        self.source, self.family, self.split = SOURCES.index(source), family, split

    def __len__(self) -> int:
        return self.qpos.shape[0]


class ShardBuilder:
    """Builds the episodes of one shard from joint trajectories."""

    def __init__(self, agent: ProxyAgent, sim: Simulator, config: GenerateConfig,
                 torque_sigma: np.ndarray, rng: np.random.Generator, min_frames: int = 52
                 ) -> None:
        self.agent, self.sim, self.config = agent, sim, config
        self.sigma = torque_sigma
        self.rng = rng
        self.min_frames = min_frames
        self.ik = InverseKinematics(agent, restarts=2, max_iter=60)

    # -- from joint trajectories -------------------------------------------------------------
    def replays(self, qpos: np.ndarray, qvel: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """Per transition: does one simulator step with the torque reproduce the next state?"""
        nxt_q, nxt_v = self.sim.step(qpos[:-1], qvel[:-1], torque)
        return ((np.abs(nxt_q - qpos[1:]).max(axis=1) < 1e-7)
                & (np.abs(nxt_v - qvel[1:]).max(axis=1) < 1e-5))

    def replayable_pieces(self, qpos: np.ndarray, qvel: np.ndarray, torque: np.ndarray,
                          ok: np.ndarray, min_frames: int | None = None
                          ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Cut a trajectory where a transition does not match one simulator step; keep the
        pieces of at least `min_frames` frames (default: the builder's)."""
        ok = ok & self.replays(qpos, qvel, torque)
        min_frames = self.min_frames if min_frames is None else min_frames
        pieces = []
        start = 0
        for t in range(len(ok) + 1):
            if t == len(ok) or not ok[t]:
                if t + 1 - start >= min_frames:
                    act = np.full((t + 1 - start, self.agent.num_dofs), np.nan)
                    act[:-1] = torque[start:t]
                    pieces.append((qpos[start:t + 1], qvel[start:t + 1], act))
                start = t + 1
        return pieces

    def from_trajectory(self, q: np.ndarray, source: str, family: int, split: int,
                        from_rest: bool = False) -> list[Episode]:
        if from_rest:  # start at rest: the frame before equals the first frame
            q = np.concatenate([q[:1], q])
        # Keep a hair inside the ranges: a frame exactly on a limit, reached with velocity,
        # would be stopped there by the simulator's range projection and not replay.
        q = np.clip(q, self.agent.lower + 1e-6, self.agent.upper - 1e-6)
        idyn = inverse_dynamics(self.agent, q)
        return [Episode(a, b, c, source, family, split)
                for a, b, c in self.replayable_pieces(idyn.qpos, idyn.qvel, idyn.torque,
                                                      ~idyn.saturated)]

    # -- augmentation -------------------------------------------------------------------------
    def _starts(self, episodes: list[Episode], n: int, need: int):
        """n random (episode, frame) pairs with `need` actions after the frame."""
        cand = [(i, t) for i, e in enumerate(episodes) for t in range(0, len(e) - need, 5)]
        if not cand:
            return []
        pick = self.rng.integers(len(cand), size=n)
        return [cand[k] for k in pick]

    def _simulate_windows(self, episodes: list[Episode], starts, torques: np.ndarray,
                          source: str) -> list[Episode]:
        q0 = np.stack([episodes[i].qpos[t] for i, t in starts])
        v0 = np.stack([episodes[i].qvel[t] for i, t in starts])
        labels = [(episodes[i].family, episodes[i].split) for i, _ in starts]
        return self._simulate_states(q0, v0, torques, source, labels)

    def noise_windows(self, episodes: list[Episode], n: int) -> list[Episode]:
        W = self.config.window
        starts = self._starts(episodes, n, W)
        if not starts:
            return []
        base = np.stack([episodes[i].action[t:t + W] for i, t in starts])
        noise = self.rng.normal(0.0, 1.0, base.shape) * (self.config.noise_scale * self.sigma)
        return self._simulate_windows(episodes, starts, base + noise, "noise")

    def passive_windows(self, episodes: list[Episode], n: int) -> list[Episode]:
        W = self.config.window
        starts = self._starts(episodes, n, 1)
        if not starts:
            return []
        # Half exactly zero torque, half a faint tremor of 5% of the mocap torque std.
        scale = (self.rng.random(len(starts)) < 0.5)[:, None, None] * 0.05 * self.sigma
        torques = self.rng.normal(0.0, 1.0, (len(starts), W, self.agent.num_dofs)) * scale
        return self._simulate_windows(episodes, starts, torques, "passive")

    # -- coverage augmentation ------------------------------------------------------------
    def spread_states(self, n: int, library: MotionLibrary) -> tuple[np.ndarray, np.ndarray]:
        """n start states spread uniformly over the joint ranges (arms clear of the torso),
        moving with random joint speeds of up to 2 rad/s."""
        a = self.agent
        q = np.empty((n, a.num_dofs))
        for k in range(n):
            for _ in range(10):
                q[k] = self.rng.uniform(a.lower, a.upper)
                if not library.passes_through_torso(q[k][None]):
                    break
        v = self.rng.uniform(-2.0, 2.0, q.shape) * (self.rng.random((n, 1)) < 0.5)
        # No start moving out of its range.
        v = np.where(q >= a.upper - 0.05, np.minimum(v, 0), np.where(q <= a.lower + 0.05,
                                                                     np.maximum(v, 0), v))
        return q, v

    def _coverage_windows(self, episodes: list[Episode], n: int, library: MotionLibrary,
                          source: str, make_torque: Callable[[np.ndarray], np.ndarray]
                          ) -> list[Episode]:
        """n windows of `source` torques: `make_torque(base)` maps base torques (n, W, D)
        (the data's own torques, or zero) to the window's torques. Half start from data
        states, half (every mix but the paper's) from states spread over the joint ranges."""
        W, D = self.config.window, self.agent.num_dofs
        # A dataset of only the user's clips keeps every window on their motion.
        n_spread = n // 2 if self.config.mix != "paper" and self.config.frames > 0 else 0
        starts = self._starts(episodes, n - n_spread, W)
        q0 = [episodes[i].qpos[t] for i, t in starts]
        v0 = [episodes[i].qvel[t] for i, t in starts]
        base = [episodes[i].action[t:t + W] * (self.rng.random() < 0.6) for i, t in starts]
        labels = [(episodes[i].family, episodes[i].split) for i, _ in starts]
        if n_spread:
            qs, vs = self.spread_states(n_spread, library)
            q0 += list(qs)
            v0 += list(vs)
            base += [np.zeros((W, D))] * n_spread
            spread = DATA_FAMILIES.index("spread")
            labels += [(spread, assign_split(self.rng)) for _ in range(n_spread)]
        if not q0:
            return []
        torques = make_torque(np.stack(base))
        return self._simulate_states(np.stack(q0), np.stack(v0), torques, source, labels)

    def ou_torques(self, base: np.ndarray, std_range: tuple[float, float] = (0.03, 0.8)
                   ) -> np.ndarray:
        """Smooth random torques: an Ornstein-Uhlenbeck process per DoF around `base`, with
        a correlation of 0.7-0.97 per step and a stationary std from 3% to 80% (`std_range`)
        of the torque limit (log-uniform), so every torque scale up to the limits is visited."""
        n, W, D = base.shape
        rho = self.rng.uniform(0.7, 0.97, (n, 1))
        std = np.exp(self.rng.uniform(np.log(std_range[0]), np.log(std_range[1]), (n, 1)))
        innov = std * np.sqrt(1.0 - rho ** 2)
        u = np.empty((n, W, D))
        u[:, 0] = self.rng.normal(0.0, 1.0, (n, D)) * std
        for t in range(1, W):
            u[:, t] = rho * u[:, t - 1] + innov * self.rng.normal(0.0, 1.0, (n, D))
        return base + u * self.agent.torque_limit

    def white_torques(self, base: np.ndarray, std_range: tuple[float, float] = (0.05, 1.0)
                      ) -> np.ndarray:
        """Torques drawn independently every step: Gaussian per DoF with a std from 5 % to
        100 % of the torque limit (log-uniform per window), around `base` and, in half the
        windows, around smooth random torques too (`ou_torques`, up to 50 % of the limit),
        as a policy's mean action moves while its exploration noise does not."""
        n, W, D = base.shape
        std = np.exp(self.rng.uniform(np.log(std_range[0]), np.log(std_range[1]), (n, 1, 1)))
        mean = self.ou_torques(base, std_range=(0.03, 0.5))
        mean = np.where(self.rng.random((n, 1, 1)) < 0.5, mean, base)
        return mean + std * self.rng.normal(0.0, 1.0, (n, W, D)) * self.agent.torque_limit

    def bangbang_torques(self, base: np.ndarray) -> np.ndarray:
        """Held bang-bang torques: each DoF (half of them, at random) holds a level of
        -1, 0 or +1 times 30-100% of its limit for 3-25 steps at a time, over `base`."""
        n, W, D = base.shape
        out = base.copy()
        lim = self.agent.torque_limit
        active = self.rng.random((n, D)) < 0.5
        for b, d in zip(*np.nonzero(active)):
            t = 0
            while t < W:
                hold = int(self.rng.integers(3, 26))
                level = self.rng.choice([-1.0, 0.0, 1.0]) * self.rng.uniform(0.3, 1.0)
                out[b, t:t + hold, d] = base[b, t:t + hold, d] + level * lim[d]
                t += hold
        return out

    def push_torques(self, base: np.ndarray) -> np.ndarray:
        """Impulse pushes of 50-400 N·m (saturated at the torque limits, as in the envs) on a
        waist or neck DoF for 3-15 steps, over `base` plus a little smooth noise."""
        n, W, D = base.shape
        out = base + 0.05 * self.sigma * self.rng.normal(0.0, 1.0, base.shape)
        for b in range(n):
            d = self.agent.dof_index(PUSH_JOINTS[int(self.rng.integers(len(PUSH_JOINTS)))])
            start = int(self.rng.integers(0, W - 15))
            dur = int(self.rng.integers(3, 16))
            out[b, start:start + dur, d] += self.rng.choice([-1, 1]) * self.rng.uniform(50, 400)
        return out

    def holding_torque(self, q: np.ndarray) -> np.ndarray:
        """`inverse_dynamics.holding_torque` of pose q. Where it exceeds a limit, the simulated
        windows clip it and the pose sags."""
        return holding_torque(self.agent, q)

    def rest_windows(self, episodes: list[Episode], n: int, library: MotionLibrary
                     ) -> list[Episode]:
        """n windows that start at rest (zero joint velocity, so zero 2D velocity): 70 % at
        data poses, 30 % at poses spread over the joint ranges. A quarter each under zero
        torque (the person lets go), the exact holding torque (stays still), the holding
        torque plus a smooth tremor of 1-10 % of the limit, and the holding torque scaled by
        0.5-1.5 per DoF plus tremor (sags or rises slowly)."""
        if n <= 0:
            return []
        W, D = self.config.window, self.agent.num_dofs
        n_spread = int(round(0.3 * n))
        starts = self._starts(episodes, n - n_spread, 1)
        q0 = [episodes[i].qpos[t] for i, t in starts]
        labels = [(episodes[i].family, episodes[i].split) for i, _ in starts]
        if n_spread:
            qs, _ = self.spread_states(n_spread, library)
            q0 += list(qs)
            spread = DATA_FAMILIES.index("spread")
            labels += [(spread, assign_split(self.rng)) for _ in range(n_spread)]
        if not q0:
            return []
        q0 = np.stack(q0)
        hold = np.stack([self.holding_torque(q) for q in q0])
        kind = self.rng.integers(4, size=len(q0))
        gain = np.where(kind[:, None] == 3, self.rng.uniform(0.5, 1.5, (len(q0), D)), 1.0)
        gain = np.where(kind[:, None] == 0, 0.0, gain)
        base = np.repeat((hold * gain)[:, None], W, axis=1)
        tremor = self.ou_torques(np.zeros_like(base), std_range=(0.01, 0.1)) \
            * (kind >= 2)[:, None, None]
        return self._simulate_states(q0, np.zeros_like(q0), base + tremor, "rest", labels)

    def _simulate_states(self, q0: np.ndarray, v0: np.ndarray, torques: np.ndarray,
                         source: str, labels: list[tuple[int, int]]) -> list[Episode]:
        torques = np.clip(torques, -self.agent.torque_limit, self.agent.torque_limit)
        qs, vs = self.sim.simulate(q0, v0, torques)
        out = []
        for b, (family, split) in enumerate(labels):
            act = np.full((torques.shape[1] + 1, self.agent.num_dofs), np.nan)
            act[:-1] = torques[b]
            out.append(Episode(qs[b], vs[b], act, source, family, split))
        return out

    def reaches(self, episodes: list[Episode], n: int, library: MotionLibrary) -> list[Episode]:
        out: list[Episode] = []
        starts = self._starts(episodes, n, 1)
        a = self.agent
        for i, t in starts:
            q0 = episodes[i].qpos[t]
            # Targets: wrist positions of random poses inside the range of motion.
            for _ in range(5):
                q_rand = a.clip_qpos(q0 + self.rng.uniform(0.3, 1.0)
                                     * (self.rng.uniform(a.lower, a.upper) - q0))
                if not library.passes_through_torso(q_rand[None]):
                    break
            target = a.landmarks(q0)
            w = np.zeros(len(target))
            which = self.rng.integers(3)  # right, left or both wrists
            lm = a.landmarks(q_rand)
            for k, wrist in enumerate((R_WRIST, L_WRIST)):
                if which == 2 or which == k:
                    target[wrist], w[wrist] = lm[wrist], 1.0
            q1 = self.ik.solve(target, q_init=q0, q_prior=q0, weights=w).qpos
            n_move = int(self.rng.uniform(0.5, 1.5) * 50)
            n_hold = int(self.rng.uniform(0.2, 0.8) * 50)
            path = q0 + (q1 - q0) * minimum_jerk_profile(n_move)[:, None]
            path = np.concatenate([path, np.repeat(q1[None], n_hold, axis=0)])
            if library.passes_through_torso(path):
                continue
            out += self.from_trajectory(path, "reach", episodes[i].family, episodes[i].split,
                                        from_rest=True)
        return out

    def augment(self, mocap: list[Episode], library: MotionLibrary) -> list[Episode]:
        """Augmented episodes in the mix's proportions relative to the mocap frames."""
        n_mocap = sum(len(e) for e in mocap)
        mix = self.config.source_mix
        per = {s: mix[s] / mix["mocap"] * n_mocap for s in mix}
        W = self.config.window + 1
        out = self.noise_windows(mocap, int(per.get("noise", 0) / W))
        out += self.reaches(mocap, int(per.get("reach", 0) / 90), library)
        out += self.passive_windows(mocap, int(per.get("passive", 0) / W))
        out += self.rest_windows(mocap, int(per.get("rest", 0) / W), library)
        for source, make in (("ou", self.ou_torques), ("bangbang", self.bangbang_torques),
                             ("push", self.push_torques), ("white", self.white_torques)):
            if source in mix:
                out += self._coverage_windows(mocap, int(per[source] / W), library, source,
                                              make)
        return out


#: Shortest piece of a user's clip kept as an episode: one transition. Only the transitions
#: that do not replay are lost; pieces shorter than a training window still seed augmentation.
MOCAP_MIN_FRAMES = 2


def mocap_clip_episodes(builder: ShardBuilder, clip: mocap.MocapClip, ik: InverseKinematics,
                        family: int, split: int, train_window: int = 50
                        ) -> tuple[list[Episode], ClipReport]:
    """Episodes of one mocap clip (retargeted, fitted by IK, inverse dynamics) and its report.

    Transitions whose torque exceeds a DoF's limit, or that do not replay in the simulator,
    are cut, and only those: the frames around them stay as separate episodes. A clip too
    short for one torque is skipped and reported, not an error; a clip that cannot be
    retargeted raises MocapError naming it. `train_window` only labels the report's count of
    frames in pieces too short for one training window.
    """
    agent = builder.agent
    report = ClipReport(name=clip.name, source=clip.source, fps_in=clip.fps,
                        frames_in=clip.num_frames, info=dict(clip.info))
    n50 = int(np.floor((clip.num_frames - 1) * FPS / clip.fps + 1e-6)) + 1
    report.frames_50fps = n50
    if n50 < mocap.MIN_FRAMES:
        report.skipped = (f"too short: {clip.num_frames} frames at {clip.fps:g} FPS "
                          f"({clip.duration:.3f} s) give {n50} at {FPS} FPS, fewer than "
                          f"{mocap.MIN_FRAMES}")
        report.frames_cut = {"too short": n50}
        return [], report
    try:
        fit = mocap.fit_clip(clip, agent, ik)
        # A hair inside the ranges, as `ShardBuilder.from_trajectory` does.
        q = np.clip(fit.qpos, agent.lower + 1e-6, agent.upper - 1e-6)
        idyn = inverse_dynamics(agent, q)
    except mocap.MocapError:
        raise
    except ValueError as exc:
        raise mocap.MocapError(f"{clip.source}: {clip.name}: {exc}") from exc
    report.set_ik_error(fit.error)
    over = np.abs(idyn.torque) - agent.torque_limit
    for d in np.nonzero(np.any(over > 0, axis=0))[0]:
        bad = over[:, d] > 0
        report.torque_violations.append({
            "dof": agent.dof_names[d], "frames": int(bad.sum()),
            "max_over_nm": round(float(over[bad, d].max()), 3),
            "max_ratio": round(float((np.abs(idyn.torque[bad, d])
                                      / agent.torque_limit[d]).max()), 3)})
    replay = builder.replays(idyn.qpos, idyn.qvel, idyn.torque)
    pieces = builder.replayable_pieces(idyn.qpos, idyn.qvel, idyn.torque, ~idyn.saturated,
                                       min_frames=MOCAP_MIN_FRAMES)
    kept = sum(len(p[0]) for p in pieces)
    report.frames_kept = kept
    report.frames_cut = {"first frame (no velocity)": 1,
                         "between two cut transitions": len(idyn.qpos) - kept}
    report.transitions_cut = {"torque over the limit": int(idyn.saturated.sum()),
                              "does not replay (joint range)": int((~replay
                                                                    & ~idyn.saturated).sum())}
    report.info["pieces"] = len(pieces)
    report.info[f"frames_in_pieces_shorter_than_{train_window + 1}"] = int(
        sum(len(p[0]) for p in pieces if len(p[0]) < train_window + 1))
    episodes = [Episode(a, b, c, "mocap", family, split) for a, b, c in pieces]
    return episodes, report


def assign_split(rng: np.random.Generator) -> int:
    """80 / 10 / 10 train / val / test, drawn per source clip so derived data stays with it."""
    u = rng.random()
    return SPLITS.index("train") if u < 0.8 else SPLITS.index("val") if u < 0.9 \
        else SPLITS.index("test")


def episodes_to_arrays(agent: ProxyAgent, episodes: list[Episode], first_id: int
                       ) -> dict[str, np.ndarray]:
    """Stack episodes into the dataset's frame arrays, computing keypoints and dx."""
    cols: dict[str, list] = {k: [] for k in ("qpos", "qvel", "action", "keypoints", "dx",
                                             "episode", "source", "family", "split")}
    for k, e in enumerate(episodes):
        x = agent.keypoints(e.qpos)
        # The frame before the first one is where the backward-difference velocity came from.
        x_prev0 = agent.keypoints(e.qpos[0] - e.qvel[0] * agent.dt)
        dx = np.diff(np.concatenate([x_prev0[None], x]), axis=0)
        n = len(e)
        cols["qpos"].append(e.qpos)
        cols["qvel"].append(e.qvel)
        cols["action"].append(e.action)
        cols["keypoints"].append(x.astype(np.float32))
        cols["dx"].append(dx.astype(np.float32))
        cols["episode"].append(np.full(n, first_id + k, dtype=np.int64))
        cols["source"].append(np.full(n, e.source, dtype=np.uint8))
        cols["family"].append(np.full(n, e.family, dtype=np.uint8))
        cols["split"].append(np.full(n, e.split, dtype=np.uint8))
    return {k: np.concatenate(v) for k, v in cols.items()}


def _shard_rng(seed: int, shard: int) -> np.random.Generator:
    return np.random.default_rng([seed, shard, 0x50554241])


_sigma_cache: dict[tuple, np.ndarray] = {}


def calibrate_torque_sigma(agent: ProxyAgent, library: MotionLibrary, seed: int,
                           clips: int = 48, families: tuple[str, ...] = PAPER_FAMILIES
                           ) -> np.ndarray:
    """Per-DoF std of mocap-like torques, from a fixed set of procedural clips (of the
    paper's families, so that the paper's noise level does not depend on the mix).

    The clips take seconds to make, so the answer is kept per body (its model file's
    content), seed, clip count and families for the rest of the process; `library` must be
    the body's `MotionLibrary`, as `generate` makes it."""
    body = hashlib.sha256(Path(agent.model_path).read_bytes()).hexdigest()
    key = (body, int(seed), int(clips), tuple(families))
    if key not in _sigma_cache:
        rng = np.random.default_rng([seed, 0xCA1])
        torques = []
        for k in range(clips):
            clip = library.sample(rng, families[k % len(families)])
            idyn = inverse_dynamics(agent, clip.qpos)
            torques.append(idyn.torque[~idyn.saturated])
        _sigma_cache[key] = np.concatenate(torques).std(axis=0)
    return _sigma_cache[key].copy()


def _config_digest(cfg: GenerateConfig) -> str:
    d = asdict(cfg)
    # The joint map is the fix a failed run asks for ("pass --joint-map"): a rerun with it
    # resumes. Each clip's report records the joints it was read with.
    d.pop("joint_map", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def shard_is_complete(path: Path) -> bool:
    try:
        with np.load(path) as z:
            return "episode" in z.files and z["episode"].shape[0] > 0
    except Exception:
        return False


def generate(out: str | Path, config: GenerateConfig,
             load_mocap: Callable[[str], Iterable] | None = None,
             progress: bool = True, log: Callable[[str], None] = print,
             ray: bool = False, address: str | None = None,
             num_cpus: int | None = None) -> Path:
    """Generate (or resume) a dataset in `out`; returns the stats path.

    `load_mocap(kind_and_path)` (returning `MocapClip`s) is injected for tests; by default
    real files are read with `puba_env.mocap`. A bad mocap file raises
    `puba_env.mocap.MocapError` after the shards before it are safely on disk. Each mocap
    shard gets a per-clip report (`shard_XXXXX.clips.json`), gathered in
    `mocap_report.json` and logged as a table at the end.

    The run is refused before it starts when its shards would not fit on the disk
    (`sizes.check_disk_space`). A run that fails before its first shard is written removes
    what it wrote (its settings, clip reports, and `out` itself if it made it), so a failure
    leaves either nothing or finished shards that a rerun resumes after.

    `ray=True` makes the shards as Ray tasks, one CPU each, on the cluster at `address`
    (`puba_env.ray_cluster.cluster`; None: a local one of `num_cpus` CPUs). A shard depends
    only on (seed, shard index), so the files are the same bytes as a local run's, and the
    driver writes each as its task finishes: an interrupted run resumes as a local one does.
    """
    out = Path(out)
    check_disk_space(out, config.frames, config.frames_per_shard)
    with contextlib.ExitStack() as stack:
        ray_module = None
        if ray:  # joined before anything is written, so that a cluster not found costs nothing
            from puba_env.ray_cluster import cluster
            ray_module = stack.enter_context(cluster(address, num_cpus,
                                                     what="puba-data generate --ray"))
        elif address is not None:
            raise ValueError("address is the Ray cluster of ray=True; without ray the shards "
                             "are made here")
        return _generate_in(out, config, load_mocap, progress, log, ray_module)


def _generate_in(out: Path, config: GenerateConfig, load_mocap, progress: bool,
                 log: Callable[[str], None], ray_module) -> Path:
    made = not out.exists()
    before = set(out.iterdir()) if not made else set()
    out.mkdir(parents=True, exist_ok=True)
    try:
        return _generate(out, config, load_mocap, progress, log, ray_module)
    except BaseException:
        if not shard_paths(out):
            _remove_new_files(out, before, made)
        raise


def _remove_new_files(out: Path, before: set[Path], made: bool) -> None:
    """Remove the files a failed run added to `out` (and `out`, if the run made it)."""
    for path in set(out.iterdir()) - before:
        if path.is_file():
            path.unlink()
    if made and not any(out.iterdir()):
        out.rmdir()


def _generate(out: Path, config: GenerateConfig, load_mocap, progress: bool,
              log: Callable[[str], None], ray_module=None) -> Path:
    agent = ProxyAgent()
    library = MotionLibrary(agent)
    sim = Simulator(agent)
    cfg_path = out / CONFIG_FILE
    saved = json.loads(cfg_path.read_text()) if cfg_path.exists() else None
    if saved is not None and saved.get("digest") != _config_digest(config) \
            and not shard_paths(out):
        # A run that failed before its first shard (a clip needing a joint map, say) left
        # only its settings: nothing is lost by starting over with the new ones.
        saved = None
        for stale in out.glob("shard_*.clips.json"):
            stale.unlink()
    if saved is not None:
        if saved.get("digest") != _config_digest(config):
            raise DatasetError(f"{out} holds a dataset made with other settings "
                               f"({cfg_path}); use another --out or delete it")
        sigma = np.array(saved["torque_sigma"])
    else:
        sigma = calibrate_torque_sigma(agent, library, config.seed)
        write_json_atomic(cfg_path, {"config": asdict(config), "digest": _config_digest(config),
                                     "torque_sigma": sigma.tolist()})

    jobs = shard_jobs(config)
    from tqdm import tqdm
    bar = tqdm(total=len(jobs), desc="puba-data shards", unit="shard", disable=not progress)
    todo = [(k, kind, arg) for k, (kind, arg) in enumerate(jobs)
            if not shard_is_complete(out / SHARD_PATTERN.format(k))]
    bar.update(len(jobs) - len(todo))
    try:
        if ray_module is None:
            parts = (agent, library, sim)
            for k, kind, arg in todo:
                write_shard(out, k, make_shard(k, kind, arg, config, sigma, load_mocap, parts))
                bar.update(1)
        else:
            _ray_shards(ray_module, out, todo, config, sigma, load_mocap, bar)
    finally:
        bar.close()
    reports = _gather_clip_reports(out, log)
    if not shard_paths(out):
        raise DatasetError(f"{out}: no usable frames: every clip was skipped "
                           f"(see {out / REPORT_FILE})" if reports else
                           f"{out}: no shards were written")

    stats = compute_stats(load_shard_arrays(out))
    stats.update({"fps": 50, "image_size": [agent.camera.width, agent.camera.height],
                  "families": list(DATA_FAMILIES), "sources": list(SOURCES),
                  "splits": list(SPLITS), "dof_names": list(agent.dof_names),
                  "torque_limit": agent.torque_limit.tolist(),
                  "keypoint_names": list(KEYPOINT_NAMES),
                  "config": asdict(config)})
    write_json_atomic(out / STATS_FILE, stats)
    sim.close()
    log(f"wrote {stats['counts']['frames']} frames in {len(jobs)} shards to {out}")
    return out / STATS_FILE


def shard_jobs(config: GenerateConfig) -> list[tuple[str, object]]:
    """The dataset's shards in order: (kind, argument) with kind "procedural" (argument: its
    index), "bvh" or "h36m" (argument: the file)."""
    jobs: list[tuple[str, object]] = [("procedural", k) for k in range(config.procedural_shards)]
    jobs += [("bvh", f) for f in config.bvh_files]
    if config.h36m_file:
        jobs.append(("h36m", config.h36m_file))
    return jobs


@dataclass
class ShardResult:
    """What one shard's work made: its frame arrays (None: every clip was skipped) and, for
    a mocap file, its clips' reports."""

    arrays: dict[str, np.ndarray] | None
    reports: list[ClipReport] | None = None


def make_shard(k: int, kind: str, arg: object, config: GenerateConfig, sigma: np.ndarray,
               load_mocap=None, parts: tuple[ProxyAgent, MotionLibrary, Simulator] | None = None
               ) -> ShardResult:
    """Make shard `k` (`shard_jobs`' k-th job) in memory. It depends only on the config,
    `sigma` and k, never on the shards made before it in this process, which is what lets
    any worker make it. `parts`: the (agent, motion library, simulator) to use (default:
    this process's own, made once)."""
    agent, library, sim = parts if parts is not None else _process_parts()
    rng = _shard_rng(config.seed, k)
    builder = ShardBuilder(agent, sim, config, sigma, rng)
    episodes: list[Episode] = []
    reports = None
    if kind == "procedural":
        target = config.frames_per_shard * config.source_mix["mocap"]
        while sum(len(e) for e in episodes) < target:
            clip = library.sample(rng, families=config.families, fast_prob=config.fast_prob)
            episodes += builder.from_trajectory(clip.qpos, "mocap", DATA_FAMILIES.index(
                clip.family), assign_split(rng))
    else:
        reports = _mocap_shard(builder, k, kind, str(arg), config, load_mocap, episodes)
    episodes = episodes + builder.augment(episodes, library)
    # A shard of clips that were all skipped holds nothing.
    arrays = episodes_to_arrays(agent, episodes, first_id=k * 1_000_000) if episodes else None
    return ShardResult(arrays, reports)


def write_shard(out: Path, k: int, result: ShardResult) -> None:
    """Write shard `k`: its clip reports first, then its frames (each atomically)."""
    if result.reports is not None:
        write_reports(out / SHARD_REPORT_PATTERN.format(k), result.reports)
    if result.arrays is not None:
        write_shard_npz(out / SHARD_PATTERN.format(k), result.arrays)


def write_shard_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """`np.savez`'s file (what `np.load` reads), written atomically, with every member
    stamped 1980-01-01 instead of the time of writing: the same shard is then the same
    bytes whenever and wherever it is made (a local run, a rerun, a Ray worker)."""
    import os
    import zipfile
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_STORED,
                             allowZip64=True) as zf:
            for key, value in arrays.items():
                info = zipfile.ZipInfo(key + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                with zf.open(info, "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value),
                                              allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


_PARTS: tuple[ProxyAgent, MotionLibrary, Simulator] | None = None


def _process_parts() -> tuple[ProxyAgent, MotionLibrary, Simulator]:
    """This process's agent, motion library and one-thread simulator, made on first use (a
    Ray worker makes many shards; each task has one CPU)."""
    global _PARTS
    if _PARTS is None:
        agent = ProxyAgent()
        _PARTS = (agent, MotionLibrary(agent), Simulator(agent, nthread=1))
    return _PARTS


def _ray_shards(ray, out: Path, todo: list[tuple[int, str, object]], config: GenerateConfig,
                sigma: np.ndarray, load_mocap, bar) -> None:
    """Make the shards `todo` as Ray tasks (one CPU each) and write each as it arrives.

    At most two tasks per cluster CPU are in flight, so that finished shards (about 0.5 kB a
    frame) wait in the object store only briefly. A failed task stops the run with its own
    error once the shards already running are finished and written (as a local run keeps
    the shards before a failure); on an interruption the running ones are cancelled.
    """
    from puba_env.ray_cluster import cluster_cpus, unwrap
    task = ray.remote(num_cpus=1, max_retries=0)(make_shard)
    config_ref, sigma_ref = ray.put(config), ray.put(sigma)
    window = 2 * cluster_cpus(ray)
    pending: dict = {}
    queue = list(todo)
    failure: BaseException | None = None
    try:
        while pending or (queue and failure is None):
            while queue and failure is None and len(pending) < window:
                k, kind, arg = queue.pop(0)
                pending[task.remote(k, kind, arg, config_ref, sigma_ref, load_mocap)] = k
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                k = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:
                    failure = failure or unwrap(exc)
                    continue
                write_shard(out, k, result)
                bar.update(1)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
    if failure is not None:
        raise failure


def _load_mocap_file(spec: str, joint_map: dict[str, str] | None = None) -> list:
    """The `MocapClip`s of 'bvh:PATH' (with the joint map) or 'h36m:PATH'."""
    kind, path = spec.split(":", 1)
    return [mocap.load_bvh(path, joint_map)] if kind == "bvh" else mocap.load_h36m_npz(path)


def _mocap_shard(builder: ShardBuilder, k: int, kind: str, arg: str, config: GenerateConfig,
                 load_mocap, episodes: list[Episode]) -> list[ClipReport]:
    """Append the mocap episodes of one file's clips; return their reports (`write_shard`
    writes them before the shard, so a finished shard always has its report)."""
    spec = f"{kind}:{arg}"
    clips = list(load_mocap(spec) if load_mocap else _load_mocap_file(spec, config.joint_map))
    if not clips:
        classes = f" of the action classes {', '.join(mocap.DEFAULT_ACTIONS)}" \
            if kind == "h36m" else ""
        raise mocap.MocapError(f"{arg}: no clips{classes} in the file")
    ik = InverseKinematics(builder.agent, restarts=8)
    reports = []
    for clip in clips:
        eps, report = mocap_clip_episodes(builder, clip, ik, DATA_FAMILIES.index(kind),
                                          assign_split(builder.rng))
        report.shard = k
        report.episodes = [k * 1_000_000 + len(episodes) + i for i in range(len(eps))]
        episodes += eps
        reports.append(report)
    return reports


def _gather_clip_reports(out: Path, log: Callable[[str], None]) -> list:
    """All clip reports of the dataset in one file, and their table in the log."""
    reports = dataset_reports(out)
    if reports:
        write_reports(out / REPORT_FILE, reports)
        log(f"mocap clips ({len(reports)}; details in {out / REPORT_FILE}):\n"
            + clip_table(reports) + "\n\nIK error per keypoint, mean / max (mm):\n"
            + ik_table(reports))
    return reports
