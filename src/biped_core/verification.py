"""Closed-loop proof by simulation: perturbed walks of the full nonlinear model, basins, transient gain.

The paper's test (section IV-B): start at the beginning of right stance with an error of -2 deg/s "in the
velocity components" and walk 50 steps. Both readings are run: (a) each of the 9 velocity components
alone, at -2 and at +2 deg/s (18 walks); (b) all 9 together at -2 deg/s. A walk *converges* when it
completes its steps and the deviation from x* at the last stride is below ``CONVERGED_RATIO`` of the
initial one (max-norm over the 18 states).

With a control period (``walk(..., period=dt)``) the walk runs the sampled loop of the ROS graph
(zero-order hold, :func:`biped_core.simulate.simulate_sampled`). That loop does not return to x*: it
settles on its own orbit, an O(dt) offset away (:func:`sampled_floor`, 1.3e-2 at 1 ms for the tuned
gains), so there a walk converges when it completes its steps and ends below ``SAMPLED_FLOOR_FACTOR``
times that floor.
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np

from .closed_loop import decentralized_controller
from .gait import Gait
from .gains import DEFAULT_K0, DEFAULT_K1
from .layout import NQ, STATE_LABELS, Stance
from .model import BipedModel, build_model
from .simulate import SimOptions, simulate, simulate_sampled

#: Final / initial deviation below which a walk counts as converged (the issue's 1e-3).
CONVERGED_RATIO = 1e-3
#: Integrator tolerance of the proof walks: the deviation floor it leaves (~1e-9 relative for a
#: 2 deg/s start) is six orders below CONVERGED_RATIO.
WALK_RTOL = 1e-9
#: A sampled walk converges when it ends below this multiple of the floor: the unperturbed sampled walk's
#: own deviation from x* after the same steps (2x leaves room for the slow tail of the transient without
#: counting a walk that still drifts; the same factor as bench/handover.py).
SAMPLED_FLOOR_FACTOR = 2.0


@dataclass(frozen=True)
class Walk:
    """One perturbed walk.

    Attributes
    ----------
    component : int or None
        Velocity component perturbed (index into dq), None for all nine.
    amplitude_deg_s : float
    steps : int
        Steps completed.
    status : str
        ``"completed"`` or ``"fell"``.
    reason : str
    deviation : list of float
        ||x_k - x*||_inf at the start of each right stance (k = 0 is the initial state).
    converged : bool
    """

    component: int | None
    amplitude_deg_s: float
    steps: int
    status: str
    reason: str
    deviation: list
    converged: bool

    @property
    def label(self) -> str:
        name = "all 9" if self.component is None else STATE_LABELS[NQ + self.component]
        return f"{name} {self.amplitude_deg_s:+g} deg/s"

    def as_dict(self) -> dict:
        d = asdict(self)
        d["label"] = self.label
        return d


def sampled_floor(model: BipedModel, gait: Gait, controller, n_steps: int, period: float) -> float:
    """The sampled loop's own offset from x*: ||x - x*||_inf at the last right-stance section of the
    unperturbed walk of ``n_steps`` at ``period`` s (raises RobotFell if that walk falls)."""
    if n_steps < 2:
        raise ValueError(f"the floor needs n_steps >= 2 (one stride back to the right-stance section), got {n_steps}")
    res = simulate_sampled(model, gait.x_star.copy(), controller, n_steps, dt=period)
    last = [s.x_plus for s in res.steps if s.index % 2 == 1][-1]
    return float(np.abs(last - gait.x_star).max())


def perturbed_state(gait: Gait, component: int | None, amplitude_deg_s: float) -> np.ndarray:
    """x* with ``amplitude_deg_s`` added to one velocity component (or all nine if None)."""
    x0 = gait.x_star.copy()
    if component is None:
        x0[NQ:] += np.radians(amplitude_deg_s)
    else:
        x0[NQ + component] += np.radians(amplitude_deg_s)
    return x0


def walk(
    model: BipedModel,
    gait: Gait,
    xi: np.ndarray,
    component: int | None,
    amplitude_deg_s: float,
    *,
    n_steps: int = 50,
    k0: float = DEFAULT_K0,
    k1: float = DEFAULT_K1,
    stop_when_converged: bool = False,
    controller=None,
    impact_correction: float = 0.0,
    period: float = 0.0,
    floor: float | None = None,
) -> Walk:
    """Walk ``n_steps`` from a perturbed x* with the decentralized controllers of ``xi``.

    With ``stop_when_converged`` the walk ends at the first stride whose deviation is below
    ``CONVERGED_RATIO`` of the initial one (used by the basin bisection). With ``period`` (s, > 0) it runs
    the sampled loop instead and converges when it ends below ``SAMPLED_FLOOR_FACTOR * floor``
    (``floor``: :func:`sampled_floor` of the same controller, period and steps; required); it then always
    walks all ``n_steps`` (a sampled walk starting near its floor says nothing early).
    """
    ctrl = controller or decentralized_controller(model, gait, xi=xi, k0=k0, k1=k1, impact_correction=impact_correction)
    x0 = perturbed_state(gait, component, amplitude_deg_s)
    d0 = float(np.abs(x0 - gait.x_star).max())
    dev = [d0]
    if period and (not period > 0 or floor is None or not floor > 0):
        raise ValueError(f"a sampled walk needs period > 0 s and its floor > 0 (sampled_floor), got period {period!r}, floor {floor!r}")
    stop_early = stop_when_converged and not period

    class _Done(Exception):
        pass

    def progress(step):
        if step.index % 2 == 1:  # end of left stance: back on the right-stance section
            dev.append(float(np.abs(step.x_plus - gait.x_star).max()))
            if stop_early and dev[-1] < CONVERGED_RATIO * d0:
                raise _Done

    if period:
        res = simulate_sampled(model, x0, ctrl, n_steps, dt=period, raise_on_fall=False, progress=progress)
        converged = res.status == "completed" and dev[-1] < SAMPLED_FLOOR_FACTOR * floor
        return Walk(component, float(amplitude_deg_s), res.n_steps, res.status, res.reason, dev, bool(converged))

    try:
        res = simulate(model, x0, ctrl, n_steps, options=SimOptions(rtol=WALK_RTOL, atol=WALK_RTOL),
                       raise_on_fall=False, progress=progress)
        steps, status, reason = res.n_steps, res.status, res.reason
    except _Done:
        steps, status, reason = 2 * (len(dev) - 1), "completed", "converged early"
    converged = status == "completed" and dev[-1] < CONVERGED_RATIO * d0
    return Walk(component, float(amplitude_deg_s), steps, status, reason, dev, bool(converged))


# --- parallel runs ------------------------------------------------------------------------------------

_W = {}


def _init(params, gait_path, xi, k0, k1, impact_correction=0.0):
    _W["model"] = build_model(params)
    _W["gait"] = Gait.load(gait_path)
    _W["args"] = (xi, k0, k1, impact_correction)


def _run(job):
    comp, amp, n_steps, early = job
    xi, k0, k1, beta = _W["args"]
    return walk(_W["model"], _W["gait"], xi, comp, amp, n_steps=n_steps, k0=k0, k1=k1, stop_when_converged=early,
                impact_correction=beta)


class WalkPool:
    """Runs walks of one (gait, xi) on a process pool (each worker builds its own model); the law with
    the post-impact correction when ``impact_correction`` > 0."""

    def __init__(self, model: BipedModel, gait_path, xi, *, k0=DEFAULT_K0, k1=DEFAULT_K1, workers: int = 2,
                 impact_correction: float = 0.0):
        self.pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("fork"), initializer=_init,
            initargs=(model.params, str(gait_path) if gait_path is not None else None, np.asarray(xi), k0, k1,
                      float(impact_correction)),
        )

    def map(self, jobs):
        return list(self.pool.map(_run, jobs))

    def close(self):
        self.pool.shutdown(cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


SINGLE_JOBS = [(c, a) for c in range(NQ) for a in (-2.0, 2.0)]


def paper_test(pool: WalkPool, *, n_steps: int = 50, amplitude: float = 2.0):
    """Readings (a) and (b) of the paper's test; returns (list of 18 Walks, the all-9 Walk)."""
    jobs = [(c, np.sign(a) * amplitude, n_steps, False) for c, a in SINGLE_JOBS] + [(None, -amplitude, n_steps, False)]
    out = pool.map(jobs)
    return out[:-1], out[-1]


def basin(pool: WalkPool, *, single: bool, lo: float = 0.0, hi: float = 8.0, resolution: float = 0.125,
          n_steps: int = 50, progress=None) -> float:
    """Largest amplitude (deg/s) for which reading (a) (``single``: all 18 walks) or (b) converges.

    Bisection on [lo, hi] to ``resolution``; returns ``lo`` if even the smallest amplitude tried fails
    (0 for an unstable orbit). Walks stop as soon as they converge.
    """

    def ok(amp):
        jobs = [(c, np.sign(a) * amp, n_steps, True) for c, a in SINGLE_JOBS] if single else [(None, -amp, n_steps, True)]
        res = pool.map(jobs)
        good = all(w.converged for w in res)
        if progress:
            bad = [w.label for w in res if not w.converged]
            progress(f"[basin {'single' if single else 'all'}] {amp:.3f} deg/s: "
                     + ("converges" if good else f"fails ({', '.join(bad[:3])}{'...' if len(bad) > 3 else ''})"))
        return good

    if ok(hi):
        return hi
    a, b = lo, hi
    while b - a > resolution:
        mid = 0.5 * (a + b)
        if ok(mid):
            a = mid
        else:
            b = mid
    return a


def max_transient_gain(A: np.ndarray, horizon: int = 200) -> float:
    """max_k ||A^k||_2 for k = 1..horizon (the 18-state map in physical units)."""
    P = np.eye(A.shape[0])
    best = 0.0
    for _ in range(horizon):
        P = P @ A
        best = max(best, float(np.linalg.norm(P, 2)))
        if not np.isfinite(best) or best > 1e12:
            return float("inf")
    return best


def right_stance_reference(gait: Gait, step_index: int) -> np.ndarray:
    """The orbit state a post-impact state of step ``step_index`` should be compared with."""
    # the start of left stance: the mirror of x* for a symmetric gait, its own state for a two-step one
    return gait.start_state(Stance.LEFT) if step_index % 2 == 0 else gait.x_star
