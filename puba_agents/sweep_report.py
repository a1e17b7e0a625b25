"""The tables and learning curves of a `puba-sweep`, from its trials' reported results.

Kept apart from the Ray code so that a sweep's results can be summarised (and tested)
without Ray: `summarize` groups the trials by cell (env, algorithm, training dynamics,
hyperparameters) and takes the mean and the sample standard deviation over the seeds that
finished; `write_report` writes `trials.csv` (one row per trial), `results.csv` and
`results.md` (one row per cell) and `curves/<cell>.png` (mean ± std over seeds of the test
wrist error and the training return against env steps).
"""

from __future__ import annotations

import csv
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

#: The final scores of a trial, as `sweep_trial` reports them, and their table headings.
SCORES: dict[str, str] = {
    "learned_l2_final": "final wrist L2 on the learned model (px)",
    "learned_success": "success on the learned model",
    "mujoco_l2_final": "final wrist L2 on MuJoCo (px)",
    "mujoco_success": "success on MuJoCo",
    "train_minutes": "training minutes",
}
#: Statuses of a trial in the tables.
STATUSES = ("done", "stopped early", "error", "unfinished")


@dataclass
class TrialRecord:
    """One trial: what it ran, how it ended, its scores and its learning curve."""

    cell: str
    name: str
    env_id: str
    algo: str
    dynamics: str
    hyperparams: dict[str, Any]
    seed: int
    status: str
    timesteps: int = 0
    scores: dict[str, float] = field(default_factory=dict)
    curve: dict[str, np.ndarray] = field(default_factory=dict)  # timesteps, eval_error_px, ...
    checkpoint: str = ""


def hyperparams_label(hp: dict[str, Any]) -> str:
    """`key=value` pairs, sorted; "defaults" for none."""
    return ", ".join(f"{k}={hp[k]}" for k in sorted(hp)) or "defaults"


def cell_slug(cell: str) -> str:
    """A file name for a cell."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", cell).strip("_")[:150]


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def summarize(trials: Sequence[TrialRecord]) -> list[dict[str, Any]]:
    """One row per cell, in the order the cells first appear: the trial counts by status and,
    over the finished seeds, the mean and sample std of every score."""
    cells: dict[str, list[TrialRecord]] = {}
    for t in trials:
        cells.setdefault(t.cell, []).append(t)
    rows = []
    for cell, ts in cells.items():
        done = [t for t in ts if t.status == "done"]
        first = ts[0]
        row: dict[str, Any] = {"cell": cell, "env_id": first.env_id, "algo": first.algo,
                               "dynamics": first.dynamics,
                               "hyperparams": hyperparams_label(first.hyperparams),
                               "seeds": len(ts), "done": len(done)}
        for s in STATUSES[1:]:
            row[s.replace(" ", "_")] = sum(t.status == s for t in ts)
        for key in SCORES:
            row[f"{key}_mean"], row[f"{key}_std"] = _mean_std([t.scores.get(key) for t in done])
        rows.append(row)
    return rows


def _pm(mean: float, std: float, percent: bool = False) -> str:
    if not np.isfinite(mean):
        return "—"
    if percent:
        return f"{100 * mean:.1f} ± {100 * std:.1f} %"
    return f"{mean:.2f} ± {std:.2f}"


def markdown_table(rows: Sequence[dict[str, Any]], title: str = "") -> str:
    """The cells as markdown: mean ± std over the seeds that finished."""
    head = ["env", "algorithm", "trained on", "hyperparameters", "seeds done"] + \
        list(SCORES.values())
    lines = [title, ""] if title else []
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        seeds = f"{r['done']} / {r['seeds']}"
        extra = [f"{r[k.replace(' ', '_')]} {k}" for k in STATUSES[1:]
                 if r[k.replace(" ", "_")]]
        if extra:
            seeds += " (" + ", ".join(extra) + ")"
        cols = [r["env_id"], r["algo"].upper(), r["dynamics"], r["hyperparams"], seeds]
        cols += [_pm(r[f"{k}_mean"], r[f"{k}_std"], percent=k.endswith("success"))
                 for k in SCORES]
        lines.append("| " + " | ".join(cols) + " |")
    lines += ["", "Mean ± sample standard deviation over the seeds that finished; each trial "
              "scored on the test part of the start-pose pool, on the learned model and on "
              "MuJoCo physics, whatever it was trained on."]
    return "\n".join(lines) + "\n"


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _csv_text(rows: Sequence[dict[str, Any]]) -> str:
    import io
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def trial_rows(trials: Sequence[TrialRecord]) -> list[dict[str, Any]]:
    """`trials.csv`'s rows."""
    return [{"cell": t.cell, "trial": t.name, "env_id": t.env_id, "algo": t.algo,
             "dynamics": t.dynamics, "hyperparams": hyperparams_label(t.hyperparams),
             "seed": t.seed, "status": t.status, "timesteps": t.timesteps,
             **{k: t.scores.get(k, "") for k in SCORES}, "checkpoint": t.checkpoint}
            for t in trials]


def curve_rows(trials: Sequence[TrialRecord]) -> list[dict[str, Any]]:
    """`curves.csv`'s rows: one per trial and report, in step order."""
    rows = []
    for t in trials:
        steps = t.curve.get("timesteps")
        if steps is None:
            continue
        for i, step in enumerate(steps):
            rows.append({"cell": t.cell, "trial": t.name, "timesteps": int(step),
                         **{k: float(v[i]) for k, v in t.curve.items() if k != "timesteps"}})
    return rows


def plot_cell(trials: Sequence[TrialRecord], path: Path, title: str) -> Path:
    """A PNG of one cell: the test wrist error and the training return against env steps,
    mean and mean ± std over the seeds at each reported step."""
    import cv2

    from puba_agents.curves import _panel
    dark, light = (31, 119, 180), (158, 202, 225)  # RGB
    panels = []
    for key, label, unit in (("eval_error_px", "test wrist error", "px"),
                             ("train_return", "training episode return", "return")):
        by_step: dict[float, list[float]] = {}
        for t in trials:
            xs, ys = t.curve.get("timesteps"), t.curve.get(key)
            if xs is None or ys is None:
                continue
            for x, y in zip(xs, ys):
                if np.isfinite(y):
                    by_step.setdefault(float(x), []).append(float(y))
        steps = np.array(sorted(by_step))
        mean = np.array([np.mean(by_step[s]) for s in steps])
        std = np.array([np.std(by_step[s], ddof=1) if len(by_step[s]) > 1 else 0.0
                        for s in steps])
        n = len(trials)
        series = [(steps, mean + std, "+1 std", light), (steps, mean - std, "-1 std", light),
                  (steps, mean, f"mean of {n} seed{'s' if n > 1 else ''}", dark)]
        panels.append(_panel(series, label, unit))
    img = np.concatenate(panels, axis=1)
    # The cell above both panels (its name is longer than a panel's title has room for).
    head = np.full((34, img.shape[1], 3), 255, np.uint8)
    cv2.putText(head, title[:150], (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1,
                cv2.LINE_AA)
    img = np.concatenate([head, img], axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {path}")
    os.replace(tmp, path)
    return path


def write_report(trials: Sequence[TrialRecord], out: str | Path, title: str = ""
                 ) -> dict[str, Path]:
    """Write the sweep's tables and curves into `out`; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = summarize(trials)
    paths = {"trials_csv": out / "trials.csv", "results_csv": out / "results.csv",
             "results_md": out / "results.md", "curves_csv": out / "curves.csv"}
    _atomic_text(paths["trials_csv"], _csv_text(trial_rows(trials)))
    _atomic_text(paths["curves_csv"], _csv_text(curve_rows(trials)))
    _atomic_text(paths["results_csv"], _csv_text(rows))
    _atomic_text(paths["results_md"], markdown_table(rows, title))
    for cell in dict.fromkeys(t.cell for t in trials):
        members = [t for t in trials if t.cell == cell]
        if any(t.curve for t in members):
            paths[f"curve:{cell}"] = plot_cell(members, out / "curves" / f"{cell_slug(cell)}.png",
                                               cell)
    return paths
