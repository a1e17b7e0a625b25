"""Read-only data that every env of a process shares: one copy per file.

A single env reads its start-pose pool (about 2.7 MB in memory) and its dynamics model's
weights from disk, and gymnasium's `SyncVectorEnv` of 1000 single envs held 1000 copies of
them. Both are only read once loaded, so `shared(load, path)` keeps one result per file,
keyed by the resolved path and the file's modification time, size and inode (a file written
again is read again), and its arrays are made read-only (`read_only`), so that no env can
change what the others see.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any, Callable, TypeVar

import numpy as np

T = TypeVar("T")

#: Files kept at once; an older one is dropped (and read again if asked for again).
MAX_FILES = 16


def shared(load: Callable[[Path], T], path: str | Path) -> T:
    """`load(path)`, computed once per process and file version; its arrays read-only.

    A path that does not exist is passed to `load` every time, so its own error is raised."""
    p = Path(path).resolve()
    try:
        st = p.stat()
    except OSError:
        return load(Path(path))
    return _cached(load, str(p), st.st_mtime_ns, st.st_size, st.st_ino)


@functools.lru_cache(maxsize=MAX_FILES)
def _cached(load: Callable[[Path], Any], path: str, mtime_ns: int, size: int, inode: int
            ) -> Any:
    return read_only(load(Path(path)))


def read_only(value: T) -> T:
    """`value` with every numpy array in it (in dicts, lists, tuples and dataclasses, to any
    depth) marked read-only; returns the same object."""
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, dict):
        for v in value.values():
            read_only(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            read_only(v)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            read_only(getattr(value, f.name))
    return value


def clear() -> None:
    """Forget every shared file (the next `shared` call reads its file again)."""
    _cached.cache_clear()
