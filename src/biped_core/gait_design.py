"""Design of the nominal gait (paper Assumption 1) by single shooting on the zero dynamics.

Method (in the spirit of the paper's ref. [8], with time instead of theta as the curve parameter):

* During a stance step of duration T the six actuated joints follow Bézier polynomials
  ``q_a(t) = b(t / T)`` of degree M, enforced exactly by a centralized computed-torque law; what remains
  is the 6-state zero dynamics of the unactuated torso angles,
  ``M_uu ddq_u = -(M_ua ddq_a + h_u)``, integrated from the unknown initial torso state. The resulting
  torques ``u = M_au ddq_u + M_aa ddq_a + h_a`` make (x*(t), u*(t)) an exact solution of the full
  18-state open-loop model.
* Symmetric model (:func:`design_gait`): the left stance step is the mirror image of the right one, so the
  period-two orbit is a fixed point of ``x(0) = Mirror(Delta(x(T)))``. The joint positions are periodic
  by construction (``b_0 = Mirror(b_M)``); the torso angles and all nine rates are residuals (12). Five
  more equality residuals: the swing foot reaches the ground exactly at T, the average speed (step
  length / T), the step length, the step width and the mid-step clearance (without explicit targets a
  prototype found a 4 mm shuffle) -- 17 residuals for 37 unknowns.
* Asymmetric model (:func:`design_two_step_gait`, e.g. a prosthesis lighter than the intact leg): no
  mirror. Two steps, each with its own Bézier curves, initial torso state and duration, joined by the
  impact maps (multiple shooting: ``x_L(0) = Delta_R(x_R(T_R))`` and ``x_R(0) = Delta_L(x_L(T_L))`` on
  the torso angles and all rates, 24 residuals; joint positions continuous by construction); per step
  the touchdown, width and clearance residuals (6), and for the stride the average speed and the stride
  length (2): 32 residuals for 74 unknowns. Step lengths and durations may differ between the sides.
* Stage 1 (optional, ``scipy.optimize.minimize`` with SLSQP) lowers the cost of mechanical transport
  subject to the equalities and the feasibility inequalities of :class:`DesignProblem`; stage 2, a
  minimum-norm Gauss-Newton iteration with backtracking and the finer integrator step, drives the
  equality residuals to round-off. The two-step design keeps its finite-difference Jacobian between
  iterations (Broyden updates), and when the Gauss-Newton correction of the guess leaves a feasibility
  margin negative it projects onto the feasible set (SLSQP on ||z - z_1||^2) and polishes again.

The integrator is DOP853 with a *fixed* step (tolerances out of play), so the residuals are smooth
functions of the unknowns and finite-difference gradients are clean.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

from .bezier import power_basis
from .dynamics import contact_force, reduced_dynamics
from .impact import impact
from .kinematics import phase, step_vector, swing_foot_velocity, swing_height
from .layout import ACTUATED_IDX, NQ, NX, TORSO_IDX, Stance, mirror_q, mirror_x
from .model import GRAVITY, BipedModel, Workspace

U_IDX = list(TORSO_IDX)  # unactuated coordinates (torso yaw, roll, pitch)
A_IDX = list(ACTUATED_IDX)
_U_RATE = [NQ + i for i in U_IDX]
_A_RATE = [NQ + i for i in A_IDX]
_PERIODIC_ROWS = U_IDX + list(range(NQ, NX))  # torso angles and all 9 rates
#: Equality residuals of the symmetric design (12 periodicity + touchdown, speed, length, width, clearance).
N_EQ = len(_PERIODIC_ROWS) + 5
#: Equality residuals of the two-step design (2 x 12 periodicity, 2 x 3 per-step targets, speed, stride).
N_EQ_TWO_STEP = 2 * len(_PERIODIC_ROWS) + 2 * 3 + 2
_KNEE_IDX = [A_IDX[2], A_IDX[5]]  # right and left knee (layout order: hip roll, hip pitch, knee per leg)


def mirror_actuated(qa: np.ndarray) -> np.ndarray:
    """Mirror of the 6 actuated coordinates (legs swapped, hip rolls negated)."""
    q = np.zeros(NQ)
    q[A_IDX] = qa
    return mirror_q(q)[A_IDX]


def mirror_torso(torso: np.ndarray) -> np.ndarray:
    """Mirror of a torso state (yaw, roll, pitch, their rates): (6,) -> (6,)."""
    x = np.zeros(NX)
    x[U_IDX] = torso[:3]
    x[[NQ + i for i in U_IDX]] = torso[3:]
    m = mirror_x(x)
    return np.concatenate([m[U_IDX], m[[NQ + i for i in U_IDX]]])


@dataclass(frozen=True)
class DesignSpec:
    """Targets and limits of the gait design.

    Attributes
    ----------
    speed : float
        Average forward speed, m/s. Default 0.6 (the paper).
    step_length : float
        Forward distance between the feet at impact, m (so T = step_length / speed). Default 0.3:
        without it the CMT optimum takes 0.42 m steps of 0.70 s, whose higher potential hump at
        mid-stance made the walk stall after a -2 deg/s torso-pitch-rate kick.
    step_width : float
        Lateral distance between the feet at impact, m. Default 0.15.
    clearance : float
        Swing-foot height at mid-step, m. Default 0.06.
    degree : int
        Bézier degree M of the joint curves. Default 5.
    max_friction : float
        Design limit of the friction ratio (the check allows 0.6). Default 0.45.
    min_normal_force : float
        N. Default 100.
    torque_limit : float
        |u| limit, N m. Default 150.
    min_knee : float
        Knee flexion lower bound (no hyperextension), rad. Default 0.05.
    min_liftoff_speed : float
        Upward speed of the trailing foot right after impact, m/s. Default 0.05.
    min_touchdown_speed : float
        Downward speed of the swing foot at touchdown, m/s. Default 0.15. A nearly tangential
        touchdown makes the impact time, and so the Poincaré map, hypersensitive to errors (the
        saltation term divides by this speed): a first design without this margin landed at
        0.008 m/s and had rho(A) ~ 2000 for every gain.
    max_touchdown_forward_speed : float
        |forward velocity| of the swing foot at touchdown, m/s. Default 0.6 (a human heel lands at a
        few tenths of a m/s after terminal swing; a foot still swinging forward at 2 m/s, as a
        CMT-optimal gait without this bound does, makes the impact map large and non-normal).
    clearance_floor, lift_slope, land_slope : float
        Swing-foot height profile: h(s) >= min(clearance_floor, lift_slope * s, land_slope * (1 - s))
        over the step (s = t / T), m. Defaults 0.02, 0.2, 0.1. Keeps the foot clear of the ground
        right after lift-off and before touchdown (early touchdowns were a failure mode).
    h_design, h_final : float
        Fixed DOP853 step during the optimization and for the final polish/export, s.
    """

    speed: float = 0.6
    step_length: float = 0.3
    step_width: float = 0.15
    clearance: float = 0.06
    degree: int = 5
    max_friction: float = 0.45
    min_normal_force: float = 100.0
    torque_limit: float = 150.0
    min_knee: float = 0.05
    min_liftoff_speed: float = 0.05
    min_touchdown_speed: float = 0.15
    max_touchdown_forward_speed: float = 0.6
    clearance_floor: float = 0.02
    lift_slope: float = 0.2
    land_slope: float = 0.1
    h_design: float = 1e-2
    h_final: float = 2.5e-3


@dataclass(frozen=True)
class DesignVector:
    """The unknowns of the design.

    Attributes
    ----------
    coeffs : (M + 1, 6) array
        Bézier control points of the actuated joints (b_0 = Mirror(b_M) is enforced by :meth:`pack`).
    torso0 : (6,) array
        Torso yaw, roll, pitch and their rates at the start of right stance.
    period : float
        Step duration T, s.
    """

    coeffs: np.ndarray
    torso0: np.ndarray
    period: float

    def pack(self) -> np.ndarray:
        return np.concatenate([self.coeffs[1:].ravel(), self.torso0, [self.period]])

    @staticmethod
    def unpack(z: np.ndarray, degree: int) -> "DesignVector":
        n_c = degree * 6
        rest = np.asarray(z[:n_c]).reshape(degree, 6)
        b0 = mirror_actuated(rest[-1])
        coeffs = np.vstack([b0, rest])
        return DesignVector(coeffs, np.asarray(z[n_c : n_c + 6]), float(z[n_c + 6]))


def initial_guess(spec: DesignSpec, model: BipedModel) -> DesignVector:
    """A kinematic guess: straight-ish legs swinging through +-half a step, swing knee flexed mid-step."""
    T = spec.step_length / spec.speed
    half = np.arcsin(0.5 * spec.speed * T / model.leg_length)
    pitch = 0.05
    M = spec.degree
    s = np.linspace(0, 1, M + 1)
    coeffs = np.zeros((M + 1, 6))
    # right (stance) leg: absolute leg angle from -half to +half; knee small flexion mid-stance
    coeffs[:, 1] = -half - pitch + 2 * half * s
    coeffs[:, 2] = 0.05 + 0.15 * np.sin(np.pi * s)
    # left (swing) leg: from +half to -half, knee flexes to lift the foot
    coeffs[:, 4] = half - pitch - 2 * half * s
    coeffs[:, 5] = 0.05 + 1.1 * np.sin(np.pi * s) ** 1.5
    coeffs[0] = mirror_actuated(coeffs[-1])
    torso0 = np.array([0.0, 0.0, pitch, 0.0, 0.0, 0.0])
    return DesignVector(coeffs, torso0, T)


@dataclass
class StepSolution:
    """One designed right-stance step (zero dynamics solution).

    Attributes
    ----------
    dv : DesignVector
    t : (N,) array
        Sample times on [t_lo, t_hi] (t_lo <= 0 and t_hi >= T when extended), s.
    x : (N, 18) array
    u : (N, 6) array
    x_minus : (18,) array
        State at t = T.
    energy_abs : float
        Integral of sum |u_j dq_j| over [0, T], J (positive mechanical work).
    """

    dv: DesignVector
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_minus: np.ndarray
    energy_abs: float
    sol: object = field(repr=False, default=None)


class ZeroDynamics:
    """Zero dynamics of one stance phase for given Bézier joint curves (computed-torque exact tracking)."""

    def __init__(self, model: BipedModel, ws: Workspace, dv: DesignVector, stance: Stance = Stance.RIGHT):
        self.model, self.ws, self.dv, self.stance = model, ws, dv, stance
        T = dv.period
        P = power_basis(dv.coeffs)  # q_a(t) = sum_j P[j] (t/T)^j
        m = P.shape[0] - 1
        j = np.arange(m + 1)
        self._P0 = P
        self._P1 = (j[1:, None] * P[1:]) / T  # d/dt
        self._P2 = (j[2:, None] * (j[2:, None] - 1) * P[2:]) / T**2

    def actuated(self, t: float):
        s = t / self.dv.period
        pw = s ** np.arange(self._P0.shape[0])
        return pw @ self._P0, pw[:-1] @ self._P1, pw[:-2] @ self._P2

    def _assemble(self, zu, qa, dqa):
        x = np.empty(NX)
        x[U_IDX] = zu[:3]
        x[A_IDX] = qa
        x[_U_RATE] = zu[3:6]
        x[_A_RATE] = dqa
        return x

    def full_state(self, t: float, zu: np.ndarray) -> np.ndarray:
        qa, dqa, _ = self.actuated(t)
        return self._assemble(zu, qa, dqa)

    def accel_and_torque(self, t: float, zu: np.ndarray):
        qa, dqa, ddqa = self.actuated(t)
        x = self._assemble(zu, qa, dqa)
        M, h = reduced_dynamics(self.model, self.ws, x[:NQ], x[NQ:], self.stance)
        # Partition M ddq + h = (0, u) into unactuated (torso) rows and actuated rows.
        M_uu, M_ua = M[np.ix_(U_IDX, U_IDX)], M[np.ix_(U_IDX, A_IDX)]
        M_au, M_aa = M[np.ix_(A_IDX, U_IDX)], M[np.ix_(A_IDX, A_IDX)]
        ddqu = np.linalg.solve(M_uu, -(M_ua @ ddqa + h[U_IDX]))
        u = M_au @ ddqu + M_aa @ ddqa + h[A_IDX]
        return x, ddqu, u

    def rhs(self, t: float, z: np.ndarray) -> np.ndarray:
        x, ddqu, u = self.accel_and_torque(t, z[:6])
        power = u * x[NQ:][A_IDX]
        # quadratures: positive mechanical work (smoothed |.| for the optimizer) and torque squared
        return np.concatenate([z[3:6], ddqu, [np.sum(np.sqrt(power**2 + 1e-4))], [u @ u]])


def solve_step(
    model: BipedModel,
    ws: Workspace,
    dv: DesignVector,
    h: float,
    *,
    t_span: tuple[float, float] | None = None,
    n_samples: int = 0,
    stance: Stance = Stance.RIGHT,
) -> StepSolution:
    """Integrate the zero dynamics with fixed-step DOP853 over [0, T] (or ``t_span``, which may extend it).

    Backward extension (t_lo < 0) integrates from t = 0 backwards, so the step start is always the same.
    ``stance`` is the stance leg of the step (``dv`` is in absolute coordinates either way).
    """
    zd = ZeroDynamics(model, ws, dv, stance)
    T = dv.period
    t_lo, t_hi = t_span if t_span is not None else (0.0, T)
    z0 = np.concatenate([dv.torso0, [0.0, 0.0]])
    big = 1e3  # tolerances out of play: every step of length h is accepted

    def run(t0, t1):
        return solve_ivp(
            zd.rhs, (t0, t1), z0, method="DOP853", first_step=h, max_step=h, rtol=big, atol=big, dense_output=True
        )

    fwd = run(0.0, t_hi)
    if not fwd.success:
        raise RuntimeError(f"zero dynamics integration failed: {fwd.message}")
    zT = fwd.sol(T)
    x_minus = zd.full_state(T, zT[:6])
    bwd = run(0.0, t_lo) if t_lo < 0 else None
    ts = np.linspace(t_lo, t_hi, n_samples) if n_samples else np.array([0.0, T])
    xs, us = [], []
    for t in ts:
        zt = bwd.sol(t) if (t < 0 and bwd is not None) else fwd.sol(t)
        x, _, u = zd.accel_and_torque(t, zt[:6])
        xs.append(x)
        us.append(u)
    return StepSolution(dv, ts, np.array(xs), np.array(us), x_minus, float(zT[6]), sol=(fwd, bwd, zd))


def periodicity_map(model: BipedModel, ws: Workspace, x_minus: np.ndarray) -> np.ndarray:
    """Right-stance start state implied by a right-stance pre-impact state: Mirror(Delta(x-))."""
    return mirror_x(impact(model, ws, x_minus, Stance.RIGHT).x_plus)


def _task_residuals(model: BipedModel, ws: Workspace, dv: DesignVector, st: StepSolution, spec: DesignSpec,
                    stance: Stance):
    """Per-step equality targets: touchdown exactly at T, step width, mid-step clearance (scaled), and
    the step vector (3,) at impact (for the speed and length targets)."""
    xm = st.x_minus
    sv = step_vector(model, ws, xm[:NQ], stance)
    zm = st.sol[0].sol(0.5 * dv.period)
    x_mid = ZeroDynamics(model, ws, dv, stance).full_state(0.5 * dv.period, zm[:6])
    clearance = swing_height(model, ws, x_mid[:NQ], stance)
    touchdown = 10.0 * swing_height(model, ws, xm[:NQ], stance)
    return touchdown, 10.0 * (abs(sv[1]) - spec.step_width), 10.0 * (clearance - spec.clearance), sv


def equality_residuals(
    model: BipedModel, ws: Workspace, z: np.ndarray, spec: DesignSpec, h: float, step: StepSolution | None = None
) -> np.ndarray:
    """The N_EQ = 17 residuals of the symmetric design (see module docstring), suitably scaled.

    ``step`` may pass an already integrated step of the same ``z`` and ``h``.
    """
    dv = DesignVector.unpack(z, spec.degree)
    st = step if step is not None else solve_step(model, ws, dv, h)
    x0 = ZeroDynamics(model, ws, dv).full_state(0.0, dv.torso0)
    # The actuated joint positions are periodic by construction (b_0 = Mirror(b_M)); their residual
    # rows are identically zero and would make the constraint Jacobian rank deficient, so they are left out.
    per = (x0 - periodicity_map(model, ws, st.x_minus))[_PERIODIC_ROWS]
    touchdown, width, clearance, sv = _task_residuals(model, ws, dv, st, spec, Stance.RIGHT)
    return np.concatenate(
        [per, [touchdown], [sv[0] / dv.period - spec.speed], [10.0 * (sv[0] - spec.step_length)], [width], [clearance]]
    )


@dataclass(frozen=True)
class TwoStepDesign:
    """The unknowns of the two-step (asymmetric) design: one :class:`DesignVector` per stance step.

    Both are in absolute coordinates (the left step's curves are the left stance's actual joint angles,
    not mirrored). Joint positions are continuous through each impact, so ``left.coeffs[0] ==
    right.coeffs[-1]`` and ``right.coeffs[0] == left.coeffs[-1]`` (enforced by :meth:`unpack`).

    Attributes
    ----------
    right, left : DesignVector
    """

    right: DesignVector
    left: DesignVector

    def pack(self) -> np.ndarray:
        """(2 (6 M + 7),) vector: right curves b_1..b_M, torso0, T, then the same for the left step."""
        r, l = self.right, self.left
        return np.concatenate([r.coeffs[1:].ravel(), r.torso0, [r.period], l.coeffs[1:].ravel(), l.torso0, [l.period]])

    @staticmethod
    def unpack(z: np.ndarray, degree: int) -> "TwoStepDesign":
        z = np.asarray(z, dtype=float)
        n_c = degree * 6
        n = n_c + 7
        if z.shape != (2 * n,):
            raise ValueError(f"a two-step design vector of degree {degree} has {2 * n} entries, got {z.shape}")
        rest_r, rest_l = z[:n_c].reshape(degree, 6), z[n : n + n_c].reshape(degree, 6)
        right = DesignVector(np.vstack([rest_l[-1], rest_r]), z[n_c : n_c + 6].copy(), float(z[n_c + 6]))
        left = DesignVector(np.vstack([rest_r[-1], rest_l]), z[n + n_c : n + n_c + 6].copy(), float(z[n + n_c + 6]))
        return TwoStepDesign(right, left)

    @staticmethod
    def from_symmetric(dv: DesignVector) -> "TwoStepDesign":
        """The two-step form of a mirror-symmetric design (the left step is the mirror of ``dv``)."""
        left = DesignVector(np.array([mirror_actuated(b) for b in dv.coeffs]), mirror_torso(dv.torso0), dv.period)
        return TwoStepDesign(dv, left)

    def step(self, stance: Stance) -> DesignVector:
        return self.right if stance is Stance.RIGHT else self.left


class StepCache:
    """Least-recently-used store of integrated steps keyed by (stance, h, design bytes).

    A finite-difference column of the two-step residual perturbs one step's unknowns; the other step is
    then found here instead of being integrated again, which halves the cost of a Jacobian.
    """

    def __init__(self, size: int = 6):
        from collections import OrderedDict

        self.size, self._d = size, OrderedDict()

    def get(self, model, ws, dv: DesignVector, h: float, stance: Stance, n_samples: int = 0) -> StepSolution:
        key = (stance, h, n_samples, dv.coeffs.tobytes(), dv.torso0.tobytes(), dv.period)
        if key in self._d:
            self._d.move_to_end(key)
            return self._d[key]
        st = solve_step(model, ws, dv, h, stance=stance, n_samples=n_samples)
        self._d[key] = st
        if len(self._d) > self.size:
            self._d.popitem(last=False)
        return st


def two_step_residuals(
    model: BipedModel, ws: Workspace, z: np.ndarray, spec: DesignSpec, h: float, steps: tuple | None = None,
    cache: StepCache | None = None,
) -> np.ndarray:
    """The N_EQ_TWO_STEP = 32 residuals of the two-step design (module docstring), scaled as the
    symmetric ones. ``steps`` may pass the already integrated (right, left) steps of ``z``; ``cache``
    reuses integrated steps across calls."""
    td = TwoStepDesign.unpack(z, spec.degree)
    if steps is None:
        if cache is not None:
            steps = tuple(cache.get(model, ws, td.step(s), h, s) for s in (Stance.RIGHT, Stance.LEFT))
        else:
            steps = tuple(solve_step(model, ws, td.step(s), h, stance=s) for s in (Stance.RIGHT, Stance.LEFT))
    out, svs = [], []
    for stance, other, st in ((Stance.RIGHT, Stance.LEFT, steps[0]), (Stance.LEFT, Stance.RIGHT, steps[1])):
        x0_next = ZeroDynamics(model, ws, td.step(other), other).full_state(0.0, td.step(other).torso0)
        out.append((x0_next - impact(model, ws, st.x_minus, stance).x_plus)[_PERIODIC_ROWS])
    for stance, st in ((Stance.RIGHT, steps[0]), (Stance.LEFT, steps[1])):
        touchdown, width, clearance, sv = _task_residuals(model, ws, td.step(stance), st, spec, stance)
        out.append([touchdown, width, clearance])
        svs.append(sv[0])
    stride = svs[0] + svs[1]
    duration = td.right.period + td.left.period
    out.append([stride / duration - spec.speed, 10.0 * (stride - 2.0 * spec.step_length)])
    return np.concatenate(out)


#: Residual at which the coarse polish stage hands over to the fine integrator step. (DOP853 is of
#: order 8: on the transpelvic design the two steps gave the same residual to 4 digits at 1.6e-8.)
COARSE_TOL = 1e-7

#: Scaled margin the feasibility projection of the two-step design keeps every inequality above (1e-4 is
#: 0.01 N of normal force, 0.01 mm of clearance), so the final equality polish cannot tip one below zero.
PROJECTION_MARGIN = 1e-4

#: Accepted violation of a (scaled) feasibility margin after the equality polish: 1e-4 is 0.01 N of
#: normal force, 0.01 mm of clearance, 1e-5 rad of knee angle -- far below any physical meaning.
FEASIBILITY_TOL = 1e-4


def clearance_profile(spec: DesignSpec, s: float) -> float:
    """Lowest allowed swing-foot height at step fraction s, m (see :class:`DesignSpec`)."""
    return float(min(spec.clearance_floor, spec.lift_slope * s, spec.land_slope * (1.0 - s)))


class DesignProblem:
    """Cost, equality residuals and inequality margins of a design vector, from one integration.

    Inequalities (all ``>= 0`` when satisfied) are evaluated on ``n_grid`` points of the step:
    normal force above ``spec.min_normal_force``, friction cone ``(mu f_z)^2 - f_x^2 - f_y^2`` (scaled),
    torque limits, knee flexion above ``spec.min_knee``, swing-foot height above
    :func:`clearance_profile`, theta increasing, the trailing foot lifting off at impact and the swing
    foot landing at ``spec.min_touchdown_speed`` or faster.
    """

    n_eq = N_EQ

    def __init__(self, model: BipedModel, spec: DesignSpec, h: float, n_grid: int = 41):
        self.model, self.spec, self.h, self.n_grid = model, spec, h, n_grid
        self.ws = model.create_workspace()
        self._key = None
        self._val = None

    def evaluate(self, z: np.ndarray) -> dict:
        z = np.asarray(z, dtype=float)
        key = z.tobytes()
        if key == self._key:
            return self._val
        model, ws, spec = self.model, self.ws, self.spec
        try:
            dv = DesignVector.unpack(z, spec.degree)
            st = solve_step(model, ws, dv, self.h, n_samples=self.n_grid)
            eq = equality_residuals(model, ws, z, spec, self.h, step=st)
            ineq, sv = _step_inequalities(model, ws, spec, dv, st, Stance.RIGHT)
            # smoothed positive work per unit weight and distance (cost of mechanical transport)
            cost = st.energy_abs / (model.total_mass * GRAVITY * max(sv[0], 1e-3))
            val = {"eq": eq, "ineq": ineq, "cost": float(cost), "ok": True}
        except (RuntimeError, np.linalg.LinAlgError, ValueError):
            val = {"eq": np.full(self.n_eq, 1e3), "ineq": np.full(1, -1e3), "cost": 1e3, "ok": False}
        self._key, self._val = key, val
        return val


def _step_inequalities(model: BipedModel, ws: Workspace, spec: DesignSpec, dv: DesignVector, st: StepSolution,
                       stance: Stance):
    """Feasibility margins (>= 0 when satisfied) of one integrated stance step, and its step vector."""
    T = dv.period
    fz, cone, knees, sw, dth = [], [], [], [], []
    for t, x, u in zip(st.t, st.x, st.u):
        f, _ = contact_force(model, ws, x, u, stance)
        fz.append((f[2] - spec.min_normal_force) / 100.0)
        cone.append(((spec.max_friction * f[2]) ** 2 - f[0] ** 2 - f[1] ** 2) / 1e4)
        knees.append(x[_KNEE_IDX] - spec.min_knee)
        if 0.0 < t < T:
            sw.append(10.0 * (swing_height(model, ws, x[:NQ], stance) - clearance_profile(spec, t / T)))
        dth.append(phase(model, ws, x, stance)[1])
    imp = impact(model, ws, st.x_minus, stance)
    v_foot = swing_foot_velocity(model, ws, st.x_minus, stance)
    torque = (spec.torque_limit - np.abs(st.u).ravel()) / spec.torque_limit
    ineq = np.concatenate(
        [
            fz,
            cone,
            np.ravel(knees),
            sw,
            dth,
            torque,
            [
                imp.old_foot_velocity[2] - spec.min_liftoff_speed,
                imp.impulse[2] / 10.0,
                10.0 * (-v_foot[2] - spec.min_touchdown_speed),
                spec.max_touchdown_forward_speed - v_foot[0],
                spec.max_touchdown_forward_speed + v_foot[0],
            ],
        ]
    )
    return np.asarray(ineq, dtype=float), step_vector(model, ws, st.x_minus[:NQ], stance)


class TwoStepProblem(DesignProblem):
    """:class:`DesignProblem` of the two-step design: both steps' margins, the stride's CMT."""

    n_eq = N_EQ_TWO_STEP

    def evaluate(self, z: np.ndarray) -> dict:
        z = np.asarray(z, dtype=float)
        key = z.tobytes()
        if key == self._key:
            return self._val
        model, ws, spec = self.model, self.ws, self.spec
        if not hasattr(self, "cache"):
            self.cache = StepCache()  # a finite-difference column changes one step: the other is reused
        try:
            td = TwoStepDesign.unpack(z, spec.degree)
            steps = tuple(self.cache.get(model, ws, td.step(s), self.h, s, self.n_grid) for s in (Stance.RIGHT, Stance.LEFT))
            eq = two_step_residuals(model, ws, z, spec, self.h, steps=steps)
            parts = [_step_inequalities(model, ws, spec, td.step(s), st, s) for s, st in zip((Stance.RIGHT, Stance.LEFT), steps)]
            stride = parts[0][1][0] + parts[1][1][0]
            cost = (steps[0].energy_abs + steps[1].energy_abs) / (model.total_mass * GRAVITY * max(stride, 2e-3))
            val = {"eq": eq, "ineq": np.concatenate([parts[0][0], parts[1][0]]), "cost": float(cost), "ok": True}
        except (RuntimeError, np.linalg.LinAlgError, ValueError):
            val = {"eq": np.full(self.n_eq, 1e3), "ineq": np.full(1, -1e3), "cost": 1e3, "ok": False}
        self._key, self._val = key, val
        return val


@dataclass(frozen=True)
class GaitMetrics:
    """Feasibility figures of a designed step (over a dense grid of the right stance)."""

    period: float
    step_length: float
    step_width: float
    speed: float
    min_normal_force: float
    max_friction_ratio: float
    max_abs_torque: float
    min_knee: float
    min_swing_height_after_liftoff: float
    liftoff_speed: float
    touchdown_speed: float
    theta_monotonic: bool
    cmt: float
    impulse_normal: float


def step_metrics(model: BipedModel, ws: Workspace, dv: DesignVector, h: float, n: int = 400,
                 stance: Stance = Stance.RIGHT) -> GaitMetrics:
    """Evaluate feasibility of the designed step (of stance leg ``stance``) on a dense grid."""
    st = solve_step(model, ws, dv, h, n_samples=n, stance=stance)
    fn, fr, th = [], [], []
    for x, u in zip(st.x, st.u):
        f, ratio = contact_force(model, ws, x, u, stance)
        fn.append(f[2])
        fr.append(ratio)
        th.append(phase(model, ws, x, stance)[1])
    sw = np.array([swing_height(model, ws, x[:NQ], stance) for x in st.x])
    t = st.t
    after = (t > 0.1 * dv.period) & (t < 0.98 * dv.period)
    sv = step_vector(model, ws, st.x_minus[:NQ], stance)
    imp = impact(model, ws, st.x_minus, stance)
    # Positive mechanical work over the step, both legs (exact |.|, trapezoid on the dense grid).
    power = np.abs(st.u * st.x[:, NQ:][:, A_IDX]).sum(axis=1)
    work = float(np.trapezoid(power, t))
    return GaitMetrics(
        period=dv.period,
        step_length=float(sv[0]),
        step_width=float(abs(sv[1])),
        speed=float(sv[0] / dv.period),
        min_normal_force=float(np.min(fn)),
        max_friction_ratio=float(np.max(fr)),
        max_abs_torque=float(np.abs(st.u).max()),
        min_knee=float(st.x[:, _KNEE_IDX].min()),
        min_swing_height_after_liftoff=float(sw[after].min()),
        liftoff_speed=float(imp.old_foot_velocity[2]),
        touchdown_speed=float(-swing_foot_velocity(model, ws, st.x_minus, stance)[2]),
        theta_monotonic=bool(np.all(np.array(th) > 0)),
        cmt=work / (model.total_mass * GRAVITY * float(sv[0])),
        impulse_normal=float(imp.impulse[2]),
    )


@dataclass(frozen=True)
class DesignResult:
    """Outcome of :func:`design_gait`.

    Attributes
    ----------
    status : str
        ``"converged"`` (equality residual below ``tol``) or ``"not_converged"``.
    design : DesignVector or TwoStepDesign
        The right-stance step (symmetric design) or both steps (:func:`design_two_step_gait`).
    residual : float
        max |equality residual| at the final integrator step ``spec.h_final``.
    iterations : int
        Residual evaluations of the least-squares stage.
    history : list of float
        Residual norm after each progress report.
    metrics : GaitMetrics or list of GaitMetrics
        One per designed step (a list [right, left] for the two-step design).
    wall_s : float
    message : str
    """

    status: str
    design: DesignVector
    residual: float
    iterations: int
    history: list
    metrics: GaitMetrics
    wall_s: float
    message: str


def _fd_jacobian(fun, z, step):
    f0 = fun(z)
    J = np.empty((f0.size, z.size))
    for i in range(z.size):
        dz = np.zeros_like(z)
        dz[i] = step * max(1.0, abs(z[i]))
        J[:, i] = (fun(z + dz) - f0) / dz[i]
    return J


# --- parallel finite differences (one model per worker process) ---------------------------------------

_WORKER = {}


def _worker_init(params, spec, h, problem_cls):
    from .model import build_model

    _WORKER["prob"] = problem_cls(build_model(params), spec, h)


def _worker_eval(z):
    v = _WORKER["prob"].evaluate(z)
    return np.concatenate([[v["cost"]], v["eq"], v["ineq"]])


class _ParallelStack:
    """Evaluates the stacked (cost, eq, ineq) vector at many points on a process pool."""

    def __init__(self, model: BipedModel, spec: DesignSpec, h: float, workers: int, problem_cls=DesignProblem):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("fork"), initializer=_worker_init,
            initargs=(model.params, spec, h, problem_cls),
        )

    def jacobian(self, f0: np.ndarray, z: np.ndarray, step: float) -> np.ndarray:
        pts, dzs = [], []
        for i in range(z.size):
            dz = step * max(1.0, abs(z[i]))
            w = z.copy()
            w[i] += dz
            pts.append(w)
            dzs.append(dz)
        cols = list(self.pool.map(_worker_eval, pts, chunksize=max(1, len(pts) // 8)))
        return np.column_stack([(c - f0) / d for c, d in zip(cols, dzs)])

    def close(self):
        self.pool.shutdown(cancel_futures=True)


def _residual_worker_init(params, spec):
    from .model import build_model

    _WORKER["model"] = model = build_model(params)
    _WORKER["ws"], _WORKER["cache"], _WORKER["spec"] = model.create_workspace(), StepCache(), spec


def _residual_worker_eval(args):
    z, h = args
    w = _WORKER
    try:
        r = two_step_residuals(w["model"], w["ws"], z, w["spec"], h, cache=w["cache"])
    except (RuntimeError, np.linalg.LinAlgError, ValueError):
        return np.full(N_EQ_TWO_STEP, 1e3)
    return r if np.all(np.isfinite(r)) else np.full(N_EQ_TWO_STEP, 1e3)


class _ParallelTwoStepJacobian:
    """Forward-difference Jacobian of :func:`two_step_residuals` on a process pool.

    Columns go to the workers in contiguous chunks, so each worker's :class:`StepCache` integrates the
    unperturbed other step once and reuses it for every column of the chunk.
    """

    def __init__(self, model: BipedModel, spec: DesignSpec, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork"),
                                        initializer=_residual_worker_init, initargs=(model.params, spec))

    def __call__(self, fun, z: np.ndarray, step: float, h: float) -> np.ndarray:
        f0 = fun(z)
        pts, dzs = [], []
        for i in range(z.size):
            dz = step * max(1.0, abs(z[i]))
            w = z.copy()
            w[i] += dz
            pts.append((w, h))
            dzs.append(dz)
        cols = list(self.pool.map(_residual_worker_eval, pts, chunksize=max(1, -(-len(pts) // self.workers))))
        return np.column_stack([(c - f0) / d for c, d in zip(cols, dzs)])

    def close(self):
        self.pool.shutdown(cancel_futures=True)


def design_gait(
    model: BipedModel,
    spec: DesignSpec | None = None,
    *,
    guess: DesignVector | None = None,
    max_iter: int = 60,
    tol: float = 1e-11,
    optimize_cost: bool = True,
    workers: int = 2,
    progress: Callable[[str], None] | None = print,
) -> DesignResult:
    """Find a mirror-symmetric period-two walking gait satisfying ``spec`` (the model must be symmetric).

    Stage 1 (SLSQP): minimize the cost of mechanical transport subject to the equality residuals and
    the feasibility inequalities of :class:`DesignProblem` (skipped with ``optimize_cost=False``).
    Stage 2 (minimum-norm Gauss-Newton with backtracking on the equalities alone, with the finer
    integrator step): drive the periodicity residual to round-off from the stage-1 point.

    Parameters
    ----------
    model : BipedModel
    spec : DesignSpec
    guess : DesignVector, optional
        Starting point (default :func:`initial_guess`).
    max_iter : int
        Iteration budget of each stage (SLSQP iterations; Gauss-Newton iterations).
    tol : float
        Target max |equality residual|.
    workers : int
        Processes for the finite-difference gradients of stage 1 (1: serial).
    progress : callable
        Receives one line per optimizer iteration.

    Returns
    -------
    DesignResult
        ``status`` is ``"converged"`` only if the final equality residual is below ``tol`` and every
        feasibility inequality holds; the message says which failed otherwise.

    Raises
    ------
    ValueError
        If the model is not left-right symmetric (use :func:`design_two_step_gait`).
    """
    if not model.is_symmetric:
        raise ValueError("the model's legs differ (a prosthesis that is not the intact leg): the mirror design "
                         "does not apply; use design_two_step_gait (biped-gait design --subject FILE does)")
    spec = spec or DesignSpec()
    dv0 = guess or initial_guess(spec, model)
    z, res = _optimize(model, spec, dv0.pack(), DesignProblem, equality_residuals, max_iter, tol, optimize_cost,
                       workers, progress)
    dv = DesignVector.unpack(z, spec.degree)
    metrics = step_metrics(model, model.create_workspace(), dv, spec.h_final)
    return DesignResult(res["status"], dv, res["residual"], res["n_eval"], res["history"], metrics, res["wall_s"], res["message"])


def design_two_step_gait(
    model: BipedModel,
    spec: DesignSpec | None = None,
    *,
    guess: TwoStepDesign | DesignVector | None = None,
    max_iter: int = 60,
    tol: float = 1e-11,
    optimize_cost: bool = True,
    workers: int = 2,
    progress: Callable[[str], None] | None = print,
    checkpoint: str | None = None,
) -> DesignResult:
    """Find a two-step periodic gait whose right and left steps may differ (no mirror assumption).

    The same two stages as :func:`design_gait` on the two-step unknowns and residuals
    (:class:`TwoStepDesign`, :func:`two_step_residuals`, :class:`TwoStepProblem`). On a symmetric model
    the mirror gait is a solution of these equations too (tested), so both designs agree there.

    Parameters
    ----------
    guess : TwoStepDesign or DesignVector, optional
        Starting point; a symmetric :class:`DesignVector` (e.g. the shipped gait's design) is expanded
        with :meth:`TwoStepDesign.from_symmetric`. Default: the mirror of :func:`initial_guess`.
    checkpoint : str, optional
        ``.npy`` path: the packed unknowns are saved there after each round.
    Other parameters as :func:`design_gait`.

    Returns
    -------
    DesignResult
        ``design`` is a :class:`TwoStepDesign`, ``metrics`` the list [right step, left step].
    """
    spec = spec or DesignSpec()
    if guess is None:
        guess = initial_guess(spec, model)
    if isinstance(guess, DesignVector):
        guess = TwoStepDesign.from_symmetric(guess)
    cache = StepCache()
    z = guess.pack()
    pjac = _ParallelTwoStepJacobian(model, spec, workers) if workers > 1 else None
    # Round 1 polishes the equalities alone (minimum-norm Gauss-Newton). A CMT-optimal guess sits on some
    # of its constraints, so that correction may leave a few margins slightly negative; round 2 then
    # projects onto the feasible set (SLSQP: min ||z - z_1||^2 subject to the equalities and every margin
    # >= PROJECTION_MARGIN, with the design integrator step) and polishes the equalities again.
    # (Holding the near-active margins as equalities in the Gauss-Newton polish instead stalled: measured.)
    say = progress or (lambda _line: None)

    def residuals(model_, ws_, zz, spec_, h):
        return two_step_residuals(model_, ws_, zz, spec_, h, cache=cache)

    try:
        say("[two-step] round 1: polish the equalities from the guess")
        z, res = _optimize(model, spec, z, TwoStepProblem, residuals, max_iter, tol, optimize_cost, workers, progress,
                           broyden=True, parallel_jacobian=pjac, coarse_first=True)
        if checkpoint is not None:
            np.save(checkpoint, z)
        if res["status"] != "converged":
            say(f"[two-step] round 2: {res['message']}; projecting onto the feasible set")
            z, res = _optimize(model, spec, z, TwoStepProblem, residuals, max_iter, tol, True, workers, progress,
                               broyden=True, parallel_jacobian=pjac, coarse_first=True, objective="projection",
                               ineq_margin=PROJECTION_MARGIN)
            if checkpoint is not None:
                np.save(checkpoint, z)
    finally:
        if pjac is not None:
            pjac.close()
    td = TwoStepDesign.unpack(z, spec.degree)
    ws = model.create_workspace()
    metrics = [step_metrics(model, ws, td.step(s), spec.h_final, stance=s) for s in (Stance.RIGHT, Stance.LEFT)]
    return DesignResult(res["status"], td, res["residual"], res["n_eval"], res["history"], metrics, res["wall_s"], res["message"])


def _optimize(model, spec, z, problem_cls, residual_fun, max_iter, tol, optimize_cost, workers, progress,
              broyden: bool = False, parallel_jacobian=None, coarse_first: bool = False,
              objective: str = "cmt", ineq_margin: float = 0.0):
    """The two design stages on a packed design vector; returns (z, figures).

    With ``broyden`` the polish keeps its finite-difference Jacobian between iterations with Broyden's
    rank-one update J += (dr - J dz) dz^T / (dz^T dz), and recomputes it only when a step fails to
    lower the residual (each finite-difference Jacobian costs one integration per unknown). With
    ``coarse_first`` the polish first runs with the design integrator step ``spec.h_design`` (4x
    cheaper) down to ``COARSE_TOL``, then continues with ``spec.h_final`` from there, keeping the Jacobian.
    ``parallel_jacobian(fun, z, step, h)`` replaces the serial finite differences. ``objective``
    of the SLSQP stage: ``"cmt"`` (cost of mechanical transport) or ``"projection"`` (0.5 ||z - z_start||^2,
    the nearest point satisfying the constraints); ``ineq_margin``: SLSQP keeps every margin >= it.
    """
    from scipy.optimize import minimize

    t_start = time.perf_counter()
    history: list[float] = []
    n_eval = {"n": 0}
    n_eq = problem_cls.n_eq

    def say(line):
        if progress:
            progress(line)

    if optimize_cost:
        prob = problem_cls(model, spec, spec.h_design)

        def ev(zz):
            n_eval["n"] += 1
            return prob.evaluate(zz)

        it = {"k": 0}

        def cb(zz):
            it["k"] += 1
            v = ev(zz)
            history.append(float(np.abs(v["eq"]).max()))
            say(
                f"[cost] iter {it['k']:3d}  CMT~{v['cost']:.4f}  max|eq| {history[-1]:.2e}  "
                f"min ineq {v['ineq'].min():+.3f}  T {zz[-1]:.4f} s  ({time.perf_counter() - t_start:.0f} s)"
            )

        # One finite-difference sweep serves the cost gradient and both constraint Jacobians.
        jcache = {"key": None, "J": None}

        par = _ParallelStack(model, spec, spec.h_design, workers, problem_cls) if workers > 1 else None

        def jac_all(zz):
            zz = np.asarray(zz, float)
            key = zz.tobytes()
            if key != jcache["key"]:
                stack = lambda w: np.concatenate([[ev(w)["cost"]], ev(w)["eq"], ev(w)["ineq"]])  # noqa: E731
                if par is None:
                    J = _fd_jacobian(stack, zz, 1e-7)
                else:
                    n_eval["n"] += zz.size
                    J = par.jacobian(stack(zz), zz, 1e-7)
                jcache["key"], jcache["J"] = key, J
            return jcache["J"]

        cons = [
            {"type": "eq", "fun": lambda zz: ev(zz)["eq"], "jac": lambda zz: jac_all(zz)[1 : 1 + n_eq]},
            {"type": "ineq", "fun": lambda zz: ev(zz)["ineq"] - ineq_margin, "jac": lambda zz: jac_all(zz)[1 + n_eq :]},
        ]
        if objective == "projection":
            z_ref = np.array(z, dtype=float)
            fobj, fgrad = (lambda zz: 0.5 * float(np.sum((zz - z_ref) ** 2))), (lambda zz: zz - z_ref)
        else:
            fobj, fgrad = (lambda zz: ev(zz)["cost"]), (lambda zz: jac_all(zz)[0])
        # Step durations (the last entry of each step's block) are bounded to [0.3, 1] s.
        n_step = spec.degree * 6 + 7
        bounds = [(0.3, 1.0) if (i + 1) % n_step == 0 else (None, None) for i in range(z.size)]
        res = minimize(
            fobj,
            z,
            jac=fgrad,
            method="SLSQP",
            constraints=cons,
            bounds=bounds,
            callback=cb,
            options={"maxiter": max_iter, "ftol": 1e-7},
        )
        z = res.x
        if par is not None:
            par.close()
        say(f"[cost] SLSQP: {res.message} ({res.nit} iterations)")

    # Stage 2: polish the equalities with the fine integrator step.
    ws = model.create_workspace()
    h_now = {"h": spec.h_design if coarse_first else spec.h_final}

    def fun(zz):
        n_eval["n"] += 1
        try:
            r = residual_fun(model, ws, zz, spec, h_now["h"])
        except (RuntimeError, np.linalg.LinAlgError, ValueError):
            return np.full(n_eq, 1e3)  # a trial step the model cannot integrate: reject it
        return r if np.all(np.isfinite(r)) else np.full(n_eq, 1e3)

    def jacobian(zz):
        if parallel_jacobian is not None:
            n_eval["n"] += zz.size
            return parallel_jacobian(fun, zz, 1e-8, h_now["h"])
        return _fd_jacobian(fun, zz, 1e-8)

    # Minimum-norm Gauss-Newton with backtracking: the system is under-determined (37 unknowns and 17
    # residuals symmetric, 74 and 32 two-step), so each step is the smallest change that zeroes the
    # linearized residual.
    r = fun(z)
    J, fresh = None, False
    for k in range(1, max_iter + 1):
        nrm = float(np.abs(r).max())
        history.append(nrm)
        say(f"[polish] iter {k:3d}  max|eq| {nrm:.3e}  h {h_now['h']:.1e} s  ({time.perf_counter() - t_start:.0f} s)")
        if h_now["h"] != spec.h_final and nrm <= COARSE_TOL:
            h_now["h"] = spec.h_final  # switch to the fine step; the coarse Jacobian is a good start
            r = fun(z)
            continue
        if nrm <= tol:
            break
        if J is None or not broyden:
            J, fresh = jacobian(z), True
        dz = -np.linalg.lstsq(J, r, rcond=None)[0]
        step = 1.0
        while step > 1e-4:
            z_try = z + step * dz
            r_try = fun(z_try)
            if np.abs(r_try).max() < nrm:
                if broyden:
                    sz = z_try - z
                    J = J + np.outer(r_try - r - J @ sz, sz) / (sz @ sz)
                    fresh = False
                z, r = z_try, r_try
                break
            step *= 0.5
        else:
            if broyden and not fresh:
                say("[polish] no decrease with the updated Jacobian; recomputing it by finite differences")
                J = None
                continue
            say("[polish] no decrease along the Gauss-Newton direction; stopping")
            break
    r = fun(z)
    resid = float(np.abs(r).max())
    problems = []
    if resid > tol:
        problems.append(f"equality residual {resid:.2e} > tol {tol:.0e}")
    ineq = problem_cls(model, spec, spec.h_final).evaluate(z)["ineq"]
    if ineq.min() < -FEASIBILITY_TOL:
        problems.append(f"feasibility inequality violated (min margin {ineq.min():.3g})")
    status = "converged" if not problems else "not_converged"
    msg = (
        f"equality residual {resid:.2e}, all feasibility margins >= 0, {n_eval['n']} model integrations"
        if not problems
        else "; ".join(problems) + "; raise max_iter or start from another guess"
    )
    return z, {"status": status, "residual": resid, "n_eval": n_eval["n"], "history": history,
               "wall_s": time.perf_counter() - t_start, "message": msg}
