"""The integrity check of the dynamics weights files, without torch.

Checkpoints (`torch.save` zips) and their numpy exports (`.npz` zips) carry the SHA-256 of
their bytes in the zip's comment field (the last bytes of the file), so that a changed byte
anywhere is refused before anything is read: neither torch nor numpy checks the zip's CRCs,
and most flipped bytes in weights would load as slightly different numbers.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, or does not fit the expected model."""


_EOCD = b"PK\x05\x06"  # zip end-of-central-directory signature; the record is 22 bytes + comment
_MARK = b"puba-sha256:"


def with_checksum(data: bytes) -> bytes:
    """A zip file's bytes (a torch.save or numpy .npz file) with the SHA-256 of its bytes
    appended as the zip comment."""
    if data[-22:-18] != _EOCD or data[-2:] != b"\0\0":
        raise ValueError("not a zip file without comment")
    body = data[:-2] + (len(_MARK) + 64).to_bytes(2, "little")
    return body + _MARK + hashlib.sha256(body).hexdigest().encode()


def verify_checksum(data: bytes, path: Path, what: str = "dynamics checkpoint") -> bool:
    """Check the checksum of a weights file's bytes; False for a file from before checksums.

    Raises `CheckpointError` when the checksum or the zip's end record does not match.
    """
    corrupt = f"{what} {path} is corrupt"
    eocd = data.rfind(_EOCD, max(0, len(data) - 22 - 65535))
    if eocd < 0 or eocd + 22 > len(data):
        raise CheckpointError(f"{corrupt}: no zip end record (truncated or not a checkpoint)")
    n = int.from_bytes(data[eocd + 20:eocd + 22], "little")
    if eocd + 22 + n != len(data):
        raise CheckpointError(f"{corrupt}: its zip end record does not match its length "
                              f"(truncated or extended)")
    if n == 0:
        return False
    m = re.fullmatch(re.escape(_MARK) + rb"([0-9a-f]{64})", data[eocd + 22:])
    if m is None:
        raise CheckpointError(f"{corrupt}: unreadable checksum record")
    if hashlib.sha256(data[:eocd + 22]).hexdigest().encode() != m.group(1):
        raise CheckpointError(f"{corrupt}: SHA-256 checksum mismatch (the file changed after "
                              f"it was written: a damaged download or disk?)")
    return True
