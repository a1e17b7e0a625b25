"""Throughput of dynamics-model inference per backend (numba, numpy, torch), batch 1 / 64 / 1024.

    python benchmarks/bench_dynamics_inference.py [--model-path PATH] [--threads 2] [--seconds 1]

Without --model-path the shipped default weights are used, or, if none are shipped, a randomly
initialised GRU of --hidden units (same cost). Prints env-steps/s (batch x steps / s) of the
in-place step the envs use (`DynamicsModel.advance`), for each backend in float32 and for the
"auto" choice, and the memory one env's recurrent state takes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from puba_env.dynamics.checkpoint import save_checkpoint
from puba_env.dynamics.inference import BACKENDS, DynamicsModel, default_weights_path
from puba_env.dynamics.model import ModelConfig, NormStats, build_model


def _model_path(args: argparse.Namespace, tmp: Path) -> Path:
    if args.model_path:
        return Path(args.model_path)
    if default_weights_path().is_file():
        return default_weights_path()
    K, D = 13, 14
    norm = NormStats(x_center=np.full((K, 2), 128.0), x_scale=np.full((K, 2), 60.0),
                     dx_scale=np.full((K, 2), 5.0), torque_mean=np.zeros(D),
                     torque_std=np.ones(D), torque_limit=np.full(D, 100.0))
    net = build_model(ModelConfig(hidden_size=args.hidden, action_size=args.hidden // 2), norm)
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
    ap.add_argument("--model-path", default=None, metavar="FILE",
                    help="dynamics checkpoint (default: the shipped one)")
    ap.add_argument("--hidden", type=int, default=96,
                    help="GRU hidden size, units, of the random model used when none is shipped (default 96)")
    ap.add_argument("--threads", type=int, default=2,
                    help="torch threads (torch.set_num_threads; default 2)")
    ap.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024],
                    help="batch sizes measured, states per call (default 1 64 1024)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        path = _model_path(args, Path(tmp))
        models = {be: DynamicsModel.load(path, backend=be) for be in BACKENDS}
        m64 = DynamicsModel.load(path, dtype=np.float64)
    auto = models["auto"]
    print(f"model {path}: {auto.arch}, hidden {auto.hidden_size}, layers {auto.num_layers}; "
          f"torch threads {args.threads}")
    print(f"memory per env: hidden state {auto.hidden_bytes_per_env()} B (float32), "
          f"{m64.hidden_bytes_per_env()} B (float64); plus x and dx "
          f"{2 * auto.num_keypoints * 2 * 4} B (float32)")
    rng = np.random.default_rng(0)
    names = [b for b in BACKENDS if b != "auto"] + ["auto"]
    print(f"{'batch':>6} " + " ".join(f"{n + ' f32':>12}" for n in names)
          + f"   env-steps/s (auto: numba below {auto.blas_min_batch} envs, else numpy)")
    for B in args.batches:
        x0 = rng.uniform(60, 200, (B, auto.num_keypoints, 2))
        dx0 = rng.normal(0, 0.5, (B, auto.num_keypoints, 2))
        a = rng.normal(0, 5, (B, auto.num_dofs))
        q0 = rng.normal(0, 0.3, (B, auto.num_dofs))  # read only by a pose_input model
        rates = []
        for name in names:
            m = models[name]
            h = m.initial_hidden(x0, dx0, q0, np.zeros_like(q0))
            dx = np.empty((B, 2 * m.num_keypoints), dtype=m.dtype)
            rates.append(_rate(lambda m=m, h=h, dx=dx: m.advance(h, a, dx), B, args.seconds))
        print(f"{B:>6} " + " ".join(f"{r:>12,.0f}" for r in rates))


if __name__ == "__main__":
    main()
