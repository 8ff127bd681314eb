"""Hybrid simulation of the walking biped: stance flows joined by impacts.

Two integrators share the guard, the reset map and the fall checks:

* :func:`simulate` -- a continuous-time controller ``u = controller(t, x, stance)`` integrated by
  DOP853 (adaptive, tolerance set in :class:`SimOptions`) with exact event location: every accepted step
  is checked for a downward crossing of the switching surface, the crossing time is found by Brent's
  method on the dense output to 1e-14 s.
* :func:`advance` / :func:`simulate_sampled` -- a sampled (zero-order-hold) controller: the input is
  held over each control period and the flow is integrated by fixed-step RK4 with a secant/Brent
  touchdown inside the period. This is what the ROS simulator node runs, tick by tick, so offline and
  ROS runs agree to round-off.

Touchdowns are ignored for the first ``arm_time`` seconds of a step (the swing foot starts on the
ground) and only downward crossings count. A fall stops the run with a reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
import pinocchio as pin
from scipy.integrate import DOP853
from scipy.optimize import brentq

from .direct import all_finite
from .dynamics import last_contact_force, pin_q, stance_acceleration, stance_rhs
from .errors import RobotFell, check_vector
from .impact import impact
from .kinematics import step_vector, swing_height
from .layout import NQ, NU, NX, Stance
from .model import BipedModel, Workspace

Controller = Callable[[float, np.ndarray, Stance], np.ndarray]


@dataclass(frozen=True)
class SimOptions:
    """Settings of the hybrid simulator.

    Attributes
    ----------
    rtol, atol : float
        DOP853 tolerances (continuous controller). Defaults 1e-10 / 1e-10.
    max_step_time : float
        s. A stance phase longer than this is a fall ("no impact"). Default 2.
    arm_time : float
        s. Lift-off window: a touchdown counts only once the swing foot has risen above ``lift_height``
        or ``arm_time`` has passed since the step start. Default 0.05.
    lift_height : float
        m. See ``arm_time``. Default 0.002.
    min_pelvis_height : float
        Fraction of the leg length; a pelvis lower than this above the stance foot is a fall. Default 0.5.
    check_normal_force : bool
        Stop with a fall when the stance normal force becomes negative. Default True.
    ground_heights : sequence of float
        Height (m) of each successive landing patch relative to the previous one; step k lands on
        ``ground_heights[k]`` (missing entries are 0). Default flat ground.
    rk4_substeps : int
        RK4 substeps per control period in :func:`advance`. Default 2.
    """

    rtol: float = 1e-10
    atol: float = 1e-10
    max_step_time: float = 2.0
    arm_time: float = 0.05
    lift_height: float = 0.002
    min_pelvis_height: float = 0.5
    check_normal_force: bool = True
    ground_heights: tuple = ()
    rk4_substeps: int = 2

    def ground(self, step_index: int) -> float:
        return float(self.ground_heights[step_index]) if step_index < len(self.ground_heights) else 0.0


@dataclass(frozen=True)
class StepRecord:
    """One completed step (stance phase + impact).

    Attributes
    ----------
    index : int
    stance : Stance
    t_start, t_impact : float
        s.
    x_start, x_minus, x_plus : (18,) arrays
        State at the step start, just before and just after the impact.
    impulse : (3,) array
        Ground impulse on the new stance foot, N s.
    step_vector : (3,) array
        New stance foot minus old stance foot at impact (world axes), m.
    stance_foot_world : (3,) array
        World position of this step's stance foot, m.
    """

    index: int
    stance: Stance
    t_start: float
    t_impact: float
    x_start: np.ndarray
    x_minus: np.ndarray
    x_plus: np.ndarray
    impulse: np.ndarray
    step_vector: np.ndarray
    stance_foot_world: np.ndarray


@dataclass(frozen=True)
class SimulationResult:
    """Trajectory of a hybrid simulation.

    Attributes
    ----------
    t : (N,) array
        Sample times, s (accepted integrator steps, impacts included twice: pre and post).
    x : (N, 18) array
    u : (N, 6) array
        Inputs at the samples, N m.
    stance : (N,) int array
        0 right, 1 left.
    normal_force : (N,) array
        Stance-foot normal force, N.
    friction_ratio : (N,) array
        Tangential over normal force.
    steps : list of StepRecord
    status : str
        ``"completed"`` or ``"fell"``.
    reason : str
        Empty when completed; why it stopped otherwise.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    stance: np.ndarray
    normal_force: np.ndarray
    friction_ratio: np.ndarray
    steps: list
    status: str
    reason: str = ""

    @property
    def impact_states(self) -> np.ndarray:
        """(n_steps, 18) post-impact states."""
        return np.array([s.x_plus for s in self.steps]).reshape(-1, NX)

    @property
    def n_steps(self) -> int:
        return len(self.steps)


class _Recorder:
    def __init__(self):
        self.t, self.x, self.u, self.stance, self.fn, self.fr = [], [], [], [], [], []
        self.steps = []

    def add(self, t, x, u, stance, force):
        self.t.append(t)
        self.x.append(np.array(x))
        self.u.append(np.array(u))
        self.stance.append(int(stance))
        fz = force[2]
        self.fn.append(fz)
        self.fr.append(float(np.hypot(force[0], force[1]) / fz) if fz > 0 else np.inf)

    def result(self, status, reason=""):
        n = len(self.t)
        return SimulationResult(
            t=np.array(self.t),
            x=np.array(self.x).reshape(n, NX),
            u=np.array(self.u).reshape(n, NU),
            stance=np.array(self.stance, dtype=int),
            normal_force=np.array(self.fn),
            friction_ratio=np.array(self.fr),
            steps=list(self.steps),
            status=status,
            reason=reason,
        )


def _pelvis_height(model, ws, q, stance):
    """Pelvis height above the stance foot, m: the stance foot frame alone of
    :func:`~biped_core.kinematics.frame_positions` (the same forward kinematics and frame placement)."""
    pm, data = model.pin_model, ws.data
    pin.forwardKinematics(pm, data, pin_q(q))
    return -pin.updateFramePlacement(pm, data, model.foot_frame[stance]).translation[2]


def _swing_height_and_stance_z(model, ws, q, stance, ground):
    """(:func:`~biped_core.kinematics.swing_height`, z of the stance foot) from one forward kinematics:
    the stance foot's z with the pelvis at the origin is minus :func:`_pelvis_height` at q (the same
    Pinocchio calls on the same q, so the fall check need not repeat them)."""
    pm, data = model.pin_model, ws.data
    qp = ws.q_pin
    qp[3:] = q
    pin.forwardKinematics(pm, data, qp)
    z_sw = pin.updateFramePlacement(pm, data, model.foot_frame[stance.other]).translation[2]
    z_st = pin.updateFramePlacement(pm, data, model.foot_frame[stance]).translation[2]
    return float(z_sw - z_st - ground), z_st


def _fall_check(model, ws, x, stance, opts, force, pelvis_height=None):
    """Why the robot has fallen at x ('' if it has not). ``pelvis_height`` (m): the value of
    :func:`_pelvis_height` at x when the caller has it already (the same kinematics, evaluated once)."""
    if not _finite(x):
        return "state became non-finite"
    if opts.check_normal_force and force[2] < 0:
        return f"normal force < 0 ({force[2]:.1f} N): the stance foot would lift off"
    h = _pelvis_height(model, ws, x[:NQ], stance) if pelvis_height is None else pelvis_height
    if h < opts.min_pelvis_height * model.leg_length:
        return f"pelvis too low ({h:.3f} m above the stance foot)"
    return ""


def _start_point(model, ws, t, x, stance, controller):
    u = np.asarray(controller(t, x, stance), dtype=float)
    stance_acceleration(model, ws, x, u, stance, validate=False)
    return u, last_contact_force(ws)


def reset_controller(controller) -> None:
    """``controller.reset()`` if the controller has memory (a ``reset`` method: the impact correction of
    :class:`~biped_core.controllers.OutputZeroingController`, a filter, a delay line); the simulators
    call it at their start, so a controller object can run several simulations."""
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()


def simulate(
    model: BipedModel,
    x0: np.ndarray,
    controller: Controller,
    n_steps: int,
    *,
    stance0: Stance = Stance.RIGHT,
    t0: float = 0.0,
    options: SimOptions | None = None,
    raise_on_fall: bool = True,
    workspace: Workspace | None = None,
    progress: Callable[[StepRecord], None] | None = None,
) -> SimulationResult:
    """Simulate ``n_steps`` steps with a continuous-time controller.

    Parameters
    ----------
    model : BipedModel
    x0 : (18,) array
        Initial state at the start of a ``stance0`` phase.
    controller : callable
        ``u = controller(t, x, stance)`` -> (6,) torques, N m.
    n_steps : int
        Number of impacts to simulate.
    raise_on_fall : bool
        Raise :class:`~biped_core.errors.RobotFell` (with the partial result attached) on a fall;
        otherwise return a result with ``status == "fell"``.
    progress : callable, optional
        Called with each completed :class:`StepRecord`.

    Returns
    -------
    SimulationResult
    """
    opts = options or SimOptions()
    ws = workspace or model.create_workspace()
    x = check_vector("initial state x0", x0, NX)
    reset_controller(controller)
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    stance = Stance(stance0)
    rec = _Recorder()
    t = float(t0)
    foot_world = np.zeros(3)

    for k in range(n_steps):
        t_start, x_start = t, x.copy()
        ground = opts.ground(k)

        def rhs(tt, xx, _st=stance):
            return stance_rhs(model, ws, xx, controller(tt, xx, _st), _st, validate=False)

        u, force = _start_point(model, ws, t, x, stance, controller)
        rec.add(t, x, u, stance, force)
        # the step's first instant is a state like any other: after an impact the new stance foot must be
        # pushed on by the command of the new stance (a pull lifts it off at once)
        reason = _fall_check(model, ws, x, stance, opts, force)
        if reason:
            when = "at the start" if k == 0 else "right after the impact"
            return _fell(rec, f"{reason} at t = {t:.3f} s ({when} of step {k})", raise_on_fall)
        solver = DOP853(rhs, t, x, t_bound=t + opts.max_step_time, rtol=opts.rtol, atol=opts.atol)
        s_prev = swing_height(model, ws, x[:NQ], stance, ground)
        lifted = s_prev > opts.lift_height
        t_hit = None
        while solver.status == "running":
            t_old = solver.t
            message = solver.step()  # scipy's OdeSolver.step returns the failure message (None on success)
            if solver.status == "failed":
                reason = f"integrator failed in step {k}: {message}"
                return _fell(rec, reason, raise_on_fall)
            tn, xn = solver.t, solver.y
            s_new = swing_height(model, ws, xn[:NQ], stance, ground) if np.all(np.isfinite(xn)) else np.nan
            if lifted or tn - t_start >= opts.arm_time:
                if not lifted and s_new <= 0:
                    return _fell(rec, f"swing foot below the ground at lift-off (step {k}, scuffing)", raise_on_fall)
                lifted = True
                if s_prev > 0 and s_new <= 0:
                    dense = solver.dense_output()
                    t_hit = brentq(
                        lambda tau: swing_height(model, ws, dense(tau)[:NQ], stance, ground),
                        t_old,
                        tn,
                        xtol=1e-14,
                        rtol=4 * np.finfo(float).eps,
                    )
                    x_minus = dense(t_hit)
                    break
            u, force = _start_point(model, ws, tn, xn, stance, controller)
            reason = _fall_check(model, ws, xn, stance, opts, force)
            rec.add(tn, xn, u, stance, force)
            if reason:
                return _fell(rec, f"{reason} at t = {tn:.3f} s (step {k})", raise_on_fall)
            s_prev = s_new
        if t_hit is None:
            return _fell(rec, f"no impact within {opts.max_step_time} s (step {k})", raise_on_fall)

        u, force = _start_point(model, ws, t_hit, x_minus, stance, controller)
        rec.add(t_hit, x_minus, u, stance, force)
        reason = _fall_check(model, ws, x_minus, stance, opts, force)
        if reason:
            return _fell(rec, f"{reason} at t = {t_hit:.3f} s (at the touchdown that ends step {k})", raise_on_fall)
        step_vec = step_vector(model, ws, x_minus[:NQ], stance)
        imp = impact(model, ws, x_minus, stance)
        if imp.impulse[2] <= 0:
            return _fell(rec, f"non-positive impact impulse at step {k} (foot would not stick)", raise_on_fall)
        record = StepRecord(
            index=k,
            stance=stance,
            t_start=t_start,
            t_impact=t_hit,
            x_start=x_start,
            x_minus=x_minus,
            x_plus=imp.x_plus,
            impulse=imp.impulse,
            step_vector=step_vec,
            stance_foot_world=foot_world.copy(),
        )
        rec.steps.append(record)
        if progress is not None:
            progress(record)
        foot_world = foot_world + step_vec
        stance = imp.new_stance
        x = imp.x_plus
        t = t_hit
    # final sample at the start of the next step
    u, force = _start_point(model, ws, t, x, stance, controller)
    rec.add(t, x, u, stance, force)
    return rec.result("completed")


def _fell(rec: _Recorder, reason: str, raise_on_fall: bool):
    res = rec.result("fell", reason)
    if raise_on_fall:
        raise RobotFell(reason, res)
    return res


# --- sampled (zero-order hold) simulation --------------------------------------------------------------


@dataclass(frozen=True)
class HybridState:
    """Where the hybrid system is: the continuous state plus the discrete mode and bookkeeping.

    Attributes
    ----------
    t : float
        s.
    x : (18,) array
    stance : Stance
    step_index : int
        Number of impacts so far.
    step_start : float
        Time the current stance phase began, s.
    stance_foot_world : (3,) array
        World position of the current stance foot, m.
    x_step_start : (18,) array
        State at the start of the current stance phase.
    lifted : bool
        Whether the swing foot has left the lift-off window of this step.
    """

    t: float
    x: np.ndarray
    stance: Stance
    step_index: int = 0
    step_start: float = 0.0
    stance_foot_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    x_step_start: np.ndarray | None = None
    lifted: bool = False

    def __post_init__(self):
        if self.x_step_start is None:
            object.__setattr__(self, "x_step_start", np.array(self.x, dtype=float))


def _rk4(model, ws, x, u, stance, h):
    """One classical RK4 step of length h (s) of the stance flow under the held input u."""

    def f(xx):  # stance_rhs without its validation and wrapper: (dq, ddq)
        out = np.empty(NX)
        out[:NQ] = xx[NQ:]
        out[NQ:] = stance_acceleration(model, ws, xx, u, stance, validate=False)
        return out

    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


_finite = all_finite  # np.isfinite(x).all() in one BLAS call


@dataclass(frozen=True)
class PeriodResult:
    """One control period of :func:`advance_period`.

    Attributes
    ----------
    state : HybridState
        At t + dt (the stance may have changed); the last valid state if the robot fell.
    impacts : list of StepRecord
        Impacts inside the period.
    fall_reason : str
        Empty unless the robot fell during the period.
    ddq : (9,) array or None
        rad/s^2. Joint accelerations at ``state`` under the held input (the evaluation the fall check
        needs for the contact force; the next tick's accelerometers read the same one, see
        :mod:`biped_core.loop`). None when the period ended early (a fall before t + dt).
    """

    state: HybridState
    impacts: list
    fall_reason: str
    ddq: np.ndarray | None = None


def advance(
    model: BipedModel,
    ws: Workspace,
    state: HybridState,
    u: np.ndarray,
    dt: float,
    options: SimOptions | None = None,
) -> tuple[HybridState, list[StepRecord], str]:
    """Integrate one control period with the input held constant (zero-order hold).

    ``(state, impacts, fall_reason)`` of :func:`advance_period`; see there.
    """
    r = advance_period(model, ws, state, u, dt, options)
    return r.state, r.impacts, r.fall_reason


def advance_period(
    model: BipedModel,
    ws: Workspace,
    state: HybridState,
    u: np.ndarray,
    dt: float,
    options: SimOptions | None = None,
) -> PeriodResult:
    """Integrate one control period with the input held constant (zero-order hold).

    Parameters
    ----------
    state : HybridState
    u : (6,) array
        Torques held over [t, t + dt], N m.
    dt : float
        Control period, s.

    Returns
    -------
    PeriodResult
        The state at t + dt, the impacts inside the period (x_start is the state at the step start if
        known, else the pre-impact state), the fall reason (empty unless the robot fell: then the
        state is the last valid one) and the accelerations at the new state.
    """
    opts = options or SimOptions()
    u = check_vector("input u", u, NU)
    t_end = state.t + dt
    n_sub = max(1, int(opts.rk4_substeps))
    h = dt / n_sub
    t, x, stance = state.t, state.x, state.stance
    k, step_start, foot_world = state.step_index, state.step_start, state.stance_foot_world
    x_step_start = state.x_step_start
    impacts = []
    ground = opts.ground(k)
    memo = ws.swing_memo  # the swing height at the state the last call returned (the same x, usually)
    if memo is not None and memo[1] is stance and memo[2] == ground and memo[0] == x[:NQ].tobytes():
        s_prev = memo[3]
    else:
        s_prev = swing_height(model, ws, x[:NQ], stance, ground)
    z_stance = None  # the stance foot's height in the last swing-height evaluation at x (-pelvis height)
    lifted = state.lifted or s_prev > opts.lift_height
    if t - step_start < dt:
        # the first command of a step (after an impact, or at the start) acts from this instant on: the
        # stance foot must take it without a pull, as at every later sample
        stance_acceleration(model, ws, x, u, stance, validate=False)
        reason = _fall_check(model, ws, x, stance, opts, last_contact_force(ws))
        if reason:
            return PeriodResult(state, impacts, f"{reason} at t = {t:.4f} s (the first command of step {k})")
    while t < t_end - 1e-15:
        hh = min(h, t_end - t)
        xn = _rk4(model, ws, x, u, stance, hh)
        if not _finite(xn):
            return PeriodResult(HybridState(t, x, stance, k, step_start, foot_world, x_step_start, lifted), impacts, f"state became non-finite at t = {t:.4f} s")
        s_new, z_new = _swing_height_and_stance_z(model, ws, xn[:NQ], stance, ground)
        armed = lifted or t + hh - step_start >= opts.arm_time
        if armed and s_prev > 0 and s_new <= 0:
            # Secant/Brent touchdown on the RK4 step length from the current point.
            g = lambda tau: swing_height(model, ws, _rk4(model, ws, x, u, stance, tau)[:NQ], stance, ground)  # noqa: E731
            tau = brentq(g, 0.0, hh, xtol=1e-15, rtol=4 * np.finfo(float).eps)
            x_minus = _rk4(model, ws, x, u, stance, tau) if tau > 0 else x
            step_vec = step_vector(model, ws, x_minus[:NQ], stance)
            imp = impact(model, ws, x_minus, stance)
            impacts.append(
                StepRecord(
                    index=k,
                    stance=stance,
                    t_start=step_start,
                    t_impact=t + tau,
                    x_start=x_step_start,
                    x_minus=x_minus,
                    x_plus=imp.x_plus,
                    impulse=imp.impulse,
                    step_vector=step_vec,
                    stance_foot_world=foot_world.copy(),
                )
            )
            foot_world = foot_world + step_vec
            t = t + tau
            x = imp.x_plus
            stance = imp.new_stance
            k += 1
            step_start = t
            x_step_start = x
            ground = opts.ground(k)
            s_prev, z_stance = _swing_height_and_stance_z(model, ws, x[:NQ], stance, ground)
            lifted = s_prev > opts.lift_height
            if imp.impulse[2] <= 0:
                return PeriodResult(HybridState(t, x, stance, k, step_start, foot_world, x_step_start, lifted), impacts, "non-positive impact impulse")
            # right after the impact the held command (computed for the old stance) acts on the new one
            stance_acceleration(model, ws, x, u, stance, validate=False)
            reason = _fall_check(model, ws, x, stance, opts, last_contact_force(ws))
            if reason:
                return PeriodResult(HybridState(t, x, stance, k, step_start, foot_world, x_step_start, lifted), impacts,
                                    f"{reason} at t = {t:.4f} s (right after the impact, under the held command)")
            continue
        if armed and not lifted and s_new <= 0:
            return PeriodResult(
                HybridState(t, x, stance, k, step_start, foot_world, x_step_start, lifted),
                impacts,
                f"swing foot below the ground at lift-off (step {k}, scuffing)",
            )
        lifted = lifted or armed or s_new > opts.lift_height
        t, x, s_prev, z_stance = t + hh, xn, s_new, z_new
    new_state = HybridState(t_end, x, stance, k, step_start, foot_world, x_step_start, lifted)
    ws.swing_memo = (x[:NQ].tobytes(), stance, ground, s_prev)  # s_prev is s(x) here
    ddq = stance_acceleration(model, ws, x, u, stance, validate=False)  # for the contact force of the fall check
    pelvis = None if z_stance is None else -z_stance
    reason = _fall_check(model, ws, x, stance, opts, last_contact_force(ws), pelvis)
    if not reason and t_end - step_start > opts.max_step_time:
        reason = f"no impact within {opts.max_step_time} s (step {k})"
    return PeriodResult(new_state, impacts, reason, ddq)


def simulate_sampled(
    model: BipedModel,
    x0: np.ndarray,
    controller: Controller,
    n_steps: int,
    *,
    dt: float = 1e-3,
    stance0: Stance = Stance.RIGHT,
    options: SimOptions | None = None,
    raise_on_fall: bool = True,
    latency_ticks: int = 0,
    progress: Callable[[StepRecord], None] | None = None,
) -> SimulationResult:
    """Simulate with a sampled controller: u_k = controller(t_k, x_k, stance_k), held for ``dt``.

    ``latency_ticks`` delays the command by that many control periods (the zero command is used
    before the first one arrives is *not* assumed: the first commands are computed from the initial
    state). Records one sample per control period. ``progress(step_record)`` is called after each
    impact, as in :func:`simulate` (an exception it raises ends the run and propagates).
    """
    from .loop import Plant  # the plant step of the closed loop (it imports this module)

    x = check_vector("initial state x0", x0, NX)
    reset_controller(controller)
    plant = Plant(model, HybridState(0.0, x, Stance(stance0)), dt, options)
    ws = plant.ws
    rec = _Recorder()
    queue = []
    while plant.state.step_index < n_steps:
        state = plant.state
        u_now = np.asarray(controller(state.t, state.x, state.stance), dtype=float)
        queue.append(u_now)
        u = queue.pop(0) if len(queue) > latency_ticks else queue[0]
        stance_acceleration(model, ws, state.x, u, state.stance, validate=False)
        rec.add(state.t, state.x, u, state.stance, last_contact_force(ws))
        r = plant.step(u)
        rec.steps.extend(r.impacts)
        if progress is not None:
            for record in r.impacts:
                progress(record)
        if r.fall_reason:
            return _fell(rec, r.fall_reason, raise_on_fall)
    return rec.result("completed")


__all__ = [
    "reset_controller",
    "Controller",
    "SimOptions",
    "StepRecord",
    "SimulationResult",
    "HybridState",
    "simulate",
    "advance",
    "advance_period",
    "PeriodResult",
    "simulate_sampled",
    "replace",
]
