"""Checks of the envs' arguments and reset options, with messages that name the argument.

A wrong value must fail where it is given, saying which argument and why, instead of
surfacing later as a NaN reward, an episode that ends at step 1 or a numpy traceback.
"""

from __future__ import annotations

import math
import numbers
import operator
from pathlib import Path
from typing import Any


def real(name: str, value: Any, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> float:
    """A finite real number (not a bool) in [lo, hi] ((lo, hi] with lo_open)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi:g}, got {v:g}")
    return v


def integer(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (Python or numpy, not a bool or a float such as 1.7) in [lo, hi]."""
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an integer, got the bool {value}")
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} "
                        f"{value!r}") from None
    if lo is not None and v < lo:
        raise ValueError(f"{name} must be >= {lo}, got {v}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}, got {v}")
    return v


def boolean(name: str, value: Any) -> bool:
    """True or False (Python or numpy bool; not 0/1 or a string)."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    raise TypeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")


def choice(name: str, value: Any, options: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, options))}, got {value!r}")
    return value


def optional_path(name: str, value: Any) -> Path | None:
    if value is None:
        return None
    if not isinstance(value, (str, Path)):
        raise TypeError(f"{name} must be a file path or None, got {type(value).__name__}")
    return Path(value)


def model_paths(name: str, value: Any) -> Path | tuple[Path, ...] | None:
    """One model file, or a list or tuple of two or more (an ensemble); a list of one is that
    file."""
    if isinstance(value, (list, tuple)):
        if not value:
            raise ValueError(f"{name} is an empty list: give one model file or several")
        paths = tuple(optional_path(f"{name}[{i}]", v) for i, v in enumerate(value))
        if any(p is None for p in paths):
            raise TypeError(f"{name} must hold file paths, got {list(value)!r}")
        return paths[0] if len(paths) == 1 else paths
    return optional_path(name, value)


def interval(name: str, value: Any, kind: str, lo: float | None = None,
             hi: float | None = None) -> tuple:
    """A (low, high) pair with low <= high; kind "int" or "real"; both ends in [lo, hi]."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name} must be a (low, high) pair, got {value!r}")
    check = integer if kind == "int" else real
    a = check(f"{name}[0]", value[0], lo, hi)
    b = check(f"{name}[1]", value[1], lo, hi)
    if a > b:
        raise ValueError(f"{name} must have low <= high, got ({a}, {b})")
    return a, b


__all__ = ["real", "integer", "boolean", "choice", "optional_path", "interval"]
