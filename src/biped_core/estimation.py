"""On-board estimation of the prosthesis's thigh angles: a complementary filter on psi_2.

The prosthesis controller measures the thigh angles psi_2 (left/right thigh roll and yaw,
:data:`biped_core.layout.IMU_ANGLE_NAMES`) and their rates dpsi_2 with the two thigh IMUs. Its output
error enters the output dynamics ddy = -k1 dy - k0 y with k0 = 900 1/s^2, so white noise of sigma rad on
the angles becomes commanded output accelerations of 900 sigma rad/s^2 at every tick: 2 deg of noise
is 31 rad/s^2, enough to pull the stance foot off the ground within three steps (measured,
``docs/robust.md``). The rates enter with k1 = 60 1/s only, 15 times less.

A complementary filter uses what each signal is good at: the angle is the integral of the rate (smooth,
exact up to the integration rule), corrected slowly toward the noisy angle measurement::

    p_k       = psihat_{k-1} + dt (dpsi_{k-1} + dpsi_k) / 2        (trapezoidal prediction)
    psihat_k  = p_k + alpha (psi_k - p_k),   alpha = dt / (tau + dt)

- **Exact in the noise-free limit**, up to the trapezoid's truncation: the estimation error obeys
  e_k = (1 - alpha) (e_{k-1} + r_k), r_k = dt (dpsi_{k-1} + dpsi_k)/2 - (psi_k - psi_{k-1}) =
  O(dt^3 psi'''), so it stays below tau dt^2 max|psi'''| / 12 (~1e-6 rad on the gait). At an impact the
  rates jump while the angles are continuous, so one tick has r <= dt |jump| / 2; that error decays
  with the time constant tau.
- **Angle noise** of standard deviation sigma leaves sigma sqrt(alpha / (2 - alpha)) on the estimate
  (the stationary variance of the first-order recursion): x 0.071 at tau = 0.1 s, dt = 1 ms.
- **Rate noise** is integrated: white rate noise sigma_r leaves about dt sigma_r / sqrt(2 alpha).
- **A constant angle bias** passes unchanged (the DC gain from the angle measurement is 1), as without
  the filter: the filter does not hide a miscalibrated IMU.
- ``tau = 0`` gives alpha = 1: the raw measurement, bit for bit.

The filter carries state from tick to tick, so it belongs in a *sampled* loop that calls the controller
once per control period (:func:`biped_core.simulate.simulate_sampled`, the graph's prosthesis node);
with the adaptive integrator of :func:`~biped_core.simulate.simulate` it would be updated at every
stage of every step. :class:`ThighAngleEstimator` holds a filter and its state;
:class:`FilteredProsthesis` wraps a prosthesis controller with one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError, check_vector
from .layout import N_PSI
from .measurements import ProsthesisMeasurement
from .simulate import reset_controller

#: s. Default time constant of the correction toward the angle measurement (see the module docstring:
#: noise x 0.071 at 1 kHz; an impact's one-tick error of dt |jump| / 2 decays over ~0.1 s).
DEFAULT_TAU = 0.1
#: s. Upper bound of tau (longer would trust the integrated rate over whole strides).
MAX_TAU = 10.0


@dataclass(frozen=True)
class FilterState:
    """State of :class:`ComplementaryFilter` after a tick.

    Attributes
    ----------
    psi : (4,) array
        rad. The estimate psihat_k.
    dpsi : (4,) array
        rad/s. The rate measured at tick k (the trapezoid's left end at the next tick).
    """

    psi: np.ndarray
    dpsi: np.ndarray


@dataclass(frozen=True)
class ComplementaryFilter:
    """The filter's constants (the state is a separate :class:`FilterState`).

    Attributes
    ----------
    tau : float
        s, in [0, :data:`MAX_TAU`]. Time constant of the correction toward the measured angle; 0 turns
        the filter off (the estimate is the measurement). Default :data:`DEFAULT_TAU`.
    dt : float
        s, > 0. The control period (one update per tick). Default 1e-3.
    """

    tau: float = DEFAULT_TAU
    dt: float = 1e-3

    def __post_init__(self):
        if not (isinstance(self.tau, (int, float)) and math.isfinite(self.tau) and 0.0 <= self.tau <= MAX_TAU):
            raise ParameterError(f"ComplementaryFilter.tau = {self.tau!r} s must be in [0, {MAX_TAU:g}] (0 turns it off)")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ParameterError(f"ComplementaryFilter.dt = {self.dt!r} s must be a finite number > 0 (the control period)")

    @property
    def alpha(self) -> float:
        """Weight of the angle measurement per tick, dt / (tau + dt), in (0, 1]."""
        return self.dt / (self.tau + self.dt)

    @property
    def noise_factor(self) -> float:
        """Standard deviation of the estimate over that of white angle noise, sqrt(alpha / (2 - alpha))."""
        a = self.alpha
        return math.sqrt(a / (2.0 - a))

    def start(self, psi, dpsi) -> FilterState:
        """The state at the first tick: the estimate is the measurement itself."""
        return FilterState(_checked("psi", psi), _checked("dpsi", dpsi))

    def update(self, state: FilterState | None, psi, dpsi) -> FilterState:
        """One tick: the new state from the previous one and this tick's measurement (``state`` None: start).

        Raises
        ------
        StateShapeError, NonFiniteError
            If ``psi`` or ``dpsi`` is not 4 finite numbers (the state is not touched: the caller keeps it).
        """
        psi, dpsi = _checked("psi", psi), _checked("dpsi", dpsi)
        if state is None or self.tau == 0.0:  # off: the measurement itself, bit for bit
            return FilterState(psi, dpsi)
        pred = state.psi + (0.5 * self.dt) * (state.dpsi + dpsi)
        return FilterState(pred + self.alpha * (psi - pred), dpsi)


def _checked(name: str, value) -> np.ndarray:
    return check_vector(f"thigh IMU {name}", value, N_PSI).copy()


class ThighAngleEstimator:
    """The filter and its state for one prosthesis: ``estimate(meas)`` once per tick.

    The prosthesis controller node and :class:`FilteredProsthesis` (the offline loops) both use it, so a
    lockstep run and its offline twin filter with the same arithmetic.

    Parameters
    ----------
    filt : ComplementaryFilter
    """

    def __init__(self, filt: ComplementaryFilter):
        if not isinstance(filt, ComplementaryFilter):
            raise TypeError(f"filt must be a ComplementaryFilter, got {type(filt).__name__}")
        self.filter = filt
        self.state: FilterState | None = None

    def estimate(self, meas: ProsthesisMeasurement) -> ProsthesisMeasurement:
        """``meas`` with psi replaced by the filter's estimate (and the filter advanced one tick); the
        rates as measured. Bad readings raise before the state changes."""
        self.state = self.filter.update(self.state, meas.psi, meas.dpsi)
        return ProsthesisMeasurement(meas.q, meas.dq, self.state.psi.copy(), meas.dpsi, meas.phase)

    def reset(self) -> None:
        """Forget the state: the next estimate starts from its measurement."""
        self.state = None


class FilteredProsthesis:
    """A prosthesis controller whose thigh angles psi_2 pass through a :class:`ThighAngleEstimator`.

    ``command(meas)`` advances the estimator with ``meas`` and calls the wrapped controller on the
    estimated measurement. Everything else (gains, subsystem, ...) is the wrapped controller's. One call
    per control period (see the module docstring).

    Parameters
    ----------
    controller
        Anything with ``command(ProsthesisMeasurement) -> (3,)``.
    filt : ComplementaryFilter
    """

    def __init__(self, controller, filt: ComplementaryFilter):
        self.estimator = ThighAngleEstimator(filt)
        self.controller = controller

    @property
    def state(self) -> FilterState | None:
        return self.estimator.state

    def command(self, meas: ProsthesisMeasurement) -> np.ndarray:
        return self.controller.command(self.estimator.estimate(meas))

    def reset(self) -> None:
        """Forget the filter's state and the wrapped controller's memory, if it has one."""
        self.estimator.reset()
        reset_controller(self.controller)

    def __getattr__(self, name):
        # only reached for attributes this wrapper does not have: the wrapped controller's
        if name in ("controller", "estimator"):
            raise AttributeError(name)
        return getattr(self.controller, name)


__all__ = ["DEFAULT_TAU", "MAX_TAU", "FilterState", "ComplementaryFilter", "ThighAngleEstimator", "FilteredProsthesis"]
