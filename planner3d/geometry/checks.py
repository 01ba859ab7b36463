"""Input validation for the geometry core: coerce to float64, check shapes, say what was expected."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError


def check_points(points: npt.ArrayLike, dim: int, name: str = "points", min_count: int = 1) -> npt.NDArray[np.float64]:
    """Return ``points`` as a float64 array of shape (N, dim), N >= min_count, all finite.

    Raises:
        PlannerError: wrong shape, too few points or a non-finite value (expected vs got).
    """
    array = np.asarray(points, dtype=np.float64)
    if array.ndim == 1 and array.shape[0] == dim:
        array = array[np.newaxis]
    if array.ndim != 2 or array.shape[1] != dim:
        raise PlannerError(f"{name} must have shape (N, {dim}), got {array.shape}")
    if array.shape[0] < min_count:
        raise PlannerError(f"{name}: at least {min_count} points are needed, got {array.shape[0]}")
    if not np.all(np.isfinite(array)):
        raise PlannerError(f"{name} contains non-finite values")
    return array


def check_matrix(matrix: npt.ArrayLike, shape: tuple[int, int], name: str = "matrix") -> npt.NDArray[np.float64]:
    """Return ``matrix`` as a finite float64 array of the given shape."""
    array = np.asarray(matrix, dtype=np.float64)
    if array.shape != shape:
        raise PlannerError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise PlannerError(f"{name} contains non-finite values")
    return array


def check_same_count(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    """Raise PlannerError unless ``a`` and ``b`` hold the same number of rows."""
    if a.shape[0] != b.shape[0]:
        raise PlannerError(
            f"{name_a} and {name_b} must correspond one to one, got {a.shape[0]} and {b.shape[0]} points"
        )
