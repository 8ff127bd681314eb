"""The iterative BMI tuner applied to the biped: xi in R^78 of the decentralized controllers.

With ``output_degree`` D > 0 (phase-scheduled output matrices, :mod:`biped_core.gains`) xi has
(D + 1) * 78 entries (312 for D = 3); the default start is xi0 elevated to degree D (the same constant
law), so the tuner starts from the paper's rho(A(xi0)) and uses the extra freedom where it helps.

The generic :func:`bmi_tuner.tune` only sees a parameterized Jacobian. Here it is the 17x17 restriction
of the two-step Poincaré map Jacobian to the section (:mod:`biped_core.poincare`), expressed in
*balanced* coordinates: a fixed diagonal similarity T (from ``scipy.linalg.matrix_balance`` of A(xi0))
so that A_bal = T^-1 A T. A similarity changes neither eigenvalues nor the spectral radius, but the raw
Jacobian mixes radians and rad/s and is strongly non-normal (||A||_2 ~ 6000 at rho ~ 80 for xi0), which
makes the BMI's bound on cond(W) the binding constraint; balanced, ||A||_2 drops ~50x.

Two variants:

* ``method="paper"`` -- the paper's BMI (12)-(15): one Lyapunov matrix W for the two-step map.
* ``method="per_step"`` -- an extension beyond the paper: one Lyapunov matrix per step (W_R, W_L) with
  the per-step maps A = A_L A_R (:func:`bmi_tuner.tune_product`), which also bounds each one-step map.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import matrix_balance

from biped_core.gains import DEFAULT_K0, DEFAULT_K1, check_degree, elevate_xi, gains_from_xi, initial_gains, xi_from_gains
from biped_core.layout import MIRROR_X, Stance
from biped_core.poincare import OrbitLinearization, jacobian

from .algorithm import TuneResult, tune, tune_product
from .conditioning import DEFAULT_MAX_CONDITION, condition_start


#: Initial trust radius of each BMI in xi units: None, the tuner's scale-free default (the length of the
#: first phase-0 step, lowered only when the true Jacobian disagrees with the linearization). Before
#: phase 0 it had to be hand-picked here: the sensitivity-scale default (~1e-4, some dA/dxi ~ 3e4)
#: stalled at rho ~ 4, 0.3 diverged (rho to 1.8e3), 0.1 converged in five, 0.03 ended infeasible at 1.13.
#: ``bmi-tune --trust-radius R`` still sets it by hand.
DEFAULT_TRUST_RADIUS = None
#: Bound on cond(W). With 1e4 the certificate saturates before rho < 1 (measured), 1e6 does not.
DEFAULT_KAPPA = 1e6
#: The iterates of :func:`tune_biped` keep cond(D) <= this factor times its ``max_condition`` (the start's bound).
TUNE_CONDITION_FACTOR = 3.0
#: Outer iterations of :func:`tune_biped` and ``bmi-tune``: the nominal start needs 3; starts a hundred
#: times more unstable (bench/intuitive_starts.py) lower rho by a factor 2-3 per iteration and need 10-25,
#: and start 24 reaches the target in 32 (its stagnation restart comes at iteration 29).
DEFAULT_MAX_ITER = 40


@dataclass
class BipedJacobian:
    """A(xi) and dA/dxi of the biped in balanced section coordinates, with a one-entry cache.

    Attributes
    ----------
    lin : OrbitLinearization
    k0, k1 : float
        PD gains of the output dynamics (fixed during tuning).
    T : (17,) array
        Diagonal of the balancing similarity (A_bal = T^-1 A_section T).
    evaluations : int
        Number of (A, dA) computations so far.
    seconds : float
        Time spent in them.
    """

    lin: OrbitLinearization
    k0: float
    k1: float
    T: np.ndarray = field(default=None)
    evaluations: int = 0
    seconds: float = 0.0
    impact_correction: float = 0.0

    def __post_init__(self):
        from biped_core.poincare import section_basis

        self.V_R = section_basis(self.lin)
        # The left-stance section is the mirror image of the right one on a symmetric gait; an asymmetric
        # (two-step) gait has its own.
        self.V_L = MIRROR_X @ self.V_R if self.lin.gait.symmetric else section_basis(self.lin, Stance.LEFT)
        self._key = None
        self._val = None
        if self.T is None:
            A0 = self._raw(xi_from_gains(*initial_gains(k0=self.k0, k1=self.k1)), sensitivity=False)["A"]
            _, (scale, _) = matrix_balance(A0, permute=False, separate=True)
            self.T = np.asarray(scale, dtype=float)

    def _raw(self, xi, sensitivity=True):
        # A alone when only A is asked for (the tuner's line-search trials and its final check): at output
        # degree 3 the forward sensitivities cost ~60x the Jacobian itself (6 s against 0.1 s of CPU).
        key = np.asarray(xi, dtype=float).tobytes()
        if key != self._key or (sensitivity and self._val["dA"] is None):
            t0 = time.perf_counter()
            J = jacobian(self.lin, xi, k0=self.k0, k1=self.k1, sensitivity=sensitivity, impact_correction=self.impact_correction)
            VR, VL = self.V_R, self.V_L
            MR, ML = J.step_maps[Stance.RIGHT], J.step_maps[Stance.LEFT]
            self._val = {
                "J": J,
                "A": VR.T @ J.A @ VR,
                "dA": np.einsum("ia,kij,jb->kab", VR, J.dA, VR) if sensitivity else None,
                "AR": VL.T @ MR @ VR,
                "AL": VR.T @ ML @ VL,
            }
            self._key = key
            self.evaluations += 1
            self.seconds += time.perf_counter() - t0
        return self._val

    def _bal(self, M):
        return (M / self.T[:, None]) * self.T[None, :] if M.ndim == 2 else (M / self.T[None, :, None]) * self.T[None, None, :]

    def A(self, xi) -> np.ndarray:
        """(17, 17) balanced section Jacobian."""
        return self._bal(self._raw(xi, sensitivity=False)["A"])

    def dA(self, xi) -> np.ndarray:
        """(p, 17, 17) its sensitivity (p = len(xi))."""
        return self._bal(self._raw(xi)["dA"])

    def spectral_radius(self, xi) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self._raw(xi, sensitivity=False)["A"]))))

    # per-step factors (balanced): A = A_L A_R
    def factors(self, xi):
        raw = self._raw(xi, sensitivity=False)
        return [self._bal(raw["AR"]), self._bal(raw["AL"])]

    def factor_sensitivities(self, xi):
        J = self._raw(xi)["J"]
        VR, VL = self.V_R, self.V_L
        sR = np.einsum("ia,kij,jb->kab", VL, J.step_sensitivities[Stance.RIGHT], VR)
        sL = np.einsum("ia,kij,jb->kab", VR, J.step_sensitivities[Stance.LEFT], VL)
        return [self._bal(sR), self._bal(sL)]


@dataclass(frozen=True)
class BipedTuning:
    """Outcome of :func:`tune_biped`.

    Attributes
    ----------
    result : TuneResult
        The generic tuner's result (``spectral_radius`` of the true A(xi)).
    xi0, xi : (p,) arrays
        p = (output_degree + 1) * 78.
    rho_initial, rho_final : float
    human, prosthesis : LocalGains
        The tuned gains (k0, k1 unchanged).
    method : str
    wall_s : float
        Whole tuning: sensitivities + every BMI.
    jacobian_s : float
        Part of it spent computing A and dA.
    output_degree : int
        Bezier degree of the output matrices (0: the paper's 78 parameters).
    start_repair : StartRepair or None
        :func:`bmi_tuner.conditioning.condition_start` applied to xi0 (None if it was turned off); the
        BMI iteration starts from ``start_repair.xi``.
    rho_start : float
        rho(A) where the BMI iteration started (``rho_initial`` unless the start was repaired).
    """

    result: TuneResult
    xi0: np.ndarray
    xi: np.ndarray
    rho_initial: float
    rho_final: float
    human: object
    prosthesis: object
    method: str
    wall_s: float
    jacobian_s: float
    output_degree: int = 0
    start_repair: object = None
    rho_start: float = math.nan


def tune_biped(
    lin: OrbitLinearization,
    xi0: np.ndarray | None = None,
    *,
    k0: float = DEFAULT_K0,
    k1: float = DEFAULT_K1,
    method: str = "paper",
    w: float = 1.0,
    max_iter: int = DEFAULT_MAX_ITER,
    target: float = 0.5,
    progress=None,
    verbose: bool | int = False,
    output_degree: int = 0,
    max_condition: float | None = DEFAULT_MAX_CONDITION,
    impact_correction: float = 0.0,
    **tune_options,
) -> BipedTuning:
    """Run the iterative BMI on the biped from xi0 (default: :func:`biped_core.gains.initial_gains`).

    Parameters
    ----------
    lin : OrbitLinearization
        From :func:`biped_core.poincare.linearize_orbit`.
    method : {"paper", "per_step"}
    target : float
        Stop when rho(A(xi)) < target (the issue asks for <= 0.5; the paper reached 0.4908).
    output_degree : int
        Bezier degree D of the output matrices in the phase; xi0 (default or given at a lower degree)
        is elevated to D, which leaves the law unchanged.
    max_condition : float or None
        Repair the start first (:func:`bmi_tuner.conditioning.condition_start`): every output matrix
        whose decoupling matrix has a condition number above this somewhere on the orbit is moved to
        the nearest one that has not (well-conditioned ones are untouched; the nominal start is); and
        the same projection, with the bound ``TUNE_CONDITION_FACTOR`` (3) times larger, is applied to
        every candidate of the iteration (``tune(project=...)``), so that every iterate keeps it. None:
        start from xi0 as given, no bound.
    impact_correction : float
        ``LocalGains.impact_correction`` of both controllers (0: the paper's law): xi is tuned for the law
        with the post-impact correction, whose exact Jacobian :func:`biped_core.poincare.jacobian` gives.
    tune_options
        Passed to :func:`bmi_tuner.tune` / :func:`bmi_tuner.tune_product` (e.g. ``kappa``).
    """
    if method not in ("paper", "per_step"):
        raise ValueError(f"method must be 'paper' or 'per_step', got {method!r}")
    t0 = time.perf_counter()
    degree = check_degree(output_degree)
    xi0 = xi_from_gains(*initial_gains(k0=k0, k1=k1)) if xi0 is None else np.asarray(xi0, dtype=float)
    xi0 = elevate_xi(xi0, degree)
    bj = BipedJacobian(lin, k0, k1, impact_correction=impact_correction)
    try:
        rho0 = bj.spectral_radius(xi0)
    except (ValueError, np.linalg.LinAlgError):  # a singular decoupling matrix at xi0: no law there at all
        if max_condition is None:
            raise
        rho0 = math.inf
    repair = None
    xi_start = xi0
    if max_condition is not None:
        repair = condition_start(lin, xi0, max_condition)
        xi_start = repair.xi
        if repair.repaired and verbose:
            print(f"[bmi] {repair.describe()}", flush=True)
    rho_start = bj.spectral_radius(xi_start) if repair is not None and repair.repaired else rho0
    # bmi_time_limit=None: a wall-time cap would make the iterates depend on the machine's load; each
    # BMI is still bounded by max_inner SDPs (30), ~0.5-4 s here.
    opts = dict(w=w, max_iter=max_iter, target=target, progress=progress, verbose=verbose,
                trust_radius=DEFAULT_TRUST_RADIUS, kappa=DEFAULT_KAPPA, bmi_time_limit=None)
    if max_condition is not None:
        # every candidate of the outer iteration keeps the decoupling matrices well conditioned (the
        # linearization does not see D's conditioning; near-singular D made rho hypersensitive and the
        # iteration stall, bench/intuitive_starts.py start 13), with room above the start's bound: at the
        # bound itself the repaired starts sit on its boundary, where projected steps stalled (start 52)
        bound = TUNE_CONDITION_FACTOR * max_condition
        opts["project"] = lambda x: condition_start(lin, x, bound).xi
    opts.update(tune_options)
    if method == "paper":
        res = tune(bj.A, bj.dA, xi_start, **opts)
    else:
        res = tune_product(bj.factors, bj.factor_sensitivities, xi_start, **opts)
    hum, pro = gains_from_xi(res.xi, k0=k0, k1=k1, impact_correction=impact_correction)
    return BipedTuning(
        result=res,
        xi0=xi0,
        xi=np.asarray(res.xi),
        rho_initial=rho0,
        rho_final=bj.spectral_radius(res.xi),
        human=hum,
        prosthesis=pro,
        method=method,
        wall_s=time.perf_counter() - t0,
        jacobian_s=bj.seconds,
        output_degree=degree,
        start_repair=repair,
        rho_start=rho_start,
    )


def refine_biped(lin: OrbitLinearization, xi: np.ndarray, *, k0: float = DEFAULT_K0, k1: float = DEFAULT_K1,
                 horizon: int = 10, max_iter: int = 200, time_limit: float | None = 600.0, progress=None,
                 verbose: bool = False, impact_correction: float = 0.0):
    """Transient-growth refinement (:func:`bmi_tuner.refine.refine_transient`) of the biped's xi, in the
    same balanced section coordinates as :func:`tune_biped`. An extension beyond the paper."""
    from .refine import refine_transient

    bj = BipedJacobian(lin, k0, k1, impact_correction=impact_correction)
    return refine_transient(bj.A, bj.dA, xi, horizon=horizon, max_iter=max_iter, time_limit=time_limit,
                            progress=progress, verbose=verbose)
