"""Direct calls of numpy's and scipy's compiled kernels for the per-tick hot path, without their wrappers.

A control tick solves two or three 3x3 systems and evaluates two splines at one point. The compiled
work is ~1 us each; the Python wrappers around it (``np.linalg.solve``: array conversion, type
promotion, an ``errstate`` block; ``BSpline.__call__``: argument handling, reshapes) cost 5-15 us per
call. The functions here call the same kernels with the same arguments, so their results are the same
bits; they fall back to the public functions whenever an input is outside the case they handle (and
when the private names they use are missing, e.g. after a numpy or scipy upgrade).
"""

from __future__ import annotations

import math

import numpy as np

try:  # numpy's LAPACK gufuncs and the error hook np.linalg.solve installs around them
    from numpy.linalg import _umath_linalg
    from numpy.linalg._linalg import _raise_linalgerror_singular

    _SOLVE1, _SOLVE = _umath_linalg.solve1, _umath_linalg.solve
except (ImportError, AttributeError):  # pragma: no cover - other numpy versions
    _SOLVE1 = _SOLVE = None

try:  # the kernel BSpline.__call__ hands its work to
    from scipy.interpolate._dierckx import evaluate_spline as _evaluate_spline
except ImportError:  # pragma: no cover - other scipy versions
    _evaluate_spline = None


def _f64(a) -> bool:
    return type(a) is np.ndarray and a.dtype == np.float64


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)``: the same LAPACK ``gesv`` gufunc under the same error state.

    Parameters
    ----------
    a : (..., M, M) float64 array
    b : (M,) or (..., M, K) float64 array
        Other types and shapes go to ``np.linalg.solve`` itself.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``a`` is singular (as ``np.linalg.solve``).
    """
    if _SOLVE is None or not (_f64(a) and _f64(b)) or a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        return np.linalg.solve(a, b)
    gufunc = _SOLVE1 if b.ndim == 1 else _SOLVE
    with np.errstate(call=_raise_linalgerror_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return gufunc(a, b, signature="dd->d")


class SplineAt:
    """``spline(x)`` of a real ``scipy.interpolate.BSpline`` (interpolation axis 0) at one float x.

    The coefficients are flattened once; each call hands them, the knots, the degree and x to the
    kernel ``BSpline.__call__`` uses, and reshapes the result as it does. Any other spline (complex,
    periodic extrapolation, another axis) is evaluated by the spline itself.
    """

    __slots__ = ("spline", "_args", "_shape")

    def __init__(self, spline):
        self.spline = spline
        c = np.asarray(spline.c)
        ok = _evaluate_spline is not None and c.dtype == np.float64 and spline.axis == 0 and spline.extrapolate in (True, False)
        self._args = (np.ascontiguousarray(spline.t, dtype=np.float64), np.ascontiguousarray(c).reshape(c.shape[0], -1),
                      int(spline.k), bool(spline.extrapolate)) if ok else None  # fmt: skip
        self._shape = c.shape[1:]

    def __call__(self, x: float) -> np.ndarray:
        if self._args is None or type(x) is not float:
            return self.spline(x)
        t, c, k, extrapolate = self._args
        return _evaluate_spline(t, c, k, np.array((x,)), 0, extrapolate).reshape(self._shape)


_ZEROS = np.zeros(64)


def all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()`` of a 1-D float64 array: a . 0 is NaN exactly when an entry is NaN or
    +-inf (inf * 0 = NaN), +-0 otherwise; one BLAS call instead of a ufunc and a reduction."""
    n = a.shape[0] if a.ndim == 1 else -1
    if 0 <= n <= _ZEROS.shape[0] and a.dtype == np.float64:
        return not math.isnan(a.dot(_ZEROS[:n]))
    return bool(np.isfinite(a).all())


__all__ = ["solve", "SplineAt", "all_finite"]
