"""The learned dynamics model of PUBA: definition, checkpoints, training, evaluation, inference.

- `model`: the paper's GRU (`GRUDynamics`) and the single-step MLP ablation (`MLPDynamics`).
- `config`: their architecture (`ModelConfig`) and normalisation (`NormStats`), torch-free.
- `checkpoint`: `load_checkpoint` / `save_checkpoint` with clear errors.
- `integrity`: the SHA-256 every weights file carries, checked before it is read.
- `weights`: `load_weights`, what inference needs of a checkpoint, read from its torch-free
  mirror (`puba_env.npz_mirror`) while that is current.
- `train`: multi-step training on dataset windows (`puba-dynamics train`).
- `evaluate`: the synthetic / mocap / idle ablation evaluation (`puba-dynamics eval`).
- `inference`: `DynamicsModel`, the inference the envs use, in numpy (with the shipped
  weights' mirror, torch is never imported).
- `kernels`: its numba-compiled GRU step for small batches and gate pass for large ones.

Importing this package is cheap; torch is imported by the submodules that need it.
"""

from __future__ import annotations

from typing import Any

_EXPORTS = {
    "DynamicsModel": "puba_env.dynamics.inference",
    "default_weights_path": "puba_env.dynamics.inference",
    "load_checkpoint": "puba_env.dynamics.checkpoint",
    "save_checkpoint": "puba_env.dynamics.checkpoint",
    "CheckpointError": "puba_env.dynamics.checkpoint",
    "ModelConfig": "puba_env.dynamics.model",
    "GRUDynamics": "puba_env.dynamics.model",
    "MLPDynamics": "puba_env.dynamics.model",
    "build_model": "puba_env.dynamics.model",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'puba_env.dynamics' has no attribute {name!r}")
