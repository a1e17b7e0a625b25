"""`puba-aggregate`: close the gap between the learned world and the body, round by round.

Policies trained on a learned model find the torques where the model is wrong. The standard
cure of model-based RL (MBPO, PETS, Dreamer) is to refit the model on the policy's own
experience; here the ground truth is ours, so each round

1. **collects** true transitions where the policies drive the body: each policy on MuJoCo
   physics with exploration noise and random waist/neck pushes, and each policy's actions
   chosen closed-loop on the *learned* model replayed on MuJoCo from the same start (exactly
   the torques with which a policy exploits the model);
2. **adds** them to the training data (the base dataset's shards are linked, not copied);
3. **fine-tunes** the dynamics model on it (starting from the previous round's weights and
   normalisation), drawing 40 % of every epoch from the policy rollouts, which are few
   beside the base data but are where the model must be right;
4. **fine-tunes** both policies on the new model (from their previous weights and
   observation statistics);
5. **measures** every gap figure (`puba_agents.gap`) and the model's held-out errors on the
   base data, and appends a row to `OUT/rounds.md`.

Each stage leaves a `*.done.json` marker in `OUT/round_K/`; a rerun of the same command skips
finished stages and resumes an interrupted dynamics training from its last epoch. `OUT/start.json`
records where the rounds started (the model file's digest, the policies, the base data); a
rerun from another start is refused rather than mixed into the rounds already made (later
rounds may change their own settings, e.g. more `--rounds` or other `--policy-steps`).

    puba-aggregate --data datasets/coverage --out runs/agg --rounds 2 \\
        --model runs/dyn_cov/best.pt --reach runs/ppo/reach_cov --track runs/ppo/track_cov
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from puba_agents.gap import ENV_TASKS

ENVS = tuple(ENV_TASKS)
#: Pushes while collecting: the waist (as the paper's perturbation) and the neck (head pushes).
COLLECT_PUSH = {"prob": 0.5, "magnitude": [50.0, 300.0], "duration": [3, 15], "start": [2, 40],
                "joints": ["waist_lateral", "waist_twist", "waist_flex", "neck_flex",
                           "neck_lateral", "neck_yaw"]}


def _log(msg: str) -> None:
    print(msg, flush=True)


def _done(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def _mark(path: Path, info: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(info, indent=2))
    os.replace(tmp, path)


def check_start(out: Path, model: Path, policies: dict[str, Path], data: Path) -> None:
    """Record the rounds' start in `out/start.json`, or refuse a start other than the one
    recorded there (paths compared resolved; for a folder made before start.json was kept,
    the model round 0 was reported on)."""
    from puba_agents.train import file_digest
    start = {"model": str(Path(model).resolve()), "model_sha256_16": file_digest(model),
             "policies": {e: str(Path(p).resolve()) for e, p in sorted(policies.items())},
             "data": str(Path(data).resolve())}
    path = out / "start.json"
    before = _done(path)
    if before is None:
        first = _done(out / "round_0" / "report.done.json")
        if first is not None and "model" in first and \
                Path(first["model"]).resolve() != Path(model).resolve():
            raise ValueError(f"{out} holds rounds started from model {first['model']} (its "
                             f"round 0 report); this run starts from {model}. Give another "
                             f"--out, or that model.")
        _mark(path, start)
        return
    changed = [k for k in ("model_sha256_16", "policies", "data") if before.get(k) != start[k]]
    if changed:
        raise ValueError(
            f"{out} holds rounds started from another {', '.join(changed)} ({path}: model "
            f"{before.get('model')} [{before.get('model_sha256_16')}], policies "
            f"{before.get('policies')}, data {before.get('data')}); this run starts from model "
            f"{start['model']} [{start['model_sha256_16']}], policies {start['policies']}, data "
            f"{start['data']}. Give another --out, or the start recorded there.")


def _policy_zip(run_dir: Path) -> Path:
    z = run_dir / "model.zip"
    if not z.exists():
        raise FileNotFoundError(f"{run_dir}: no model.zip (a finished puba-train run folder "
                                f"is expected)")
    return z


def _load_policy(run_dir: Path, env_id: str):
    """A run's final policy from its pickle-free copy (`policy.pt`, `obs_stats.npz`), or
    the shipped one for `pretrained`."""
    from puba_agents.evaluate import load_policy
    return load_policy(str(run_dir), env_id)


def rollouts_to_episodes(rollout, split_rng: np.random.Generator):
    """MuJoCo rollouts as dataset episodes (states, applied torques; the last frame has no
    action), each assigned to train / val / test like a mocap clip."""
    from puba_env.datagen.pipeline import DATA_FAMILIES, Episode, assign_split
    fam = DATA_FAMILIES.index("policy")
    out = []
    for n in range(rollout.qpos.shape[0]):
        act = np.full((rollout.qpos.shape[1], 14), np.nan)
        act[:-1] = rollout.torque[n]
        out.append(Episode(rollout.qpos[n], rollout.qvel[n], act, "policy", fam,
                           assign_split(split_rng)))
    return out


def collect_release(env_id: str, policy, model_path, episodes: int, seed: int, noise: float,
                    split_rng: np.random.Generator) -> list:
    """True transitions of pushes of the studio's kind held and let go
    (`closed_loop.ReleasePush`, 150-step episodes, half from rest): half the episodes the
    policy on physics, exploring; half its actions on the learned model under the same push
    torques, replayed on physics with them (how the body answers what the policy does where
    the model has not let it recover)."""
    from puba_agents.baselines import PolicyController
    from puba_agents.closed_loop import ReleasePush, ReleasePushes
    from puba_agents.gap import NoisyPolicy, Pushed, Replay, run
    rp = ReleasePush()
    kw = dict(env_kwargs={"horizon": rp.horizon}, pool_split="train", rest_share=0.5)
    half = episodes // 2
    pushing = ReleasePushes(NoisyPolicy(policy, noise, seed), rp, seed)
    on_mj = run(env_id, pushing, half, seed=seed, dynamics="mujoco", **kw)
    pushes = np.stack(pushing.torques, axis=1)
    closed = run(env_id, Pushed(PolicyController(policy, deterministic=False, seed=(seed, 2)),
                                pushes), half,
                 seed=seed, dynamics="learned", model_path=model_path, **kw)
    replay = run(env_id, Pushed(Replay(closed.actions), pushes), half, seed=seed,
                 dynamics="mujoco", **kw)
    return rollouts_to_episodes(on_mj, split_rng) + rollouts_to_episodes(replay, split_rng)


def collect(env_id: str, policy, model_path, episodes: int, seed: int, noise: float,
            rest_share: float = 0.0, release_share: float = 0.0) -> list:
    """True transitions where the policy drives the body (see the module docstring);
    `rest_share` of the policy's own episodes on physics start at rest (`gap.run`);
    `release_share` of the episodes are `collect_release`'s instead."""
    from puba_agents.baselines import PolicyController
    from puba_agents.gap import NoisyPolicy, Replay, run
    rng = np.random.default_rng([seed, 7])
    n_release = int(round(release_share * episodes))
    released = collect_release(env_id, policy, model_path, n_release, seed + 50_000, noise,
                               rng) if n_release >= 2 else []
    episodes -= n_release
    half = episodes // 2
    # 1. The policy on physics, exploring and pushed.
    on_mj = run(env_id, NoisyPolicy(policy, noise, seed), half, seed=seed, dynamics="mujoco",
                env_kwargs={"random_push": COLLECT_PUSH}, pool_split="train",
                rest_share=rest_share)
    # 2. Its actions on the learned model, replayed on physics from the same starts.
    closed = run(env_id, PolicyController(policy, deterministic=False, seed=(seed, 2)),
                 episodes - half,
                 seed=seed + half, dynamics="learned", model_path=model_path,
                 env_kwargs={"random_push": COLLECT_PUSH}, pool_split="train")
    replay = run(env_id, Replay(closed.actions), episodes - half, seed=seed + half,
                 dynamics="mujoco", env_kwargs={"random_push": COLLECT_PUSH},
                 pool_split="train")
    return rollouts_to_episodes(on_mj, rng) + rollouts_to_episodes(replay, rng) + released


def _write_round_data(base: Path, round_dirs: list[Path], dest: Path) -> Path:
    """A dataset folder of links to the base shards and every round's policy shards."""
    from puba_env.dataset import link_datasets
    return link_datasets(dest, [base], [p for r in round_dirs
                                        for p in sorted(r.glob("policy_*.npz"))])


def heldout_errors(model: Path, data: Path) -> dict[str, float]:
    """Mean L2 (px) of the model on the base data's held-out test windows, per setup: the
    policy-driven fine-tuning must not buy the policies' states with the rest."""
    from puba_env.dynamics.evaluate import evaluate
    rep = evaluate({"model": model}, data, threads=None, log=lambda m: None)
    return {s: e["models"]["model"]["mean_l2"] for s, e in rep["setups"].items()
            if "model" in e["models"]}


def _train_policy(kwargs: dict) -> dict:
    """One policy fine-tuning, in its own process (one core each)."""
    from puba_agents.train import train
    res = train(**kwargs)
    return {"out": str(res.out), "timesteps": res.timesteps, "seconds": res.seconds}


def run_rounds(data: str | Path, out: str | Path, rounds: int, model: str | Path,
               policies: dict[str, Path], episodes: int = 4000, noise: float = 0.15,
               dyn_minutes: float = 10.0, dyn_lr: float = 5e-4,
               policy_steps: int | dict[str, int] = 1_000_000,
               report_episodes: int = 200, seed: int = 0, dyn_epochs: int = 200,
               focus_share: float = 0.4, rest_share: float = 0.0, release_share: float = 0.0,
               joint_epochs: int = 4, joint_rollout: int = 10,
               log: Callable[[str], None] = _log) -> list[dict[str, Any]]:
    """Run (or resume) `rounds` rounds; returns the per-round reports.

    `policy_steps`: PPO steps added per round, for both policies or per env id; with 0 a
    policy is kept as it is (the round then refits only the model to it). `rest_share`: the
    share of the collected episodes on physics that start at rest, `release_share` the share
    that are pushes let go (`collect`). A joint-space `model` (`*.joint.npz`) is fine-tuned
    each round for `joint_epochs` on `joint_rollout`-step rollouts (`puba-dynamics
    joint-train --init`) at `dyn_lr`, instead of the 2D model's training for `dyn_minutes`.
    """
    from puba_agents.gap import format_report, gap_report
    from puba_env.agent import ProxyAgent
    from puba_env.datagen.pipeline import episodes_to_arrays
    from puba_env.dataset import write_npz_atomic
    from puba_env.dynamics.config import is_joint_space_file
    from puba_env.dynamics.train import TrainConfig, kept_settings, train
    data, out = Path(data), Path(out)
    cur_pol = {e: Path(p) for e, p in policies.items()}
    steps = policy_steps if isinstance(policy_steps, dict) else {e: policy_steps for e in ENVS}
    steps = {e: int(steps[e]) for e in ENVS}
    for e in ENVS:
        _load_policy(cur_pol[e], e)  # a missing policy fails before any work
        if steps[e] > 0:
            _policy_zip(cur_pol[e])  # fine-tuning resumes from the run's SB3 zip
    out.mkdir(parents=True, exist_ok=True)
    check_start(out, Path(model), cur_pol, data)
    agent = ProxyAgent()
    reports: list[dict[str, Any]] = []
    cur_model = Path(model)

    def report(rdir: Path, k: int) -> dict:
        marker = rdir / "report.done.json"
        rep = _done(marker)
        if rep is None:
            pols = {e: _load_policy(cur_pol[e], e) for e in ENVS}
            rep = gap_report(pols, model_path=str(cur_model), episodes=report_episodes,
                             seed=10_000, log=lambda m: None)
            rep["heldout"] = heldout_errors(cur_model, data)
            rep["round"] = k
            rep["model"] = str(cur_model)
            rep["policies_dirs"] = {e: str(p) for e, p in cur_pol.items()}
            _mark(marker, rep)
            (rdir / "report.md").write_text(format_report(rep) + "\n")
        if "heldout" not in rep:  # reports written before it was part of them
            rep["heldout"] = heldout_errors(cur_model, data)
            _mark(marker, rep)
        log(f"round {k}:\n{format_report(rep)}\nheld-out test split, mean L2: "
            + ", ".join(f"{s} {v:.2f} px" for s, v in rep["heldout"].items()))
        return rep

    r0 = out / "round_0"
    r0.mkdir(exist_ok=True)
    reports.append(report(r0, 0))
    round_dirs: list[Path] = []
    for k in range(1, rounds + 1):
        rdir = out / f"round_{k}"
        rdir.mkdir(exist_ok=True)
        round_dirs.append(rdir)
        t0 = time.time()
        # 1. collect
        if _done(rdir / "collect.done.json") is None:
            info = {}
            for j, env_id in enumerate(ENVS):
                pol = _load_policy(cur_pol[env_id], env_id)
                eps = collect(env_id, pol, str(cur_model), episodes, seed=seed + 100_000 * k
                              + 10_000 * j, noise=noise, rest_share=rest_share,
                              release_share=release_share)
                arrays = episodes_to_arrays(agent, eps, first_id=(1000 + 10 * k + j) * 1_000_000)
                write_npz_atomic(rdir / f"policy_{env_id}.npz", **arrays)
                info[env_id] = int(arrays["episode"].shape[0])
            _mark(rdir / "collect.done.json", {"frames": info, "seconds": time.time() - t0})
            log(f"round {k}: collected {info} frames in {time.time() - t0:.0f} s")
        # 2. data
        round_data = _write_round_data(data, round_dirs, rdir / "data")
        # 3. dynamics
        dyn_dir = rdir / "dyn"
        if is_joint_space_file(cur_model):
            # A joint-space model is fine-tuned on rollouts of the round's data.
            joint_out = rdir / "dyn.joint.npz"
            if _done(rdir / "dyn.done.json") is None:
                from puba_env.dynamics.joint_space import train_main
                t1 = time.time()
                train_main(str(round_data), str(joint_out), joint_epochs, seed=seed + k,
                           threads=2, init=str(cur_model), rollout=joint_rollout, lr=dyn_lr,
                           focus_sources=("policy", "rest"), focus_share=focus_share)
                _mark(rdir / "dyn.done.json", {"epochs": joint_epochs,
                                                "train_seconds": time.time() - t1})
            cur_model = joint_out
        elif _done(rdir / "dyn.done.json") is None:
            from puba_env.dynamics.checkpoint import load_checkpoint
            # A model that reads the 3D start (or its holding torque) keeps doing so.
            summary = train(TrainConfig(data=str(round_data), out=str(dyn_dir), init=str(cur_model),
                                        **kept_settings(load_checkpoint(cur_model)),
                                        lr=dyn_lr, minutes=dyn_minutes, epoch_windows=50_000,
                                        batch=256, patience=4, resume=True, threads=2,
                                        progress=False, seed=seed + k, epochs=dyn_epochs,
                                        # Starts at rest (`puba-data generate --mix
                                        # rest`), where a base dataset has them, are as
                                        # rare and as needed as the policies' rollouts.
                                        focus_sources=("policy", "rest"),
                                        focus_share=focus_share),
                            log=log)
            _mark(rdir / "dyn.done.json", {k2: summary[k2] for k2 in
                                            ("stop_reason", "epochs", "best_val",
                                             "train_seconds")})
        if not is_joint_space_file(cur_model):
            cur_model = dyn_dir / "best.pt"
        # 4. policies, one process each (a policy given no steps is kept as it is)
        trained = [e for e in ENVS if steps[e] > 0]
        if _done(rdir / "policies.done.json") is None:
            jobs = []
            for env_id in trained:
                with zipfile.ZipFile(_policy_zip(cur_pol[env_id])) as z:
                    meta = json.loads(z.read("data").decode()) if "data" in z.namelist() else {}
                prev = int(meta.get("num_timesteps", 0))
                # The runs are this command's own (or the user's, named on its command
                # line), so resuming them from SB3's zip and VecNormalize pickle is trusted.
                jobs.append(dict(env_id=env_id, resume=str(_policy_zip(cur_pol[env_id])),
                                 timesteps=prev + steps[env_id], model_path=str(cur_model),
                                 out=str(rdir / f"ppo_{env_id}"), seed=seed + k,
                                 progress=False, threads=1, trust_pickle=True))
            results = []
            if jobs:
                ctx = mp.get_context("spawn")
                with ctx.Pool(len(jobs)) as pool:
                    results = pool.map(_train_policy, jobs)
            _mark(rdir / "policies.done.json", {"results": results})
            log(f"round {k}: policies {results}")
        # The policies this round trained (also when it ran with other settings before).
        cur_pol.update({e: rdir / f"ppo_{e}" for e in ENVS
                        if (rdir / f"ppo_{e}" / "model.zip").exists()})
        # 5. report
        reports.append(report(rdir, k))
        log(f"round {k} finished in {(time.time() - t0) / 60:.1f} min")
    (out / "rounds.md").write_text(rounds_table(reports) + "\n")
    log(f"per-round table: {(out / 'rounds.md').resolve()}")
    return reports


def rounds_table(reports: list[dict[str, Any]]) -> str:
    """One row per round with the headline gap figures."""
    head = ("| round | Reach success learned / MuJoCo | Track wrist error learned / MuJoCo "
            "(px) | Track MuJoCo with PAPER_PUSH (px) | closed loop vs replay, Reach / Track "
            "(px, worst direction) | OU 0.2 / 0.6, zero (px) | push thorax ratio | held-out "
            "L2 synthetic / mocap / idle (px) |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in reports:
        # By task, so that reports written under an earlier env version still read.
        by_task = {k.rsplit("-", 1)[0]: v for k, v in r["policies"].items()}
        re_, tr = by_task["Puba-Reach"], by_task["Puba-Track"]

        def worst(rec):
            return max(rec["closed_learned_replay_mujoco_px"],
                       rec["closed_mujoco_replay_learned_px"])
        ol = r["open_loop"]
        lines.append(
            f"| {r['round']} | {100 * re_['learned']['success']:.1f} % / "
            f"{100 * re_['mujoco']['success']:.1f} % | {tr['learned']['wrist_l2']:.2f} / "
            f"{tr['mujoco']['wrist_l2']:.2f} | {tr['mujoco_push']['wrist_l2']:.2f} | "
            f"{worst(re_):.2f} / {worst(tr):.2f} | {ol['ou0.2']:.2f} / {ol['ou0.6']:.2f}, "
            f"{ol['zero']:.2f} | {r['push']['ratio_t30']:.2f} | "
            + (" / ".join(f"{v:.2f}" for v in r["heldout"].values()) if r.get("heldout")
               else "—") + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="puba-aggregate", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="the base dataset (puba-data generate)")
    ap.add_argument("--out", required=True, help="folder for the rounds")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--model", required=True, help="the starting dynamics checkpoint")
    ap.add_argument("--reach", required=True, help="starting Reach policy (puba-train run; "
                                                   "'pretrained' with --policy-steps 0)")
    ap.add_argument("--track", required=True, help="starting Track policy (puba-train run; "
                                                   "'pretrained' with --policy-steps 0)")
    ap.add_argument("--episodes", type=int, default=4000,
                    help="episodes collected per policy per round")
    ap.add_argument("--noise", type=float, default=0.15, help="exploration noise (action units)")
    ap.add_argument("--dyn-minutes", type=float, default=10.0)
    ap.add_argument("--dyn-lr", type=float, default=5e-4,
                    help="learning rate of the model's fine-tuning (2e-4 suits joint-space "
                         "models)")
    ap.add_argument("--joint-epochs", type=int, default=4,
                    help="joint-space model (*.joint.npz): rollout fine-tune epochs per round")
    ap.add_argument("--joint-rollout", type=int, default=10,
                    help="joint-space model: steps of each rollout of its fine-tune")
    ap.add_argument("--focus-share", type=float, default=0.4,
                    help="share of each dynamics epoch drawn from the policy rollouts")
    ap.add_argument("--policy-steps", type=float, default=1_000_000,
                    help="PPO steps added to each policy per round (0: keep the policies, "
                         "refit only the model to them)")
    ap.add_argument("--reach-steps", type=float, default=None,
                    help="steps for the Reach policy instead (it trains about twice as fast as "
                         "Track, so more steps fill the time Track takes)")
    ap.add_argument("--track-steps", type=float, default=None,
                    help="steps for the Track policy instead")
    ap.add_argument("--rest-share", type=float, default=0.0,
                    help="share of the episodes collected on physics that start at rest, as "
                         "a photo or the studio starts a person (half of Reach's holding the "
                         "wrists still)")
    ap.add_argument("--release-share", type=float, default=0.0,
                    help="share of the episodes collected that are pushes of the studio's "
                         "kind held and let go, 150 steps each (closed_loop.ReleasePush)")
    ap.add_argument("--report-episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for name in ("rounds", "episodes", "report_episodes", "joint_epochs", "joint_rollout"):
        if getattr(args, name) < {"rounds": 0, "joint_epochs": 1, "joint_rollout": 1}.get(name, 2):
            print(f"puba-aggregate: error: --{name.replace('_', '-')} is too small: "
                  f"{getattr(args, name)}", file=sys.stderr)
            return 2
    for name in ("rest_share", "release_share"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            print(f"puba-aggregate: error: --{name.replace('_', '-')} must lie in [0, 1], got "
                  f"{getattr(args, name)}", file=sys.stderr)
            return 2
    if not 0.0 <= args.focus_share < 1.0:
        print(f"puba-aggregate: error: --focus-share must lie in [0, 1), got "
              f"{args.focus_share}", file=sys.stderr)
        return 2
    for name in ("reach_steps", "track_steps"):
        if getattr(args, name) is None:
            setattr(args, name, args.policy_steps)
    for name in ("noise", "dyn_minutes", "dyn_lr", "policy_steps", "reach_steps", "track_steps"):
        v = getattr(args, name)
        if not np.isfinite(v) or v < 0:
            print(f"puba-aggregate: error: --{name.replace('_', '-')} must be finite and "
                  f">= 0, got {v}", file=sys.stderr)
            return 2
    try:
        run_rounds(args.data, args.out, args.rounds, args.model,
                   dict(zip(ENVS, (Path(args.reach), Path(args.track)))),
                   episodes=args.episodes, noise=args.noise, dyn_minutes=args.dyn_minutes,
                   dyn_lr=args.dyn_lr,
                   policy_steps=dict(zip(ENVS, (int(args.reach_steps), int(args.track_steps)))),
                   focus_share=args.focus_share, rest_share=args.rest_share,
                   release_share=args.release_share, report_episodes=args.report_episodes,
                   seed=args.seed, joint_epochs=args.joint_epochs,
                   joint_rollout=args.joint_rollout)
    except (FileNotFoundError, ValueError) as exc:
        print(f"puba-aggregate: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
