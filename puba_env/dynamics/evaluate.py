"""The paper's ablation evaluation: per-step keypoint error of multi-step predictions.

Three setups on the held-out (test) episodes, windows of 50 steps drawn every 50 steps:

- synthetic: windows of the augmented "noise" source (perturbed mocap torques);
- mocap: windows of the "mocap" source (torques from inverse dynamics);
- idle: start from mocap states, apply zero torque; the ground truth is simulated from the
  dataset's (qpos, qvel) with `puba_env.simulation.Simulator` and projected with
  `ProxyAgent.keypoints`, while dx_0 is the dataset's.

For every model and setup: mean keypoint L2 error (px) and L1 error (|du| + |dv|, px) at steps
1..50, averaged over windows and all keypoints (the pelvis and hips, which never move, are
included as they are part of the state; `*_moving` averages leave them out). Results go to
`ablation.csv`, `ablation.json` and `ablation.png`.

`split="all"` evaluates on every episode. Where the dataset holds mocap clips with reports
(`puba-data generate --bvh/--h36m`), the mocap windows are also scored clip by clip; a clip
too short for one window is listed with the reason instead of a number.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from puba_env.agent import ProxyAgent
from puba_env.dataset import SPLITS, Dataset, load_dataset, write_json_atomic
from puba_env.dynamics.checkpoint import load_checkpoint
from puba_env.dynamics.config import is_joint_space_file
from puba_env.dynamics.joint_inference import JointSpaceModel
from puba_env.dynamics.model import DynamicsNet
from puba_env.simulation import Simulator
from puba_env.skeleton import FIXED_KEYPOINTS

SETUPS: tuple[str, ...] = ("synthetic", "mocap", "idle")
#: Splits `evaluate` accepts: the dataset's, and every episode at once.
EVAL_SPLITS: tuple[str, ...] = SPLITS + ("all",)


def _split_filter(split: str) -> str | None:
    if split not in EVAL_SPLITS:
        raise ValueError(f"split must be one of {', '.join(EVAL_SPLITS)}, got {split!r}")
    return None if split == "all" else split


@dataclass
class EvalWindows:
    """Ground truth of one setup: start states, torques and the true states 1..T."""

    x0: np.ndarray  # (N, K, 2)
    dx0: np.ndarray  # (N, K, 2)
    torque: np.ndarray  # (N, T, D)
    x: np.ndarray  # (N, T, K, 2)
    qpos0: np.ndarray | None = None  # (N, D) the start's 3D pose, for pose_input models
    qvel0: np.ndarray | None = None  # (N, D)


def _dataset_windows(ds: Dataset, starts: np.ndarray, steps: int) -> EvalWindows:
    rows = starts[:, None] + np.arange(steps + 1)
    kp = ds["keypoints"].astype(np.float64)
    return EvalWindows(x0=kp[starts], dx0=ds["dx"][starts].astype(np.float64),
                       torque=ds["action"][rows[:, :-1]], x=kp[rows[:, 1:]],
                       qpos0=ds["qpos"][starts].astype(np.float64),
                       qvel0=ds["qvel"][starts].astype(np.float64))


def setup_windows(ds: Dataset, setup: str, steps: int = 50, stride: int = 50,
                  split: str = "test", synthetic_sources: tuple[str, ...] = ("noise",),
                  agent: ProxyAgent | None = None) -> EvalWindows:
    """Ground-truth windows of one evaluation setup (may hold zero windows)."""
    split = _split_filter(split)
    if setup == "synthetic":
        return _dataset_windows(ds, ds.window_starts(steps, split, synthetic_sources, stride),
                                steps)
    starts = ds.window_starts(steps, split, ("mocap",), stride)
    if setup == "mocap":
        return _dataset_windows(ds, starts, steps)
    if setup != "idle":
        raise ValueError(f"unknown setup {setup!r}; known: {SETUPS}")
    agent = agent or ProxyAgent()
    D = agent.num_dofs
    kp = ds["keypoints"].astype(np.float64)
    if len(starts) == 0:
        return EvalWindows(np.zeros((0,) + kp.shape[1:]), np.zeros((0,) + kp.shape[1:]),
                           np.zeros((0, steps, D)), np.zeros((0, steps) + kp.shape[1:]),
                           np.zeros((0, D)), np.zeros((0, D)))
    sim = Simulator(agent)
    try:
        torque = np.zeros((len(starts), steps, D))
        qs, _ = sim.simulate(ds["qpos"][starts], ds["qvel"][starts], torque)
    finally:
        sim.close()
    return EvalWindows(x0=kp[starts], dx0=ds["dx"][starts].astype(np.float64), torque=torque,
                       x=agent.keypoints(qs[:, 1:]), qpos0=ds["qpos"][starts].astype(np.float64),
                       qvel0=ds["qvel"][starts].astype(np.float64))


@torch.no_grad()
def predict(model: "DynamicsNet | JointSpaceModel", w: EvalWindows, batch: int = 1024
            ) -> np.ndarray:
    """Model rollouts (N, T, K, 2) px for the windows' start states and torques. A
    joint-space model starts from the windows' 3D states, its keypoints moved by the start's
    offset from the body's (~0: the data's keypoints are the body's), as the envs start it."""
    if isinstance(model, JointSpaceModel):
        if len(w.x0) == 0:
            return np.zeros_like(w.x)
        offset = w.x0 - model.keypoints(np.asarray(w.qpos0, dtype=np.float64))
        return model.rollout(w.qpos0, w.qvel0, w.torque) + offset[:, None]
    model.eval()
    outs = []
    for i in range(0, len(w.x0), batch):
        sl = slice(i, i + batch)
        t = lambda a: None if a is None else torch.as_tensor(a[sl], dtype=torch.float32)  # noqa: E731
        x, _ = model.rollout(t(w.x0), t(w.dx0), t(w.torque), t(w.qpos0), t(w.qvel0))
        outs.append(x.double().numpy())
    if not outs:
        return np.zeros_like(w.x)
    return np.concatenate(outs)


def errors(pred: np.ndarray, truth: np.ndarray) -> dict[str, Any]:
    """Per-step and mean L2 / L1 keypoint errors in pixels."""
    diff = pred - truth
    l2 = np.linalg.norm(diff, axis=-1)  # (N, T, K)
    l1 = np.abs(diff).sum(axis=-1)
    moving = [k for k in range(truth.shape[2]) if k not in FIXED_KEYPOINTS]
    per_l2 = l2.mean(axis=(0, 2))
    per_l1 = l1.mean(axis=(0, 2))
    return {
        "per_step_l2": per_l2.tolist(),
        "per_step_l1": per_l1.tolist(),
        "mean_l2": float(per_l2.mean()),
        "mean_l1": float(per_l1.mean()),
        "mean_l2_moving": float(l2[:, :, moving].mean()),
        "mean_l1_moving": float(l1[:, :, moving].mean()),
        "final_l2": float(per_l2[-1]),
    }


def load_model(path: str | Path) -> "DynamicsNet | JointSpaceModel":
    """A 2D model's torch module from its checkpoint, or a joint-space model (`*.joint.npz`)."""
    if is_joint_space_file(path):
        return JointSpaceModel(path)
    return load_checkpoint(path).model


def evaluate(models: dict[str, DynamicsNet | str | Path], data: str | Path,
             out: str | Path | None = None, steps: int = 50, stride: int = 50,
             split: str = "test", synthetic_sources: tuple[str, ...] = ("noise",),
             threads: int | None = 2, log=print) -> dict[str, Any]:
    """Evaluate named models (modules or checkpoint paths, joint-space models too) on the
    three setups.

    Returns the report dict; with `out` also writes ablation.csv / .json / .png there.
    """
    _split_filter(split)
    if threads:
        torch.set_num_threads(threads)
    ds = load_dataset(data)
    agent = ProxyAgent()
    nets: dict[str, DynamicsNet] = {}
    sources: dict[str, str] = {}
    for name, m in models.items():
        if isinstance(m, (str, Path)):
            nets[name] = load_model(m)
            sources[name] = str(m)
        else:
            nets[name] = m
            sources[name] = "<in memory>"
    report: dict[str, Any] = {"data": str(data), "split": split, "steps": steps,
                              "stride": stride, "synthetic_sources": list(synthetic_sources),
                              "models": sources, "setups": {}}
    for setup in SETUPS:
        w = setup_windows(ds, setup, steps, stride, split, synthetic_sources, agent)
        entry: dict[str, Any] = {"windows": int(len(w.x0)), "models": {}}
        if len(w.x0) == 0:
            log(f"{setup}: no {split} windows of {steps} steps; skipped")
        for name, net in nets.items():
            if len(w.x0) == 0:
                continue
            e = errors(predict(net, w), w.x)
            entry["models"][name] = e
            log(f"{setup:9s} {name:14s} n={len(w.x0):5d}  mean L2 {e['mean_l2']:7.3f} px  "
                f"mean L1 {e['mean_l1']:7.3f} px  step-{steps} L2 {e['final_l2']:7.3f} px")
        report["setups"][setup] = entry
    report["clips"] = clip_errors(ds, nets, steps, stride, split)
    if out is not None:
        write_report(report, Path(out))
    return report


def clip_errors(ds: Dataset, nets: dict[str, DynamicsNet], steps: int = 50, stride: int = 50,
                split: str = "all") -> list[dict[str, Any]]:
    """Per mocap clip (from the dataset's clip reports): its windows and each model's errors.

    A clip's windows are those of its own "mocap" episodes (the clip's motion with its
    inverse-dynamics torques) in the split; with a split other than "all", only the clips
    with frames in it are listed. A clip with no window says why in "note".
    """
    from puba_env.mocap.report import dataset_reports
    reports = dataset_reports(ds.root)
    if not reports:
        return []
    sel = _split_filter(split)
    starts = ds.window_starts(steps, sel, ("mocap",), stride)
    ep = ds["episode"]
    ep_start = ep[starts]
    rows = []
    for r in reports:
        row: dict[str, Any] = {"clip": r.name, "source": r.source, "frames": r.frames_kept,
                               "windows": 0, "models": {}, "note": ""}
        mine = np.isin(ep, r.episodes)
        if sel is not None and not np.any(mine & (ds["split"] == SPLITS.index(sel))):
            continue
        if r.skipped:
            row["note"] = f"skipped at generation: {r.skipped}"
        elif not mine.any():
            row["note"] = "no frames in the dataset"
        else:
            sub = starts[np.isin(ep_start, r.episodes)]
            row["windows"] = int(len(sub))
            if len(sub) == 0 and not row["note"]:
                longest = int(max(np.sum(ep == e) for e in r.episodes))
                row["note"] = (f"too short for one {steps}-step window: its longest piece has "
                               f"{longest} frames, {steps + 1} are needed")
            elif len(sub):
                w = _dataset_windows(ds, sub, steps)
                for name, net in nets.items():
                    e = errors(predict(net, w), w.x)
                    row["models"][name] = {"mean_l2": e["mean_l2"], "final_l2": e["final_l2"],
                                           "mean_l2_moving": e["mean_l2_moving"]}
        rows.append(row)
    return rows


def evaluate_bvh_dir(bvh_dir: str | Path, work: str | Path,
                     model: DynamicsNet | str | Path | None = None,
                     joint_map: dict[str, str] | None = None, steps: int = 50,
                     seed: int = 0, log=print) -> dict[str, Any]:
    """A dynamics model's errors on a folder of BVH clips, clip by clip.

    Exactly `puba-data generate --frames 0 --bvh DIR --out WORK` followed by
    `puba-dynamics eval --data WORK --split all` (default model: the shipped weights); the
    dataset in `work` is resumed if it is already there. Returns the evaluation report, whose
    "clips" entry holds each clip's `steps`-step mean L2 error (px) per model.
    """
    from puba_env.datagen.pipeline import GenerateConfig, generate
    from puba_env.dynamics.inference import default_weights_path
    from puba_env.mocap import bvh_files
    files = [str(p) for p in bvh_files(bvh_dir)]
    generate(work, GenerateConfig(frames=0, seed=seed, bvh_files=files, joint_map=joint_map),
             progress=False, log=log)
    report = evaluate({"gru": model if model is not None else default_weights_path()}, work,
                      steps=steps, stride=steps, split="all", log=log)
    log(clip_table(report))
    return report


def clip_table(report: dict[str, Any]) -> str:
    """Markdown table of `report["clips"]`: per clip, each model's mean and final L2 (px)."""
    rows = report.get("clips") or []
    names = list(dict.fromkeys(n for r in rows for n in r["models"])) or list(report["models"])
    steps = report["steps"]
    lines = [f"| clip | frames | {steps}-step windows | "
             + " | ".join(f"{n}: mean / step-{steps} L2 (px)" for n in names) + " | note |",
             "|---|---|---|" + "---|" * len(names) + "---|"]
    for r in rows:
        cells = []
        for n in names:
            e = r["models"].get(n)
            cells.append(f"{e['mean_l2']:.2f} / {e['final_l2']:.2f}" if e else "-")
        lines.append(f"| {r['clip']} | {r['frames']} | {r['windows']} | " + " | ".join(cells)
                     + f" | {r['note'] or '-'} |")
    return "\n".join(lines)


def write_report(report: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "ablation.json", report)
    cols: list[tuple[str, str, str]] = []
    for setup, entry in report["setups"].items():
        for name in entry["models"]:
            cols += [(setup, name, "l2"), (setup, name, "l1")]
    with open(out / "ablation.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["step"] + [f"{s}/{n}/{m}_px" for s, n, m in cols])
        for t in range(report["steps"]):
            wr.writerow([t + 1] + [f"{report['setups'][s]['models'][n][f'per_step_{m}'][t]:.5f}"
                                   for s, n, m in cols])
    plot_report(report, out / "ablation.png")


def summary_table(report: dict[str, Any]) -> str:
    """Markdown table: rows are models, columns setups, cells 'mean L2 / mean L1' px."""
    setups = [s for s in report["setups"] if report["setups"][s]["models"]]
    names = list(dict.fromkeys(n for s in setups for n in report["setups"][s]["models"]))
    lines = ["| model | " + " | ".join(f"{s} L2 / L1 (px)" for s in setups) + " |",
             "|---|" + "---|" * len(setups)]
    for n in names:
        cells = []
        for s in setups:
            e = report["setups"][s]["models"].get(n)
            cells.append(f"{e['mean_l2']:.2f} / {e['mean_l1']:.2f}" if e else "-")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


_COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14)]


def plot_report(report: dict[str, Any], path: Path) -> None:
    """One panel per setup, error vs step, one line per model (matplotlib, else OpenCV)."""
    setups = [s for s in report["setups"] if report["setups"][s]["models"]]
    if not setups:
        return
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        _plot_cv2(report, setups, path)
        return
    fig, axes = plt.subplots(1, len(setups), figsize=(4.5 * len(setups), 3.6), squeeze=False)
    for ax, s in zip(axes[0], setups):
        for i, (n, e) in enumerate(report["setups"][s]["models"].items()):
            rgb = tuple(c / 255 for c in _COLOURS[i % len(_COLOURS)])
            ax.plot(range(1, len(e["per_step_l2"]) + 1), e["per_step_l2"], label=n, color=rgb)
        ax.set_title(s)
        ax.set_xlabel("step")
        ax.set_ylabel("keypoint L2 error (px)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _nice_step(span: float) -> float:
    raw = span / 5.0
    mag = 10 ** np.floor(np.log10(raw)) if raw > 0 else 1.0
    for m in (1, 2, 5, 10):
        if m * mag >= raw:
            return float(m * mag)
    return float(10 * mag)


def _plot_cv2(report: dict[str, Any], setups: list[str], path: Path) -> None:
    import cv2

    pw, ph, ml, mr, mt, mb = 480, 380, 62, 14, 34, 44
    img = np.full((ph, pw * len(setups), 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for p, s in enumerate(setups):
        ox = p * pw
        models = report["setups"][s]["models"]
        ymax = max(max(e["per_step_l2"]) for e in models.values()) * 1.05 or 1.0
        ystep = _nice_step(ymax)
        ymax = ystep * np.ceil(ymax / ystep)
        T = len(next(iter(models.values()))["per_step_l2"])
        x0, x1, y0, y1 = ox + ml, ox + pw - mr, ph - mb, mt

        def to_px(t: float, v: float) -> tuple[int, int]:
            return (int(round(x0 + (t - 1) / max(T - 1, 1) * (x1 - x0))),
                    int(round(y0 - v / ymax * (y0 - y1))))

        for k in range(int(round(ymax / ystep)) + 1):
            v = k * ystep
            _, yy = to_px(1, v)
            cv2.line(img, (x0, yy), (x1, yy), (230, 230, 230), 1)
            cv2.putText(img, f"{v:g}", (ox + 8, yy + 4), font, 0.4, (60, 60, 60), 1,
                        cv2.LINE_AA)
        for t in range(10, T + 1, 10):
            xx, _ = to_px(t, 0)
            cv2.line(img, (xx, y0), (xx, y0 + 4), (60, 60, 60), 1)
            cv2.putText(img, str(t), (xx - 8, y0 + 18), font, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
        cv2.rectangle(img, (x0, y1), (x1, y0), (60, 60, 60), 1)
        cv2.putText(img, s, (ox + pw // 2 - 30, 22), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, "step", (ox + pw // 2 - 14, ph - 8), font, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
        cv2.putText(img, "L2 px", (ox + 4, mt - 8), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for i, (n, e) in enumerate(models.items()):
            r, g, b = _COLOURS[i % len(_COLOURS)]
            pts = np.array([to_px(t + 1, v) for t, v in enumerate(e["per_step_l2"])], np.int32)
            cv2.polylines(img, [pts], False, (b, g, r), 2, cv2.LINE_AA)
            ly = y1 + 16 + 18 * i
            cv2.line(img, (x0 + 10, ly - 4), (x0 + 34, ly - 4), (b, g, r), 2, cv2.LINE_AA)
            cv2.putText(img, n, (x0 + 40, ly), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write plot {path}")


__all__ = ["SETUPS", "EVAL_SPLITS", "EvalWindows", "setup_windows", "predict", "errors",
           "evaluate", "clip_errors", "clip_table", "evaluate_bvh_dir", "write_report",
           "summary_table",
           "plot_report"]
