"""One BMI (12)-(15) by trust-region sequential SDP with exact acceptance, in named pieces.

:mod:`bmi_tuner.algorithm` documents the mathematics. The pieces:

* :class:`_State` -- the current accepted point (dxi, W, mu), its merit, the phase and trust radii;
* :meth:`BMISolver.solve` -- the phase machine (phase 1: raise mu above the floor; phase 2: the
  paper's objective with mu kept above the floor) and the stopping rules;
* :meth:`BMISolver._line_search` -- exact acceptance on the segment to the SDP's candidate, with
  the extrapolation of a good full step and the cut of a step that crosses the floor;
* :func:`_update_trust_region` -- the radius update from the ratio of actual to predicted decrease.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from . import statuses as st
from ._sdp import LinearizedSDP, SDPSolution
from .linalg import best_mu_cyclic, lyapunov_start_cyclic, product, spectral_radius

#: Trust-region constants (dimensionless).
_TR_GOOD, _TR_POOR = 0.5, 0.25
_R_W_START = 0.5
_R_W_MAX = 0.9  # < 1 keeps I + D > 0
_R_COLLAPSED = 1e-9
_LINE_SEARCH = (1.0, 0.5, 0.25)
_EXTRAPOLATE = (2.0, 4.0, 8.0)
_CROSSING_BISECTIONS = 8
#: Relative margin of the Lyapunov start gamma = rho(A_hat) (1 + margin) (capped for Schur starts).
_LYAP_MARGIN = 1e-2
#: The SDP asks for mu >= 1.5 * floor (when the current point allows it) so that linearization errors
#: still leave the exact mu above the floor.
_FLOOR_SDP = 1.5
#: Phase 1 minimizes -mu + c * eta / r0^2 (r0 the initial trust radius, so the weight does not depend
#: on the units of xi), c = 2e-2, divided by 10 each time phase 1 stalls with mu below the floor, down
#: to 1e-6; a stall there with mu <= 0 means 'infeasible'.
_PHASE1_ETA_WEIGHT = 2e-2
_PHASE1_ETA_WEIGHT_MIN = 1e-6
#: Phase 1 has stalled after this many consecutive rounds (rejected ones included) that raised mu by
#: less than _PHASE1_MIN_GAIN * min(1, |mu|): relative below |mu| = 1, because on problems whose
#: Jacobian is close to I (an Euler map I + h M) mu itself is O(h) and an absolute threshold would
#: call every round slow.
_PHASE1_SLOW_ROUNDS = 3
#: A BMI is at the conditioning bound after this many consecutive rejected rounds whose candidates
#: violated cond(W) <= kappa even after :func:`cap_condition` (measured on the degree-3 biped, n = 17,
#: p = 312: 18 of the first BMI's 30 SDPs were such rounds, every one rejected, while the phase-1
#: continuation on the eta weight went on); phase 1 then skips the rest of the continuation and phase 2
#: stops with status ``"kappa_bound"``.
_KAPPA_ROUNDS = 2
_PHASE1_MIN_GAIN = 1e-3
_PHASE1_MIN_GAIN_FLOOR = 1e-9


def _lin(factors, S, dxi):
    return [F + np.tensordot(dxi, Sj, axes=1) for F, Sj in zip(factors, S)]


def normalize(Ws):
    """Scale the tuple of Lyapunov matrices jointly so that the smallest eigenvalue over all is 1.

    The LMIs are jointly homogeneous in (W_1, ..., W_m). Returns the scaled tuple and the joint
    condition number ``max lambda_max / min lambda_min`` (``(None, inf)`` if one is not positive
    definite).
    """
    Ws = tuple(0.5 * (W + W.T) for W in Ws)
    evs = [np.linalg.eigvalsh(W) for W in Ws]
    lo = min(e[0] for e in evs)
    hi = max(e[-1] for e in evs)
    if lo <= 0 or not all(np.all(np.isfinite(e)) for e in evs):
        return None, math.inf
    return tuple(W / lo for W in Ws), hi / lo


def cap_condition(Ws, kappa):
    """Raise the eigenvalues of the W_j below ``lambda_max / kappa`` (lambda_max over all factors) to it.

    The SDP does not carry the bound ``cond(W) <= kappa`` (it is checked on each candidate, see
    :mod:`bmi_tuner._sdp`), so near the bound its candidates overshoot it. This is a repair, not a
    projection: the returned tuple (normalized as by :func:`normalize`) has joint condition number
    <= kappa and the same eigenvectors, and its exact mu is recomputed by the caller like any candidate's.
    """
    decs = [np.linalg.eigh(0.5 * (W + W.T)) for W in Ws]
    hi = max(w[-1] for w, _ in decs)
    floor = hi / kappa * (1.0 + 1e-9)  # the relative margin keeps the rounded condition number <= kappa
    out = tuple((V * np.maximum(w, floor)) @ V.T for w, V in decs)
    return normalize(out)


def _blend(W0, W1, t):
    """``(1 - t) W0 + t W1`` factor by factor (convex for 0 <= t <= 1; t > 1 extrapolates)."""
    return tuple((1.0 - t) * a + t * b for a, b in zip(W0, W1))


@dataclass
class BMIOutcome:
    """What one BMI returns to the outer loop (see ``IterationRecord`` for the meaning)."""

    dxi: np.ndarray
    W: tuple
    mu: float
    status: str
    mu_start: float = math.nan
    inner: int = 0
    phase1: int = 0
    sdp_seconds: float = 0.0
    solver_status: str = ""
    fallbacks: int = 0


@dataclass
class _State:
    """The current accepted point of a BMI and the search's bookkeeping."""

    d: np.ndarray
    W: tuple
    mu: float
    f: float = math.nan
    phase: int = 1
    floor: float = 0.0  # phase-2 floor of mu, fixed once phase 2 starts
    r_xi: float = 1.0
    r_W: float = _R_W_START
    eta_weight: float = _PHASE1_ETA_WEIGHT  # phase-1 weight of eta (continuation)
    slow: int = 0  # consecutive phase-1 rounds that raised mu by less than the minimal gain
    capped: int = 0  # consecutive rejected rounds whose full step violated cond(W) <= kappa


@dataclass
class _Trial:
    """An exactly evaluated point on the segment from the current point to the SDP's candidate."""

    t: float
    d: np.ndarray
    W: tuple
    mu: float
    f: float


def _update_trust_region(s: _State, trial: _Trial | None, ratio: float, step: float) -> None:
    """Trust-region update: double after a good full step that used the region, halve after a poor
    one, shrink by 4 after a rejection. ``step`` is the accepted length relative to r_xi."""
    if trial is None:
        s.r_xi *= 0.25
        s.r_W *= 0.25
    elif trial.t >= 1.0 and ratio > _TR_GOOD and step > 0.5:
        s.r_xi *= 2.0
        s.r_W = min(2.0 * s.r_W, _R_W_MAX)
    elif ratio < _TR_POOR:
        s.r_xi *= 0.5
        s.r_W *= 0.5


class BMISolver:
    """Solves BMIs of fixed size (n states, p parameters, m factors), re-using one compiled SDP."""

    def __init__(self, n, p, opts):
        self.n, self.p, self.o = n, p, opts
        t0 = time.perf_counter()
        self.sdp = LinearizedSDP(n, p, opts["eps"], opts["m"])
        self.sdp.setup_seconds = time.perf_counter() - t0
        self.compiled = False
        self._over_kappa = False

    # -- convex solves ---------------------------------------------------------------------------
    def _solve_sdp(self, out: BMIOutcome) -> SDPSolution:
        sol = self.sdp.solve(self.o["solver"])
        out.inner += 1
        out.sdp_seconds += sol.seconds
        if sol.usable or self.o["fallback"] is None:
            return sol
        fb = self.sdp.solve(self.o["fallback"])
        out.inner += 1
        out.sdp_seconds += fb.seconds
        if fb.usable:
            return SDPSolution(fb.W, fb.dxi, fb.mu, fb.objective, fb.status, fb.solver, fb.seconds,
                               note=f"{fb.solver} fallback after {sol.solver}: {sol.status}", iterations=fb.iterations)
        return SDPSolution(None, None, math.nan, math.nan, f"{sol.solver}: {sol.status}; {fb.solver}: {fb.status}", fb.solver, sol.seconds + fb.seconds)

    # -- exact evaluation ------------------------------------------------------------------------
    def _exact_mu(self, d, W):
        return best_mu_cyclic(_lin(self._F, self._S, d), W) - self.o["eps"]

    def _weights(self, s: _State):
        if s.phase == 1:
            return 1.0, s.eta_weight / self._r0**2
        return self.o["w"], 1.0

    def _merit(self, s: _State, mu, d):
        wm, we = self._weights(s)
        return -wm * mu + we * float(d @ d)

    def _evaluate(self, s: _State, sol: SDPSolution, t: float) -> _Trial | None:
        d_t = s.d + t * (sol.dxi - s.d)
        if float(np.linalg.norm(d_t)) > self._max_step:
            return None  # outside the outer radius (where the true Jacobian disagreed with the linearization)
        W_t, cond = normalize(_blend(s.W, sol.W, t))
        if W_t is None:
            return None
        if cond > self.o["kappa"]:
            self._over_kappa = True
            W_t, cond = cap_condition(W_t, self.o["kappa"])
            if W_t is None or cond > self.o["kappa"]:  # pragma: no cover - guarded by the margin of cap_condition
                return None
        mu_t = self._exact_mu(d_t, W_t)
        return _Trial(t, d_t, W_t, mu_t, self._merit(s, mu_t, d_t))

    # -- the pieces of a round -------------------------------------------------------------------
    def _start(self, d0, W_prev, r0) -> _State:
        """Start point: dxi = d0 (phase 0's step, or 0) with the Lyapunov matrix of A_hat(d0) / gamma,
        or the previous outer iteration's W if it certifies a larger mu."""
        o = self.o
        lin0 = _lin(self._F, self._S, d0)
        # gamma = r (1 + margin) with the default 1 % margin, but at most halfway to 1 when r < 1, so that a
        # Schur start (e.g. phase 0's point) starts with mu > 0
        r = spectral_radius(product(lin0)) ** (1.0 / len(lin0))
        margin = _LYAP_MARGIN if r >= 1.0 else min(_LYAP_MARGIN, max(0.5 * (1.0 - r) / max(r, 1e-300), 1e-9))
        W, _ = lyapunov_start_cyclic(lin0, o["kappa"], rel_margin=margin)
        W, _ = normalize(W)
        mu = self._exact_mu(d0, W)
        if W_prev is not None:
            mu_prev = self._exact_mu(d0, W_prev)
            if mu_prev > mu:
                W, mu = W_prev, mu_prev
        s = _State(d0.copy(), W, mu, phase=1 if mu < o["mu_min"] else 2, floor=min(o["mu_min"], mu), r_xi=r0)
        s.f = self._merit(s, s.mu, s.d)
        return s

    def _line_search(self, s: _State, sol: SDPSolution) -> _Trial | None:
        """Exact acceptance with backtracking on the segment to the candidate (W(t) is a convex
        combination of positive definite matrices), then the extrapolation of an accepted full step
        while the exact objective keeps falling (the model is often pessimistic along a good
        direction), then the cut of a phase-1 step that crosses the floor."""
        # phase 1 may trade mu for a shorter step, but never gives up a certificate (mu > 0) it has
        floor_ok = (0.0 if s.mu > 0 else -math.inf) if s.phase == 1 else s.floor
        acc = None
        self._over_kappa = False
        for t in _LINE_SEARCH:
            tr = self._evaluate(s, sol, t)
            if tr is not None and tr.mu >= floor_ok and tr.f < s.f:
                acc = tr
                break
        if acc is None:
            return None
        if acc.t == 1.0:
            for t in _EXTRAPOLATE:
                tr = self._evaluate(s, sol, t)
                if tr is None or not (tr.mu >= floor_ok and tr.f < acc.f):
                    break
                acc = tr
        if s.phase == 1 and acc.mu >= _FLOOR_SDP * self.o["mu_min"] and s.mu < self.o["mu_min"]:
            acc = self._cut_at_floor(s, sol, acc)
        return acc

    def _cut_at_floor(self, s: _State, sol: SDPSolution, acc: _Trial) -> _Trial:
        """Shortest part of a floor-crossing step that still reaches 1.5 * floor (bisection on the exact
        mu), so phase 2 starts with a small dxi."""
        goal = _FLOOR_SDP * self.o["mu_min"]
        lo, hi, sel = 0.0, acc.t, acc
        for _ in range(_CROSSING_BISECTIONS):
            mid = 0.5 * (lo + hi)
            tr = self._evaluate(s, sol, mid)
            if tr is not None and tr.mu >= goal:
                hi, sel = mid, tr
            else:
                lo = mid
        return _Trial(sel.t, sel.d, sel.W, sel.mu, self._merit(s, sel.mu, sel.d))

    def _phase1_transition(self, s: _State, tiny_pred: bool) -> str | None:
        """Phase 1 bookkeeping after a round: to phase 2 once mu >= mu_min; on a stall, continuation
        on the eta weight, then phase 2 at the floor reached (mu > 0) or 'infeasible' (mu <= 0)."""
        mu_min = self.o["mu_min"]
        if s.mu >= mu_min:
            s.phase, s.floor = 2, mu_min
            s.f = self._merit(s, s.mu, s.d)
            return None
        if s.slow >= _PHASE1_SLOW_ROUNDS or tiny_pred or s.r_xi < _R_COLLAPSED or s.capped >= _KAPPA_ROUNDS:
            s.slow = 0
            if s.capped >= _KAPPA_ROUNDS:
                # the conditioning bound, not the eta weight, blocks the steps: the continuation cannot help
                s.eta_weight = _PHASE1_ETA_WEIGHT_MIN
                s.capped = 0
            if s.eta_weight > _PHASE1_ETA_WEIGHT_MIN:
                s.eta_weight *= 0.1
                s.r_xi, s.r_W = max(s.r_xi, self._r0), max(s.r_W, _R_W_START)
                s.f = self._merit(s, s.mu, s.d)
                return None
            if s.mu <= 0:
                return st.INFEASIBLE
            s.phase, s.floor = 2, min(mu_min, s.mu)
            s.f = self._merit(s, s.mu, s.d)
        return None

    def _budget_status(self, out, bmi_deadline, total_deadline) -> str | None:
        """Why the BMI must stop now, or None. ``bmi_deadline`` applies only once an SDP has been solved:
        a BMI that stopped on its own budget before its first solve would carry no information (and the
        caller must not read its mu <= 0 as infeasibility); the call's ``total_deadline`` always applies."""
        if out.inner >= self.o["max_inner"]:
            return st.MAX_INNER
        now = time.perf_counter()
        if total_deadline is not None and now > total_deadline:
            return st.TIME_LIMIT
        if bmi_deadline is not None and now > bmi_deadline and out.inner >= 1:
            return st.BMI_TIME_LIMIT
        return None

    # -- the phase machine -----------------------------------------------------------------------
    def solve(self, F, S, W_prev, bmi_time_limit, total_deadline, *, d0=None, r0=1.0, max_step=math.inf) -> BMIOutcome:
        """One BMI at the factors F (list of m (n, n)) with sensitivities S (list of m (p, n, n)).

        W (and every candidate) is a tuple of m Lyapunov matrices (m = 1: one). ``d0`` is the start
        step (phase 0's, default 0), ``r0`` the initial trust radius of dxi (xi units) and
        ``max_step`` a bound on ``||dxi||`` (the outer radius; candidates beyond it are rejected).
        ``bmi_time_limit`` (s or None) is the budget of this BMI's rounds, counted from now; the one-off
        setup of the SDP for a solver (``LinearizedSDP.compile``) extends it by its own duration.
        ``total_deadline`` (a ``time.perf_counter`` instant or None) is the call's.
        """
        o = self.o
        bmi_deadline = None if bmi_time_limit is None else time.perf_counter() + bmi_time_limit
        self._F, self._S, self._r0, self._max_step = F, S, r0, max_step
        self.sdp.set_outer(F, S)
        s = self._start(np.zeros(self.p) if d0 is None else np.asarray(d0, dtype=float), W_prev, r0)
        out = BMIOutcome(s.d, s.W, s.mu, st.MAX_INNER, mu_start=s.mu)
        last_status = ""
        while True:
            stop = self._budget_status(out, bmi_deadline, total_deadline)
            if stop is not None:
                out.status = stop
                break
            wm, we = self._weights(s)
            mu_before = s.mu
            mu_lb = (s.mu - 10.0) if s.phase == 1 else min(_FLOOR_SDP * s.floor, s.mu)
            self.sdp.set_point(s.d, s.W, s.mu, r_dxi=s.r_xi, r_W=s.r_W, w_mu=wm, w_eta=we, mu_lb=mu_lb)
            if not self.compiled:
                before = self.sdp.setup_seconds
                self.sdp.compile(o["solver"])
                self.compiled = True
                if bmi_deadline is not None:
                    bmi_deadline += self.sdp.setup_seconds - before
            sol = self._solve_sdp(out)
            last_status = sol.status if not sol.note else f"{sol.status} ({sol.note})"
            if sol.note:
                out.fallbacks += 1
            if s.phase == 1:
                out.phase1 = out.inner
            if not sol.usable:
                out.status = st.SOLVER_FAILED
                break
            pred = s.f - sol.objective
            acc = self._line_search(s, sol)
            small = False
            if acc is not None:
                decrease = s.f - acc.f
                ratio = decrease / pred if pred > 0 else 0.0
                step = acc.t * math.sqrt(float((sol.dxi - s.d) @ (sol.dxi - s.d))) / s.r_xi
                s.d, s.W, s.mu, s.f = acc.d, acc.W, acc.mu, acc.f
                _update_trust_region(s, acc, ratio, step)
                s.r_xi = min(s.r_xi, 2.0 * self._max_step)
                small = decrease <= o["inner_ftol"] * max(1.0, abs(s.f))
            else:
                _update_trust_region(s, None, 0.0, 0.0)
            s.capped = s.capped + 1 if acc is None and self._over_kappa else 0
            # A negative prediction is solver inaccuracy (the current point is feasible for the SDP),
            # not convergence.
            tiny_pred = 0.0 <= pred <= 1e-2 * o["inner_ftol"] * max(1.0, abs(s.f))
            if s.phase == 1:
                min_gain = _PHASE1_MIN_GAIN * max(min(1.0, abs(mu_before)), _PHASE1_MIN_GAIN_FLOOR)
                s.slow = s.slow + 1 if s.mu - mu_before < min_gain else 0
            if o["verbose"] >= 2:
                print(f"    [inner {out.inner}] phase {s.phase}: {sol.solver} {sol.status} {sol.seconds:.3f} s ({sol.iterations} it), "
                      f"{'accepted t=' + format(acc.t, 'g') if acc is not None else 'rejected'}, mu {s.mu:.5g}, objective {s.f:.6g}, "
                      f"predicted decrease {pred:.3g}, radii ({s.r_xi:.3g}, {s.r_W:.3g})", flush=True)
            if s.phase == 1:
                verdict = self._phase1_transition(s, tiny_pred)
                if verdict is not None:
                    out.status = verdict
                    break
            elif small or tiny_pred:
                out.status = st.LOCAL_OPTIMUM
                break
            elif s.r_xi < _R_COLLAPSED:
                out.status = st.BMI_STALLED
                break
            elif s.capped >= _KAPPA_ROUNDS:
                out.status = st.KAPPA_BOUND
                break
        out.dxi, out.W, out.mu = s.d, s.W, s.mu
        out.solver_status = last_status
        if out.fallbacks and "fallback" not in last_status:
            out.solver_status += f" ({out.fallbacks} round(s) used the fallback solver)"
        return out
