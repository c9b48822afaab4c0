"""Boundary validation helpers: every error names the argument, the bad value and the fix."""

from __future__ import annotations

import numbers

import numpy as np

from guidance.errors import GuidanceInputError


def as_time_ns(name: str, value: object) -> int:
    """Integer nanoseconds (Python or numpy integer; floats are refused so no rounding is silent)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise GuidanceInputError(
            f"{name} must be an integer count of nanoseconds, got {value!r} ({type(value).__name__}); "
            "convert with int(round(seconds * 1e9))"
        )
    return int(value)


def as_vector(name: str, value: object, size: int) -> np.ndarray:
    """A finite float64 vector of the given size (a copy)."""
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise GuidanceInputError(f"{name} must be a numeric vector of {size} values, got {value!r}") from exc
    if arr.shape != (size,):
        raise GuidanceInputError(f"{name} must have shape ({size},), got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise GuidanceInputError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def as_matrix(name: str, value: object, shape: tuple[int, int]) -> np.ndarray:
    """A finite float64 matrix of the given shape (a copy)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GuidanceInputError(f"{name} must be a numeric {shape} matrix, got {value!r}") from exc
    if arr.shape != shape:
        raise GuidanceInputError(f"{name} must have shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GuidanceInputError(f"{name} must be finite")
    return arr


def as_covariance(name: str, value: object, n: int) -> np.ndarray:
    """A symmetric positive-definite n x n covariance (symmetrised copy)."""
    arr = as_matrix(name, value, (n, n))
    if not np.allclose(arr, arr.T, rtol=1e-9, atol=1e-12 * max(1.0, float(np.max(np.abs(arr))))):
        raise GuidanceInputError(
            f"{name} must be symmetric; max |C - C^T| = {np.max(np.abs(arr - arr.T)):.3g}"
        )
    arr = 0.5 * (arr + arr.T)
    try:
        np.linalg.cholesky(arr)
    except np.linalg.LinAlgError as exc:
        eig = float(np.min(np.linalg.eigvalsh(arr)))
        raise GuidanceInputError(
            f"{name} must be positive definite; smallest eigenvalue {eig:.3g} (use variances > 0)"
        ) from exc
    return arr


def as_unit_quaternion(name: str, value: object) -> np.ndarray:
    """A scalar-first unit quaternion (norm within 1e-6 of 1), renormalised exactly."""
    q = as_vector(name, value, 4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-6:
        raise GuidanceInputError(
            f"{name} must be a unit quaternion (scalar-first), got norm {norm:.9g}; normalise it first"
        )
    return q / norm


def positive(name: str, value: object, *, allow_zero: bool = False) -> float:
    """A finite float > 0 (or >= 0 with allow_zero)."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise GuidanceInputError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise GuidanceInputError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def in_range(
    name: str, value: object, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False
) -> float:
    """A finite float within [lo, hi] (ends optionally open)."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise GuidanceInputError(f"{name} must be a number, got {value!r}") from exc
    ok = np.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise GuidanceInputError(f"{name} must be in {lb}{lo}, {hi}{rb}, got {value!r}")
    return v


def readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr
