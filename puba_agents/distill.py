"""`puba-distill`: a policy that sees only the 2D state, taught by a 3D controller (DAgger).

PPO on the learned model, or even on MuJoCo physics, tracks far worse than the paper's
"3D simulation" baseline (IK reference + PD control, `puba_agents.baselines.Sim3DBaseline`),
which knows the body's joint angles. On MuJoCo the envs know them too, so that controller
can teach: DAgger (Ross et al., 2011) rolls out a mixture of teacher and student on
physics, labels every state the student visits with the teacher's action, and fits the
student to all labels so far. The student has the PPO policy's architecture and
observation, so the result is an ordinary PUBA policy: it exports like one, and `puba-train
--resume` or `puba-aggregate` can fine-tune it.

The teacher acts from the true joint state, and from nothing the student cannot also see
(the state and the targets, never the step count or a plan made at the start), so that its
labels are a function the student can learn. For Track it solves, every step and from the
current pose, the 2D IK of the farthest wrist targets the observation previews (6 steps
ahead) with the wrist depths held, and a PD controller pulls toward that pose: 2.6 px on 64
test episodes on MuJoCo. (The baseline's plan, made once from the start, tracks to 5.0 px
but taught a student that tracked to 9.7 px; a teacher that aimed at the next target with
the velocity of the one after as feed forward tracked to 2.1 px, but its labels were too
jittery to learn: 11.2 px.)
For Reach it solves the pose with the wrists at the targets once per episode (it depends on
the targets far more than on the start) and approaches it with a softer, critically damped
PD. (`--reach-plan step` re-solves it every step from the current pose, as for Track; on
200 test episodes its student reached 79 % on MuJoCo against the plan-once student's 83 %,
and a stiffer PD at omega 16, which reaches more precisely itself, taught a student of
69 % in 2 iterations.) The controller compensates gravity and the joint springs; its
torques, divided by the torque limits and clipped, are the labels. The students' rollouts
keep the env's training conditions, random pushes included.

Each iteration leaves `iter_K.npz` (observations, labels) and `iter_K.done.json` (scores)
in OUT; a rerun continues after the last finished iteration.

    puba-distill --env Puba-Track-v0 --out runs/distill/track --iterations 5 --episodes 512
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from puba_agents.gap import ENV_TASKS
from puba_env.envs.tasks import PREVIEW

#: Teacher PD natural frequencies (rad/s). For Track the baseline's 24 saturates about a
#: fifth of its torques; at 16 the teacher below saturates 0.4 % and tracks to 2.6 px (64
#: test episodes). For Reach, 8 settles on the targets within the 50 steps without saturating.
TEACHER_OMEGA = {"track": 16.0, "reach": 8.0}
#: Track: the teacher aims at the farthest target the observation previews (steps ahead).
LOOKAHEAD = PREVIEW + 1
#: How the Reach teacher finds its goal pose: every step from the current pose, or once per
#: episode from the start pose.
REACH_PLANS = ("step", "once")


class Teacher:
    """IK + PD control on the MuJoCo backend's true joint state (`act(obs, core)`).

    Track: every step, the pose that puts the wrists on the target `LOOKAHEAD` steps ahead is
    solved from the current pose, with the current wrist depths held, and the PD pulls toward
    it (aiming ahead makes up for the PD's lag). Reach: the pose with the wrists at the
    targets is solved once per episode (at core.t == 0) and approached by a critically damped
    PD; `reach_plan="step"` re-solves it every step from the current pose instead, as Track
    does (a teacher that is a function of what the student sees, but its students did no
    better: 79 % against 83 % on MuJoCo).
    """

    def __init__(self, task: str, omega: float | None = None, reach_plan: str = "once") -> None:
        from puba_agents.baselines import Sim3DBaseline
        if task not in TEACHER_OMEGA:
            raise ValueError(f"task must be one of {sorted(TEACHER_OMEGA)}, got {task!r}")
        if reach_plan not in REACH_PLANS:
            raise ValueError(f"reach_plan must be one of {REACH_PLANS}, got {reach_plan!r}")
        self.task = task
        self.reach_plan = reach_plan
        self.omega = float(TEACHER_OMEGA[task] if omega is None else omega)
        self.base = Sim3DBaseline(omega=self.omega)
        self.ref: np.ndarray | None = None
        self.name = "teacher"

    def _step_reference(self, core, goal_px: np.ndarray) -> np.ndarray:
        """Joint angles (N, nq) that put the wrists on goal_px (N, 2, 2), solved from the
        current pose."""
        from puba_env.pool import WRISTS
        b, a = self.base, self.base.agent
        w = list(WRISTS)
        q, kp = core.backend.qpos, core.x
        q_ref = np.empty_like(q)
        for i in range(q.shape[0]):
            depth = np.full(kp.shape[1], np.nan)
            depth[w] = a.camera.depth(a.landmarks(q[i])[w])
            goal = kp[i].copy()
            goal[w] = goal_px[i]
            q_ref[i] = b.ik.solve_2d(goal, q_init=q[i], q_prior=q[i], weights=b.weights,
                                     depths=depth, restarts=0).qpos
        return q_ref

    def act(self, obs: np.ndarray, core) -> np.ndarray:
        from puba_agents.evaluate import _all_targets
        if core.backend.name != "mujoco":
            raise ValueError("the teacher needs the joint state: run it with dynamics='mujoco'")
        q, v = core.backend.qpos, core.backend.qvel
        if self.task == "track":
            n = np.arange(q.shape[0])
            q_ref = self._step_reference(core, core._target_points()[n, core.t + LOOKAHEAD])
        elif self.reach_plan == "step":
            q_ref = self._step_reference(core, _all_targets(core)[:, 1])
        else:
            if self.ref is None or np.any(core.t == 0):
                self.ref = self.base.reference(q.copy(), _all_targets(core)[:, :2])[:, 1]
            q_ref = self.ref
        tau = self.base._pd(q, v, q_ref)
        return np.clip(tau / core.torque_limit, -1.0, 1.0).astype(np.float32)

    def close(self) -> None:
        self.base.close()


class DAggerMixer:
    """Acts as the teacher with probability `beta` per env and step, else as the student
    (plus Gaussian `noise`); records every observation with the teacher's label."""

    def __init__(self, teacher: Teacher, student, beta: float, noise: float, seed: int) -> None:
        self.teacher, self.student = teacher, student
        self.beta, self.noise = float(beta), float(noise)
        self.rng = np.random.default_rng(seed)
        self.obs: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.name = "dagger"

    def act(self, obs: np.ndarray, core) -> np.ndarray:
        label = self.teacher.act(obs, core)
        self.obs.append(np.asarray(obs, dtype=np.float32).copy())
        self.labels.append(label)
        a = label.astype(np.float64)
        if self.student is not None and self.beta < 1.0:
            own = np.asarray(self.student.predict(obs, deterministic=True)[0], dtype=np.float64)
            use_own = self.rng.random(a.shape[0]) >= self.beta
            a[use_own] = own[use_own]
        if self.noise > 0:
            a = a + self.noise * self.rng.normal(0.0, 1.0, a.shape)
        return np.clip(a, -1.0, 1.0).astype(np.float32)


def new_student(env_id: str, config: str | Path | None = None,
                net_arch: list[int] | None = None, members: int = 1):
    """An untrained PPO model with the config's hyperparameters and architecture (or hidden
    layers `net_arch` for actor and critic), on the config's number of envs (MuJoCo; one
    batched core), as `puba-train` would make it. With `members` K > 1 the actor's layers
    are K times as wide, to hold K members side by side (`fit_student`)."""
    from stable_baselines3 import PPO
    from puba_agents.config import load_config
    from puba_agents.train import make_venv
    spec = load_config(config, env_id)
    venv = make_venv(env_id, spec.n_envs, 0, {**spec.env_kwargs, "dynamics": "mujoco"})
    kwargs = dict(spec.policy_kwargs or {})
    if net_arch is not None:
        kwargs["net_arch"] = dict(pi=list(net_arch), vf=list(net_arch))
    if members < 1:
        raise ValueError(f"members must be >= 1, got {members}")
    if members > 1:
        arch = kwargs.get("net_arch") or dict(pi=[64, 64], vf=[64, 64])
        if not isinstance(arch, dict):
            arch = dict(pi=list(arch), vf=list(arch))
        kwargs["net_arch"] = dict(pi=[members * w for w in arch["pi"]], vf=list(arch["vf"]))
    model = PPO(spec.policy, venv, seed=0, device="cpu", policy_kwargs=kwargs,
                **spec.ppo_kwargs)
    return model, venv


class Members:
    """K actor MLPs held side by side in one SB3 policy: each hidden layer of the policy is
    block-diagonal (member k owns block k) and the action layer averages the members. A
    policy so built is an ordinary MLP policy (exports, loads and fine-tunes like any), and
    computes exactly the mean of its members' actions.

    Averaging students is what this is for: a student's closed loop inherits its own
    imitation errors, and those of students fitted from different initialisations and batch
    orders largely cancel (Track: the mean of four students refitted to the same labels
    tracks to 6.1 px on MuJoCo where each alone tracks to 7.9-8.4 px)."""

    def __init__(self, policy, k: int) -> None:
        import torch
        from torch import nn
        layers = [m for m in policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
        acts = [m for m in policy.mlp_extractor.policy_net if not isinstance(m, nn.Linear)]
        if len(acts) != len(layers) or any(w.out_features % k for w in layers):
            raise ValueError(f"the actor's layers ({[w.out_features for w in layers]}) do not "
                             f"split into {k} members")
        self.k = int(k)
        self.layers, self.act = layers + [policy.action_net], type(acts[0])()
        self.params: list[tuple[torch.Tensor, torch.Tensor]] = []
        for i, lin in enumerate(self.layers):
            W, b = lin.weight.detach(), lin.bias.detach()
            if i == 0:
                Wk = W.reshape(k, -1, W.shape[1])
            elif i < len(layers):
                o, n = W.shape[0] // k, W.shape[1] // k
                Wk = torch.stack([W[j * o:(j + 1) * o, j * n:(j + 1) * n] for j in range(k)])
            else:  # the action layer: the mean over members
                Wk = k * W.reshape(W.shape[0], k, -1).transpose(0, 1)
            bk = b.reshape(k, -1) if i < len(layers) else b.expand(k, -1)
            self.params.append((Wk.clone().requires_grad_(True),
                                bk.clone().requires_grad_(True)))

    def parameters(self) -> list:
        return [t for pair in self.params for t in pair]

    def forward(self, X):
        """Each member's action mean (K, B, A) for inputs X (K, B, obs)."""
        h = X
        for i, (W, b) in enumerate(self.params):
            h = h @ W.transpose(1, 2) + b[:, None]
            if i < len(self.params) - 1:
                h = self.act(h)
        return h

    def write(self) -> None:
        """The members into the policy's layers (block-diagonal, averaging read-out)."""
        import torch
        k, last = self.k, len(self.params) - 1
        with torch.no_grad():
            for i, (lin, (W, b)) in enumerate(zip(self.layers, self.params)):
                if i == 0:
                    lin.weight.copy_(W.reshape(-1, W.shape[2]))
                elif i < last:
                    lin.weight.copy_(torch.block_diag(*W))
                else:
                    lin.weight.copy_(W.transpose(0, 1).reshape(W.shape[1], -1) / k)
                lin.bias.copy_(b.reshape(-1) if i < last else b.mean(0))


def fit_student(policy, obs: np.ndarray, labels: np.ndarray, mean: np.ndarray,
                var: np.ndarray, epochs: int, lr: float, batch: int, seed: int,
                members: int = 1) -> float:
    """Regress the policy's action mean on the labels (MSE), then set its log-std to the
    log of the remaining error per DoF; returns the last epoch's mean loss of the members.

    The policy holds `members` students side by side (`Members`), each fitted on its own
    batch order; the learning rate decays to 0 along a cosine, so that the fit ends at a
    minimum rather than at wherever the last steps of a constant rate left it (Track: 7.3
    against 8.2 px on MuJoCo for the same labels and seed)."""
    import math

    import torch
    from puba_agents.policy import NormalizedPolicy
    g = torch.Generator().manual_seed(int(seed))
    X = torch.as_tensor(NormalizedPolicy(policy, mean, var).normalize(obs))
    Y = torch.as_tensor(labels, dtype=torch.float32)
    net = Members(policy, members)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    steps = max(1, int(epochs) * math.ceil(X.shape[0] / batch))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.5 * (1.0 + math.cos(math.pi * min(i, steps) / steps)))
    last = float("nan")
    for _ in range(int(epochs)):
        perm = torch.stack([torch.randperm(X.shape[0], generator=g) for _ in range(members)])
        total, n = 0.0, 0
        for i in range(0, X.shape[0], batch):
            idx = perm[:, i:i + batch]
            loss = torch.mean((net.forward(X[idx]) - Y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * idx.shape[1]
            n += idx.shape[1]
        last = total / max(n, 1)
    net.write()
    policy.set_training_mode(False)
    # PPO's exploration (and puba-aggregate's stochastic rollouts) start from the student's
    # own imitation error per DoF rather than the untrained policy's std.
    with torch.no_grad():
        mu = policy.get_distribution(X).distribution.mean
        rmse = torch.sqrt(torch.mean((mu.clamp(-1, 1) - Y) ** 2, dim=0))
        policy.log_std.copy_(torch.log(rmse.clamp(0.05, 0.37)))
    return last


def save_student(model, venv, mean: np.ndarray, var: np.ndarray, count: int, env_id: str,
                 out: Path) -> None:
    """`model.zip` + `vecnormalize.pkl` (resumable by PPO) and the pickle-free
    `policy.pt` + `obs_stats.npz`, like a `puba-train` run folder."""
    from stable_baselines3.common.vec_env import VecNormalize
    from puba_agents.policy import NormalizedPolicy
    out.mkdir(parents=True, exist_ok=True)
    vn = VecNormalize(venv, training=True, norm_obs=True, norm_reward=True,
                      gamma=float(model.gamma))
    vn.obs_rms.mean, vn.obs_rms.var, vn.obs_rms.count = mean.copy(), var.copy(), float(count)
    for name, save in (("model.zip", model.save), ("vecnormalize.pkl", vn.save)):
        tmp = out / f".{name}.tmp"
        save(str(tmp))
        # SB3 appends ".zip" to a path without it.
        written = tmp if tmp.exists() else tmp.with_name(tmp.name + ".zip")
        os.replace(written, out / name)
    safe = NormalizedPolicy(model.policy, mean, var, env_id=env_id)
    safe.save(out)


def score(env_id: str, policy, episodes: int, seed: int, model_path=None
          ) -> dict[str, dict[str, float]]:
    """The student's task scores on both backends (test split)."""
    from puba_agents.baselines import PolicyController
    from puba_agents.gap import _task_scores, run
    return {dyn: _task_scores(run(env_id, PolicyController(policy), episodes, seed=seed,
                                  dynamics=dyn, model_path=model_path))
            for dyn in ("mujoco", "learned")}


def distill(env_id: str, out: str | Path, iterations: int = 6, episodes: int = 512,
            beta_decay: float = 0.5, noise: float = 0.1, epochs: int = 60, lr: float = 1e-3,
            batch: int = 1024, eval_episodes: int = 200, seed: int = 0,
            omega: float | None = None, reach_plan: str = "once",
            model_path: str | Path | None = None, config: str | Path | None = None,
            net_arch: list[int] | None = None, env_overrides: dict[str, Any] | None = None,
            rest_share: float = 0.0, raised_share: float = 0.0, members: int = 1,
            command: str | None = None, log: Callable[[str], None] = print
            ) -> list[dict[str, Any]]:
    """Run (or continue) `iterations` DAgger iterations; returns each one's record.

    The rollouts run under the config's env arguments updated by `env_overrides` (e.g.
    random pushes for Reach, whose config has none, so that the student learns to recover).

    Iteration k acts as the teacher with probability beta_decay**k (iteration 0: the teacher
    alone, with exploration `noise`); later iterations add the noise to the mixture too.
    `rest_share` of each iteration's episodes start at rest, half of Reach's holding the
    wrists where they are (`puba_agents.gap.run`), as the studio's idle person does;
    `raised_share` of Reach's reach overhead (targets from the pool's raised ones,
    `puba_agents.gap.raised_targets`), a tenth of the pool's, which the teacher reaches
    and its students failed.
    """
    import torch
    from puba_agents.config import load_config
    from puba_agents.gap import run
    from puba_agents.policy import NormalizedPolicy
    from puba_env.dataset import write_json_atomic, write_npz_atomic
    if env_id not in ENV_TASKS:
        raise ValueError(f"unknown PUBA env id {env_id!r}; known: {', '.join(ENV_TASKS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_num_threads(1)  # the MuJoCo rollouts and IK dominate; one core per run
    spec = load_config(config, env_id)
    rollout_kwargs = {**spec.env_kwargs, **(env_overrides or {})}
    model, venv = new_student(env_id, config, net_arch, members)
    records: list[dict[str, Any]] = []
    obs_all: list[np.ndarray] = []
    lab_all: list[np.ndarray] = []
    student = None
    teacher = Teacher(ENV_TASKS[env_id], omega=omega, reach_plan=reach_plan)

    def fit(k: int):
        """The student fitted to every label so far, saved; and its loss."""
        X, Y = np.concatenate(obs_all), np.concatenate(lab_all)
        mean, var = X.mean(0).astype(np.float64), X.var(0).astype(np.float64)
        loss = fit_student(model.policy, X, Y, mean, var, epochs, lr, batch, seed + k,
                           members=members)
        save_student(model, venv, mean, var, X.shape[0], env_id, out)
        return NormalizedPolicy(model.policy, mean, var, env_id=env_id), loss

    for k in range(iterations):
        marker = out / f"iter_{k}.done.json"
        data_file = out / f"iter_{k}.npz"
        if marker.exists() and data_file.exists():
            with np.load(data_file) as z:
                obs_all.append(z["obs"])
                lab_all.append(z["labels"])
            records.append(json.loads(marker.read_text()))
            log(f"iteration {k}: done before ({records[-1]['scores']})")
            continue
        if k > 0 and student is None:  # resuming: the last finished iteration's student
            if (out / "policy.pt").exists():
                saved = NormalizedPolicy.load_safe(out / "policy.pt", out / "obs_stats.npz",
                                                   env_id=env_id)
                model.policy.load_state_dict(saved.policy.state_dict())
                student = NormalizedPolicy(model.policy, saved.obs_mean, saved.obs_var,
                                           env_id=env_id)
            else:  # only the labels were kept (e.g. copied from another run)
                student, _ = fit(k - 1)
        t0 = time.time()
        beta = beta_decay ** k
        mixer = DAggerMixer(teacher, student, beta, noise, seed=seed + 1000 * k)
        roll = run(env_id, mixer, episodes, seed=seed + 100_000 + episodes * k,
                   dynamics="mujoco", env_kwargs=rollout_kwargs, pool_split="train",
                   rest_share=rest_share, raised_share=raised_share)
        alive = roll.alive[:, :-1].T.reshape(-1)  # the recorded steps are time-major
        obs = np.concatenate(mixer.obs)[alive]
        labels = np.concatenate(mixer.labels)[alive]
        write_npz_atomic(data_file, obs=obs, labels=labels)
        obs_all.append(obs)
        lab_all.append(labels)
        collect_s = time.time() - t0
        student, loss = fit(k)
        scores = score(env_id, student, eval_episodes, seed=10_000, model_path=model_path)
        rec = {"iteration": k, "beta": beta, "samples": int(sum(map(len, obs_all))),
               "loss": loss, "rest_share": rest_share, "raised_share": raised_share,
               "teacher_saturation": float(np.mean(np.abs(labels) >= 0.999)),
               "scores": scores, "collect_seconds": collect_s,
               "seconds": time.time() - t0}
        write_json_atomic(marker, rec)
        records.append(rec)
        log(f"iteration {k}: beta {beta:.3f}, {rec['samples']} labels, loss {loss:.4f}, "
            f"scores {scores}, {rec['seconds']:.0f} s")
    if records and not (out / "policy.pt").exists():
        # Every iteration's labels are there but no student (they were copied from another
        # run, e.g. to fit them with other --members or --epochs): fit and score one.
        t0 = time.time()
        student, loss = fit(len(records) - 1)
        scores = score(env_id, student, eval_episodes, seed=10_000, model_path=model_path)
        rec = {**records[-1], "samples": int(sum(map(len, obs_all))), "loss": loss,
               "scores": scores, "refit": True,
               "refit_seconds": time.time() - t0}
        write_json_atomic(out / f"iter_{len(records) - 1}.done.json", rec)
        records[-1] = rec
        log(f"refitted on the {rec['samples']} labels of {len(records)} iterations: loss "
            f"{loss:.4f}, scores {scores}, {rec['refit_seconds']:.0f} s")
    teacher.close()
    venv.close()
    # What puba-export-policy records in the shipped policies' info.json.
    summary = {"env_id": env_id, "method": "puba-distill: DAgger from the IK + PD teacher on "
               "MuJoCo physics", "command": command, "seed": seed,
               "teacher_omega": teacher.omega, "net_arch": net_arch, "members": members,
               "env_overrides": env_overrides or {}, "rest_share": rest_share,
               "raised_share": raised_share,
               **({"reach_plan": reach_plan} if teacher.task == "reach" else {}),
               "samples": records[-1]["samples"] if records else 0,
               "seconds": float(sum(r["seconds"] + r.get("refit_seconds", 0.0)
                                    for r in records)),
               "iterations": [{k: r[k] for k in ("iteration", "beta", "samples", "loss",
                                                  "rest_share", "raised_share", "scores",
                                                  "seconds", "refit", "refit_seconds")
                               if k in r} for r in records]}
    write_json_atomic(out / "train_summary.json", summary)
    log(f"student: {(out / 'policy.pt').resolve()} (and model.zip for PPO fine-tuning)")
    return records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="puba-distill", allow_abbrev=False, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, choices=sorted(ENV_TASKS),
                    help="the env id whose teacher the student learns from")
    ap.add_argument("-o", "--out", required=True, help="folder for the iterations and the student")
    ap.add_argument("--iterations", type=int, default=6, help="DAgger iterations (default 6)")
    ap.add_argument("--episodes", type=int, default=512, help="episodes per iteration (default 512)")
    ap.add_argument("--beta-decay", type=float, default=0.5,
                    help="iteration k acts as the teacher with probability beta_decay**k")
    ap.add_argument("--noise", type=float, default=0.1, help="exploration noise, in action units (default 0.1)")
    ap.add_argument("--epochs", type=int, default=60, help="student epochs per iteration (default 60)")
    ap.add_argument("--net-arch", default=None, metavar="W,W,...",
                    help="hidden layers of the student's actor and critic (default: the PPO "
                         "config's)")
    ap.add_argument("--members", type=int, default=1,
                    help="students fitted side by side in one policy, which acts as their "
                         "mean (its actor's layers are this many times --net-arch)")
    ap.add_argument("--lr", type=float, default=1e-3, help="the student's Adam learning rate (default 1e-3)")
    ap.add_argument("--omega", type=float, default=None,
                    help="teacher PD natural frequency (rad/s); default "
                         + ", ".join(f"{k} {v:g}" for k, v in TEACHER_OMEGA.items()))
    ap.add_argument("--reach-plan", choices=REACH_PLANS, default="once",
                    help="Reach teacher: solve the goal pose once per episode from the start "
                         "(once) or every step from the current pose (step)")
    ap.add_argument("--eval-episodes", type=int, default=200,
                    help="episodes of the student's final scoring (default 200)")
    ap.add_argument("--model-path", default=None, metavar="FILE",
                    help="dynamics model the student is also scored on (default: shipped)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the rollouts and the student (default 0)")
    ap.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE",
                    help="env argument for the rollouts (YAML value), e.g. "
                         "'random_push={prob: 0.5, magnitude: [75, 225]}'")
    ap.add_argument("--rest-share", type=float, default=0.0,
                    help="share of each iteration's episodes that start at rest (half of "
                         "Reach's holding the wrists where they are)")
    ap.add_argument("--raised-share", type=float, default=0.0,
                    help="Reach: share of each iteration's episodes whose targets raise a "
                         "wrist more than 40 px above its shoulder (overhead reaches)")
    args = ap.parse_args(argv)
    for name in ("iterations", "episodes", "epochs", "eval_episodes", "members"):
        if getattr(args, name) < 1:
            print(f"puba-distill: error: --{name.replace('_', '-')} must be >= 1",
                  file=sys.stderr)
            return 2
    for name, lo, hi in (("beta_decay", 0.0, 1.0), ("noise", 0.0, 1.0), ("lr", 1e-8, 1.0),
                         ("omega", 1e-3, 1e3), ("rest_share", 0.0, 1.0),
                         ("raised_share", 0.0, 1.0)):
        v = getattr(args, name)
        if v is None:
            continue
        if not (np.isfinite(v) and lo <= v <= hi):
            print(f"puba-distill: error: --{name.replace('_', '-')} must lie in [{lo:g}, "
                  f"{hi:g}], got {v}", file=sys.stderr)
            return 2
    net_arch = None
    if args.net_arch is not None:
        try:
            net_arch = [int(w) for w in args.net_arch.split(",")]
        except ValueError:
            net_arch = []
        if not net_arch or min(net_arch) < 1:
            print(f"puba-distill: error: --net-arch must be positive layer widths like "
                  f"256,256, got {args.net_arch!r}", file=sys.stderr)
            return 2
    try:
        from puba_agents.config import parse_env_kwargs
        overrides = parse_env_kwargs(args.env_kwarg)
        distill(args.env, args.out, iterations=args.iterations, episodes=args.episodes,
                beta_decay=args.beta_decay, noise=args.noise, epochs=args.epochs, lr=args.lr,
                eval_episodes=args.eval_episodes, seed=args.seed, omega=args.omega,
                reach_plan=args.reach_plan,
                model_path=args.model_path, net_arch=net_arch, env_overrides=overrides,
                rest_share=args.rest_share, raised_share=args.raised_share,
                members=args.members, command=" ".join(["puba-distill", *(argv if argv is not None
                                                    else sys.argv[1:])]))
    except (FileNotFoundError, ValueError) as exc:
        print(f"puba-distill: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
