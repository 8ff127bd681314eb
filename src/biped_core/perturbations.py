"""Perturbations of the closed loop for robustness studies: IMU noise, ground steps, section metrics.

None of these changes the control law. They wrap or parametrize what is around it:

* :class:`ImuAngleNoise` and :class:`NoisyProsthesisImu` -- white noise on the prosthesis's thigh-IMU
  angles psi_2 and rates dpsi_2, drawn once per controller call. Use it with the sampled simulation
  (:func:`~biped_core.simulate.simulate_sampled`), which calls the controller exactly once per control
  period, so the noise has that sample rate; with the adaptive integrator of
  :func:`~biped_core.simulate.simulate` the "noise" would be redrawn at every stage of every step, which
  is no sensor model at all.
* :class:`DelayedCommand` -- one subsystem's torques delayed by a whole number of control periods
  (e.g. the prosthesis on its own computer behind a network link), the other's on time; sampled
  simulation only, like the noise. (``simulate_sampled(latency_ticks=n)`` delays both.)
* :func:`ground_step` -- the ``SimOptions.ground_heights`` of a single step up or down.
* :func:`impact_section_states`, :func:`stride_differences` -- the Poincaré-section states of a
  simulation (start of each right stance, the exact post-impact states the simulator recorded) and the
  stride-to-stride difference ``||x_{k+1} - x_k||``, which measures convergence to *a* periodic walk
  when the plant no longer has the nominal orbit (model mismatch, sampling, delay).

Model mismatch needs no helper: build the controllers on the nominal model
(:func:`~biped_core.closed_loop.decentralized_controller` of ``build_model()``: nominal gait, nominal
decoupling) and simulate a plant ``build_model(BodyParameters(prosthesis_mass_scale=1.2))``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .layout import HUMAN, NU, NX, N_PSI, PROSTHESIS, Stance, Subsystem
from .measurements import ProsthesisMeasurement, measure_human, measure_prosthesis
from .simulate import reset_controller


@dataclass(frozen=True)
class ImuAngleNoise:
    """White Gaussian noise on the thigh-IMU quantities the prosthesis controller uses.

    Attributes
    ----------
    angle_std : float
        rad, >= 0. Standard deviation added to each of the 4 angles psi_2 (left/right thigh roll, yaw).
    rate_std : float
        rad/s, >= 0. Standard deviation added to each of the 4 rates dpsi_2.
    seed : int
        Seed of the generator (runs are repeatable).
    """

    angle_std: float = 0.0
    rate_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name in ("angle_std", "rate_std"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ParameterError(f"ImuAngleNoise.{name} = {v!r} must be a finite number >= 0")

    @classmethod
    def from_degrees(cls, angle_deg: float, rate_deg_s: float, seed: int = 0) -> "ImuAngleNoise":
        """The noise of ``angle_deg`` deg and ``rate_deg_s`` deg/s (1 sigma)."""
        return cls(float(np.radians(angle_deg)), float(np.radians(rate_deg_s)), int(seed))

    def corrupt(self, meas: ProsthesisMeasurement, rng: np.random.Generator) -> ProsthesisMeasurement:
        """``meas`` with one draw of the noise on psi and dpsi (joint states and phase unchanged)."""
        return ProsthesisMeasurement(
            meas.q,
            meas.dq,
            meas.psi + rng.normal(0.0, self.angle_std, N_PSI),
            meas.dpsi + rng.normal(0.0, self.rate_std, N_PSI),
            meas.phase,
        )


class NoisyProsthesisImu:
    """``u = f(t, x, stance)`` of a decentralized controller whose prosthesis sees noisy thigh IMUs.

    Same two local controllers and measurements as
    :class:`~biped_core.closed_loop.DecentralizedController`; only the prosthesis measurement passes
    through :meth:`ImuAngleNoise.corrupt` (one draw per call). The human's measurement is exact.

    Parameters
    ----------
    controller : DecentralizedController
        Supplies ``model``, ``human`` and ``prosthesis``.
    noise : ImuAngleNoise
    """

    def __init__(self, controller, noise: ImuAngleNoise):
        if not isinstance(noise, ImuAngleNoise):
            raise TypeError(f"noise must be an ImuAngleNoise, got {type(noise).__name__}")
        self.controller = controller
        self.noise = noise
        self.rng = np.random.default_rng(noise.seed)
        self._ws = controller.model.create_workspace()
        self.calls = 0

    def reset(self) -> None:
        """Reset the wrapped controller's memory (the noise generator runs on: a new draw each run)."""
        reset_controller(self.controller)

    def __call__(self, t: float, x: np.ndarray, stance: Stance) -> np.ndarray:
        c, ws = self.controller, self._ws
        self.calls += 1
        u = np.empty(NU)
        u[:3] = c.human.command(measure_human(c.model, ws, x, stance))
        u[3:] = c.prosthesis.command(self.noise.corrupt(measure_prosthesis(c.model, ws, x, stance), self.rng))
        return u


class DelayedCommand:
    """``u = f(t, x, stance)`` of ``controller`` with ``subsystem``'s torques from ``ticks`` calls ago.

    Before ``ticks`` calls have been made the oldest command is used (the first commands are computed
    from the initial state, as in :func:`~biped_core.simulate.simulate_sampled`). Meant for the sampled
    simulation, which calls the controller once per control period, so the delay is ``ticks * dt``.

    Parameters
    ----------
    controller : callable
        ``u = controller(t, x, stance)``, (6,).
    subsystem : Subsystem
        ``layout.HUMAN`` or ``layout.PROSTHESIS``: whose torques are delayed.
    ticks : int
        >= 0.
    """

    def __init__(self, controller, subsystem: Subsystem, ticks: int):
        if subsystem not in (HUMAN, PROSTHESIS):
            raise ParameterError("subsystem must be layout.HUMAN or layout.PROSTHESIS")
        if not (isinstance(ticks, (int, np.integer)) and ticks >= 0):
            raise ParameterError(f"ticks must be an integer >= 0, got {ticks!r}")
        self.controller = controller
        self.subsystem = subsystem
        self.ticks = int(ticks)
        self._idx = list(subsystem.u_idx)
        self._queue: deque = deque()

    def reset(self) -> None:
        """Empty the delay line and reset the wrapped controller's memory."""
        self._queue.clear()
        reset_controller(self.controller)

    def __call__(self, t: float, x: np.ndarray, stance: Stance) -> np.ndarray:
        u = np.array(self.controller(t, x, stance), dtype=float)
        self._queue.append(u[self._idx].copy())
        if len(self._queue) > self.ticks + 1:
            self._queue.popleft()
        u[self._idx] = self._queue[0]
        return u


def ground_step(step_index: int, height_m: float) -> tuple:
    """``SimOptions.ground_heights`` for one step of ``height_m`` (m, + up) at step ``step_index``.

    Step ``step_index`` (0 = the first stance phase) lands ``height_m`` above the patch its stance foot
    is on; every later step lands level with the one before (the ground stays at the new height).
    """
    if step_index < 0:
        raise ParameterError(f"step_index must be >= 0, got {step_index}")
    if not np.isfinite(height_m):
        raise ParameterError(f"height_m must be finite, got {height_m!r}")
    return tuple([0.0] * step_index + [float(height_m)])


def first_affected_stride(step_index: int) -> int:
    """Index of the first section state (start of a right stance) that a ground step at step
    ``step_index`` changes, for a walk that starts in right stance (section state j starts step 2j)."""
    return step_index // 2 + 1


def impact_section_states(steps, x0: np.ndarray | None = None) -> np.ndarray:
    """(K, 18) states at the start of each right stance: ``x0`` first (if given), then the post-impact
    state of every step that ended a left stance, as recorded by the simulator (exact impacts)."""
    rows = [] if x0 is None else [np.asarray(x0, float).reshape(NX)]
    rows += [np.asarray(s.x_plus, float) for s in steps if Stance(s.stance) is Stance.LEFT]
    return np.array(rows, dtype=float).reshape(-1, NX)


def stride_differences(states: np.ndarray) -> np.ndarray:
    """(K - 1,) ``||x_{k+1} - x_k||`` (Euclidean norm over the 18 states) of section states (K, 18)."""
    states = np.asarray(states, float).reshape(-1, NX)
    return np.linalg.norm(np.diff(states, axis=0), axis=1)
