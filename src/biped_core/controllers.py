"""Local (decentralized) controllers: pure functions of one subsystem's measurement.

Contract shared by every local controller (offline simulation and ROS nodes alike):

* ``controller.subsystem`` -- :data:`~biped_core.layout.HUMAN` or :data:`~biped_core.layout.PROSTHESIS`;
* ``controller.command(meas) -> (3,) array`` -- torques (N m) for that subsystem's joints, from a
  :class:`~biped_core.measurements.HumanMeasurement` or
  :class:`~biped_core.measurements.ProsthesisMeasurement` only (a wrong type raises ``TypeError``).

This module holds the joint-space PD law (the "impedance" baseline of prosthetics practice, and with
zero stiffness the joint-damping safe command of the nodes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Union

import numpy as np

from .direct import SplineAt, solve
from .errors import ParameterError
from .gains import bernstein
from .layout import HUMAN, PROSTHESIS, Stance, Subsystem
from .measurements import HumanMeasurement, ProsthesisMeasurement

Measurement = Union[HumanMeasurement, ProsthesisMeasurement]


class LocalController(Protocol):
    subsystem: Subsystem

    def command(self, meas: Measurement) -> np.ndarray: ...


def expected_measurement_type(subsystem: Subsystem) -> type:
    return HumanMeasurement if subsystem is HUMAN else ProsthesisMeasurement


def check_measurement(subsystem: Subsystem, meas) -> None:
    """Raise ``TypeError`` unless ``meas`` is the measurement type of ``subsystem``."""
    want = expected_measurement_type(subsystem)
    if not isinstance(meas, want):
        raise TypeError(
            f"the {subsystem.name} controller takes a {want.__name__}, got {type(meas).__name__}: "
            "a local controller only receives its own subsystem's measurements"
        )


@dataclass(frozen=True)
class JointPDController:
    """u = -kp (q_a - q_ref) - kd dq_a on the subsystem's own actuated joints.

    Attributes
    ----------
    subsystem : Subsystem
    kp : float
        N m/rad, >= 0 (0 gives pure joint damping: the safe command).
    kd : float
        N m s/rad, >= 0.
    q_ref : (3,) array
        Reference joint angles, rad (hip roll, hip pitch, knee of the subsystem's leg).
    """

    subsystem: Subsystem
    kp: float = 0.0
    kd: float = 5.0
    q_ref: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.subsystem not in (HUMAN, PROSTHESIS):
            raise ParameterError("subsystem must be layout.HUMAN or layout.PROSTHESIS")
        for name in ("kp", "kd"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} = {v!r} must be a finite number >= 0")
        if np.shape(self.q_ref) != (3,) or not np.all(np.isfinite(self.q_ref)):
            raise ParameterError(f"q_ref must be 3 finite angles (rad), got {self.q_ref!r}")

    def command(self, meas: Measurement) -> np.ndarray:
        check_measurement(self.subsystem, meas)
        # The actuated joints are the last three local coordinates of either subsystem.
        q, dq = meas.q[-3:], meas.dq[-3:]
        return -self.kp * (q - np.asarray(self.q_ref)) - self.kd * dq


# --- the paper's local output-zeroing controllers (section II-D) ---------------------------------------

#: A decoupling matrix along the orbit whose condition number exceeds this is treated as singular.
MAX_DECOUPLING_CONDITION = 1e6
#: Number of theta samples on which invertibility along the orbit is checked.
N_DECOUPLING_CHECK = 201
#: N m. Bounds of a non-zero ``feedback_torque_limit`` of :class:`OutputZeroingController` (0 is off). Below
#: 1 N m the law is the feedforward alone; above 1e4 N m no actuator of a human-sized leg exists.
FEEDBACK_TORQUE_LIMIT_BOUNDS = (1.0, 1e4)


def check_feedback_torque_limit(value) -> float:
    """``value`` as a float if it is a valid ``feedback_torque_limit`` (0: off, or in
    :data:`FEEDBACK_TORQUE_LIMIT_BOUNDS`, N m); :class:`ParameterError` naming the bounds otherwise."""
    lo, hi = FEEDBACK_TORQUE_LIMIT_BOUNDS
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) and np.isfinite(value)
    if not ok or not (value == 0 or lo <= value <= hi):
        raise ParameterError(f"feedback_torque_limit = {value!r} N m must be 0 (off) or a finite number in [{lo:g}, {hi:g}] N m")
    return float(value)


@dataclass(frozen=True, eq=False)
class OrbitDecoupling:
    """Gamma_i(theta) for both subsystems and stance phases, as splines in theta.

    For the local error e_i = (q_i - q_d,i(theta), psi_i - psi_d,i(theta)) (psi only for the prosthesis),
    the output is y_i = L_i e_i with L_i = [H_i  Hhat_i], and its second derivative depends on the
    local inputs through

        d ddy_i / d u_i = L_i Gamma_i,   Gamma_i = (d e_i / d q) M(q)^-1 B_i,

    with d e_i / d q = [E_i - q_d,i'(theta) dtheta/dq ; dpsi/dq - psi_d'(theta) dtheta/dq] (the theta
    dependence of the outputs included). The paper's local decoupling matrix is this evaluated on the
    orbit, D_i(theta, xi_i) = L_i Gamma_i(q*(theta)): it depends only on theta (which the subsystem
    measures) and on its own parameters, and equals the true decoupling matrix on O.

    Attributes
    ----------
    splines : dict
        ``{(subsystem name, Stance): BSpline}`` of Gamma_i flattened row-major ((n_i + v_i) * 3 values).
    shapes : dict
        ``{subsystem name: (n_i + v_i, 3)}``.
    """

    splines: dict
    shapes: dict

    def gamma(self, subsystem: Subsystem, stance, theta: float) -> np.ndarray:
        return self.splines[(subsystem.name, Stance(stance))](theta).reshape(self.shapes[subsystem.name])


def error_jacobian_q(model, ws, gait, subsystem: Subsystem, stance, x: np.ndarray) -> np.ndarray:
    """d e_i / d q at a state on (or near) the orbit, ((n_i + v_i), 9); see :class:`OrbitDecoupling`."""
    from .kinematics import phase, thigh_angle_jacobian

    stance = Stance(stance)
    pf = gait.phases[stance]
    th, _, th_q = phase(model, ws, x, stance)
    E = np.zeros((subsystem.nq, 9))
    E[np.arange(subsystem.nq), list(subsystem.q_idx)] = 1.0
    rows = [E - np.outer(pf.q_d(th, 1)[list(subsystem.q_idx)], th_q)]
    if subsystem is PROSTHESIS:
        rows.append(thigh_angle_jacobian(model, ws, x[:9]) - np.outer(pf.psi_d(th, 1), th_q))
    return np.vstack(rows)


def orbit_decoupling(model, gait, *, cache: bool = True) -> OrbitDecoupling:
    """Gamma_i(theta) on the gait's theta nodes for both subsystems and stances.

    ``cache``: look the splines up in (and store them to) the disk cache of
    :mod:`biped_core.decoupling_cache`, keyed by the model, the gait and the code (``False``: compute).
    """
    from . import decoupling_cache

    key = decoupling_cache.fingerprint(model, gait) if cache and decoupling_cache.cache_dir() is not None else None
    if key is not None:
        hit = decoupling_cache.load(key)
        if hit is not None:
            return OrbitDecoupling(*hit)
    result = _compute_orbit_decoupling(model, gait)
    if key is not None:
        decoupling_cache.store(key, result.splines, result.shapes)
    return result


def _compute_orbit_decoupling(model, gait) -> OrbitDecoupling:
    from scipy.interpolate import make_interp_spline

    from .dynamics import reduced_dynamics
    from .layout import B_MATRIX

    ws = model.create_workspace()
    splines, shapes = {}, {}
    for stance in (Stance.RIGHT, Stance.LEFT):
        pf = gait.phases[stance]
        th_nodes = pf.theta_nodes
        q_nodes = pf.q_d(th_nodes)
        dq_dth = pf.q_d(th_nodes, 1)
        vals = {HUMAN.name: [], PROSTHESIS.name: []}
        for th, q, qp in zip(th_nodes, q_nodes, dq_dth):
            # rate along the orbit does not matter for Gamma (it depends on q only): use dq = q'(theta)
            x = np.concatenate([q, qp])
            M, _ = reduced_dynamics(model, ws, q, qp, stance)
            Minv_B = np.linalg.solve(M, B_MATRIX)
            for sub in (HUMAN, PROSTHESIS):
                G = error_jacobian_q(model, ws, gait, sub, stance, x) @ Minv_B[:, list(sub.u_idx)]
                vals[sub.name].append(G.ravel())
        for sub in (HUMAN, PROSTHESIS):
            arr = np.array(vals[sub.name])
            splines[(sub.name, stance)] = make_interp_spline(th_nodes, arr, k=5)
            shapes[sub.name] = (arr.shape[1] // 3, 3)
    return OrbitDecoupling(splines, shapes)


class OutputZeroingController:
    """Local output-zeroing controller Gamma_i of the paper (eq. 7 and the law after it).

        y_i = H_i (q_i - q_d,i(theta)) + Hhat_i (psi_i - psi_d,i(theta))
        u_i = u_i*(theta) - D_i(theta)^-1 (k0 y_i + k1 dy_i),   D_i = [H_i Hhat_i] Gamma_i(theta)

    (holonomic outputs, footnote 7; Hhat_1 = 0). On the orbit y_i = dy_i = 0, so u_i = u_i*(theta) and
    the orbit is invariant under every choice of the parameters (Assumption 4). Because D_i is linear in
    [H_i Hhat_i], the law is unchanged when [H_i Hhat_i] is replaced by S [H_i Hhat_i] for an invertible
    3x3 S: 9 of each 39-entry block are a gauge freedom (:data:`N_GAUGE`).

    Phase-scheduled outputs (``gains.output_degree`` D > 0, an extension beyond the paper): L_i = [H_i
    Hhat_i] is a Bezier polynomial L_i(s) in s = (theta - theta_start) / (theta_end - theta_start)
    (:mod:`biped_core.gains`). Then y_i = L_i(theta) e_i and, differentiating the product,

        dy_i = L_i(theta) de_i + (dL_i/dtheta) dtheta e_i,

    which is what the law feeds back. The input enters ddy_i through L_i dde_i (the other terms of ddy_i
    carry e_i or de_i, and the one through ddtheta carries e_i), so the decoupling matrix on the orbit,
    where e_i = 0, is still exactly D_i = L_i(theta) Gamma_i(theta). Outside [0, 1] (theta a little
    beyond the phase's range after an early or late impact) L_i(s) is the polynomial extrapolated.
    D = 0 runs the paper's law with unchanged arithmetic.

    Post-impact correction (``gains.impact_correction`` beta > 0, an extension beyond the paper, the
    "deviation zeroing" idea of Westervelt et al., *Feedback Control of Dynamic Bipedal Robot
    Locomotion*, 2007, sec. 6.5, here per local controller): at the first call of a step the controller
    records its own error e_0 = e_i(x^+), its phase rate v_0 = (de_i / dtheta)(x^+) and theta^+, and
    then tracks the output of the error minus a correction that starts equal to it and vanishes over
    beta of the step's theta range::

        h(theta) = e_0 b_0(s) + v_0 d b_1(s),   s = (theta - theta^+) / d,   d = beta (theta_end - theta_start)
        u_i = u_i*(theta) - D_i^-1 L_i (k0 (e_i - h) + k1 (de_i - h' dtheta) - h'' dtheta^2)

    with the quintic Hermite basis b_0 = 1 - 10 s^3 + 15 s^4 - 6 s^5, b_1 = s - 6 s^3 + 8 s^4 - 3 s^5
    (h = e_0 and h' = v_0 at s = 0; h, h', h'' = 0 at s = 1; h = 0 beyond; linear for s < 0), so
    an error left by an early or late landing is not fed back as a torque spike (k0 = 900 turns 0.05 rad
    into 45 rad/s^2 at once). On the orbit e_0 = v_0 = 0 and nothing changes. It makes the controller
    stateful within a step (:meth:`reset` forgets it; the simulators reset at their start); the
    linearization is in :func:`biped_core.poincare.jacobian`. Only its own measurement enters: the law
    stays decentralized.

    Feedback torque limit (``feedback_torque_limit`` > 0, N m, an extension beyond the paper): each joint's
    feedback torque, the j-th entry of D_i^-1 (k0 y + k1 dy), is clipped to +-limit; the feedforward
    u_i*(theta) is never clipped. On the orbit the feedback is zero, so the orbit stays invariant, and
    wherever every entry is inside the limit the law is the paper's bit for bit: the stride map equals the
    unlimited one on a neighbourhood of the fixed point, so its Jacobian, rho and every certificate of the
    tuner hold unchanged. What it changes is the far field: the output error an early or late landing
    leaves (k0 = 900 turns 0.05 rad into 45 rad/s^2) is driven back with bounded torque instead of a spike
    that lifts the stance foot off. It is what a real actuator does, and it uses nothing but the
    controller's own command: the law stays decentralized.

    Parameters
    ----------
    subsystem : Subsystem
    gains : LocalGains
    gait : Gait
    decoupling : OrbitDecoupling, optional
        Precomputed Gamma_i splines (share one between controllers; computed if omitted).
    model : BipedModel, optional
        The model the decoupling is computed on when ``decoupling`` is omitted (default: today's subject).
    feedback_torque_limit : float, optional
        N m, 0 (off, the paper's law; default) or in :data:`FEEDBACK_TORQUE_LIMIT_BOUNDS`.

    Raises
    ------
    ParameterError
        If D_i(theta) is singular (condition number > :data:`MAX_DECOUPLING_CONDITION`) somewhere on
        the orbit for either stance phase.
    """

    def __init__(self, subsystem: Subsystem, gains, gait, decoupling: OrbitDecoupling | None = None, model=None,
                 feedback_torque_limit: float = 0.0):
        self.feedback_torque_limit = check_feedback_torque_limit(feedback_torque_limit)
        if gains.subsystem != subsystem.name:
            raise ParameterError(f"gains are for the {gains.subsystem} controller, not the {subsystem.name} one")
        self.subsystem = subsystem
        self.gains = gains
        self.gait = gait
        if decoupling is None:
            from .model import build_model

            decoupling = orbit_decoupling(model or build_model(), gait)
        self.decoupling = decoupling
        self.impact_correction = float(getattr(gains, "impact_correction", 0.0))
        self._step = None  # (stance, theta+, d, e_0, v_0) of the current step (impact correction)
        self._q_idx = list(subsystem.q_idx)
        self._u_idx = list(subsystem.u_idx)
        self.degree = int(getattr(gains, "output_degree", 0))
        self._L = {}
        self._coeffs = {}
        self._phase_range = {}
        self._orbit = {}
        for stance in (Stance.RIGHT, Stance.LEFT):
            sg = gains.for_stance(stance)
            pf = gait.phases[stance]
            self._phase_range[stance] = (pf.theta_start, pf.theta_end - pf.theta_start)
            if self.degree == 0:
                L = np.hstack([sg.H, sg.H_imu]) if subsystem is PROSTHESIS else np.asarray(sg.H)
                self._L[stance] = L
            else:
                self._coeffs[stance] = sg.output_coefficients()  # (D + 1, 3, n_e)
            self._check_invertible(stance)
            self._orbit[stance] = self._orbit_splines(stance)

    def output_matrix(self, stance, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """L_i(theta) = [H_i Hhat_i](theta) (3, n_e) and dL_i/dtheta (3, n_e), 1/rad (zero for D = 0)."""
        stance = Stance(stance)
        if self.degree == 0:
            return self._L[stance], np.zeros_like(self._L[stance])
        th0, span = self._phase_range[stance]
        w, dw = bernstein(self.degree, (theta - th0) / span)
        C = self._coeffs[stance]
        return np.tensordot(w, C, axes=1), np.tensordot(dw, C, axes=1) / span

    def _orbit_splines(self, stance):
        """Two splines evaluated once per call (same knots: the gait's theta nodes, quintic):
        values (q_d,i, psi_d, u_d,i, Gamma_i flattened) and first derivatives (q_d,i', psi_d').

        Stacking the columns of splines with one knot vector changes no arithmetic: each column is
        evaluated exactly as before (checked bit for bit in the tests).
        """
        from scipy.interpolate import BSpline

        pf = self.gait.phases[stance]
        gamma = self.decoupling.splines[(self.subsystem.name, Stance(stance))]
        ref = pf.q_spline
        parts = [pf.q_spline, pf.psi_spline, pf.u_spline, gamma]
        if any(p.k != ref.k or not np.array_equal(p.t, ref.t) or p.extrapolate != ref.extrapolate for p in parts):
            return None  # different knots: evaluate them one by one
        cols = [ref.c[:, self._q_idx]]
        if self.subsystem is PROSTHESIS:
            cols.append(pf.psi_spline.c)
        n_err = sum(c.shape[1] for c in cols)
        value = BSpline(ref.t, np.hstack(cols + [pf.u_spline.c[:, self._u_idx], gamma.c]), ref.k, extrapolate=ref.extrapolate)
        rate = BSpline(ref.t, np.hstack(cols), ref.k, extrapolate=ref.extrapolate).derivative(1)
        return SplineAt(value), SplineAt(rate), n_err, self.subsystem.nq  # the same kernel, without the wrapper

    def _check_invertible(self, stance):
        pf = self.gait.phases[stance]
        worst = 0.0
        for th in np.linspace(pf.theta_start, pf.theta_end, N_DECOUPLING_CHECK):
            D = self.output_matrix(stance, th)[0] @ self.decoupling.gamma(self.subsystem, stance, th)
            sv = np.linalg.svd(D, compute_uv=False)
            cond = np.inf if sv[-1] == 0 else sv[0] / sv[-1]
            if not np.isfinite(cond) or cond > MAX_DECOUPLING_CONDITION:
                raise ParameterError(
                    f"the {self.subsystem.name} decoupling matrix D = [H H_imu] Gamma(theta) is singular in "
                    f"{stance.name.lower()} stance at theta = {th:.4f} rad (condition number {cond:.3g} > "
                    f"{MAX_DECOUPLING_CONDITION:g}); choose output matrices whose rows act on the actuated joints"
                )
            worst = max(worst, cond)
        return worst

    def _errors(self, meas):
        """(stance, theta, dtheta, e, de) of a measurement and the stacked orbit values (None if the
        orbit functions have different knots: then they are evaluated one by one)."""
        ph = meas.phase
        stance = ph.stance
        th, dth = ph.theta, ph.dtheta
        orbit = self._orbit[stance]
        if orbit is None:
            pf = self.gait.phases[stance]
            e = meas.q - pf.q_d(th)[self._q_idx]
            de = meas.dq - pf.q_d(th, 1)[self._q_idx] * dth
            if self.subsystem is PROSTHESIS:
                e = np.concatenate([e, meas.psi - pf.psi_d(th)])
                de = np.concatenate([de, meas.dpsi - pf.psi_d(th, 1) * dth])
            return stance, th, dth, e, de, None
        value, rate, n_err, nq = orbit
        val = value(th)
        e = np.empty(n_err)
        e[:nq] = meas.q
        de = np.empty(n_err)
        de[:nq] = meas.dq
        if n_err > nq:
            e[nq:] = meas.psi
            de[nq:] = meas.dpsi
        e -= val[:n_err]
        de -= rate(th) * dth
        return stance, th, dth, e, de, val

    def outputs(self, meas) -> tuple[np.ndarray, np.ndarray]:
        """y_i = L_i(theta) e_i and dy_i = L_i de_i + (dL_i/dtheta) dtheta e_i, rad and rad/s, (3,) each."""
        check_measurement(self.subsystem, meas)
        stance, th, dth, e, de, _ = self._errors(meas)
        L, dL = self.output_matrix(stance, th)
        return L @ e, L @ de + dth * (dL @ e)

    def _feedback(self, stance, th, dth, e, de):
        """(L_i(theta), k0 y + k1 dy) with dy = L de + (dL/dtheta) dtheta e (the product rule on y = L e)."""
        g = self.gains
        if self.degree == 0:
            L = self._L[stance]
            return L, L @ (g.k0 * e + g.k1 * de)
        L, dL = self.output_matrix(stance, th)
        return L, L @ (g.k0 * e + g.k1 * de) + (g.k1 * dth) * (dL @ e)

    def reset(self) -> None:
        """Forget the step recorded by the impact correction (the next call starts a step)."""
        self._step = None

    def _corrected(self, stance, th, dth, e, de):
        """(e - h, de - h' dtheta, h'' dtheta^2) of the impact correction (class docstring); the first call
        of a step (a new stance, or after :meth:`reset`) records the step's e_0, v_0, theta^+."""
        if self._step is None or self._step[0] is not stance:
            th0, span = self._phase_range[stance]
            v0 = de / dth if abs(dth) > MIN_PHASE_RATE else np.zeros_like(de)
            self._step = (stance, th, self.impact_correction * span, e.copy(), v0)
        _, th_p, d, e0, v0 = self._step
        b0, b1, d0, d1, dd0, dd1 = correction_basis((th - th_p) / d)
        h = e0 * b0 + (v0 * d) * b1
        dh = (e0 * d0 + (v0 * d) * d1) / d
        ddh = (e0 * dd0 + (v0 * d) * dd1) / (d * d)
        return e - h, de - dh * dth, ddh * (dth * dth)

    def command(self, meas: Measurement) -> np.ndarray:
        check_measurement(self.subsystem, meas)
        stance, th, dth, e, de, val = self._errors(meas)
        ff = None
        if self.impact_correction > 0.0:
            e, de, ff = self._corrected(stance, th, dth, e, de)
        if val is None:
            return self._command_by_parts(meas, stance, th, dth, e, de, ff)
        nu = self.subsystem.nu
        n_err = e.size
        L, v = self._feedback(stance, th, dth, e, de)
        if ff is not None:
            v = v - L @ ff
        D = L @ val[n_err + nu :].reshape(n_err, nu)
        return val[n_err : n_err + nu] - self._limited(solve(D, v))  # np.linalg.solve's gufunc, called directly

    def _limited(self, du: np.ndarray) -> np.ndarray:
        """The feedback torque du (N m, (nu,)) clipped to +-``feedback_torque_limit`` (unchanged when off)."""
        lim = self.feedback_torque_limit
        return du if lim == 0.0 else np.clip(du, -lim, lim)

    def _command_by_parts(self, meas, stance, th, dth, e_c=None, de_c=None, ff=None) -> np.ndarray:
        """:meth:`command` with one spline evaluation per orbit function (the reference form); ``e_c``,
        ``de_c``, ``ff``: the errors and feedforward of the impact correction when it is on."""
        pf = self.gait.phases[stance]
        if e_c is None:
            qd = pf.q_d(th)[self._q_idx]
            qd1 = pf.q_d(th, 1)[self._q_idx]
            e = meas.q - qd
            de = meas.dq - qd1 * dth
            if self.subsystem is PROSTHESIS:
                e = np.concatenate([e, meas.psi - pf.psi_d(th)])
                de = np.concatenate([de, meas.dpsi - pf.psi_d(th, 1) * dth])
        else:
            e, de = e_c, de_c
        L, v = self._feedback(stance, th, dth, e, de)
        if ff is not None:
            v = v - L @ ff
        D = L @ self.decoupling.gamma(self.subsystem, stance, th)
        return pf.u_d(th)[self._u_idx] - self._limited(np.linalg.solve(D, v))


#: rad/s. Below this |dtheta| at the start of a step the impact correction takes v_0 = 0 (de / dtheta
#: would divide by ~0; on the gait dtheta is ~1 rad/s).
MIN_PHASE_RATE = 1e-6


def correction_basis(s: float):
    """(b_0, b_1, b_0', b_1', b_0'', b_1'') of the impact correction at s (derivatives in s).

    Quintic Hermite on [0, 1): b_0(0) = 1, b_1'(0) = 1, every other value, slope and curvature at 0 and 1
    zero; 0 for s >= 1; for s < 0 (theta behind theta^+) the linear extension b_0 = 1, b_1 = s.
    """
    if s >= 1.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if s < 0.0:
        return 1.0, s, 0.0, 1.0, 0.0, 0.0
    s2 = s * s
    s3 = s2 * s
    return (
        1.0 - 10.0 * s3 + 15.0 * s3 * s - 6.0 * s3 * s2,
        s - 6.0 * s3 + 8.0 * s3 * s - 3.0 * s3 * s2,
        -30.0 * s2 + 60.0 * s3 - 30.0 * s2 * s2,
        1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s2 * s2,
        -60.0 * s + 180.0 * s2 - 120.0 * s3,
        -36.0 * s + 96.0 * s2 - 60.0 * s3,
    )


#: Gauge dimensions of xi: an invertible 3x3 S per subsystem and stance phase leaves the law unchanged.
N_GAUGE = 4 * 9
