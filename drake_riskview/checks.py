"""Argument checks shared by the public functions: one helper per kind of rule.

Each helper returns the checked value (as a float or a float array) and raises `InputError`
naming the argument, what it must be and what it got, so that every public function states
its rules in one line each instead of repeating the tests.
"""

from __future__ import annotations

import math

import numpy as np

from drake_riskview.errors import InputError


def _as_float(name: str, x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {x!r}") from None


def finite(name: str, x) -> float:
    """x as a float; InputError unless it is finite."""
    v = _as_float(name, x)
    if not math.isfinite(v):
        raise InputError(f"{name} must be a finite number, got {v}")
    return v


def positive(name: str, x) -> float:
    """x as a float; InputError unless it is finite and > 0."""
    v = finite(name, x)
    if not v > 0:
        raise InputError(f"{name} must be > 0, got {v}")
    return v


def nonnegative(name: str, x) -> float:
    """x as a float; InputError unless it is finite and >= 0."""
    v = finite(name, x)
    if not v >= 0:
        raise InputError(f"{name} must be >= 0, got {v}")
    return v


def open_unit(name: str, x) -> float:
    """x as a float; InputError unless it lies strictly inside (0, 1)."""
    v = _as_float(name, x)
    if not 0.0 < v < 1.0:
        raise InputError(f"{name} must be in (0, 1), got {v}")
    return v


def upper_bound(name: str, x) -> float:
    """x as a float; InputError unless it is finite or +inf (no bound)."""
    v = _as_float(name, x)
    if math.isnan(v) or v == -math.inf:
        raise InputError(f"{name} must be a finite number or +inf (no bound), got {v}")
    return v


def _shape_text(shape: tuple) -> str:
    return "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"


def float_array(name: str, a, *, shape: tuple | None = None, allow_inf: bool = False,
                allow_nan: bool = False) -> np.ndarray:
    """a as a float64 array; InputError unless it matches `shape` (None entries: any size) and
    is finite (``allow_inf``: ±inf allowed, ``allow_nan``: NaN allowed)."""
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of numbers, got {type(a).__name__}") from None
    if shape is not None and (arr.ndim != len(shape)
                              or any(s is not None and n != s for n, s in zip(arr.shape, shape))):
        raise InputError(f"{name} must have shape {_shape_text(shape)}, got {list(arr.shape)}")
    if not (allow_nan or allow_inf):
        with np.errstate(over="ignore", invalid="ignore"):
            total = np.sum(arr)
        if math.isfinite(total):
            return arr  # one pass: any NaN or inf makes the sum NaN or inf (overflow falls through)
    bad = np.zeros(arr.shape, dtype=bool)
    if not allow_nan:
        bad |= np.isnan(arr)
    if not allow_inf:
        bad |= np.isinf(arr)
    if bad.any():
        kinds = "NaN" + ("" if allow_inf else "/inf")
        raise InputError(f"{name} contains {kinds} ({int(bad.sum())} of {arr.size} values); "
                         f"pass finite values")
    return arr


def nonnegative_array(name: str, a, *, shape: tuple | None = None) -> np.ndarray:
    """a as a finite float64 array of `shape` with every value >= 0 (else InputError)."""
    arr = float_array(name, a, shape=shape)
    if np.any(arr < 0):
        raise InputError(f"{name} must be >= 0 everywhere, got a minimum of {arr.min()}")
    return arr
