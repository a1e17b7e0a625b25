"""A dynamics model's inference weights, read without torch where a mirror allows it.

The envs step the model in numpy (`inference.DynamicsModel`), so they need only its weights,
architecture and normalisation, yet a `torch.save` checkpoint needs torch to be read, and
importing torch takes 2-3 s on a 2-core machine. `puba-dynamics export` therefore writes,
beside the checkpoint, its torch-free mirror (`puba_env.npz_mirror`: same stem, `.npz`), and
`load_weights` reads a checkpoint from its mirror while the mirror is current (else with
torch); the shipped default weights come as `dynamics_default.pt` and its mirror
`dynamics_default.npz`. Both ways give the same `InferenceWeights`, checked the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from puba_env.dynamics.config import ModelConfig, NormStats
from puba_env.dynamics.integrity import CheckpointError
from puba_env.dynamics.payload import DEFAULT_CHECK, check_fits, check_payload
from puba_env.npz_mirror import read_fresh, read_mirror, write_mirror

_NORM = ("x_center", "x_scale", "dx_scale", "torque_mean", "torque_std", "torque_limit")


@dataclass(frozen=True)
class InferenceWeights:
    """What inference needs of a trained model, as numpy arrays (no torch)."""

    path: Path
    config: ModelConfig
    stats: dict
    arrays: dict[str, np.ndarray] = field(repr=False)  # the model's state_dict
    keypoint_names: tuple[str, ...]
    dof_names: tuple[str, ...]

    def array(self, name: str) -> np.ndarray:
        """A weight or buffer as float64."""
        return np.asarray(self.arrays[name], dtype=np.float64)

    def norm(self) -> NormStats:
        return NormStats(**{n: self.array(f"norm.{n}") for n in _NORM},
                         loss_x_scale=float(self.array("norm.loss_x_scale")))

    def pose_norm(self) -> dict[str, np.ndarray]:
        return {n: self.array(f"pose_norm.{n}") for n in ("q_center", "q_scale", "qvel_scale")}

    def mlp_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The MLP ablation's linear layers in order, (weight (out, in), bias)."""
        idx = sorted(int(k.split(".")[1]) for k in self.arrays
                     if k.startswith("net.") and k.endswith(".weight"))
        return [(self.array(f"net.{i}.weight"), self.array(f"net.{i}.bias")) for i in idx]

    def torch_model(self):
        """The torch network with these weights (imports torch)."""
        import torch

        from puba_env.dynamics.model import build_model
        net = build_model(self.config)
        net.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in self.arrays.items()})
        return net.eval()


def from_checkpoint(ckpt) -> InferenceWeights:
    """`InferenceWeights` of a loaded `checkpoint.Checkpoint`."""
    arrays = {k: v.detach().cpu().numpy().copy() for k, v in ckpt.model.state_dict().items()}
    return InferenceWeights(path=ckpt.path, config=ckpt.config, stats=dict(ckpt.stats),
                            arrays=arrays,
                            keypoint_names=tuple(ckpt.payload["keypoint_names"]),
                            dof_names=tuple(ckpt.payload["dof_names"]))


def export_mirror(checkpoint: str | Path) -> Path:
    """Check that a checkpoint loads, then write its torch-free mirror beside it."""
    from puba_env.dynamics.checkpoint import load_checkpoint

    return write_mirror(checkpoint, load_checkpoint(checkpoint).payload)


def load_weights(path: str | Path, *, expected_keypoints: tuple[str, ...] | None = DEFAULT_CHECK,
                 expected_dofs: int | None = DEFAULT_CHECK) -> InferenceWeights:
    """Inference weights of a checkpoint, checked to fit this code base as
    `checkpoint.load_checkpoint` checks them: from its mirror without torch while that is
    current (`npz_mirror.read_fresh`), else from the checkpoint with torch. A path ending in
    `.npz` names a mirror itself."""
    path = Path(path)
    payload = read_mirror(path)[0] if path.suffix == ".npz" else read_fresh(path)
    if payload is None:
        from puba_env.dynamics.checkpoint import load_checkpoint
        return from_checkpoint(load_checkpoint(path, expected_keypoints=expected_keypoints,
                                               expected_dofs=expected_dofs))
    check_payload(path, payload)
    try:
        config = ModelConfig.from_dict(dict(payload["config"]))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid model config: {exc}") from exc
    names = tuple(payload["keypoint_names"])
    check_fits(path, config, names, expected_keypoints, expected_dofs)
    arrays = {k: np.asarray(v) for k, v in payload["state_dict"].items()}
    bad = [k for k, v in arrays.items() if np.issubdtype(v.dtype, np.floating)
           and not np.isfinite(v).all() and k != "norm.torque_limit"]
    if bad:
        raise CheckpointError(f"{path}: weight {bad[0]} contains NaN or infinite values")
    return InferenceWeights(path=path, config=config, stats=dict(payload["stats"]),
                            arrays=arrays, keypoint_names=names,
                            dof_names=tuple(payload["dof_names"]))
