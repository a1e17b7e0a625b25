"""A dynamics model's architecture and normalisation numbers, as plain data without torch.

Every checkpoint stores them; the numpy inference path (`inference`, loading the `.npz`
weights of `weights`) needs them without importing torch, which takes seconds to start.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from puba_env.skeleton import NUM_KEYPOINTS

ARCHS: tuple[str, ...] = ("gru", "mlp")


@dataclass
class ModelConfig:
    """Architecture of a dynamics model; stored in every checkpoint."""

    arch: str = "gru"
    num_keypoints: int = NUM_KEYPOINTS
    num_dofs: int = 14
    hidden_size: int = 96  # the shipped model's sizes
    num_layers: int = 1
    #: Width of tanh(W_a a + b_a); 0 means "same as hidden_size".
    action_size: int = 48
    #: MLP ablation only: width and number of hidden layers.
    mlp_hidden: int = 512
    mlp_layers: int = 3
    #: GRU only: h_0 also reads the start's joint angles and velocities (normalised by the
    #: joint ranges and the data's joint speeds, `PoseNormalizer`).
    pose_input: bool = False
    #: With pose_input or hold_input: the model also starts without a 3D pose (trained with
    #: pose dropout): a pose_input model's h_0 has a "known" input column, and a hold_input
    #: model reads no holding torque for such a start (see `model`).
    pose_optional: bool = False
    #: GRU only: the torque embedding also reads the torque that holds the start pose still
    #: (inverse dynamics of q_0, so the start's 3D pose is needed unless pose_optional).
    hold_input: bool = False

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"arch must be one of {ARCHS}, got {self.arch!r}")
        for name in ("num_keypoints", "num_dofs", "hidden_size", "num_layers", "mlp_hidden",
                     "mlp_layers"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.action_size < 0:
            raise ValueError(f"action_size must be >= 0, got {self.action_size}")
        if self.pose_input and self.arch != "gru":
            raise ValueError("pose_input applies to the GRU model only")
        if self.pose_optional and not (self.pose_input or self.hold_input):
            raise ValueError("pose_optional needs pose_input or hold_input")
        if self.hold_input and (self.arch != "gru" or self.num_layers != 1):
            raise ValueError("hold_input applies to the one-layer GRU model")

    @property
    def embed_size(self) -> int:
        return self.action_size or self.hidden_size

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown model config keys {sorted(unknown)}")
        return cls(**d)


@dataclass
class NormStats:
    """The numbers that map pixels and N·m to network units, in plain numpy."""

    x_center: np.ndarray  # (K, 2) px: input keypoints are (x - center) / scale
    x_scale: np.ndarray  # (K, 2) px
    dx_scale: np.ndarray  # (K, 2) px: network dx in [-1, 1] times this is pixels
    torque_mean: np.ndarray  # (D,) N·m
    torque_std: np.ndarray  # (D,) N·m
    torque_limit: np.ndarray  # (D,) N·m: inputs saturate here, as in the simulator
    loss_x_scale: float = 128.0  # px: keypoint errors in the loss are divided by this

    @classmethod
    def from_stats(cls, stats: dict, torque_limit: np.ndarray,
                   image_size: tuple[int, int] | None = None) -> "NormStats":
        """Build from a dataset's `stats.json` dict.

        Keypoint inputs are centred and scaled per coordinate by the valid range in the data
        (a 1 px floor keeps the fixed pelvis and hips finite). The loss measures keypoint
        errors in units of half the image size, so pixels weigh the same everywhere in the
        image and the x and dx terms have comparable magnitudes.
        """
        kmin = np.asarray(stats["keypoint_min"], dtype=np.float64)
        kmax = np.asarray(stats["keypoint_max"], dtype=np.float64)
        if image_size is None:
            size = stats.get("image_size") or (256, 256)
            image_size = (int(size[0]), int(size[1]))
        std = np.asarray(stats["torque_std"], dtype=np.float64)
        return cls(
            x_center=0.5 * (kmin + kmax),
            x_scale=np.maximum(0.5 * (kmax - kmin), 1.0),
            dx_scale=np.asarray(stats["dx_scale"], dtype=np.float64),
            torque_mean=np.asarray(stats["torque_mean"], dtype=np.float64),
            # A DoF that never moves in the data would otherwise blow up its input.
            torque_std=np.maximum(std, 1e-3),
            torque_limit=np.asarray(torque_limit, dtype=np.float64),
            loss_x_scale=0.5 * float(max(image_size)),
        )


#: The name every joint-space model file ends with (`puba_env.dynamics.joint_space`): the
#: envs pick that backend by it, without reading the file or importing torch.
JOINT_SPACE_SUFFIX = ".joint.npz"


def is_joint_space_file(path: object) -> bool:
    return path is not None and str(path).endswith(JOINT_SPACE_SUFFIX)
