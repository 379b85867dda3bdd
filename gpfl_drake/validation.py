"""Argument checks shared by the configuration objects: each names the argument and what it got.

No pydrake here. Booleans are refused where numbers are expected (``True`` is an int in Python,
and a flag passed as a gain or a period is a mistake, not the number 1).
"""

from __future__ import annotations

import math

import numpy as np

_REALS = (int, float, np.integer, np.floating)


def _scalar(value):
    """A 0-d numpy array as its scalar (numpy hands those out for reductions and indexing)."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return value[()]
    return value


def real(value, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    """``value`` as a finite Python float, or a TypeError / ValueError naming ``name``."""
    value = _scalar(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _REALS):
        raise TypeError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and not v > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonnegative and not v >= 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return v


def integer(value, name: str, *, minimum: int | None = None) -> int:
    """``value`` as a Python int (no bools, no floats), at least ``minimum``."""
    value = _scalar(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def boolean(value, name: str) -> bool:
    value = _scalar(value)
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def real_vector(value, name: str, size: int | None = None, *, allow_scalar: bool = False) -> np.ndarray:
    """``value`` as a finite float64 vector (of ``size`` entries if given; a scalar is broadcast
    when ``allow_scalar``)."""
    arr = np.asarray(value)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise TypeError(f"{name} must be real numbers, got {value!r}")
    arr = arr.astype(float)
    if arr.ndim == 0 and allow_scalar and size is not None:
        arr = np.full(size, float(arr))
    if arr.ndim != 1 or (size is not None and arr.shape != (size,)):
        want = f"({size},)" if size is not None else "a vector"
        raise ValueError(f"{name} must have shape {want}{' or be a scalar' if allow_scalar else ''}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has non-finite entries: {arr}")
    return arr


def writable_folder(path, name: str):
    """``path`` as a folder that exists (created if needed) and can be written, or a ValueError
    naming ``name`` and why: it names a file, or the folder cannot be created or written (checked
    by writing a temporary file, so read-only file systems are found too)."""
    import tempfile
    from pathlib import Path

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{name} {path} is not a folder (it names an existing file)")
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:
        raise ValueError(f"{name} {path} cannot be written ({exc.strerror or exc})") from None
    return path
