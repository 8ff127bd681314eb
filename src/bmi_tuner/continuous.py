r"""Continuous-time problems: make ``M(xi)`` Hurwitz (spectral abscissa < -margin) with the same tuner.

A continuous-time plant ``x' = M(xi) x`` (e.g. static output feedback, ``M = A + B K C``) needs no Euler
map. With the Cayley transform (scale s > 0)

    C_s(M) = (I - s M)^{-1} (I + s M),

each eigenvalue maps as ``lambda -> (1 + s lambda) / (1 - s lambda)``, so ``rho(C_s(M)) < 1`` iff
``Re lambda < 0`` for every eigenvalue, exactly (for any s with ``I - s M`` invertible). The Lyapunov
matrix carries over unchanged: multiplying ``C W C^T - W`` by ``(I - s M)`` on the left and by its
transpose on the right gives ``2 s (M W + W M^T)``, hence

    C W C^T < W   <=>   M W + W M^T < 0,

and with ``M + alpha I`` in place of M: ``(M + alpha I) W + W (M + alpha I)^T < 0``, i.e. the Hurwitz
LMI ``M W + W M^T < -2 alpha W`` with decay rate alpha. So the BMI (13) of :func:`bmi_tuner.tune` on
``C_s(M(xi) + margin I)`` is the continuous-time BMI in (xi, W), linearized per outer iteration like
any nonlinear parameterization. The sensitivities follow from ``dN = s N dM N`` with ``N = (I - s M)^{-1}``:

    dC/dxi_k = s N M_k (C + I).

The scale s makes ``|s lambda|`` of order one: ``s = 1 / max(||M(xi0) + margin I||_2, tiny)`` by
default (the result does not depend on s in exact arithmetic, only the conditioning does).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import _validate as v
from .algorithm import TuneResult, tune


def spectral_abscissa(M: np.ndarray) -> float:
    """Largest real part of the eigenvalues of a square matrix ``M`` (n, n)."""
    return float(np.max(np.linalg.eigvals(M).real))


def cayley(M: np.ndarray, s: float) -> np.ndarray:
    """``(I - s M)^{-1} (I + s M)`` of an (n, n) matrix (raises ``numpy.linalg.LinAlgError`` if singular)."""
    n = M.shape[0]
    return np.linalg.solve(np.eye(n) - s * M, np.eye(n) + s * M)


def tune_continuous(
    matrix: Callable[[np.ndarray], np.ndarray],
    sensitivity: Callable[[np.ndarray], np.ndarray],
    xi0,
    *,
    margin: float = 0.0,
    scale: float | None = None,
    **tune_options,
) -> tuple[TuneResult, float]:
    """Tune xi so that ``M(xi)`` is Hurwitz with spectral abscissa below ``-margin``.

    Parameters
    ----------
    matrix : callable
        ``matrix(xi) -> (n, n)`` continuous-time system matrix M(xi).
    sensitivity : callable
        ``sensitivity(xi) -> (p, n, n)`` with ``[k] = dM/dxi_k``.
    xi0 : (p,) array_like
        Starting parameters.
    margin : float, >= 0
        Required decay rate (1/s): the result has ``alpha(M(xi)) < -margin`` when ``rho(C_s) < 1``.
    scale : float > 0 or None
        Cayley scale s (1/s has the units of M); None: ``1 / ||M(xi0) + margin I||_2``.
    tune_options
        Passed to :func:`bmi_tuner.tune` (``target`` then bounds rho of the Cayley transform; the
        default ``1 - 1e-3`` means ``alpha < -margin`` with a small extra margin near the origin).

    Returns
    -------
    result : TuneResult
        The tuner's result on ``C_s(M(xi) + margin I)`` (its ``spectral_radius`` is that of the
        Cayley transform; use :func:`spectral_abscissa` on ``matrix(result.xi)`` for the abscissa).
    scale : float
        The s used.

    Raises
    ------
    BMICallableError, BMIShapeError, BMINonFiniteError, BMIOptionError
        As :func:`bmi_tuner.tune`; BMIOptionError also for a negative margin or a non-positive scale,
        and BMINonFiniteError if ``I - s M(xi0)`` is singular.
    """
    v.check_callable("matrix", matrix)
    v.check_callable("sensitivity", sensitivity)
    xi = v.check_xi0(xi0)
    margin = float(margin)
    if not math.isfinite(margin) or margin < 0:
        raise v.BMIOptionError(f"margin must be a finite number >= 0 (a decay rate, 1/s), got {margin!r}")
    M0 = v.check_jacobian_output(matrix(xi.copy()), "xi0")
    v.check_finite("matrix(xi0)", M0)
    n = M0.shape[0]
    if scale is None:
        scale = 1.0 / max(float(np.linalg.norm(M0 + margin * np.eye(n), 2)), 1e-12)
    scale = v.positive("scale", scale)
    eye = np.eye(n)

    def shifted(x):
        return np.asarray(matrix(x), dtype=float) + margin * eye

    def jac(x):
        M = shifted(x)
        try:
            return cayley(M, scale)
        except np.linalg.LinAlgError:
            return np.full((n, n), np.nan)  # I - s M singular: reported like any non-finite evaluation

    def sens(x):
        M = shifted(x)
        S = v.check_sensitivity_output(sensitivity(x), "xi", n, xi.size)
        try:
            N = np.linalg.inv(eye - scale * M)
        except np.linalg.LinAlgError:
            return np.full(S.shape, np.nan)
        C = N @ (eye + scale * M)
        return scale * np.einsum("ij,kjl,lm->kim", N, S, C + eye)

    A0 = jac(xi)
    if not np.all(np.isfinite(A0)):
        raise v.BMINonFiniteError(f"I - s M(xi0) is singular for s = {scale:g}; pass another scale=")
    return tune(jac, sens, xi, **tune_options), scale
