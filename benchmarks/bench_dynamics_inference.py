"""Throughput of dynamics-model inference: numpy path vs torch, batch 1 / 64 / 1024.

    python benchmarks/bench_dynamics_inference.py [--model PATH] [--threads 2] [--seconds 1]

Without --model the shipped default weights are used, or, if none are shipped, a randomly
initialised GRU of --hidden units (same cost). Prints env-steps/s (batch x steps / s) and the
memory one env's recurrent state takes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from puba_env.dynamics.checkpoint import load_checkpoint, save_checkpoint
from puba_env.dynamics.inference import DynamicsModel, default_weights_path
from puba_env.dynamics.model import ModelConfig, NormStats, build_model


def _model_path(args: argparse.Namespace, tmp: Path) -> Path:
    if args.model:
        return Path(args.model)
    if default_weights_path().is_file():
        return default_weights_path()
    K, D = 13, 14
    norm = NormStats(x_center=np.full((K, 2), 128.0), x_scale=np.full((K, 2), 60.0),
                     dx_scale=np.full((K, 2), 5.0), torque_mean=np.zeros(D),
                     torque_std=np.ones(D), torque_limit=np.full(D, 100.0))
    net = build_model(ModelConfig(hidden_size=args.hidden), norm)
    print(f"no shipped weights: benchmarking a random GRU with hidden {args.hidden}")
    return save_checkpoint(tmp / "random.pt", net, stats={})


def _rate(fn, batch: int, seconds: float) -> float:
    fn()  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(20):
            fn()
        n += 20
    return n * batch / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        path = _model_path(args, Path(tmp))
        net = load_checkpoint(path).model
        models = {dt: DynamicsModel.load(path, dtype=dt, backend="numpy")
                  for dt in (np.float32, np.float64)}
        auto = DynamicsModel.load(path)
    m32 = models[np.float32]
    print(f"model {path}: {m32.arch}, hidden {m32.hidden_size}, layers {m32.num_layers}; "
          f"torch threads {args.threads}")
    print(f"memory per env: hidden state {m32.hidden_bytes_per_env()} B (float32), "
          f"{models[np.float64].hidden_bytes_per_env()} B (float64); plus x and dx "
          f"{2 * m32.num_keypoints * 2 * 4} B (float32)")
    rng = np.random.default_rng(0)
    print(f"{'batch':>6} {'numpy f32':>12} {'numpy f64':>12} {'torch f32':>12} "
          f"{'auto f32':>12}   env-steps/s (auto: numpy below {auto.torch_min_batch}, else torch)")
    for B in args.batches:
        x0 = rng.uniform(60, 200, (B, m32.num_keypoints, 2))
        dx0 = rng.normal(0, 0.5, (B, m32.num_keypoints, 2))
        a = rng.normal(0, 5, (B, m32.num_dofs))
        rates = []
        for dt, m in models.items():
            state = {"h": m.initial_hidden(x0, dx0)}
            a_dt = a.astype(dt)

            def step_np(m=m, state=state, a_dt=a_dt):
                state["h"], _ = m.step(state["h"], a_dt)
            rates.append(_rate(step_np, B, args.seconds))
        if m32.arch == "gru":
            with torch.no_grad():
                h = net.initial_hidden(torch.tensor(x0, dtype=torch.float32),
                                       torch.tensor(dx0, dtype=torch.float32))
                at = torch.tensor(a, dtype=torch.float32)[:, None]
                st = {"h": h}

                def step_torch():
                    with torch.no_grad():
                        dxn, st["h"] = net.rollout_normalized(st["h"], at)
                rates.append(_rate(step_torch, B, args.seconds))
        else:
            rates.append(float("nan"))
        st_auto = {"h": auto.initial_hidden(x0, dx0)}
        a32 = a.astype(np.float32)

        def step_auto():
            st_auto["h"], _ = auto.step(st_auto["h"], a32)
        rates.append(_rate(step_auto, B, args.seconds))
        print(f"{B:>6} " + " ".join(f"{r:>12,.0f}" for r in rates))


if __name__ == "__main__":
    main()
