"""Typed exceptions of the core. Each subclasses a built-in and says how to fix the call."""

from __future__ import annotations

import numpy as np

from .direct import all_finite


class StateShapeError(ValueError):
    """An array has the wrong shape (e.g. a state that is not of length 18)."""


class NonFiniteError(ValueError):
    """An input array holds NaN or inf."""


class ParameterError(ValueError):
    """A parameter is outside its documented bounds or has the wrong shape."""


class GaitFileError(ValueError):
    """A gait file is missing, unreadable or inconsistent."""


class RobotFell(RuntimeError):
    """The simulated robot fell (or left the model's validity domain).

    Attributes
    ----------
    reason : str
        Why the simulation stopped (e.g. ``"normal force < 0"``).
    result : object
        The partial :class:`~biped_core.simulate.SimulationResult` up to the fall.
    """

    def __init__(self, reason: str, result=None):
        super().__init__(f"the robot fell: {reason}")
        self.reason = reason
        self.result = result


class NoConvergence(RuntimeError):
    """An iterative solver stopped without meeting its tolerance (the result is attached)."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


def check_vector(name: str, value, length: int) -> np.ndarray:
    """Return ``value`` as a float array of shape (length,), or raise a typed error naming ``name``.

    Raises
    ------
    StateShapeError
        If the array does not have shape ``(length,)``.
    NonFiniteError
        If it contains NaN or inf.
    """
    arr = np.asarray(value, dtype=float)
    if arr.shape != (length,):
        raise StateShapeError(f"{name} must have shape ({length},), got {arr.shape}; pass a flat vector of {length} floats")
    if not all_finite(arr):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise NonFiniteError(f"{name} has non-finite entries at indices {bad}; check the sensor or state that produced it")
    return arr
