"""The periodic walk of a mismatched plant: the fixed point of its own stride map, its stability, its margins.

The controllers keep the nominal model (gait x*, u*(theta), decoupling), so on a plant with other masses
the nominal orbit is no longer invariant and x* is no longer a fixed point of the stride map. Whether the
mismatched plant still walks periodically, how stable that walk is and how much contact margin it keeps is
a question about the plant's OWN fixed point x_m = P_m(x_m) of the two-step map P_m (start of a right
stance to the next), which this module finds and analyses:

* :func:`plant_orbit` solves P_m(x) - x = 0 by Newton's method on the full nonlinear hybrid model
  (:func:`biped_core.poincare_check.poincare_map`'s two steps), with a central-difference Jacobian at the
  start, Broyden rank-one updates along the iteration, a backtracking line search (a trial point whose two
  steps fall is a failed trial, not an error) and a fresh central-difference Jacobian when a direction
  fails. The result (:class:`PlantOrbit`) carries status, iterations and residual, the fixed point, the
  central-difference Jacobian A_m = dP_m/dx at it, its eigenvalues, and the margins of the periodic walk
  (smallest normal force, largest friction ratio, largest torque, step times and vectors).
* The stride map holds the stance foot down whatever its normal force (``SimOptions.check_normal_force``
  off): a periodic walk whose foot would lift off is still found, and its margins say so. A negative
  ``min_normal_force_n`` means that no walk of these gains exists on this plant near that orbit; the
  simulator's walks stop there with "the stance foot would lift off".
* The Jacobian is by differences because the exact machinery of :mod:`biped_core.poincare` linearizes
  along the *invariant* orbit only; at x* on the nominal plant the two agree (tested), which checks the
  differences.
* A has a near-zero eigenvalue along the flow (a shift along the orbit; :mod:`biped_core.poincare`), so
  rho(A_m) is the plain spectral radius. rho(A_m) < 1 means the mismatched walk is locally exponentially
  stable; then a walk started at x* falls only if x* - x_m lies outside that walk's basin, or if the walk
  itself violates a contact constraint (its margins).

Near the nominal plant, x_m - x* = (I - A)^-1 E d + O(d^2) with E the disturbance channel of
:mod:`biped_core.disturbances` (tested): the linear prediction the robust tuner works with, which this
module extends to finite mismatch.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import ParameterError
from .layout import NX, STATE_LABELS
from .simulate import SimOptions, simulate

#: Integrator tolerance of the stride map here (DOP853 rtol = atol): the differences with FD_STEP divide
#: its ~1e-10 error by 2e-5, leaving ~1e-5 absolute noise on Jacobian entries of size 1..1e3 -- three
#: digits of the eigenvalues that matter (|lambda| ~ 0.1..1), at a third of the cost of rtol 1e-13.
MAP_RTOL = 1e-10
#: Central-difference step on the state (rad, rad/s).
FD_STEP = 1e-5
#: Newton stops when ||P_m(x) - x||_inf is below this (rad, rad/s): 1e3 x the map's integration error.
FIXED_POINT_TOL = 1e-7
#: Backtracking factors of the line search.
LINE_SEARCH = (1.0, 0.5, 0.25, 0.125, 0.0625)
#: Statuses of :class:`PlantOrbit`.
CONVERGED, MAX_ITER, FELL, STALLED = "converged", "max_iter", "fell", "stalled"

@dataclass(frozen=True)
class OrbitMargins:
    """Contact and actuation margins of the periodic walk (both steps of one stride).

    Over every sample of the stride, including its start (the post-impact state, where the new stance
    foot's force is first loaded) and each pre-impact state.

    Attributes
    ----------
    min_normal_force_n : float
        Smallest stance-foot normal force, N (> 0: the stance foot stays on the ground).
    max_friction_ratio : float
        Largest tangential over normal force (the friction cone needs it below mu).
    max_abs_torque_nm : float
        Largest joint torque, N m.
    step_times_s : (2,) tuple
        Durations of the right and the left stance, s.
    step_vectors_m : (2, 3) tuple
        New stance foot minus old stance foot at each impact (world axes), m.
    """

    min_normal_force_n: float
    max_friction_ratio: float
    max_abs_torque_nm: float
    step_times_s: tuple
    step_vectors_m: tuple


@dataclass(frozen=True)
class PlantOrbit:
    """Result of :func:`plant_orbit`.

    Attributes
    ----------
    status : str
        ``"converged"`` (residual below ``tol``), ``"max_iter"``, ``"fell"`` (the two steps from the start
        fall: there is nothing to iterate on) or ``"stalled"`` (no trial point along a fresh Newton
        direction lowered the residual).
    iterations : int
        Newton steps taken.
    residual : float
        ||P_m(x) - x||_inf at ``x``, rad and rad/s.
    x : (18,) array
        The (approximate) fixed point: the state at the start of a right stance.
    jacobian : (18, 18) array or None
        Central differences of P_m at ``x`` (None unless converged).
    eigenvalues : (18,) complex array or None
        Of ``jacobian``, by decreasing modulus.
    margins : OrbitMargins or None
        Of the stride from ``x`` (None if it falls).
    distance_from_start : float
        ||x - x0||_2 (rad and rad/s): how far the mismatched walk is from where the iteration started
        (x* for a walk started on the nominal orbit).
    map_evaluations : int
    wall_s : float
    message : str
    """

    status: str
    iterations: int
    residual: float
    x: np.ndarray
    jacobian: np.ndarray | None
    eigenvalues: np.ndarray | None
    margins: OrbitMargins | None
    distance_from_start: float
    map_evaluations: int
    wall_s: float
    message: str = ""

    @property
    def rho(self) -> float | None:
        """Spectral radius of the Jacobian at the fixed point (None unless converged)."""
        return None if self.eigenvalues is None else float(np.abs(self.eigenvalues[0]))

    def dominant_mode(self, n: int = 3) -> list[tuple[str, float]]:
        """The ``n`` states with the largest share of the eigenvector of the largest eigenvalue:
        ``[(state name, |v_i| / ||v||_2), ...]`` (angles in rad, rates in rad/s, as the state)."""
        if self.jacobian is None:
            return []
        w, V = np.linalg.eig(self.jacobian)
        v = np.abs(V[:, int(np.argmax(np.abs(w)))])
        v = v / np.linalg.norm(v)
        order = np.argsort(v)[::-1][:n]
        return [(STATE_LABELS[i], float(v[i])) for i in order]

    def as_dict(self) -> dict:
        """JSON-ready summary (eigenvalues as [re, im] pairs)."""
        m = self.margins
        return {
            "status": self.status,
            "iterations": self.iterations,
            "residual": self.residual,
            "x": [float(v) for v in self.x],
            "rho": self.rho,
            "eigenvalues": None if self.eigenvalues is None else [[float(e.real), float(e.imag)] for e in self.eigenvalues],
            "dominant_mode": self.dominant_mode(),
            "margins": None if m is None else {
                "min_normal_force_n": m.min_normal_force_n, "max_friction_ratio": m.max_friction_ratio,
                "max_abs_torque_nm": m.max_abs_torque_nm, "step_times_s": list(m.step_times_s),
                "step_vectors_m": [list(v) for v in m.step_vectors_m],
            },
            "distance_from_start": self.distance_from_start,
            "map_evaluations": self.map_evaluations,
            "wall_s": self.wall_s,
            "message": self.message,
        }  # fmt: skip


class _Map:
    """P_m(x) with an evaluation count; ``None`` when the two steps fall."""

    def __init__(self, plant, controller, rtol: float):
        self.plant, self.controller, self.rtol, self.count = plant, controller, rtol, 0
        self.falls, self.last_fall = 0, ""

    def run(self, x: np.ndarray):
        self.count += 1
        # the foot is held whatever the contact force: the orbit is found where it exists, and its margins
        # say whether the stance foot would stay down on it (the simulator's normal-force check, off here)
        opts = SimOptions(rtol=self.rtol, atol=self.rtol, check_normal_force=False)
        res = simulate(self.plant, x, self.controller, 2, options=opts, raise_on_fall=False)
        if res.status == "completed" and res.n_steps == 2:
            return res
        self.falls += 1
        self.last_fall = res.reason
        return None

    def fall_note(self) -> str:
        return f"{self.falls} trial strides fell (last: {self.last_fall})" if self.falls else ""

    def __call__(self, x: np.ndarray) -> np.ndarray | None:
        res = self.run(x)
        return None if res is None else res.steps[-1].x_plus

    def jacobian(self, x: np.ndarray, step: float) -> np.ndarray | None:
        """Central differences (18, 18); None if a perturbed stride falls."""
        J = np.zeros((NX, NX))
        for j in range(NX):
            e = np.zeros(NX)
            e[j] = step
            hi, lo = self(x + e), self(x - e)
            if hi is None or lo is None:
                return None
            J[:, j] = (hi - lo) / (2 * step)
        return J


def orbit_margins(res) -> OrbitMargins:
    """:class:`OrbitMargins` of a two-step :class:`~biped_core.simulate.SimulationResult`."""
    return OrbitMargins(
        min_normal_force_n=float(np.min(res.normal_force)),
        max_friction_ratio=float(np.max(res.friction_ratio)),
        max_abs_torque_nm=float(np.max(np.abs(res.u))),
        step_times_s=tuple(float(s.t_impact - s.t_start) for s in res.steps),
        step_vectors_m=tuple(tuple(float(c) for c in s.step_vector) for s in res.steps),
    )


def plant_orbit(
    plant,
    controller,
    x0: np.ndarray,
    *,
    tol: float = FIXED_POINT_TOL,
    max_iter: int = 30,
    rtol: float = MAP_RTOL,
    step: float = FD_STEP,
    jacobian0: np.ndarray | None = None,
    progress: Callable[[int, float, float], None] | None = None,
) -> PlantOrbit:
    """Fixed point of the two-step stride map of ``plant`` under ``controller``, from the guess ``x0``.

    Parameters
    ----------
    plant : BipedModel
        The plant (e.g. built with other mass scales than the controllers' model).
    controller : callable
        ``u = controller(t, x, stance)`` (:func:`biped_core.closed_loop.decentralized_controller`); reset
        at the start of every stride.
    x0 : (18,) array
        Start of a right stance: the initial guess (x* of the gait, or the fixed point of a nearby plant).
    tol : float
        Residual ||P_m(x) - x||_inf to stop at, rad and rad/s.
    max_iter : int
        Newton steps at most.
    rtol : float
        Integrator tolerance of the map.
    step : float
        Central-difference step of the Jacobians.
    jacobian0 : (18, 18) array, optional
        A Jacobian of the map near ``x0`` to start Broyden's model from (the one of a nearby plant, in a
        continuation); default: central differences at ``x0``.
    progress : callable, optional
        ``progress(iteration, residual, step length)`` after every accepted step.

    Returns
    -------
    PlantOrbit

    Raises
    ------
    ParameterError
        For an ``x0`` that is not 18 finite numbers or a non-positive ``tol`` / ``step`` / ``max_iter``.
    """
    t0 = time.perf_counter()
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (NX,) or not np.all(np.isfinite(x0)):
        raise ParameterError(f"x0 must be {NX} finite numbers (the state at the start of a right stance), got shape {x0.shape}")
    if not (tol > 0 and step > 0 and max_iter >= 1):
        raise ParameterError(f"tol and step must be > 0 and max_iter >= 1, got tol={tol!r}, step={step!r}, max_iter={max_iter!r}")
    if jacobian0 is not None and np.shape(jacobian0) != (NX, NX):
        raise ParameterError(f"jacobian0 must be ({NX}, {NX}), got {np.shape(jacobian0)}")
    P = _Map(plant, controller, rtol)
    eye = np.eye(NX)

    def done(status, x, r, it, msg=""):
        J = eig = margins = None
        if status == CONVERGED:
            J = P.jacobian(x, step)
            if J is None:
                msg = (msg + "; " if msg else "") + "a perturbed stride of the Jacobian fell"
            else:
                eig = np.linalg.eigvals(J)
                eig = eig[np.argsort(-np.abs(eig), kind="stable")]
        res = P.run(x)
        if res is not None:
            margins = orbit_margins(res)
        note = P.fall_note()
        if note and status != CONVERGED:
            msg = f"{msg}; {note}" if msg else note
        return PlantOrbit(status, it, float(r), x.copy(), J, eig, margins, float(np.linalg.norm(x - x0)), P.count,
                          time.perf_counter() - t0, msg)  # fmt: skip

    x = x0.copy()
    px = P(x)
    if px is None:
        return done(FELL, x, np.inf, 0, "the two steps from x0 fall")
    r = px - x
    rn = float(np.max(np.abs(r)))
    G = None if jacobian0 is None else np.asarray(jacobian0, dtype=float) - eye  # approximation of dP/dx - I
    fresh = False
    for it in range(max_iter + 1):
        if rn < tol:
            return done(CONVERGED, x, rn, it)
        if it == max_iter:
            break
        if G is None:
            J = P.jacobian(x, step)
            if J is None:
                return done(STALLED, x, rn, it, "a perturbed stride of the Jacobian fell")
            G, fresh = J - eye, True
        dx = np.linalg.solve(G, -r)
        accepted = False
        for t in LINE_SEARCH:
            xt = x + t * dx
            pt = P(xt)
            if pt is None:
                continue
            rt = pt - xt
            rtn = float(np.max(np.abs(rt)))
            if rtn < rn:
                s, y = xt - x, rt - r
                G = G + np.outer(y - G @ s, s) / float(s @ s)  # Broyden's rank-one update of dP/dx - I
                x, r, rn, fresh, accepted = xt, rt, rtn, False, True
                if progress is not None:
                    progress(it + 1, rn, t)
                break
        if not accepted:
            if fresh:
                return done(STALLED, x, rn, it, "no step along a fresh Newton direction lowered the residual")
            G = None  # the Broyden model went stale: differences again at x
    return done(MAX_ITER, x, rn, max_iter, f"max_iter = {max_iter} Newton steps reached")


@dataclass(frozen=True)
class ContinuationPoint:
    """One level of :func:`orbit_continuation`: the mismatch level and the orbit found there."""

    level: float
    orbit: PlantOrbit


def orbit_continuation(
    make_plant: Callable[[float], object],
    controller,
    levels,
    x0: np.ndarray,
    *,
    max_halvings: int = 3,
    progress: Callable[[ContinuationPoint], None] | None = None,
    **kwargs,
) -> list[ContinuationPoint]:
    """Follow the plant's fixed point along mismatch ``levels`` (e.g. mass scales 0.95, 0.9, ... 0.7).

    Each level starts from the previous level's fixed point and Jacobian. When a level fails (the
    iteration stalls, falls or does not converge), up to ``max_halvings`` intermediate levels are tried
    between the last solved one and it, so that the list ends where the periodic walk is lost to within
    that resolution. The list holds every attempted level in order, the failed one last if any.

    Parameters
    ----------
    make_plant : callable
        ``make_plant(level) -> BipedModel``.
    controller : callable
        As for :func:`plant_orbit`.
    levels : sequence of float
        Mismatch levels in the order to follow them, starting next to the nominal one.
    x0 : (18,) array
        Guess for the first level (x* of the gait).
    kwargs
        Passed to :func:`plant_orbit`.
    """
    out: list[ContinuationPoint] = []
    x, J = np.asarray(x0, dtype=float), None
    last = None  # last solved level
    for target in (float(v) for v in levels):
        level, halvings = target, 0  # intermediate levels inserted before this target
        while True:
            orbit = plant_orbit(make_plant(level), controller, x, jacobian0=J, **kwargs)
            point = ContinuationPoint(level, orbit)
            out.append(point)
            if progress is not None:
                progress(point)
            if orbit.status == CONVERGED:
                x, J, last = orbit.x, orbit.jacobian, level
                if level == target:
                    break
                level = target  # an intermediate level solved: try the target again from it
                continue
            if last is None or halvings >= max_halvings:
                return out
            halvings += 1
            level = 0.5 * (last + level)
    return out
