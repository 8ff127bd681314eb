"""Stride-by-stride analysis of a sampled walk: Poincaré-section states, deviation from the fixed point,
the contraction rate of the (two-step) Poincaré map, peak torques, stance normal forces.

Everything here works on plain arrays sampled at the control ticks (what the simulator publishes on
``/biped/state`` and the controllers on their effort topics, or what
:func:`~biped_core.simulate.simulate_sampled` records), so a recorded run and an offline run are
analysed by the same code (``biped-analyze`` reads a bag into these arrays).

Poincaré section
----------------
The section is the start of each right stance (the orbit's fixed point x* is the state at the start of
right stance, :attr:`biped_core.gait.Gait.x_star`); one stride = two steps. A stride starts at the
first tick whose stance is right after a tick whose stance was left (and, with ``include_initial``,
at tick 0 if the run starts in right stance: the initial condition is a section point too). The
state on the section is taken by one of two methods:

``"impact"`` (default when the torques are known)
    the exact post-impact state x+: the tick before the stance change is integrated again over one
    control period with the command held in it, by the simulator's own
    :func:`~biped_core.simulate.advance` (default :class:`~biped_core.simulate.SimOptions`). In a
    lockstep run that is the very computation the simulator did, so x+ is reproduced to round-off
    (:data:`IMPACT_FLOOR`).
``"sample"``
    the first sampled state of the right stance: up to one control period after the impact, so it
    differs from x+ by up to |f| dt; that one-tick change |x(t_b + dt) - x(t_b)| is reported as the
    stride's *floor*.

Contraction rate
----------------
With d_k = |x_k - x*| (Euclidean norm of the 18-vector, rad and rad/s) the rate is
rho = exp(slope) of the least-squares line through (k, log d_k). The fit skips the first
``transient`` strides and ends before the first stride whose deviation is within ``floor_factor``
times its floor (below that the deviation is measurement, not dynamics); it needs ``min_strides``
points. Its quality is the R^2 of the log-linear fit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .dynamics import last_contact_force, stance_acceleration
from .errors import StateShapeError, check_vector
from .layout import NU, NX, Stance
from .model import BipedModel
from .simulate import HybridState, SimOptions, advance

#: Floor of a reconstructed post-impact state (method "impact"): RK4 + Brent touchdown from float64
#: samples reproduce the simulator's x+ to ~1e-13; 1e-9 leaves a wide margin.
IMPACT_FLOOR = 1e-9
#: A deviation must exceed its floor by this factor to enter the contraction fit.
FLOOR_FACTOR = 10.0
#: Strides skipped at the start of the fit (the initial transient).
DEFAULT_TRANSIENT = 1
#: Fewest strides a contraction fit uses.
MIN_STRIDES = 3


@dataclass(frozen=True)
class SectionStates:
    """States of a walk on the Poincaré section (start of right stance), one per stride.

    Attributes
    ----------
    sample_index : (K,) int array
        Index of the first sample of each stride's right stance.
    t : (K,) array
        Time of the section point, s: the impact time for method ``"impact"``, the sample time otherwise.
    x : (K, 18) array
        States on the section.
    floor : (K,) array
        Bound on the error of each state as a section point (see the module docstring).
    method : tuple of str
        ``"initial"``, ``"impact"`` or ``"sample"`` per stride.
    """

    sample_index: np.ndarray
    t: np.ndarray
    x: np.ndarray
    floor: np.ndarray
    method: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.sample_index.size)


def stance_changes(stance: np.ndarray) -> np.ndarray:
    """Indices i with ``stance[i] != stance[i - 1]``: the first sample after each impact."""
    stance = np.asarray(stance, dtype=int).reshape(-1)
    return np.flatnonzero(stance[1:] != stance[:-1]) + 1


def count_steps(stance: np.ndarray) -> int:
    """Number of impacts (stance changes) in a sampled stance sequence."""
    return int(stance_changes(stance).size)


def section_indices(stance: np.ndarray, *, section_stance: Stance = Stance.RIGHT, include_initial: bool = True) -> np.ndarray:
    """Sample indices that start a ``section_stance`` phase (see the module docstring)."""
    stance = np.asarray(stance, dtype=int).reshape(-1)
    idx = stance_changes(stance)
    idx = idx[stance[idx] == int(section_stance)]
    if include_initial and stance.size and stance[0] == int(section_stance):
        idx = np.concatenate([[0], idx])
    return idx.astype(int)


def reconstruct_impact(
    model: BipedModel,
    ws,
    t_a: float,
    x_a: np.ndarray,
    stance_a: Stance,
    u_a: np.ndarray,
    dt: float,
    options: SimOptions | None = None,
):
    """The impact inside the control period [t_a, t_a + dt] with ``u_a`` held, or None if there is none.

    Integrates the period again with :func:`~biped_core.simulate.advance` from the sampled state (the
    swing foot is taken as lifted: the period is at the end of a step).

    Returns
    -------
    StepRecord or None
        The first impact of the period (its ``x_plus``, ``t_impact``), if the old stance ended in it.
    """
    state = HybridState(float(t_a), np.asarray(x_a, float), Stance(stance_a), step_start=float(t_a) - 1.0, lifted=True)
    _, impacts, _ = advance(model, ws, state, np.asarray(u_a, float), float(dt), options or SimOptions())
    if impacts and impacts[0].stance == Stance(stance_a):
        return impacts[0]
    return None


def section_states(
    t: np.ndarray,
    x: np.ndarray,
    stance: np.ndarray,
    u: np.ndarray | None = None,
    *,
    model: BipedModel | None = None,
    method: str = "impact",
    section_stance: Stance = Stance.RIGHT,
    include_initial: bool = True,
    options: SimOptions | None = None,
) -> SectionStates:
    """The walk's states on the Poincaré section, one per stride.

    Parameters
    ----------
    t : (N,) array
        Sample (tick) times, s.
    x : (N, 18) array
        Sampled states.
    stance : (N,) int array
    u : (N, 6) array, optional
        Torques applied over each period (NaN rows where unknown). Needed by method ``"impact"``.
    model : BipedModel, optional
        Needed by method ``"impact"``.
    method : {"impact", "sample"}
        See the module docstring. ``"impact"`` falls back to ``"sample"`` for a stride whose
        preceding tick has no torques or whose impact is not reproduced (e.g. a realtime run).

    Returns
    -------
    SectionStates
    """
    if method not in ("impact", "sample"):
        raise ValueError(f"method must be 'impact' or 'sample', got {method!r}")
    t = np.asarray(t, float).reshape(-1)
    n = t.size
    x = np.asarray(x, float)
    if x.shape != (n, NX):
        raise StateShapeError(f"x must have shape ({n}, {NX}) for {n} samples, got {x.shape}")
    stance = np.asarray(stance, int).reshape(-1)
    if stance.shape != (n,):
        raise StateShapeError(f"stance must have shape ({n},), got {stance.shape}")
    if u is not None:
        u = np.asarray(u, float)
        if u.shape != (n, NU):
            raise StateShapeError(f"u must have shape ({n}, {NU}) for {n} samples, got {u.shape}")
    use_impact = method == "impact" and u is not None and model is not None
    ws = model.create_workspace() if use_impact else None
    idx = section_indices(stance, section_stance=section_stance, include_initial=include_initial)
    ts, xs, floors, methods = [], [], [], []
    for i in idx:
        if i == 0:
            ts.append(t[0])
            xs.append(x[0])
            floors.append(IMPACT_FLOOR)
            methods.append("initial")
            continue
        rec = None
        if use_impact and np.all(np.isfinite(u[i - 1])):
            rec = reconstruct_impact(model, ws, t[i - 1], x[i - 1], Stance(int(stance[i - 1])), u[i - 1], t[i] - t[i - 1], options)
        if rec is not None:
            ts.append(rec.t_impact)
            xs.append(rec.x_plus)
            floors.append(IMPACT_FLOOR)
            methods.append("impact")
        else:
            ts.append(t[i])
            xs.append(x[i])
            floors.append(float(np.linalg.norm(x[i + 1] - x[i])) if i + 1 < n and stance[i + 1] == stance[i] else np.nan)
            methods.append("sample")
    return SectionStates(
        sample_index=idx,
        t=np.array(ts, float),
        x=np.array(xs, float).reshape(-1, NX),
        floor=np.array(floors, float),
        method=tuple(methods),
    )


def deviations(states: np.ndarray, x_star: np.ndarray) -> np.ndarray:
    """|x_k - x*| (K,) per stride: Euclidean norm over the 18 states (rad and rad/s)."""
    x_star = check_vector("x_star", x_star, NX)
    states = np.asarray(states, float).reshape(-1, NX)
    return np.linalg.norm(states - x_star, axis=1)


@dataclass(frozen=True)
class ContractionFit:
    """Least-squares fit log d_k = a + k log(rho) over strides ``first..last``.

    Attributes
    ----------
    rate : float or None
        rho, the contraction per stride (None if too few strides qualified: see ``reason``).
    r_squared : float or None
        Coefficient of determination of the log-linear fit (1 for an exact geometric decay).
    n_strides : int
        Strides used.
    first, last : int or None
        First and last stride index used.
    log_intercept : float or None
        a.
    transient : int
        Strides skipped at the start.
    floor_factor : float
    reason : str
        Empty when the fit was made; why not otherwise.
    """

    rate: float | None
    r_squared: float | None
    n_strides: int
    first: int | None
    last: int | None
    log_intercept: float | None
    transient: int
    floor_factor: float
    reason: str = ""

    def as_dict(self) -> dict:
        return {
            "rate": self.rate,
            "r_squared": self.r_squared,
            "n_strides": self.n_strides,
            "first_stride": self.first,
            "last_stride": self.last,
            "log_intercept": self.log_intercept,
            "transient": self.transient,
            "floor_factor": self.floor_factor,
            "reason": self.reason,
        }


def fit_contraction(
    deviation: np.ndarray,
    floor: np.ndarray | None = None,
    *,
    transient: int = DEFAULT_TRANSIENT,
    floor_factor: float = FLOOR_FACTOR,
    min_strides: int = MIN_STRIDES,
) -> ContractionFit:
    """Contraction rate per stride from the deviations, with its fit quality; see the module docstring.

    Parameters
    ----------
    deviation : (K,) array
        d_k >= 0.
    floor : (K,) array, optional
        Per-stride floor (NaN: unknown, treated as 0). Default 0.
    transient : int
        Strides skipped at the start (>= 0).
    floor_factor : float
        A stride enters the fit only while d_k > floor_factor * floor_k; the fit ends before the first
        stride that fails (or whose d_k is 0).
    min_strides : int
        Fewest strides for a fit (>= 2).
    """
    d = np.asarray(deviation, float).reshape(-1)
    fl = np.zeros_like(d) if floor is None else np.nan_to_num(np.asarray(floor, float).reshape(-1), nan=0.0)
    if fl.shape != d.shape:
        raise StateShapeError(f"floor must have the shape of deviation {d.shape}, got {fl.shape}")
    if transient < 0 or min_strides < 2:
        raise ValueError(f"need transient >= 0 and min_strides >= 2, got {transient}, {min_strides}")
    used = []
    for k in range(transient, d.size):
        if not (np.isfinite(d[k]) and d[k] > 0 and d[k] > floor_factor * fl[k]):
            break
        used.append(k)
    base = dict(transient=int(transient), floor_factor=float(floor_factor))
    if len(used) < min_strides:
        why = (
            f"{len(used)} strides above the floor after a transient of {transient} "
            f"({d.size} strides in all); a fit needs {min_strides}"
        )
        return ContractionFit(None, None, len(used), used[0] if used else None, used[-1] if used else None, None, reason=why, **base)
    k = np.array(used, float)
    y = np.log(d[used])
    A = np.column_stack([np.ones_like(k), k])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ coef
    ss_res = float(resid @ resid)
    ss_tot = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else (1.0 if ss_res == 0 else 0.0)
    return ContractionFit(float(np.exp(coef[1])), float(r2), len(used), used[0], used[-1], float(coef[0]), **base)


def peak_abs(values: np.ndarray) -> np.ndarray:
    """Column-wise max |value| (M,) of an (N, M) array, ignoring NaN (NaN for an all-NaN column)."""
    v = np.abs(np.asarray(values, float))
    if v.ndim != 2:
        raise StateShapeError(f"expected an (N, M) array, got shape {v.shape}")
    out = np.full(v.shape[1], np.nan)
    for j in range(v.shape[1]):
        col = v[:, j][np.isfinite(v[:, j])]
        if col.size:
            out[j] = col.max()
    return out


def normal_forces(model: BipedModel, x: np.ndarray, u: np.ndarray, stance: np.ndarray) -> np.ndarray:
    """Stance-foot normal force (N,) at each sample from the state and the torques, N (NaN where u is).

    The stance dynamics (:func:`~biped_core.dynamics.stance_acceleration`) give the contact force; with
    the torques the controllers commanded in a lockstep run this is the force the simulator saw.
    About 30 us per sample.
    """
    x = np.asarray(x, float).reshape(-1, NX)
    u = np.asarray(u, float).reshape(x.shape[0], NU)
    stance = np.asarray(stance, int).reshape(x.shape[0])
    ws = model.create_workspace()
    out = np.full(x.shape[0], np.nan)
    for i in range(x.shape[0]):
        if np.all(np.isfinite(u[i])):
            stance_acceleration(model, ws, x[i], u[i], Stance(int(stance[i])), validate=False)
            out[i] = last_contact_force(ws)[2]
    return out


@dataclass(frozen=True)
class StrideReport:
    """Stride analysis of one walk (see :func:`analyze_strides`).

    Attributes
    ----------
    steps : int
        Impacts in the samples.
    section : SectionStates
    deviation : (K,) array or None
        |x_k - x*| (None without x*).
    fit : ContractionFit or None
    predicted_rho : float or None
        The contraction the tuner predicted for the gains of the run, when given (for comparison).
    """

    steps: int
    section: SectionStates
    deviation: np.ndarray | None
    fit: ContractionFit | None
    predicted_rho: float | None = None
    extras: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """JSON-serializable summary (keys ``steps``, ``strides``, ``poincare_states``,
        ``deviation_per_stride``, ``contraction_rate``, ``contraction_fit``, ``predicted_rho``, ...)."""
        sec = self.section
        rate = self.fit.rate if self.fit is not None else None
        out = {
            "steps": self.steps,
            "strides": len(sec),
            "stride_times": [float(v) for v in sec.t],
            "section_methods": list(sec.method),
            "poincare_states": [[float(v) for v in row] for row in sec.x],
            "deviation_floor": [None if not np.isfinite(v) else float(v) for v in sec.floor],
            "deviation_per_stride": None if self.deviation is None else [float(v) for v in self.deviation],
            "contraction_rate": rate,
            "contraction_fit": None if self.fit is None else self.fit.as_dict(),
            "predicted_rho": self.predicted_rho,
            "rate_over_predicted": (rate / self.predicted_rho) if (rate is not None and self.predicted_rho) else None,
        }
        out.update(self.extras)
        return out


def analyze_strides(
    t: np.ndarray,
    x: np.ndarray,
    stance: np.ndarray,
    u: np.ndarray | None = None,
    *,
    x_star: np.ndarray | None = None,
    model: BipedModel | None = None,
    method: str = "impact",
    transient: int = DEFAULT_TRANSIENT,
    floor_factor: float = FLOOR_FACTOR,
    min_strides: int = MIN_STRIDES,
    predicted_rho: float | None = None,
) -> StrideReport:
    """Section states, deviations from ``x_star`` and the contraction fit of a sampled walk.

    ``predicted_rho`` (optional) is carried into the report for comparison with the fitted rate (the
    hook for the tuner's prediction of the recorded gains); see :func:`section_states` and
    :func:`fit_contraction` for the other arguments.
    """
    sec = section_states(t, x, stance, u, model=model, method=method)
    dev = fit = None
    if x_star is not None:
        dev = deviations(sec.x, x_star)
        fit = fit_contraction(dev, sec.floor, transient=transient, floor_factor=floor_factor, min_strides=min_strides)
    return StrideReport(count_steps(stance), sec, dev, fit, None if predicted_rho is None else float(predicted_rho))
