"""`puba-eval`: wrist errors, success and push recovery of PUBA policies and baselines.

All methods see the same test episodes (start pose, targets and push drawn from the test
part of the start-pose pool with seeds `seed .. seed + N - 1`), batched in one core:

* `ppo` (a trained or the shipped policy), `zero`, `random` act through the env, on the
  learned model or on MuJoCo (`--dynamics`);
* `sim3d`, the paper's 3D-simulation baseline (`puba_agents.baselines.Sim3DBaseline`),
  always simulates the proxy agent in MuJoCo from the start keypoints alone.

Metrics per episode, over the steps 1..50 and both wrists (pixels of the 256x256 canonical
image): mean L1 (|du| + |dv|) and L2 (Euclidean) error, the same at the last step, success
(alive and mean wrist L2 below the env's threshold at the last step) and falls. With
`--push waist` every method is also run under the paper's perturbation (an impulse torque on
the waist for t = 20..30, `PAPER_PUSH`), and the recovery time is the number of steps after
the push ends until the pushed error is back within 1.2x the same episode's unpushed error
(or below the success threshold); the peak extra error is the largest increase of the wrist
L2 error over the unpushed run from the push's start on. An episode that ends (falls) keeps its last pose, so its
remaining steps count against it. Results go to JSON and a markdown table.

    puba-eval --env Puba-Track-v0 --push waist --episodes 500 --out runs/eval
    puba-eval --env Puba-Reach-v0 --dynamics mujoco --video runs/eval/videos
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from puba_env.envs.backend_factory import DYNAMICS
from puba_env.envs.core import PAPER_PUSH
from puba_env.pool import WRISTS

METHODS = ("ppo", "sim3d", "zero", "random")
RECOVERY_FACTOR = 1.2


@dataclass
class Episodes:
    """Trajectories of N episodes: keypoints and targets after each step (index 0 = start)."""

    keypoints: np.ndarray  # (N, T+1, 13, 2) px
    targets: np.ndarray  # (N, T+1, 2, 2) px: wrist targets the state at step t should meet
    alive: np.ndarray  # (N, T+1) bool, False from the step an episode ended on


def _core(env_id: str, n: int, dynamics: str, model_path, pushes, env_kwargs):
    from puba_env import ENV_TASKS as tasks
    from puba_env.envs.backend_factory import resolve_dynamics
    from puba_env.envs.core import PubaCore, make_config
    if env_id not in tasks:
        raise ValueError(f"unknown PUBA env id {env_id!r}; known: {', '.join(tasks)}")
    task = tasks[env_id]
    kw = dict(env_kwargs or {})
    for key in ("random_push", "pool_split", "dynamics", "model_path", "pushes"):
        kw.pop(key, None)  # evaluation fixes these: explicit pushes, test split
    dynamics, model_path = resolve_dynamics(dynamics, model_path)
    return PubaCore(n, make_config(task, dynamics=dynamics, pool_split="test",
                                   model_path=model_path,
                                   pushes=tuple(pushes), **kw))


def _all_targets(core) -> np.ndarray:
    T = core.config.horizon
    steps = [core.task.targets_at(core.targets, np.full(core.num_envs, t)) for t in range(T + 1)]
    return np.stack(steps, axis=1)


def run_controller(env_id: str, controller, episodes: int, seed: int = 0,
                   dynamics: str = "learned", model_path=None, pushes: Sequence = (),
                   env_kwargs: dict[str, Any] | None = None) -> tuple[Episodes, Any]:
    """Run `controller.act(obs, core)` on `episodes` test episodes at once."""
    core = _core(env_id, episodes, dynamics, model_path, pushes, env_kwargs)
    core.reset(np.arange(episodes), seeds=[seed + i for i in range(episodes)])
    T = core.config.horizon
    kps = np.empty((episodes, T + 1) + core.x.shape[1:])
    alive = np.ones((episodes, T + 1), dtype=bool)
    kps[:, 0] = core.x
    for t in range(1, T + 1):
        actions = controller.act(core.observations(), core)
        _, terminated = core.step(actions)
        alive[:, t] = alive[:, t - 1] & ~terminated
        # An ended episode keeps the pose it ended in.
        kps[:, t] = np.where(alive[:, t - 1, None, None], core.x, kps[:, t - 1])
    return Episodes(kps, _all_targets(core), alive), core


def episode_metrics(ep: Episodes, threshold_px: float) -> dict[str, np.ndarray]:
    """Per-episode metrics (arrays of N)."""
    d = ep.keypoints[:, 1:, list(WRISTS)] - ep.targets[:, 1:]  # (N, T, 2, 2)
    l1 = np.abs(d).sum(-1)  # (N, T, 2)
    l2 = np.linalg.norm(d, axis=-1)
    return {"l1": l1.mean((1, 2)), "l2": l2.mean((1, 2)), "l1_final": l1[:, -1].mean(-1),
            "l2_final": l2[:, -1].mean(-1), "per_step_l2": l2.mean(-1),
            "success": (l2[:, -1].mean(-1) < threshold_px) & ep.alive[:, -1],
            "fell": ~ep.alive[:, -1]}


def recovery_steps(pushed_l2: np.ndarray, unpushed_l2: np.ndarray, push_end: int,
                   threshold_px: float, factor: float = RECOVERY_FACTOR) -> np.ndarray:
    """Steps after `push_end` until the pushed error (N, T) per step is back within `factor`
    of the unpushed error or below the threshold; NaN where it never is. Column t - 1 holds
    the error after step t."""
    ok = (pushed_l2 <= np.maximum(factor * unpushed_l2, threshold_px))[:, push_end - 1:]
    first = np.argmax(ok, axis=1).astype(np.float64)
    first[~ok.any(axis=1)] = np.nan
    return first


def summarize(m: dict[str, np.ndarray]) -> dict[str, float]:
    keys = ("l1", "l2", "l1_final", "l2_final")
    out = {k: float(np.mean(m[k])) for k in keys}
    out["success_rate"] = float(np.mean(m["success"]))
    out["fall_rate"] = float(np.mean(m["fell"]))
    return out


def load_policy(spec: str, env_id: str, trust: bool = False):
    """`pretrained` (the shipped PPO), `pretrained:METHOD` (a shipped policy by method,
    `puba_agents.shipped.METHODS`), a safe `*policy.pt` (statistics beside it), a run
    folder, or, with
    `trust=True` only, an SB3 model zip (VecNormalize pickle found next to it)."""
    from puba_agents.policy import NormalizedPolicy, stats_path_for
    from puba_agents.shipped import pretrained
    if spec == "pretrained" or spec.startswith("pretrained:"):
        method = spec.partition(":")[2]
        return pretrained(env_id, method=method) if method else pretrained(env_id)
    p = Path(spec)
    if p.is_dir():
        if (p / "policy.pt").exists():
            p = p / "policy.pt"
        else:
            p = p / "model.zip" if (p / "model.zip").exists() else p / "best_model.zip"
    if not p.exists():
        raise FileNotFoundError(f"no policy file {p}")
    if p.suffix == ".pt":
        stats = stats_path_for(p)
        if not stats.exists():
            _warn_raw(p)
            stats = None
        return NormalizedPolicy.load_safe(p, stats, env_id=env_id)
    if not trust:
        from puba_agents.policy import pickle_refusal
        raise pickle_refusal(p, "a Stable-Baselines3 model zip")
    from puba_agents.run_files import vecnormalize_for
    try:
        vn = vecnormalize_for(p)
    except FileNotFoundError:
        _warn_raw(p)
        vn = None
    return NormalizedPolicy.load_sb3(p, vn, env_id=env_id)


def _warn_raw(p: Path) -> None:
    import warnings
    warnings.warn(f"{p}: no observation statistics found next to it; the policy gets raw "
                  f"observations, which is right only if it was trained without "
                  f"normalisation", stacklevel=3)


def evaluate(env_id: str = "Puba-Track-v0", policy: Any = "pretrained",
             dynamics: str = "learned", model_path=None, push: str | None = "waist",
             episodes: int = 500, seed: int = 0, methods: Sequence[str] = METHODS,
             video_dir: str | Path | None = None, videos: int = 2,
             env_kwargs: dict[str, Any] | None = None, push_spec: dict[str, Any] | None = None,
             sim3d_kwargs: dict[str, Any] | None = None, log=print,
             trust_pickle: bool = False) -> dict[str, Any]:
    """Evaluate `methods` on `episodes` test episodes; returns the JSON-ready results.

    `policy`: "pretrained", a path (see `load_policy`) or an object with SB3's `predict`
    taking raw observations; an SB3 zip needs `trust_pickle=True`. `push`: None or "waist"
    (adds the pushed condition).
    """
    from puba_agents.baselines import PolicyController, RandomTorque, Sim3DBaseline, ZeroTorque
    env_id = env_id.split(":")[-1]
    thr = float((env_kwargs or {}).get("success_threshold_px", 10.0))
    push_spec = dict(push_spec or PAPER_PUSH)
    if push not in (None, "none", "waist"):
        raise ValueError(f"push must be 'waist' or None, got {push!r}")
    conditions = {"none": ()}
    if push == "waist":
        conditions["waist"] = (push_spec,)
    unknown = set(methods) - set(METHODS)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; known: {', '.join(METHODS)}")
    results: dict[str, Any] = {}
    rollouts: dict[tuple[str, str], Episodes] = {}
    timings: dict[str, float] = {}
    for method in methods:
        t0 = time.time()
        results[method] = {}
        if method == "sim3d":
            core = _core(env_id, episodes, "mujoco", None, (), env_kwargs)
            core.reset(np.arange(episodes), seeds=[seed + i for i in range(episodes)])
            targets = _all_targets(core)
            x0 = core.x.copy()
            # The same pool episodes on the learned backend start from the same keypoints.
            pushes = {}
            for cond, spec in conditions.items():
                for b in range(episodes):
                    core.set_pushes(b, spec)
                pushes[cond] = core.push_torque.copy() if spec else None
            base = Sim3DBaseline(**(sim3d_kwargs or {}))
            trajs = base.rollout(x0, targets, pushes)
            base.close()
            for cond, kps in trajs.items():
                alive = np.ones(kps.shape[:2], dtype=bool)
                rollouts[method, cond] = Episodes(kps, targets, alive)
        else:
            if method == "ppo":
                pol = load_policy(policy, env_id, trust_pickle) if isinstance(policy, (str, Path)) else policy
                ctrl = PolicyController(pol)
            elif method == "zero":
                ctrl = ZeroTorque()
            else:
                ctrl = RandomTorque(seed)
            for cond, spec in conditions.items():
                if method == "random":
                    ctrl = RandomTorque(seed)  # same noise in both conditions
                ep, _ = run_controller(env_id, ctrl, episodes, seed, dynamics, model_path,
                                       spec, env_kwargs)
                rollouts[method, cond] = ep
        for cond in conditions:
            m = episode_metrics(rollouts[method, cond], thr)
            results[method][cond] = summarize(m)
        if "waist" in conditions:
            m0 = episode_metrics(rollouts[method, "none"], thr)
            m1 = episode_metrics(rollouts[method, "waist"], thr)
            rec = recovery_steps(m1["per_step_l2"], m0["per_step_l2"], int(push_spec["end"]), thr)
            results[method]["waist"]["recovery_steps"] = (
                float(np.nanmean(rec)) if np.isfinite(rec).any() else None)
            results[method]["waist"]["recovered_frac"] = float(np.mean(np.isfinite(rec)))
            start = int(push_spec["start"])
            extra = (m1["per_step_l2"] - m0["per_step_l2"])[:, start:]
            results[method]["waist"]["push_peak_extra_l2"] = float(np.mean(extra.max(axis=1)))
        timings[method] = time.time() - t0
        log(f"{method}: " + "; ".join(
            f"{c}: L1 {r['l1']:.2f} L2 {r['l2']:.2f} final L2 {r['l2_final']:.2f} "
            f"success {100 * r['success_rate']:.1f}%" for c, r in results[method].items())
            + f"  ({timings[method]:.0f} s)")
    out = {"env_id": env_id, "dynamics": dynamics, "episodes": episodes, "seed": seed,
           "pool_split": "test", "success_threshold_px": thr,
           "push": push_spec if "waist" in conditions else None,
           "recovery_factor": RECOVERY_FACTOR,
           "policy": str(policy) if isinstance(policy, (str, Path)) else type(policy).__name__,
           "notes": {"sim3d": "always simulated in MuJoCo from 2D-IK-lifted start keypoints"},
           "results": results, "seconds": timings}
    if video_dir is not None and videos > 0:
        out["videos"] = [str(p) for p in write_videos(rollouts, env_id, video_dir, videos,
                                                      push_spec)]
    return out


def write_videos(rollouts: dict[tuple[str, str], Episodes], env_id: str,
                 video_dir: str | Path, n: int, push_spec: dict[str, Any]) -> list[Path]:
    """Skeleton videos of the first `n` episodes of every method and condition."""
    from puba_env.skeleton import KEYPOINT_INDEX
    from puba_render.rollout_video import PushMarker, render_rollout
    from puba_render.video import write_video
    video_dir = Path(video_dir)
    video_dir.mkdir(parents=True, exist_ok=True)
    written = []
    short = env_id.split("-")[1].lower()
    for (method, cond), ep in rollouts.items():
        for i in range(min(n, ep.keypoints.shape[0])):
            targets = ep.targets[i, 0] if short == "reach" else ep.targets[i]
            pushes = []
            if cond == "waist":
                sign = np.sign(push_spec["torque"])
                pushes = [PushMarker(int(push_spec["start"]), int(push_spec["end"]),
                                     KEYPOINT_INDEX["thorax"], (40.0 * sign, 0.0), "push")]
            frames = render_rollout(ep.keypoints[i], targets=targets, achieved=True,
                                    pushes=pushes, skeleton_scale=2.0,
                                    labels=f"{method} {cond} #{i}")
            written.append(write_video(frames, video_dir / f"{short}_{method}_{cond}_{i}.mp4"))
    return written


def markdown_table(res: dict[str, Any]) -> str:
    """The results as markdown: one row per method, L1/L2 (and success) per condition."""
    conds = list(next(iter(res["results"].values())).keys())
    head = ["method"]
    for c in conds:
        label = "w/o push" if c == "none" else "w/ waist push"
        head += [f"L1 {label}", f"L2 {label}"]
    head += ["final L2 (w/o)", "success (w/o)", "falls (w/o)"]
    if "waist" in conds:
        head += ["success (w/ push)", "peak extra L2 from push", "recovery steps", "recovered"]
    lines = [f"{res['env_id']}, dynamics={res['dynamics']}, {res['episodes']} test episodes "
             f"(wrist errors in px, mean over steps and both wrists)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = {"ppo": "PUBA policy", "sim3d": "3D simulation", "zero": "zero torque",
             "random": "random torque"}
    for method, by in res["results"].items():
        row = [names.get(method, method)]
        for c in conds:
            row += [f"{by[c]['l1']:.2f}", f"{by[c]['l2']:.2f}"]
        row += [f"{by['none']['l2_final']:.2f}", f"{100 * by['none']['success_rate']:.1f}%",
                f"{100 * by['none']['fall_rate']:.1f}%"]
        if "waist" in conds:
            w = by["waist"]
            rec = "-" if w.get("recovery_steps") is None else f"{w['recovery_steps']:.1f}"
            peak = w.get("push_peak_extra_l2")
            row += [f"{100 * w['success_rate']:.1f}%", "-" if peak is None else f"{peak:.2f}",
                    rec, f"{100 * w['recovered_frac']:.0f}%"]
        lines.append("| " + " | ".join(row) + " |")
    if res.get("push"):
        p = res["push"]
        lines += ["", f"Push: {p['torque']:+g} N·m on {p['joint']}, steps {p['start']}..{p['end']}; "
                  f"recovery: steps after the push until the error is within "
                  f"{res['recovery_factor']}x the unpushed error or below "
                  f"{res['success_threshold_px']:g} px. 3D simulation always runs on MuJoCo."]
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="puba-eval", allow_abbrev=False, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Puba-Track-v0", help="Puba-Reach-v0 or Puba-Track-v0 (default)")
    p.add_argument("--policy", default="pretrained",
                   help="'pretrained' (the shipped PPO), 'pretrained:distilled' (the shipped "
                        "student), a policy.pt, a run folder or (with --trust-pickle) an SB3 "
                        "model zip")
    p.add_argument("--trust-pickle", action="store_true",
                   help="allow loading an SB3 zip / VecNormalize pickle, which can run code: "
                        "only for files you trust")
    p.add_argument("--dynamics", choices=DYNAMICS, default="learned",
                   help="learned (default; the paper's 2D GRU), joint (the joint-space world) "
                        "or mujoco (physics)")
    p.add_argument("--model-path", nargs="+", default=None, metavar="FILE",
                   help="learned model file (default: the shipped one of --dynamics; a "
                        "*.joint.npz runs the joint-space world); several 2D models: an "
                        "ensemble, each episode on one of them")
    p.add_argument("--push", choices=("none", "waist"), default="none",
                   help="none (default) or waist: the paper's push on waist_lateral")
    p.add_argument("--push-torque", type=float, default=None,
                   help=f"N·m on waist_lateral (default {PAPER_PUSH['torque']:g})")
    p.add_argument("--episodes", type=int, default=500, help="test episodes per method and condition (default 500)")
    p.add_argument("--seed", type=int, default=0, help="seed of the test episodes (default 0)")
    p.add_argument("--methods", default=",".join(METHODS), help="comma list of " + ", ".join(METHODS))
    p.add_argument("--video", default=None, metavar="DIR", help="write a few rendered episodes")
    p.add_argument("--videos", type=int, default=2, help="episodes per method and condition")
    p.add_argument("-o", "--out", default="runs/eval", help="folder for the JSON and markdown")
    p.add_argument("--reuse", default=None, metavar="JSON",
                   help="take the methods not run now from an earlier result file of the same "
                        "episodes (e.g. the slow sim3d baseline)")
    return p


def check_reusable(header: dict[str, Any], earlier: dict[str, Any]) -> None:
    """Raise ValueError unless `earlier` ran the episodes that `header` describes."""
    for key in ("env_id", "episodes", "seed", "push", "success_threshold_px"):
        if header.get(key) != earlier.get(key):
            raise ValueError(f"cannot reuse results: {key} differs ({earlier.get(key)!r} vs "
                             f"{header.get(key)!r})")
    if not isinstance(earlier.get("results"), dict):
        raise ValueError("cannot reuse results: the file has no 'results'")


def reusable(method: str, dynamics: str, earlier: dict[str, Any]) -> bool:
    """Whether `earlier` holds `method`'s results for a run on `dynamics`."""
    return method in earlier["results"] and (method == "sim3d"
                                             or earlier.get("dynamics") == dynamics)


def merge_results(res: dict[str, Any], earlier: dict[str, Any]) -> dict[str, Any]:
    """Add to `res` the methods of `earlier` it lacks, if both used the same episodes.

    sim3d does not depend on `dynamics`; the other methods are only taken from a result of
    the same backend.
    """
    check_reusable(res, earlier)
    for method, by in earlier["results"].items():
        if method in res["results"] or not reusable(method, res["dynamics"], earlier):
            continue
        res["results"][method] = by
        res["seconds"][method] = earlier.get("seconds", {}).get(method)
    order = [m for m in METHODS if m in res["results"]]
    res["results"] = {m: res["results"][m] for m in order}
    return res


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import torch
    torch.set_num_threads(1)
    push_spec = dict(PAPER_PUSH)
    if args.push_torque is not None:
        push_spec["torque"] = float(args.push_torque)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    push = None if args.push == "none" else args.push
    earlier = None
    if args.reuse is not None:
        # Checked before any episode runs, and the methods it holds are not run again.
        header = {"env_id": args.env.split(":")[-1], "episodes": args.episodes,
                  "seed": args.seed, "push": push_spec if push == "waist" else None,
                  "success_threshold_px": 10.0}
        try:
            earlier = json.loads(Path(args.reuse).read_text())
            check_reusable(header, earlier)
        except (OSError, ValueError, AttributeError) as exc:
            print(f"puba-eval: error: --reuse {args.reuse}: {exc}", file=sys.stderr)
            return 2
        methods = [m for m in methods if not reusable(m, args.dynamics, earlier)]
    try:
        res = evaluate(args.env, policy=args.policy, dynamics=args.dynamics,
                       model_path=args.model_path, push=push,
                       episodes=args.episodes, seed=args.seed, methods=methods,
                       video_dir=args.video, videos=args.videos, push_spec=push_spec,
                       trust_pickle=args.trust_pickle)
    except (ValueError, FileNotFoundError) as exc:
        print(f"puba-eval: error: {exc}", file=sys.stderr)
        return 2
    if earlier is not None:
        res = merge_results(res, earlier)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"eval_{res['env_id']}_{res['dynamics']}" + ("_push" if res["push"] else "")
    (out / f"{stem}.json").write_text(json.dumps(res, indent=2))
    md = markdown_table(res)
    (out / f"{stem}.md").write_text(md)
    print(md)
    print(f"wrote {out / stem}.json and .md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
