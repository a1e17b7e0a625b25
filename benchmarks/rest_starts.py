"""How the learned world behaves where a photo or the studio starts a person: at rest.

Every figure is printed beside MuJoCo physics from the same fitted start:

- **let go**: zero torque from the fitted body of two real photos (scikit-image's astronaut
  and camera man, hand-placed keypoints in `tests/data`) and of the demo person cut at the
  chest: the first step's largest keypoint motion (photo px) and the distance to physics
  (canonical px) after 1, 10 and 50 steps;
- **let go, many poses**: zero torque from 40 test start poses at rest, given with their
  true pose and as keypoints only (MuJoCo lifts the pose by IK, the learned model takes
  the start as its backend does: v4's reads no holding torque then): the median of
  the largest keypoint distance to physics after 1, 10 and 50 steps, and the mean keypoint
  distance over the 50 steps;
- **hold**: the shipped Reach policy told to keep the wrists where they are, from 48 test
  start poses at rest, 1 s: the median wrist drift (canonical px); and from 40 others for 5 s,
  re-planned every 50 steps from where the body is (as the studio does): the median drift
  and the share of poses that drift more than 20 px;
- **holding torque**: the same 40 poses under the exact torque that holds each still
  (inverse dynamics of the pose, open loop, no policy, one 250-step episode): the median
  wrist drift after 1 and 5 s. Physics keeps them still, so any drift is the model's;
- **reach from a photo**: the shipped Reach policy from the fitted body of each photo above
  at rest, towards the targets of 100 test episodes, one
  50-step episode each: success (the env's `is_success` at the last step) on each backend and
  the mean keypoint distance between the two closed loops;
- **studio idle**: the studio's built-in person left alone: the larger wrist drift after 1,
  2, 3, 5 and 10 s (canonical px) and the largest keypoint drift in 10 s (shoulder widths);
- **hold still from a photo**: the built-in person, the astronaut and the camera man, wrists
  asked to stay where they are for 10 s (a reach whose targets are the wrists' start), as
  `puba-animate` and the studio hold them (`puba_render.animator`: posture feedback, and no
  dynamics while at rest with nothing acting), with the posture feedback alone (the dynamics
  stepped all along) and with the shipped Reach policy alone (one 500-step episode, the
  dynamics' state carried on, as re-plans do): the largest keypoint drift over the 10 s
  (shoulder widths, `puba_render.probes.shoulder_width`) and the first step's largest
  keypoint motion (photo px).

    python benchmarks/rest_starts.py [--model-path P] [--photos-only]

`--photos-only` prints the last two only (seconds, where the whole run takes minutes).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

from puba_agents.shipped import pretrained
from puba_env import ENV_IDS
from puba_env.inverse_dynamics import holding_torque
from puba_env.pool import WRISTS
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.demo_person import demo_person
from puba_render.fit import BodyFit, fit_body
from puba_render import probes
from puba_render.animator import Segment
from puba_render.pose_io import parse_pose
from puba_render.studio.session import StudioSession, demo_photo

ENV = ENV_IDS["reach"]
DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
HOLD_STARTS = 48


def photo_fits() -> dict[str, BodyFit]:
    fits = {}
    for name in ("astronaut", "camera"):
        kp, conf = parse_pose(json.loads((DATA / f"{name}_coco17.json").read_text()))
        fits[name] = fit_body(kp, conf)
    _, kp = demo_person(512)
    kp, conf = kp.copy(), np.ones(len(kp))
    for name in ("hip", "r_hip", "l_hip"):  # a chest-up portrait: no hips in the frame
        kp[K[name]], conf[K[name]] = np.nan, 0.0
    fits["demo, chest up"] = fit_body(kp, conf)
    return fits


def let_go(fit: BodyFit, kw: dict, steps: int = 50) -> np.ndarray:
    env = gym.make(ENV, passive=True, **kw)
    _, info = env.reset(seed=0, options={"keypoints": fit.canonical, "qpos": fit.qpos})
    xs = [info["keypoints"]]
    for _ in range(steps):
        _, _, _, _, info = env.step(np.zeros(14, np.float32))
        xs.append(info["keypoints"])
    return np.array(xs)


def reach_from(fit: BodyFit, policy, kw: dict, episodes: int = 100
               ) -> tuple[np.ndarray, np.ndarray]:
    """The Reach policy's closed loops from `fit`'s start at rest towards the targets of
    test episodes 0..: keypoints (episodes, 51, 13, 2) and success (episodes,)."""
    env = gym.make(ENV, pool_split="test", **kw)
    xs, success = [], []
    for seed in range(episodes):
        env.reset(seed=seed)
        targets = env.unwrapped.core.targets[0].reshape(-1, 2, 2)[0].copy()
        obs, info = env.reset(seed=seed, options={"keypoints": fit.canonical, "qpos": fit.qpos,
                                                  "targets": targets})
        run = [info["keypoints"]]
        for _ in range(50):
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            run.append(info["keypoints"])
            if terminated or truncated:
                break
        run += [run[-1]] * (51 - len(run))  # a fall ends the episode where the body lay
        xs.append(run)
        success.append(bool(info["is_success"]) and not terminated)
    return np.array(xs), np.array(success)


def rest_start(env, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints and joint angles of the test start pose drawn with `seed` (the envs then
    start it at rest, from keypoints and qpos given as reset options)."""
    env.reset(seed=seed)
    core = env.unwrapped.core
    return core.x[0].copy(), core.q_estimate[0].copy()


def wrist_drift(xs: list, x0: np.ndarray, seconds: int, reduce=np.max) -> list[float]:
    """Wrist distance from the start after each second of keypoints xs, `reduce`d over the
    two wrists."""
    wr = list(WRISTS)
    return [float(reduce(np.linalg.norm(xs[50 * k][wr] - x0[wr], axis=1)))
            for k in range(1, seconds + 1)]


def let_go_poses(kw: dict, with_pose: bool, starts: int = 40, steps: int = 50,
                 seed: int = 2000) -> np.ndarray:
    """Keypoints (starts, steps + 1, 13, 2) under zero torque from test poses at rest."""
    env = gym.make(ENV, pool_split="test", passive=True, max_episode_steps=steps, **kw)
    out = []
    for i in range(starts):
        x0, q0 = rest_start(env, seed + i)
        opts = {"keypoints": x0, "qpos": q0} if with_pose else {"keypoints": x0}
        xs = [env.reset(seed=seed + i, options=opts)[1]["keypoints"]]
        for _ in range(steps):
            xs.append(env.step(np.zeros(14, np.float32))[4]["keypoints"])
        out.append(xs)
    return np.array(out)


def hold(policy, kw: dict, starts: int = 40, seconds: int = 5, replan: bool = True,
         seed: int = 2000, reduce=np.max) -> np.ndarray:
    """Wrist drift (starts, seconds) after each second of a hold re-planned every 50 steps,
    or (`replan=False`) of one episode as long as the hold; `reduce` over the two wrists."""
    steps = 50 * seconds
    env = gym.make(ENV, pool_split="test", max_episode_steps=50 if replan else steps, **kw)
    core = env.unwrapped.core
    wr = list(WRISTS)
    out = []
    for i in range(starts):
        x0, q0 = rest_start(env, seed + i)
        opts = {"keypoints": x0, "qpos": q0, "targets": x0[wr]}
        xs = [x0]
        for t in range(steps):
            if t == 0 or (replan and t % 50 == 0):
                obs, info = env.reset(seed=seed + i + 2 * t, options=opts)
            obs, *_, info = env.step(policy.predict(obs, deterministic=True)[0])
            xs.append(info["keypoints"])
            # A re-plan goes on from where the body is, moving as it moves (MuJoCo also
            # keeps its 3D state).
            opts = {"keypoints": np.clip(xs[-1], 0.0, np.array([core.width, core.height]) - 1e-3),
                    "offsets": xs[-1] - xs[-2], "targets": x0[wr]}
            if replan and (t + 1) % 50 == 0 and core.backend.reads_pose:
                opts["qpos"], opts["qvel"] = core.body_state(0)
        out.append(wrist_drift(xs, x0, seconds, reduce))
    return np.array(out)


def held_by_torque(kw: dict, starts: int = 40, seconds: int = 5, seed: int = 2000
                   ) -> np.ndarray:
    """Wrist drift (starts, seconds), the larger of the two, after each second under the
    exact holding torque of the start pose (the starts of `hold`)."""
    steps = 50 * seconds
    env = gym.make(ENV, pool_split="test", max_episode_steps=steps, **kw)
    core = env.unwrapped.core
    out = []
    for i in range(starts):
        x0, q0 = rest_start(env, seed + i)
        env.reset(seed=seed + i, options={"keypoints": x0, "qpos": q0})
        action = np.clip(holding_torque(core.agent, q0) / core.torque_limit, -1, 1)
        xs = [x0]
        for _ in range(steps):
            xs.append(env.step(action.astype(np.float32))[4]["keypoints"])
        out.append(wrist_drift(xs, x0, seconds))
    return np.array(out)


def studio_idle(policy, model_path: str | None) -> dict[str, tuple[np.ndarray, float]]:
    """Per panel: the larger wrist drift (canonical px) after 1, 2, 3, 5 and 10 s, and the
    largest keypoint drift (shoulder widths) over the 10 s, of the demo person left alone."""
    photo, kp = demo_photo()
    s = StudioSession(photo, kp, policy, model_path=model_path, render=False)
    s.set_side_by_side(True)
    wr = list(WRISTS)
    width = probes.shoulder_width(s.fit)
    start = {d: s.keypoints(d).copy() for d in s.animators}
    drift = {d: [] for d in s.animators}
    most = {d: 0.0 for d in s.animators}
    for _ in range(500):
        s.step()
        for d, a in s.animators.items():
            now = s.keypoints(d)
            drift[d].append(np.linalg.norm(now[wr] - start[d][wr], axis=1).max() * a.fit.mapping.scale_x)
            most[d] = max(most[d], float(np.linalg.norm(now - start[d], axis=1).max()) / width)
    s.close()
    return {d: (np.array(v)[[49, 99, 149, 249, 499]], most[d]) for d, v in drift.items()}


def project_photo_fits() -> dict[str, BodyFit]:
    """The built-in person (whole), the astronaut and the camera man, fitted."""
    fits = {"demo": fit_body(demo_person(512)[1])}
    for name in ("astronaut", "camera"):
        kp, conf = parse_pose(json.loads((DATA / f"{name}_coco17.json").read_text()))
        fits[name] = fit_body(kp, conf)
    return fits


def policy_hold(fit: BodyFit, policy, kw: dict, seconds: int = 10) -> np.ndarray:
    """Keypoints (photo px) of the Reach policy alone holding the wrists where they start, in
    one episode from the photo's fitted body."""
    from puba_render.transfer import BoneTransfer
    steps = 50 * seconds
    env = gym.make(ENV, max_episode_steps=steps, horizon=steps, **kw)
    obs, info = env.reset(seed=0, options={"keypoints": fit.canonical, "qpos": fit.qpos,
                                           "targets": fit.canonical[list(WRISTS)]})
    xs = [info["keypoints"]]
    for _ in range(steps):
        obs, *_, info = env.step(policy.predict(obs, deterministic=True)[0])
        xs.append(info["keypoints"])
    env.close()
    return BoneTransfer(fit.photo_keypoints, fit.canonical).sequence(np.asarray(xs, np.float64))


def photo_holds(policy, learned: dict, model_path: str | None) -> None:
    print("\n| hold still 10 s | dynamics | as animated: drift, first step | posture feedback "
          "alone | Reach policy alone |\n|---|---|---|---|---|")
    for name, fit in project_photo_fits().items():
        width = probes.shoulder_width(fit)
        for dyn in ("joint", "mujoco"):  # the worlds photos are animated in
            extra = {"model_path": model_path} if dyn != "mujoco" and model_path else {}
            runs = [probes.run(fit, [Segment("reach", 500, fit.photo_keypoints[list(WRISTS)])],
                               policy, dyn, hold=mode, **extra)[1] for mode in ("still", "posture")]
            runs.append(policy_hold(fit, policy, {"dynamics": dyn, **extra}))
            cells = " | ".join(f"{probes.largest_motion(t) / width:.3f} S, {probes.first_step(t):.2f} px"
                               for t in runs)
            print(f"| {name} (S = {width:.0f} px) | {dyn} | {cells} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model-path", default=None, help="dynamics checkpoint (default: shipped)")
    ap.add_argument("--photos-only", action="store_true",
                    help="only the studio left alone and the photos held still")
    args = ap.parse_args()
    learned = {} if args.model_path is None else {"model_path": args.model_path}
    mujoco = {"dynamics": "mujoco"}
    if args.photos_only:
        report_idle_and_holds(pretrained(ENV, method="distilled"), learned, args.model_path)
        return
    print("| let go (zero torque) | first step, learned / physics (photo px) | "
          "off physics after 1 / 10 / 50 steps (canonical px) |\n|---|---|---|")
    for name, fit in photo_fits().items():
        x, p = let_go(fit, learned), let_go(fit, mujoco)
        s = fit.mapping.scale_x
        first = np.linalg.norm(x[1] - x[0], axis=1).max() / s
        pfirst = np.linalg.norm(p[1] - p[0], axis=1).max() / s
        off = np.linalg.norm(x - p, axis=2).max(axis=1)
        print(f"| {name} | {first:.2f} / {pfirst:.2f} | {off[1]:.2f} / {off[10]:.2f} / "
              f"{off[50]:.2f} |")
    for with_pose in (True, False):
        d = np.linalg.norm(let_go_poses(learned, with_pose) - let_go_poses(mujoco, with_pose),
                           axis=3)
        big = np.median(d.max(axis=2)[:, [1, 10, 50]], axis=0)
        given = "with their pose" if with_pose else "as keypoints only"
        print(f"let go from 40 test poses at rest, {given}: off physics after 1 / 10 / 50 "
              f"steps (median of the largest keypoint distance) "
              f"{big[0]:.2f} / {big[1]:.2f} / {big[2]:.2f} px, mean keypoint distance "
              f"{d.mean():.2f} px")
    policy = pretrained(ENV)
    short = dict(starts=HOLD_STARTS, seconds=1, seed=1000, reduce=np.mean)
    h, hp = hold(policy, learned, **short)[:, 0], hold(policy, mujoco, **short)[:, 0]
    print(f"\nhold the wrists still from {HOLD_STARTS} test poses at rest, 1 s, median wrist "
          f"drift: learned {np.median(h):.2f} px, MuJoCo {np.median(hp):.2f} px")
    lh, lhp = hold(policy, learned)[:, -1], hold(policy, mujoco)[:, -1]
    print(f"the same for 5 s, re-planned every 50 steps, {len(lh)} test poses: median "
          f"{np.median(lh):.1f} px, {np.mean(lh > 20):.0%} above 20 px; MuJoCo "
          f"{np.median(lhp):.1f} px, {np.mean(lhp > 20):.0%}")
    one = hold(policy, learned, replan=False)[:, -1]
    print(f"the same in one 250-step episode (the learned model's state carried on): median "
          f"{np.median(one):.1f} px, {np.mean(one > 20):.0%} above 20 px")
    ht, htp = held_by_torque(learned), held_by_torque(mujoco)
    print(f"the same {len(ht)} poses under their exact holding torque, open loop: median drift "
          f"after 1 / 5 s learned {np.median(ht[:, 0]):.1f} / {np.median(ht[:, -1]):.1f} px, "
          f"MuJoCo {np.median(htp[:, 0]):.1f} / {np.median(htp[:, -1]):.1f} px")
    fits = photo_fits()
    print("\n| reach from a photo (100 test targets) | success, learned / MuJoCo | closed loops "
          "apart, mean keypoint distance |\n|---|---|---|")
    for name, fit in fits.items():
        (xl, sl), (xm, sm) = reach_from(fit, policy, learned), reach_from(fit, policy, mujoco)
        print(f"| {name} | {sl.mean():.1%} / {sm.mean():.1%} | "
              f"{np.linalg.norm(xl - xm, axis=-1).mean():.2f} px |")
    report_idle_and_holds(policy, learned, args.model_path)


def report_idle_and_holds(policy, learned: dict, model_path: str | None) -> None:
    idle = studio_idle(policy, model_path)
    print("studio, the demo person left alone, wrist drift at 1 / 2 / 3 / 5 / 10 s: "
          + "; ".join(f"{d} " + " / ".join(f"{v:.1f}" for v in idle[d][0])
                      + f" px (largest keypoint drift {idle[d][1]:.3f} S)"
                      for d in idle))
    photo_holds(policy, learned, model_path)


if __name__ == "__main__":
    main()
