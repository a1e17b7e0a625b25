"""Torch-free mirrors of PUBA's plain-data `torch.save` files, as numpy `.npz` files.

PUBA's weights files (dynamics checkpoints, the safe policy files) are `torch.save` dicts of
plain data, read with `weights_only=True`. Reading one needs torch, and importing torch takes
2-3 s on a 2-core machine: more than everything else `gym.make`, a photo animation or the
studio does before its first step, and all of them compute in numpy. A mirror holds the same
dict with every tensor as a numpy array, beside its file (same stem, `.npz`), and records the
SHA-256 of the file it mirrors. `read_fresh` returns the mirror's dict only while that file
is byte for byte the one mirrored, so a replaced `.pt` never serves its old weights; callers
fall back to reading the `.pt` itself with torch.

Layout (read with `allow_pickle=False`; the zip comment carries a checksum of the file, as
the checkpoints' do, see `puba_env.dynamics.integrity`): arrays `a0, a1, ...` and
`__meta__`, a JSON string `{"format": "puba-npz-mirror", "source_sha256": ..., "payload":
...}` in which each tensor of the payload is `{"__array__": "a<i>"}`.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from puba_env.dynamics.integrity import CheckpointError, verify_checksum, with_checksum

MIRROR_FORMAT = "puba-npz-mirror"
_META = "__meta__"
_REF = "__array__"


def mirror_path(path: str | Path) -> Path:
    """Where the mirror of `path` lives: beside it, same stem, `.npz`."""
    return Path(path).with_suffix(".npz")


def _encode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if hasattr(value, "detach"):  # a torch tensor
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        key = f"a{len(arrays)}"
        arrays[key] = np.array(value)
        return {_REF: key}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value) or _REF in value:
            raise TypeError("only dicts with string keys (and no key '__array__') can be "
                            "mirrored")
        return {k: _encode(v, arrays) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_encode(v, arrays) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"cannot mirror a {type(value).__name__}")


def _decode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(value, dict):
        if set(value) == {_REF}:
            return arrays[value[_REF]]
        return {k: _decode(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, arrays) for v in value]
    return value


def write_mirror(path: str | Path, payload: dict | None = None) -> Path:
    """Write the mirror of the `torch.save` file at `path` (atomically), from `payload` if
    the caller has just loaded or saved it, else read with torch. Returns the mirror's path.

    Lists and tuples both come back as lists."""
    from puba_env.dataset import write_bytes_atomic

    path = Path(path)
    data = path.read_bytes()
    if payload is None:
        import torch
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    arrays: dict[str, np.ndarray] = {}
    meta = {"format": MIRROR_FORMAT, "source_sha256": hashlib.sha256(data).hexdigest(),
            "payload": _encode(payload, arrays)}
    buf = io.BytesIO()
    # Compressed: a policy holding several members side by side is mostly zero blocks.
    np.savez_compressed(buf, **{_META: np.array(json.dumps(meta))}, **arrays)
    return write_bytes_atomic(mirror_path(path), with_checksum(buf.getvalue()))


def read_mirror(npz: str | Path) -> tuple[dict, str]:
    """(payload with numpy arrays, SHA-256 of the mirrored file) of a mirror file.

    Raises `CheckpointError` when the file is missing, damaged or not a mirror."""
    npz = Path(npz)
    if not npz.is_file():
        raise CheckpointError(f"{npz} does not exist")
    data = npz.read_bytes()
    if not verify_checksum(data, npz, what="weights file"):
        raise CheckpointError(f"{npz} carries no checksum; mirrors are written with one")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(str(z[_META][()]))
            arrays = {k: z[k] for k in z.files if k != _META}
        if meta.get("format") != MIRROR_FORMAT:
            raise ValueError(f"no {MIRROR_FORMAT!r} marker")
        return _decode(meta["payload"], arrays), str(meta["source_sha256"])
    except (KeyError, TypeError, ValueError, OSError, AttributeError,
            zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{npz} is not a PUBA weights mirror "
                              f"({type(exc).__name__}: {exc})") from exc


def read_fresh(path: str | Path) -> dict | None:
    """The payload of `path` from its mirror, without torch, if the mirror exists and was
    written from `path`'s current bytes; None otherwise (no mirror, a stale or a damaged
    one), and the caller reads `path` itself."""
    path = Path(path)
    npz = mirror_path(path)
    if npz == path or not npz.is_file() or not path.is_file():
        return None
    try:
        payload, source = read_mirror(npz)
    except CheckpointError:
        return None
    return payload if source == hashlib.sha256(path.read_bytes()).hexdigest() else None
