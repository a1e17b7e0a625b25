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
        --model-path runs/dyn_cov/best.pt --reach runs/ppo/reach_cov --track runs/ppo/track_cov

`--ray [--address auto|HOST:PORT]` collects each round's rollouts as Ray tasks, both
policies' at once (`collect_parts`: up to three independent rollouts per policy), with the
same data for a seed as the local collection; the rest of a round runs here as before.
"""

from __future__ import annotations

import argparse
import contextlib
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
from puba_agents.recording import COLLECT_PUSH
from puba_env.ray_cluster import add_ray_arguments

ENVS = tuple(ENV_TASKS)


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


def release_rollouts(env_id: str, policy, model_path, episodes: int, seed: int,
                     noise: float) -> list:
    """The two MuJoCo rollouts of `collect_release`: the policy's own and the replay."""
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
    return [on_mj, replay]


def collect_release(env_id: str, policy, model_path, episodes: int, seed: int, noise: float,
                    split_rng: np.random.Generator) -> list:
    """True transitions of pushes of the studio's kind held and let go
    (`closed_loop.ReleasePush`, 150-step episodes, half from rest): half the episodes the
    policy on physics, exploring; half its actions on the learned model under the same push
    torques, replayed on physics with them (how the body answers what the policy does where
    the model has not let it recover)."""
    return [e for r in release_rollouts(env_id, policy, model_path, episodes, seed, noise)
            for e in rollouts_to_episodes(r, split_rng)]


def collect_parts(episodes: int, seed: int, noise: float, rest_share: float = 0.0,
                  release_share: float = 0.0) -> list[dict[str, Any]]:
    """`collect`'s rollouts as parts that depend on nothing but their own arguments, so that
    any process can run any of them (`run_collect_part`); in the order `collect` assigns
    their episodes' splits."""
    n_release = int(round(release_share * episodes))
    parts: list[dict[str, Any]] = []
    if n_release >= 2:
        parts.append(dict(kind="release", episodes=n_release, seed=seed + 50_000, noise=noise))
    episodes -= n_release
    half = episodes // 2
    parts.append(dict(kind="physics", episodes=half, seed=seed, noise=noise,
                      rest_share=rest_share))
    # The policy's sampled actions on the learned model are seeded by the collection's seed.
    parts.append(dict(kind="replay", episodes=episodes - half, seed=seed + half,
                      sampler_seed=seed))
    return parts


def run_collect_part(env_id: str, policy, model_path, part: dict[str, Any]) -> list:
    """The MuJoCo rollouts of one of `collect_parts`' parts."""
    from puba_agents.baselines import PolicyController
    from puba_agents.gap import NoisyPolicy, Replay, run
    n, seed = part["episodes"], part["seed"]
    if part["kind"] == "release":
        return release_rollouts(env_id, policy, model_path, n, seed, part["noise"])
    if part["kind"] == "physics":
        # The policy on physics, exploring and pushed.
        return [run(env_id, NoisyPolicy(policy, part["noise"], seed), n, seed=seed,
                    dynamics="mujoco", env_kwargs={"random_push": COLLECT_PUSH},
                    pool_split="train", rest_share=part["rest_share"])]
    # Its actions on the learned model, replayed on physics from the same starts.
    closed = run(env_id, PolicyController(policy, deterministic=False,
                                          seed=(part["sampler_seed"], 2)), n,
                 seed=seed, dynamics="learned", model_path=model_path,
                 env_kwargs={"random_push": COLLECT_PUSH}, pool_split="train")
    return [run(env_id, Replay(closed.actions), n, seed=seed, dynamics="mujoco",
                env_kwargs={"random_push": COLLECT_PUSH}, pool_split="train")]


def collect(env_id: str, policy, model_path, episodes: int, seed: int, noise: float,
            rest_share: float = 0.0, release_share: float = 0.0, ray=None) -> list:
    """True transitions where the policy drives the body (see the module docstring);
    `rest_share` of the policy's own episodes on physics start at rest (`gap.run`);
    `release_share` of the episodes are `collect_release`'s instead. `ray` (the module,
    connected): the rollouts run as Ray tasks, with the same episodes as here."""
    return collect_many([dict(env_id=env_id, policy=policy, model_path=model_path,
                              episodes=episodes, seed=seed, noise=noise,
                              rest_share=rest_share, release_share=release_share)], ray)[0]


def collect_many(jobs: list[dict[str, Any]], ray=None) -> list[list]:
    """`collect(**job)` for each job, their rollouts run one after the other here or, with
    `ray`, all at once as Ray tasks (one CPU each). The episodes are the same either way:
    every rollout is seeded by its own arguments, and the splits are drawn here, in
    `collect`'s order."""
    tasks = []  # (job index, env id, policy, model, part)
    for j, job in enumerate(jobs):
        for part in collect_parts(job["episodes"], job["seed"], job["noise"],
                                  job.get("rest_share", 0.0), job.get("release_share", 0.0)):
            tasks.append((j, job["env_id"], job["policy"], job["model_path"], part))
    if ray is None:
        results = [run_collect_part(e, pol, m, part) for _, e, pol, m, part in tasks]
    else:
        results = _ray_collect(ray, tasks)
    out: list[list] = []
    for j, job in enumerate(jobs):
        got = {t[4]["kind"]: r for t, r in zip(tasks, results) if t[0] == j}
        rng = np.random.default_rng([job["seed"], 7])
        # The release episodes draw their splits first, and come last.
        released = [e for r in got.get("release", []) for e in rollouts_to_episodes(r, rng)]
        eps = rollouts_to_episodes(got["physics"][0], rng) \
            + rollouts_to_episodes(got["replay"][0], rng)
        out.append(eps + released)
    return out


def _ray_collect(ray, tasks: list[tuple]) -> list:
    """`run_collect_part` of every task on Ray; the results in the tasks' order."""
    from tqdm import tqdm

    from puba_env.ray_cluster import unwrap
    remote = ray.remote(num_cpus=1, max_retries=0)(_collect_part_task)
    shared: dict[int, Any] = {}  # each policy goes to the object store once
    refs = []
    for _, env_id, policy, model, part in tasks:
        if id(policy) not in shared:
            shared[id(policy)] = ray.put(policy)
        refs.append(remote.remote(env_id, shared[id(policy)], model, part))
    try:
        with tqdm(total=len(refs), desc="rollouts on Ray", unit="part", mininterval=1.0) as bar:
            left = list(refs)
            while left:
                ready, left = ray.wait(left, num_returns=1)
                bar.update(len(ready))
        return [ray.get(r) for r in refs]
    except Exception as exc:
        raise unwrap(exc) from None
    finally:
        for r in refs:
            ray.cancel(r, force=True)


def _collect_part_task(env_id: str, policy, model_path, part: dict[str, Any]) -> list:
    """A Ray task: one part, torch on the task's one CPU."""
    import torch
    torch.set_num_threads(1)
    return run_collect_part(env_id, policy, model_path, part)


def collect_round(rdir: Path, k: int, policies: dict[str, Path], model: Path, episodes: int,
                  seed: int, noise: float, rest_share: float = 0.0,
                  release_share: float = 0.0, ray=None) -> dict[str, int]:
    """Round `k`'s collection: both policies' rollouts (`collect`) written to
    `rdir/policy_<env id>.npz`; returns the frames per env id. `ray`: on Ray, the rollouts
    of both envs at once (the same files' data as here)."""
    from puba_env.agent import ProxyAgent
    from puba_env.datagen.pipeline import episodes_to_arrays
    from puba_env.dataset import write_npz_atomic
    jobs = [dict(env_id=env_id, policy=_load_policy(policies[env_id], env_id),
                 model_path=str(model), episodes=episodes, seed=seed + 100_000 * k + 10_000 * j,
                 noise=noise, rest_share=rest_share, release_share=release_share)
            for j, env_id in enumerate(ENVS)]
    agent = ProxyAgent()
    info = {}
    for j, (env_id, eps) in enumerate(zip(ENVS, collect_many(jobs, ray))):
        arrays = episodes_to_arrays(agent, eps, first_id=(1000 + 10 * k + j) * 1_000_000)
        write_npz_atomic(rdir / f"policy_{env_id}.npz", **arrays)
        info[env_id] = int(arrays["episode"].shape[0])
    return info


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
               log: Callable[[str], None] = _log, ray: bool = False,
               address: str | None = None) -> list[dict[str, Any]]:
    """Run (or resume) `rounds` rounds; returns the per-round reports.

    `policy_steps`: PPO steps added per round, for both policies or per env id; with 0 a
    policy is kept as it is (the round then refits only the model to it). `rest_share`: the
    share of the collected episodes on physics that start at rest, `release_share` the share
    that are pushes let go (`collect`). A joint-space `model` (`*.joint.npz`) is fine-tuned
    each round for `joint_epochs` on `joint_rollout`-step rollouts (`puba-dynamics
    joint-train --init`) at `dyn_lr`, instead of the 2D model's training for `dyn_minutes`.
    `ray=True` collects each round's rollouts as Ray tasks on the cluster at `address`
    (`puba_env.ray_cluster.cluster`; None: a local one), the same data as without it.
    """
    if address is not None and not ray:
        raise ValueError("address is the Ray cluster of ray=True")
    with contextlib.ExitStack() as stack:
        joined: list = []

        def ray_module():
            """Ray, joined when a round first collects (a rerun of finished rounds, or one
            refused at the start, never waits for a cluster)."""
            if not joined:
                from puba_env.ray_cluster import cluster
                joined.append(stack.enter_context(cluster(address,
                                                          what="puba-aggregate --ray")))
            return joined[0]
        if ray:
            from puba_env.ray_cluster import require_ray
            require_ray("puba-aggregate --ray")  # before any work
        return _run_rounds(data, out, rounds, model, policies, episodes, noise, dyn_minutes,
                           dyn_lr, policy_steps, report_episodes, seed, dyn_epochs,
                           focus_share, rest_share, release_share, joint_epochs,
                           joint_rollout, log, ray_module if ray else None)


def _run_rounds(data, out, rounds, model, policies, episodes, noise, dyn_minutes, dyn_lr,
                policy_steps, report_episodes, seed, dyn_epochs, focus_share, rest_share,
                release_share, joint_epochs, joint_rollout, log, ray_module
                ) -> list[dict[str, Any]]:
    from puba_agents.gap import format_report, gap_report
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
            info = collect_round(rdir, k, cur_pol, cur_model, episodes, seed, noise,
                                 rest_share, release_share,
                                 ray_module() if ray_module is not None else None)
            _mark(rdir / "collect.done.json", {"frames": info, "seconds": time.time() - t0,
                                                "ray": ray_module is not None})
            log(f"round {k}: collected {info} frames in {time.time() - t0:.0f} s"
                + (" on Ray" if ray_module is not None else ""))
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
    from puba_env.ray_cluster import RayMissingError
    ap = argparse.ArgumentParser(prog="puba-aggregate", allow_abbrev=False, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="the base dataset (puba-data generate)")
    ap.add_argument("-o", "--out", required=True, help="folder for the rounds")
    ap.add_argument("--rounds", type=int, default=2, help="rounds to make (default 2)")
    ap.add_argument("--model-path", required=True, metavar="FILE",
                    help="the starting dynamics model file (a 2D checkpoint or a *.joint.npz)")
    ap.add_argument("--reach", required=True, help="starting Reach policy (puba-train run; "
                                                   "'pretrained' with --policy-steps 0)")
    ap.add_argument("--track", required=True, help="starting Track policy (puba-train run; "
                                                   "'pretrained' with --policy-steps 0)")
    ap.add_argument("--episodes", type=int, default=4000,
                    help="episodes collected per policy per round (default 4000)")
    ap.add_argument("--noise", type=float, default=0.15, help="exploration noise, in action units (default 0.15)")
    ap.add_argument("--dyn-minutes", type=float, default=10.0,
                    help="wall-clock minutes of the model's fine-tuning per round (default 10)")
    ap.add_argument("--dyn-lr", type=float, default=5e-4,
                    help="learning rate of the model's fine-tuning (default 5e-4; 2e-4 suits "
                         "joint-space models)")
    ap.add_argument("--joint-epochs", type=int, default=4,
                    help="joint-space model (*.joint.npz): rollout fine-tune epochs per round (default 4)")
    ap.add_argument("--joint-rollout", type=int, default=10,
                    help="joint-space model: steps of each rollout of its fine-tune (default 10)")
    ap.add_argument("--focus-share", type=float, default=0.4,
                    help="share in [0, 1) of each dynamics epoch drawn from the policy rollouts "
                         "(default 0.4)")
    ap.add_argument("--policy-steps", type=float, default=1_000_000,
                    help="PPO steps added to each policy per round (0: keep the policies, "
                         "refit only the model to them)")
    ap.add_argument("--reach-steps", type=float, default=None,
                    help="steps for the Reach policy instead (it trains about twice as fast as "
                         "Track, so more steps fill the time Track takes)")
    ap.add_argument("--track-steps", type=float, default=None,
                    help="steps for the Track policy instead (default: --policy-steps)")
    ap.add_argument("--rest-share", type=float, default=0.0,
                    help="share of the episodes collected on physics that start at rest, as "
                         "a photo or the studio starts a person (half of Reach's holding the "
                         "wrists still)")
    ap.add_argument("--release-share", type=float, default=0.0,
                    help="share of the episodes collected that are pushes of the studio's "
                         "kind held and let go, 150 steps each (closed_loop.ReleasePush)")
    ap.add_argument("--report-episodes", type=int, default=200,
                    help="episodes of each gap measurement in rounds.md (default 200)")
    ap.add_argument("--seed", type=int, default=0,
                    help="seed of the rollouts and of the training (default 0)")
    add_ray_arguments(ap, "collect each round's MuJoCo rollouts as Ray tasks (the ray extra), "
                          "both policies' at once; the same data as without it")
    args = ap.parse_args(argv)
    if args.address is not None and not args.ray:
        print("puba-aggregate: error: --address names the Ray cluster of --ray; add --ray",
              file=sys.stderr)
        return 2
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
        run_rounds(args.data, args.out, args.rounds, args.model_path,
                   dict(zip(ENVS, (Path(args.reach), Path(args.track)))),
                   episodes=args.episodes, noise=args.noise, dyn_minutes=args.dyn_minutes,
                   dyn_lr=args.dyn_lr,
                   policy_steps=dict(zip(ENVS, (int(args.reach_steps), int(args.track_steps)))),
                   focus_share=args.focus_share, rest_share=args.rest_share,
                   release_share=args.release_share, report_episodes=args.report_episodes,
                   seed=args.seed, joint_epochs=args.joint_epochs,
                   joint_rollout=args.joint_rollout, ray=args.ray, address=args.address)
    except (FileNotFoundError, ValueError, ConnectionError, RayMissingError) as exc:
        print(f"puba-aggregate: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
