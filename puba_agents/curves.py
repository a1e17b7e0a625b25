"""Learning-curve plots of a training run, drawn with OpenCV.

matplotlib is not a PUBA dependency, and a curve of two series needs little more than lines
and labels, so this draws reward and wrist error against env steps directly from the run's
monitor logs (training episodes) and `eval/evaluations.npz` / `eval/task_errors.npz`.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import cv2
import numpy as np

Series = tuple[np.ndarray, np.ndarray, str, tuple[int, int, int]]


def read_monitor_logs(run_dir: str | Path) -> dict[str, np.ndarray]:
    """Training episodes of all segments of a run: steps, return, final task error, success.

    `steps` is the env step count at each episode's end, reconstructed from the episode
    lengths (segments of a resumed run start at the step count in their file name).
    """
    rows: list[tuple[float, float, float, float]] = []
    for f in sorted(Path(run_dir).glob("train_from*.monitor.csv"),
                    key=lambda p: int(re.search(r"from(\d+)", p.name).group(1))):
        offset = int(re.search(r"from(\d+)", f.name).group(1))
        with open(f) as fh:
            fh.readline()  # JSON header of SB3's Monitor
            steps = offset
            for r in csv.DictReader(fh):
                steps += int(r["l"])
                rows.append((steps, float(r["r"]), float(r.get("task_error_px", "nan") or "nan"),
                             float(r.get("is_success", "nan") == "True")))
    a = np.array(rows, dtype=np.float64).reshape(-1, 4)
    # Episodes of all envs end interleaved; the sum of lengths counts env steps of all envs.
    return {"steps": a[:, 0], "return": a[:, 1], "task_error_px": a[:, 2], "success": a[:, 3]}


def _smooth(x: np.ndarray, y: np.ndarray, bins: int = 60) -> tuple[np.ndarray, np.ndarray]:
    if x.size < 2 * bins:
        return x, y
    edges = np.linspace(x.min(), x.max(), bins + 1)
    idx = np.clip(np.digitize(x, edges) - 1, 0, bins - 1)
    xs, ys = [], []
    for b in range(bins):
        m = idx == b
        if m.any():
            xs.append(x[m].mean())
            ys.append(np.nanmean(y[m]))
    return np.array(xs), np.array(ys)


def _panel(series: list[Series], title: str, ylabel: str, size=(640, 400)) -> np.ndarray:
    W, H = size
    img = np.full((H, W, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 36, 48
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, title, (left, 24), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    valid = [(x[np.isfinite(y)], y[np.isfinite(y)], n, c) for x, y, n, c in series]
    valid = [s for s in valid if s[0].size]
    if not valid:
        cv2.putText(img, "no data", (W // 2 - 30, H // 2), font, 0.6, (0, 0, 0), 1)
        return img
    xs = np.concatenate([s[0] for s in valid])
    ys = np.concatenate([s[1] for s in valid])
    x0, x1 = 0.0, float(xs.max()) or 1.0
    y0, y1 = float(ys.min()), float(ys.max())
    if y1 - y0 < 1e-9:
        y0, y1 = y0 - 1, y1 + 1
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad

    def px(x, y):
        u = left + (np.asarray(x) - x0) / (x1 - x0) * (W - left - right)
        v = H - bottom - (np.asarray(y) - y0) / (y1 - y0) * (H - top - bottom)
        return np.stack([u, v], -1).round().astype(np.int32)

    cv2.rectangle(img, (left, top), (W - right, H - bottom), (0, 0, 0), 1)
    for i in range(5):
        yv = y0 + (y1 - y0) * i / 4
        u, v = px(x0, yv)
        cv2.line(img, (left, int(v)), (W - right, int(v)), (225, 225, 225), 1)
        cv2.putText(img, f"{yv:.3g}", (4, int(v) + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        xv = x0 + (x1 - x0) * i / 4
        u, v = px(xv, y0)
        cv2.putText(img, f"{xv / 1e6:.2f}M", (int(u) - 18, H - bottom + 16), font, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "env steps", (W // 2 - 30, H - 10), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (left + 4, top + 14), font, 0.42, (80, 80, 80), 1, cv2.LINE_AA)
    for k, (x, y, name, color) in enumerate(valid):
        pts = px(x, y)
        if len(pts) > 1:
            cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, color, 2, cv2.LINE_AA)
        else:
            cv2.circle(img, tuple(int(c) for c in pts[0]), 3, color, -1)
        ly = top + 14 + 16 * (k + 1)
        cv2.line(img, (W - right - 150, ly - 4), (W - right - 130, ly - 4), color, 2)
        cv2.putText(img, name, (W - right - 125, ly), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def plot_learning_curves(run_dir: str | Path, out_png: str | Path, title: str = "") -> Path:
    """Write a PNG with episode return and final wrist error against env steps."""
    run_dir = Path(run_dir)
    blue, orange = (31, 119, 180), (255, 127, 14)  # RGB
    ret: list[Series] = []
    err: list[Series] = []
    mon = read_monitor_logs(run_dir)
    if mon["steps"].size:
        x, y = _smooth(mon["steps"], mon["return"])
        ret.append((x, y, "train", blue))
        x, y = _smooth(mon["steps"], mon["task_error_px"])
        err.append((x, y, "train", blue))
    ev = run_dir / "eval" / "evaluations.npz"
    if ev.exists():
        d = np.load(ev)
        ret.append((d["timesteps"].astype(float), d["results"].mean(axis=1), "eval (test)", orange))
    te = run_dir / "eval" / "task_errors.npz"
    if te.exists():
        d = np.load(te)
        err.append((d["timesteps"].astype(float), d["mean_errors"], "eval (test)", orange))
    a = _panel(ret, f"{title} episode return", "return")
    b = _panel(err, f"{title} final-step wrist error", "px")
    img = np.concatenate([a, b], axis=1)
    out_png = Path(out_png)
    cv2.imwrite(str(out_png), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return out_png
