"""Saving and loading dynamics checkpoints, with errors that say what is wrong and where.

A checkpoint is one `torch.save` file holding plain data only (tensors, numbers, strings,
lists, dicts), so it loads with `weights_only=True`:

| key              | meaning                                                             |
|------------------|---------------------------------------------------------------------|
| `format`         | "puba-dynamics"                                                     |
| `version`        | format version (int)                                                |
| `config`         | `ModelConfig` as a dict                                             |
| `keypoint_names` | keypoint order the model was trained on                             |
| `dof_names`      | DoF order of the torques                                            |
| `state_dict`     | weights and normalisation buffers                                   |
| `stats`          | the training dataset's `stats.json`                                 |
| `epoch`, `best_val`, `history`, `train` | training progress and settings (optional)    |
| `optimizer`, `scheduler` | only in resumable training checkpoints                      |

Files are written to a temporary name and moved into place with `os.replace`, so a crash
never leaves a half-written checkpoint under the real name.

Integrity: the zip's comment field (the last bytes of the file) holds `puba-sha256:` and the
SHA-256 of every byte before it, checked before anything is read, so a changed byte anywhere
in the file is refused (torch never checks the zip's CRCs, and most flipped bytes in weights
would load as slightly different numbers). Files without the comment, written before it
existed, load with a warning.
"""

from __future__ import annotations

import functools
import io
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

# CheckpointError and the checksum helpers live in a torch-free module; re-exported here.
from puba_env.dynamics.integrity import (CheckpointError, verify_checksum,  # noqa: F401
                                        with_checksum)
from puba_env.dynamics.model import DynamicsNet, ModelConfig, build_model
from puba_env.dynamics.payload import (DEFAULT_CHECK, FORMAT, VERSION, check_fits,  # noqa: F401
                                       check_payload, default_dof_names)
from puba_env.skeleton import KEYPOINT_NAMES


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model (eval mode, CPU) and everything stored beside it."""

    path: Path
    model: DynamicsNet
    config: ModelConfig
    stats: dict
    payload: dict = field(repr=False)

    @property
    def epoch(self) -> int:
        return int(self.payload.get("epoch", 0))

    @property
    def best_val(self) -> float:
        return float(self.payload.get("best_val", float("inf")))


def make_payload(model: DynamicsNet, stats: dict, dof_names: tuple[str, ...], **extra: Any
                 ) -> dict:
    payload: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "config": model.config.to_dict(),
        "keypoint_names": list(KEYPOINT_NAMES),
        "dof_names": list(dof_names),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "stats": stats,
    }
    payload.update(extra)
    return payload


def save_atomic(payload: dict, path: str | Path) -> Path:
    """torch.save to `path` (with its checksum) via a temporary file in the same directory
    and os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(payload, buf)
    from puba_env.dataset import write_bytes_atomic
    return write_bytes_atomic(path, with_checksum(buf.getvalue()))


def save_checkpoint(path: str | Path, model: DynamicsNet, stats: dict,
                    dof_names: tuple[str, ...] | None = None, **extra: Any) -> Path:
    """Write a checkpoint atomically; `extra` adds keys such as epoch or optimizer."""
    names = tuple(dof_names) if dof_names is not None else default_dof_names()
    return save_atomic(make_payload(model, stats, names, **extra), path)


def _read(path: Path) -> dict:
    if not path.is_file():
        raise CheckpointError(f"dynamics checkpoint {path} does not exist")
    data = path.read_bytes()
    if not data:
        raise CheckpointError(f"dynamics checkpoint {path} is empty (0 bytes)")
    if not verify_checksum(data, path):
        _warn_unverified(path)
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as exc:
        raise CheckpointError(f"cannot read dynamics checkpoint {path}: the file is corrupt or "
                              f"truncated ({type(exc).__name__}: {exc})") from exc
    except Exception as exc:  # unpickling errors of foreign files have many types
        raise CheckpointError(f"cannot read dynamics checkpoint {path}: not a PUBA dynamics "
                              f"checkpoint ({type(exc).__name__}: {exc})") from exc
    return check_payload(path, payload)


@functools.lru_cache(maxsize=None)
def _warn_unverified(path: Path) -> None:
    warnings.warn(f"dynamics checkpoint {path} carries no checksum (written before PUBA added "
                  f"them), so damage to it cannot be detected; re-save it with "
                  f"`puba-dynamics export --model-path {path} --out NEW.pt`", stacklevel=4)


def load_checkpoint(path: str | Path, *,
                    expected_keypoints: tuple[str, ...] | None = DEFAULT_CHECK,
                    expected_dofs: int | None = DEFAULT_CHECK) -> Checkpoint:
    """Load a checkpoint and check it fits this code base.

    Raises `CheckpointError` naming the file and the problem when the file is missing,
    corrupt or truncated, was made for another keypoint set (default: `KEYPOINT_NAMES`) or
    another number of DoFs (default: the shipped proxy agent's), or when any weight has a
    shape other than its config implies. Pass None to skip a check.
    """
    path = Path(path)
    payload = _read(path)
    try:
        config = ModelConfig.from_dict(dict(payload["config"]))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid model config: {exc}") from exc
    check_fits(path, config, tuple(payload["keypoint_names"]), expected_keypoints,
               expected_dofs)
    model = build_model(config)
    state = payload["state_dict"]
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not match a {config.arch} model "
                              f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
    bad = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
           for k, v in expected.items() if tuple(state[k].shape) != tuple(v.shape)]
    if bad:
        raise CheckpointError(f"{path}: weight shapes do not match its config "
                              f"({config.to_dict()}): " + "; ".join(bad[:5]))
    model.load_state_dict(state)
    for k, v in model.state_dict().items():
        if v.is_floating_point() and not torch.isfinite(v).all() and k != "norm.torque_limit":
            raise CheckpointError(f"{path}: weight {k} contains NaN or infinite values")
    model.eval()
    return Checkpoint(path=path, model=model, config=config, stats=dict(payload["stats"]),
                      payload=payload)


def strip_for_release(src: str | Path, dst: str | Path) -> Path:
    """Copy a checkpoint without optimiser state (the shipped file stays small)."""
    payload = _read(Path(src))
    for key in ("optimizer", "scheduler", "rng"):
        payload.pop(key, None)
    return save_atomic(payload, dst)
