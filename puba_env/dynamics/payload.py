"""The format of a dynamics checkpoint's payload, and the checks that it fits this code base.

Shared by the torch reader (`checkpoint`) and the torch-free one (`weights`), so that a file
is refused the same way whichever reads it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from puba_env.dynamics.config import ModelConfig
from puba_env.dynamics.integrity import CheckpointError
from puba_env.skeleton import KEYPOINT_NAMES

FORMAT = "puba-dynamics"
VERSION = 1
#: "Check against this code base" (its keypoints, the shipped agent's DoFs): the default.
DEFAULT_CHECK: Any = object()


def default_dof_names() -> tuple[str, ...]:
    """DoF names of the shipped proxy agent (loading its XML takes a few milliseconds)."""
    from puba_env.agent import shared_agent

    return shared_agent().dof_names


def check_fits(path: Path, config: ModelConfig, names: tuple[str, ...],
               expected_keypoints: tuple[str, ...] | None = DEFAULT_CHECK,
               expected_dofs: int | None = DEFAULT_CHECK) -> None:
    """Refuse weights made for another keypoint set or number of DoFs (default: this code
    base's `KEYPOINT_NAMES` and the shipped proxy agent); None skips a check."""
    if expected_keypoints is DEFAULT_CHECK:
        expected_keypoints = KEYPOINT_NAMES
    if expected_dofs is DEFAULT_CHECK:
        expected_dofs = len(default_dof_names())
    if len(names) != config.num_keypoints:
        raise CheckpointError(f"{path}: lists {len(names)} keypoint names but its config has "
                              f"{config.num_keypoints} keypoints")
    if expected_keypoints is not None and names != tuple(expected_keypoints):
        raise CheckpointError(
            f"{path} was trained on another keypoint set: {config.num_keypoints} keypoints "
            f"({', '.join(names)}), expected {len(expected_keypoints)} "
            f"({', '.join(expected_keypoints)})")
    if expected_dofs is not None and config.num_dofs != expected_dofs:
        raise CheckpointError(f"{path} was trained for {config.num_dofs} DoFs, the proxy agent "
                              f"has {expected_dofs}")


def check_payload(path: Path, payload: Any) -> dict:
    """Refuse a loaded file that is not a PUBA dynamics checkpoint of a readable version."""
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a PUBA dynamics checkpoint (no format "
                              f"{FORMAT!r} marker)")
    if int(payload.get("version", -1)) > VERSION:
        raise CheckpointError(f"{path} has checkpoint format version {payload['version']}; "
                              f"this PUBA reads versions up to {VERSION}")
    for key in ("config", "state_dict", "stats", "keypoint_names", "dof_names"):
        if key not in payload:
            raise CheckpointError(f"{path} lacks the {key!r} entry")
    return payload
