r"""Conditioning of the decoupling matrices along the orbit, and the repair of a start that is near-singular.

The input-output linearizing law of each local controller is ``u_i = u_i* - D_i^{-1} (...)`` with the
decoupling matrix ``D_i(theta) = L_i(theta) Gamma_i(theta)`` (3 x 3; ``L_i = [H_i Hhat_i]`` the output
matrix, ``Gamma_i`` the orbit's input-to-output-acceleration map). Where D_i is close to singular the
outputs hardly depend on the inputs: the closed-loop stride map, its Jacobian and the Jacobian's
sensitivities blow up together. Measured on the 100 intuitive starts of ``bench/intuitive_starts.py``:
the 20 starts whose human controller regulates the absolute thigh angles in its own stance have
``cond(D) = 3.4e4`` along the right stance (the stance thigh's absolute angle is nearly the unactuated
angle of the leg), every other start has ``cond(D) <= 70``, and the tuned gains ``<= 62``. From those 20
starts the tuner stalled: rho reached a local minimum (29.7 for start 44) at a triple eigenvalue whose
gradient has norm 1e12, i.e. the linearization is valid for steps ~1e-6, and straight paths to the
other families cross rho up to 3e4.

:func:`condition_start` moves each block ``L_i`` whose decoupling matrix exceeds ``max_condition``
somewhere on the orbit to the nearest block (Frobenius norm, over all its Bezier coefficients) whose
condition number is ``<= max_condition`` at every point of a phase grid (SLSQP on
``log(max_condition) - log(cond(L(theta_j) Gamma(theta_j))) >= 0``); well-conditioned blocks are not
touched. It changes the outputs only as much as it must to make the law well posed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize as so

#: Default bound of the repair. The intuitive starts that the tuner handled have cond(D) <= 70 along the
#: orbit and the tuned gains <= 62; 100 leaves those untouched.
DEFAULT_MAX_CONDITION = 100.0
#: Points of the phase grid per stance on which cond(D) is bounded.
DEFAULT_N_THETA = 41


@dataclass(frozen=True)
class StartRepair:
    """Outcome of :func:`condition_start`.

    Attributes
    ----------
    xi : (p,) array
        The repaired parameters (the input itself, as a copy, when nothing needed repair).
    before, after : dict
        ``{(subsystem, stance): max over the phase grid of cond(D_i(theta))}`` at the input and at ``xi``.
    repaired : tuple of (subsystem, stance)
        Blocks that were moved.
    step_norm : float
        ``||xi - xi_input||_2``.
    max_condition : float
    """

    xi: np.ndarray
    before: dict
    after: dict
    repaired: tuple
    step_norm: float
    max_condition: float

    def describe(self) -> str:
        if not self.repaired:
            return f"start: every decoupling matrix has cond <= {self.max_condition:g} along the orbit; not changed"
        parts = [f"{sub} ({stance} stance) cond {self.before[(sub, stance)]:.3g} -> {self.after[(sub, stance)]:.3g}"
                 for sub, stance in self.repaired]
        return (f"start repaired (nearest output matrices with cond(D) <= {self.max_condition:g} along the orbit, "
                f"||dxi|| = {self.step_norm:.3g}): " + "; ".join(parts))


def _blocks(lin, degree, n_theta):
    """``[(key, index, weights, gammas)]`` per (subsystem, stance) block of an xi of output degree D.

    ``index`` (D + 1, 3, n_e) positions of the block's Bezier coefficients in xi; ``weights`` (G, D + 1)
    Bernstein weights on the phase grid; ``gammas`` (G, n_e, 3) the orbit's Gamma_i there. Cached per
    (linearization, degree, grid): the projection of :func:`tune_biped` calls it for every candidate.
    """
    key = (id(lin), degree, n_theta)
    hit = _BLOCK_CACHE.get(key)
    if hit is not None and hit[0] is lin:
        return hit[1]
    from biped_core.gains import bernstein
    from biped_core.layout import Stance
    from biped_core.poincare import SUBSYSTEMS, xi_index

    out = []
    for stance in (Stance.RIGHT, Stance.LEFT):
        pf = lin.gait.phases[stance]
        thetas = np.linspace(pf.theta_start, pf.theta_end, n_theta)
        s = (thetas - pf.theta_start) / (pf.theta_end - pf.theta_start)
        weights, _ = bernstein(degree, s)
        for sub in SUBSYSTEMS:
            gammas = np.stack([lin.decoupling.gamma(sub, stance, th) for th in thetas])
            out.append(((sub.name, stance.name.lower()), xi_index(degree, sub.name, stance), weights, gammas))
    _BLOCK_CACHE.clear()  # one linearization at a time is what a process tunes
    _BLOCK_CACHE[key] = (lin, out)
    return out


_BLOCK_CACHE: dict = {}


def _log_conditions(coeff, weights, gammas):
    """log cond(L(theta_j) Gamma(theta_j)) on the grid; coeff (D + 1, 3, n_e). inf where singular."""
    L = np.einsum("gj,jab->gab", weights, coeff)
    sv = np.linalg.svd(L @ gammas, compute_uv=False)
    with np.errstate(divide="ignore"):
        return np.log(sv[:, 0]) - np.log(sv[:, -1])


def decoupling_conditions(lin, xi, n_theta: int = DEFAULT_N_THETA) -> dict:
    """``{(subsystem, stance): max_theta cond(D_i(theta))}`` for xi of any output degree.

    Parameters
    ----------
    lin : OrbitLinearization
    xi : ((D + 1) * 78,) array
    n_theta : int
        Points of the phase grid per stance.
    """
    from biped_core.gains import degree_of_xi

    xi = np.asarray(xi, dtype=float)
    out = {}
    for key, idx, weights, gammas in _blocks(lin, degree_of_xi(xi), int(n_theta)):
        out[key] = float(np.exp(np.max(_log_conditions(xi[idx], weights, gammas))))
    return out


def condition_start(lin, xi, max_condition: float = DEFAULT_MAX_CONDITION, n_theta: int = DEFAULT_N_THETA) -> StartRepair:
    """The nearest xi whose decoupling matrices all have ``cond <= max_condition`` on the phase grid.

    Parameters
    ----------
    lin : OrbitLinearization
    xi : ((D + 1) * 78,) array
    max_condition : float > 1
    n_theta : int >= 2

    Returns
    -------
    StartRepair
        A block for which SLSQP finds no feasible point keeps its input value (and its condition number
        stays in ``after``: the caller sees it was not repaired).
    """
    if not (isinstance(max_condition, (int, float)) and math.isfinite(max_condition) and max_condition > 1.0):
        raise ValueError(f"max_condition must be a finite number > 1, got {max_condition!r}")
    if int(n_theta) < 2:
        raise ValueError(f"n_theta must be >= 2, got {n_theta!r}")
    xi_in = np.asarray(xi, dtype=float)
    if not np.all(np.isfinite(xi_in)):
        raise ValueError("xi holds NaN or inf; pass finite output matrices")
    out = xi_in.copy()
    log_c = math.log(max_condition)
    before, after, repaired = {}, {}, []
    from biped_core.gains import degree_of_xi

    for key, idx, weights, gammas in _blocks(lin, degree_of_xi(xi_in), int(n_theta)):
        c0 = xi_in[idx].copy()
        worst0 = float(np.max(_log_conditions(c0, weights, gammas)))
        before[key] = float(np.exp(worst0))
        after[key] = before[key]
        if worst0 <= log_c:
            continue

        def margin(flat, shape=c0.shape, w=weights, g=gammas):
            lc = _log_conditions(flat.reshape(shape), w, g)
            return log_c - np.where(np.isfinite(lc), lc, 1e3)

        res = so.minimize(lambda flat, c=c0.ravel(): float(np.sum((flat - c) ** 2)), c0.ravel(),
                          jac=lambda flat, c=c0.ravel(): 2.0 * (flat - c),
                          method="SLSQP", constraints=[{"type": "ineq", "fun": margin}],
                          options={"maxiter": 300, "ftol": 1e-12})
        # the SLSQP tolerance leaves the bound met to ~1e-9 in log(cond): accept that, not more
        if np.all(np.isfinite(res.x)) and float(np.min(margin(res.x))) >= -1e-6:
            out[idx] = res.x.reshape(c0.shape)
            after[key] = float(np.exp(np.max(_log_conditions(out[idx], weights, gammas))))
            repaired.append(key)
    return StartRepair(out, before, after, tuple(repaired), float(np.linalg.norm(out - xi_in)), float(max_condition))
