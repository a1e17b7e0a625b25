"""How far the learned world is from the body it models, measured from the envs' own API.

Every probe runs the same test episodes (same seeds, so both backends start from the same
state and targets) on the learned model and on MuJoCo physics:

* the policies' scores on each backend (Reach success, Track wrist error, with and without
  the paper's push);
* closed-loop gaps: the mean keypoint distance over the episode between a policy's closed
  loops on the two backends, and between its closed loop on one backend and its actions
  replayed open-loop on the other;
* open-loop torques (smooth random torques of two scales, zero torque): mean keypoint
  distance between the backends;
* bones: the share of env-steps where any 2D bone is longer than 1.1x the longest the body
  can project, on the raw model (no projection) under random, bang-bang and policy actions,
  and how often the envs' projection acts;
* joint limits: the share of MuJoCo env-steps where a torque presses a joint into an end of
  its range, under the policies and the open-loop torques. There the body's motion changes
  abruptly, and there the learned models are furthest from it;
* the paper's push with zero policy torque: thorax displacement on each backend;
* the studio's uses, on the Reach policy from starts at rest: a push of the studio's kind
  (`puba_agents.closed_loop.ReleasePush`: a force on a torso or head keypoint, its torques
  recorded on MuJoCo and applied alike on the model) held and let go, and how far the body
  is from its start 50 steps after the release and at the end of 150 steps; and a pose held
  still for 10 s (500 steps, the wrists' targets where they are), how far it drifts.

`gap_report` returns all of it as a dict; `format_report` as markdown tables;
`benchmarks/model_gap.py` prints it. Rollouts also record the MuJoCo joint states and the
applied torques, which is what `puba_agents.aggregate` adds to the training data.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from puba_agents.rollouts import (RAISED_PX, BangBang, NoisyPolicy, OUTorque,  # noqa: F401
                                  Pushed, Replay, Rollout, raised_targets, run)
from puba_env import ENV_TASKS  # noqa: F401  (re-exported: the agents' tools import it from here)
from puba_env.bones import bone_lengths, load_bone_limits
from puba_env.envs.core import PAPER_PUSH
from puba_env.skeleton import KEYPOINT_INDEX

BONE_FACTOR = 1.1


def release_probe(policy, episodes: int, seed: int = 0, model_path=None,
                  env_id: str = "Puba-Reach-v0") -> dict[str, Any]:
    """The studio's push, held and let go, on both backends (see the module docstring):
    thorax distance (px) from its start 50 steps after the release and at the end, and the
    mean keypoint distance between the two closed loops."""
    from puba_agents.baselines import PolicyController
    from puba_agents.recording import ReleasePush, record
    rp = ReleasePush()
    mj = record(env_id, policy, "probe", episodes, seed, pool_split="test", release=rp)
    lr = run(env_id, Pushed(PolicyController(policy), mj.push), episodes, seed=seed,
             model_path=model_path, env_kwargs={"horizon": rp.horizon}, rest_share=0.5)
    th = KEYPOINT_INDEX["thorax"]
    pushed = np.abs(mj.push).sum(-1) > 0
    after = np.minimum(rp.horizon, pushed.shape[1] - np.argmax(pushed[:, ::-1], 1) + 50)
    n = np.arange(episodes)
    out: dict[str, Any] = {"closed_loops_px": float(np.linalg.norm(
        lr.keypoints[:, 1:] - mj.x[:, 1:], axis=-1).mean())}
    for name, x in (("learned", lr.keypoints), ("mujoco", mj.x)):
        d = np.linalg.norm(x[:, :, th] - x[:, :1, th], axis=-1)
        out[name] = {"thorax_release50": float(d[n, after].mean()),
                     "thorax_end": float(d[:, -1].mean())}
    return out


def hold_probe(policy, episodes: int, seed: int = 0, model_path=None, steps: int = 500
               ) -> dict[str, float]:
    """A pose held still for `steps` on both backends: the mean over episodes of the largest
    keypoint displacement from the start at the end (px)."""
    from puba_agents.baselines import PolicyController
    out = {}
    for dyn in ("learned", "mujoco"):
        r = run("Puba-Reach-v0", PolicyController(policy), 2 * episodes, seed=seed,
                dynamics=dyn, model_path=model_path, env_kwargs={"horizon": steps},
                rest_share=1.0)
        held = r.keypoints[1::2]  # every other rest start holds its wrists where they are
        out[dyn] = float(np.linalg.norm(held[:, -1] - held[:, 0], axis=-1).max(-1).mean())
    return out


def mean_distance(a: Rollout, b: Rollout) -> float:
    """Mean keypoint distance (px) over steps 1..T, keypoints and episodes."""
    return float(np.linalg.norm(a.keypoints[:, 1:] - b.keypoints[:, 1:], axis=-1).mean())


def bone_violation_rate(r: Rollout, limits: np.ndarray, factor: float = BONE_FACTOR) -> float:
    """Share of env-steps (1..T) with any bone longer than factor x its limit."""
    L = bone_lengths(r.keypoints[:, 1:])
    return float(np.mean(np.any(L > factor * limits, axis=-1)))


#: A joint this close to an end of its range (rad) is at its limit: the simulator projects
#: every step into the range, so a joint pressed against it sits exactly there.
LIMIT_TOL_RAD = 1e-3
#: A torque presses a joint into its limit when it pushes that way with more than this share
#: of the joint's torque limit (an arm hanging straight rests on its elbow's limit unpressed).
PRESS_SHARE = 0.1


def limit_press_rate(r: Rollout, lower: np.ndarray, upper: np.ndarray,
                     torque_limit: np.ndarray, tol: float = LIMIT_TOL_RAD,
                     share: float = PRESS_SHARE) -> float:
    """Share of the live env-steps (1..T) of a MuJoCo rollout where some joint ends the step
    within `tol` of an end of its range with the step's torque pushing it further that way
    by more than `share` of its torque limit."""
    if r.qpos is None:
        raise ValueError("joint limits are read from a MuJoCo rollout's joint angles")
    q, tau, push = r.qpos[:, 1:], r.torque, share * torque_limit
    pressed = ((q <= lower + tol) & (tau < -push)) | ((q >= upper - tol) & (tau > push))
    return float(pressed.any(-1)[r.alive[:, 1:]].mean())


def _task_scores(r: Rollout, threshold_px: float = 10.0) -> dict[str, float]:
    from puba_agents.evaluate import Episodes, episode_metrics
    m = episode_metrics(Episodes(r.keypoints, r.targets, r.alive), threshold_px)
    return {"success": float(np.mean(m["success"])), "wrist_l2": float(np.mean(m["l2"])),
            "wrist_l2_final": float(np.mean(m["l2_final"]))}


def gap_report(policies: dict[str, Any], model_path=None, episodes: int = 200, seed: int = 0,
               log=print) -> dict[str, Any]:
    """Every probe of the module docstring; `policies` maps env id -> policy (SB3 predict on
    raw observations)."""
    from puba_agents.baselines import PolicyController, RandomTorque, ZeroTorque
    from puba_env.agent import shared_agent
    limits = load_bone_limits()
    body = shared_agent()
    press = dict(lower=body.lower, upper=body.upper, torque_limit=body.torque_limit)
    out: dict[str, Any] = {"episodes": episodes, "seed": seed, "policies": {}, "open_loop": {},
                           "bones": {}, "push": {}}
    common = dict(episodes=episodes, seed=seed, model_path=model_path)
    for env_id, policy in policies.items():
        rec: dict[str, Any] = {}
        runs = {}
        for dyn in ("learned", "mujoco"):
            runs[dyn] = run(env_id, PolicyController(policy), dynamics=dyn, **common)
            rec[dyn] = _task_scores(runs[dyn])
            pushed = run(env_id, PolicyController(policy), dynamics=dyn, pushes=(PAPER_PUSH,),
                         **common)
            rec[dyn + "_push"] = _task_scores(pushed)
        # Where the envs are used the policy answers the model's states: how far its closed
        # loop on the model runs from its closed loop on the body.
        rec["closed_loops_px"] = mean_distance(runs["learned"], runs["mujoco"])
        for a, b in (("learned", "mujoco"), ("mujoco", "learned")):
            replay = run(env_id, Replay(runs[a].actions), dynamics=b, **common)
            rec[f"closed_{a}_replay_{b}_px"] = mean_distance(runs[a], replay)
        raw = run(env_id, PolicyController(policy), dynamics="learned", bone_limits=False,
                  **common)
        rec["bones_raw"] = bone_violation_rate(raw, limits)
        rec["bone_projection_rate"] = runs["learned"].bone_projections / (
            runs["learned"].actions.shape[0] * runs["learned"].actions.shape[1])
        rec["bones_mujoco"] = bone_violation_rate(runs["mujoco"], limits)
        rec["limit_press_mujoco"] = limit_press_rate(runs["mujoco"], **press)
        out["policies"][env_id] = rec
        log(f"{env_id}: {rec}")
    env_id = "Puba-Track-v0"
    for name, make in (("zero", lambda: ZeroTorque()), ("ou0.2", lambda: OUTorque(0.2, seed)),
                       ("ou0.6", lambda: OUTorque(0.6, seed)),
                       ("bangbang", lambda: BangBang(seed)),
                       ("random", lambda: RandomTorque(seed))):
        lr = run(env_id, make(), dynamics="learned", **common)
        mj = run(env_id, make(), dynamics="mujoco", **common)
        raw = run(env_id, make(), dynamics="learned", bone_limits=False, **common)
        out["open_loop"][name] = mean_distance(lr, mj)
        out["bones"][name] = {"raw": bone_violation_rate(raw, limits),
                              "mujoco": bone_violation_rate(mj, limits),
                              "projection_rate": lr.bone_projections / (
                                  lr.actions.shape[0] * lr.actions.shape[1])}
        out.setdefault("limit_press", {})[name] = limit_press_rate(mj, **press)
    th = KEYPOINT_INDEX["thorax"]
    for dyn in ("learned", "mujoco"):
        base = run(env_id, ZeroTorque(), dynamics=dyn, **common)
        pushed = run(env_id, ZeroTorque(), dynamics=dyn, pushes=(PAPER_PUSH,), **common)
        d = np.linalg.norm(pushed.keypoints[:, :, th] - base.keypoints[:, :, th], axis=-1)
        out["push"][dyn] = {"thorax_t30": float(d[:, 30].mean()),
                            "thorax_max": float(d.max(1).mean())}
    out["push"]["ratio_t30"] = out["push"]["learned"]["thorax_t30"] / max(
        out["push"]["mujoco"]["thorax_t30"], 1e-9)
    if "Puba-Reach-v0" in policies:
        reach = policies["Puba-Reach-v0"]
        out["release"] = release_probe(reach, episodes, seed, model_path)
        out["hold"] = hold_probe(reach, max(1, episodes // 2), seed, model_path)
        log(f"studio probes: {out['release']} {out['hold']}")
    return out


def format_report(r: dict[str, Any]) -> str:
    """The report as markdown tables."""
    lines = [f"{r['episodes']} test episodes per probe, seeds {r['seed']}..", "",
             "| policy probe | learned model | MuJoCo physics |", "|---|---|---|"]
    for env_id, rec in r["policies"].items():
        if env_id == "Puba-Reach-v0":
            lines.append(f"| Reach success | {100 * rec['learned']['success']:.1f} % | "
                         f"{100 * rec['mujoco']['success']:.1f} % |")
        lines.append(f"| {env_id.split('-')[1]} mean wrist error | "
                     f"{rec['learned']['wrist_l2']:.2f} px | {rec['mujoco']['wrist_l2']:.2f} px |")
        lines.append(f"| {env_id.split('-')[1]} mean wrist error, PAPER_PUSH | "
                     f"{rec['learned_push']['wrist_l2']:.2f} px | "
                     f"{rec['mujoco_push']['wrist_l2']:.2f} px |")
        lines.append(f"| {env_id.split('-')[1]}: closed loop here, actions replayed on the "
                     f"other backend | {rec['closed_learned_replay_mujoco_px']:.2f} px | "
                     f"{rec['closed_mujoco_replay_learned_px']:.2f} px |")
        lines.append(f"| {env_id.split('-')[1]}: its closed loops on the two backends, mean "
                     f"keypoint distance | {rec['closed_loops_px']:.2f} px | — |")
        lines.append(f"| {env_id.split('-')[1]}: steps with a bone > 1.1x its maximum | "
                     f"{100 * rec['bones_raw']:.2f} % raw model, "
                     f"{100 * rec['bone_projection_rate']:.2f} % projected | "
                     f"{100 * rec['bones_mujoco']:.2f} % |")
        if "limit_press_mujoco" in rec:  # reports written before it was measured lack it
            lines.append(f"| {env_id.split('-')[1]}: steps with a joint pressed into its "
                         f"limit | — | {100 * rec['limit_press_mujoco']:.1f} % |")
    limits = r.get("limit_press", {})
    lines += ["", "| open-loop torques (Track episodes) | learned vs MuJoCo, mean keypoint "
              "distance | steps with a bone > 1.1x max: raw model / MuJoCo | steps "
              "projected | MuJoCo steps with a joint pressed into its limit |",
              "|---|---|---|---|---|"]
    for name, d in r["open_loop"].items():
        b = r["bones"][name]
        at = f"{100 * limits[name]:.1f} %" if name in limits else "—"
        lines.append(f"| {name} | {d:.2f} px | {100 * b['raw']:.2f} % / "
                     f"{100 * b['mujoco']:.2f} % | {100 * b['projection_rate']:.2f} % | {at} |")
    p = r["push"]
    lines += ["", f"PAPER_PUSH at zero torque, thorax displacement at t = 30: learned "
              f"{p['learned']['thorax_t30']:.1f} px, MuJoCo {p['mujoco']['thorax_t30']:.1f} px "
              f"(ratio {p['ratio_t30']:.2f}); largest: {p['learned']['thorax_max']:.1f} / "
              f"{p['mujoco']['thorax_max']:.1f} px."]
    if "release" in r:
        rel, hold = r["release"], r["hold"]
        lines += ["", "| the studio's uses (Reach policy, starts at rest) | learned model | "
                  "MuJoCo physics |", "|---|---|---|",
                  f"| a push let go: thorax from its start 50 steps after the release | "
                  f"{rel['learned']['thorax_release50']:.1f} px | "
                  f"{rel['mujoco']['thorax_release50']:.1f} px |",
                  f"| a push let go: thorax from its start after 150 steps | "
                  f"{rel['learned']['thorax_end']:.1f} px | {rel['mujoco']['thorax_end']:.1f} px |",
                  f"| a push let go: its closed loops on the two backends, mean keypoint "
                  f"distance | {rel['closed_loops_px']:.2f} px | — |",
                  f"| a pose held for 10 s: largest keypoint drift | {hold['learned']:.1f} px | "
                  f"{hold['mujoco']:.1f} px |"]
    return "\n".join(lines)


__all__ = ["Rollout", "OUTorque", "BangBang", "Replay", "NoisyPolicy", "Pushed", "run",
           "release_probe", "hold_probe", "mean_distance",
           "bone_violation_rate", "limit_press_rate", "gap_report", "format_report"]
