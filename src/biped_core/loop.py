"""The closed-loop tick: the plant step with its sensing, and the controllers' side, without ROS.

One tick k of the sampled loop (zero-order hold, period ``dt``):

1. **sense** the state x_k: what the simulator publishes (:class:`SensorFrame`: the human's local
   states and the phase from :func:`biped_core.measurements.measure_human`, the prosthesis joints by
   index, both thigh IMUs from :func:`biped_core.kinematics.imu_readings`). The accelerometers need the
   accelerations ddq_k = f(x_k, u_{k-1}) under the command still held (zero at tick 0);
2. the **controllers** turn the frame into their measurements and commands (:class:`ControllerPair`:
   the prosthesis derives its thigh angles psi_2 from the two IMU readings, as on board);
3. the **plant step** integrates [t_k, t_k + dt] with u_k held (:func:`biped_core.simulate.advance_period`).
   Its last evaluation, ddq_{k+1} = f(x_{k+1}, u_k), is the one the fall check needs for the contact
   force *and* the one step 1 of tick k+1 needs: :class:`Plant` keeps it, so no memo on the workspace
   has to recognise the call.

The simulator node, the offline twin of a lockstep run (``tests/nodes/offline.py``), the benches and
:func:`biped_core.simulate.simulate_sampled` all run their ticks through :class:`Plant`, so a lockstep
run and the offline loop evaluate the same functions in the same order (bit-identical states).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .dynamics import stance_acceleration
from .errors import ParameterError
from .kinematics import ImuReading, imu_readings, thigh_angles_from_imu
from .layout import HUMAN, NQ, NU, PROSTHESIS, Stance
from .measurements import HumanMeasurement, PhaseMeasurement, ProsthesisMeasurement, measure_human
from .model import BipedModel, Workspace
from .simulate import HybridState, PeriodResult, SimOptions, advance_period


@dataclass(frozen=True)
class ImuNoise:
    """Additive IMU errors (default: all zero, i.e. ideal IMUs).

    Attributes
    ----------
    orientation_std : float
        rad. Standard deviation of a random rotation vector composed on the true orientation
        (in the sensor frame), per axis.
    gyro_std : float
        rad/s. White noise on each angular-velocity component.
    gyro_bias : (3,) tuple
        rad/s. Constant bias of the angular velocity, sensor frame (same on both IMUs).
    accel_std : float
        m/s^2. White noise on each specific-force component.
    seed : int
        Seed of the noise generator (runs are repeatable).
    """

    orientation_std: float = 0.0
    gyro_std: float = 0.0
    gyro_bias: tuple = (0.0, 0.0, 0.0)
    accel_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name in ("orientation_std", "gyro_std", "accel_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ParameterError(f"ImuNoise.{name} = {v!r} must be a finite number >= 0")
        bias = np.asarray(self.gyro_bias, dtype=float)
        if bias.shape != (3,) or not np.all(np.isfinite(bias)):
            raise ParameterError(f"ImuNoise.gyro_bias must be 3 finite rates (rad/s), got {self.gyro_bias!r}")
        object.__setattr__(self, "gyro_bias", tuple(float(b) for b in bias))

    @property
    def is_ideal(self) -> bool:
        return self.orientation_std == 0 and self.gyro_std == 0 and self.accel_std == 0 and not any(self.gyro_bias)

    @property
    def variances(self) -> tuple[float, float, float]:
        """Diagonal variances (orientation, angular velocity, acceleration) for the message covariances."""
        return (self.orientation_std**2, self.gyro_std**2, self.accel_std**2)

    def corrupt(self, reading: ImuReading, rng: np.random.Generator) -> ImuReading:
        """``reading`` with these errors added (returned unchanged when :attr:`is_ideal`)."""
        if self.is_ideal:
            return reading
        R = pin.Quaternion(np.asarray(reading.quaternion_xyzw, float)).normalized().toRotationMatrix()
        R_noisy = R @ pin.exp3(rng.normal(0.0, self.orientation_std, 3))
        quat = np.array(pin.Quaternion(R_noisy).coeffs())
        omega = reading.angular_velocity + np.asarray(self.gyro_bias) + rng.normal(0.0, self.gyro_std, 3)
        acc = reading.linear_acceleration + rng.normal(0.0, self.accel_std, 3)
        return ImuReading(quat, omega, acc)


@dataclass(frozen=True)
class SensorFrame:
    """Everything the simulator publishes for one tick.

    Attributes
    ----------
    x : (18,) array
        Ground-truth state.
    stance : Stance
    phase : PhaseMeasurement
    human : HumanMeasurement
    prosthesis_q, prosthesis_dq : (3,) arrays
        Left leg joint angles (rad) and rates (rad/s).
    imu : dict
        ``{Stance.LEFT: ImuReading, Stance.RIGHT: ImuReading}`` (thigh IMUs, noise applied).
    """

    x: np.ndarray
    stance: Stance
    phase: PhaseMeasurement
    human: HumanMeasurement
    prosthesis_q: np.ndarray
    prosthesis_dq: np.ndarray
    imu: dict = field(repr=False)


_PROSTHESIS_IDX = list(PROSTHESIS.q_idx)


def sense(
    model: BipedModel,
    ws: Workspace,
    state: HybridState,
    u_held: np.ndarray,
    noise: ImuNoise | None = None,
    rng: np.random.Generator | None = None,
    *,
    ddq: np.ndarray | None = None,
) -> SensorFrame:
    """The measurements at ``state``.

    Parameters
    ----------
    state : HybridState
    u_held : (6,) array
        Torques (N m) acting at this instant for the accelerometers: the command held over the
        period that just ended (zero at the first tick). Only the IMU linear acceleration depends on it.
    noise : ImuNoise, optional
        IMU errors; ideal IMUs when omitted.
    rng : numpy Generator, optional
        Needed when ``noise`` is not ideal.
    ddq : (9,) array, optional
        rad/s^2. The stance accelerations at ``(state.x, u_held)`` when already known (the plant step
        just computed them); evaluated here otherwise.

    Returns
    -------
    SensorFrame

    Raises
    ------
    ValueError
        If the noise is on and no generator was given.
    """
    noisy = noise is not None and not noise.is_ideal
    if noisy and rng is None:
        raise ValueError("sense: IMU noise is on but no random generator was given")
    x, stance = state.x, Stance(state.stance)
    human = measure_human(model, ws, x, stance)
    if ddq is None:
        ddq = stance_acceleration(model, ws, x, u_held, stance, validate=False)
    imu = imu_readings(model, ws, x, ddq, stance)
    if noisy:
        imu = {leg: noise.corrupt(imu[leg], rng) for leg in (Stance.LEFT, Stance.RIGHT)}
    return SensorFrame(x, stance, human.phase, human, x[_PROSTHESIS_IDX].copy(), x[NQ:][_PROSTHESIS_IDX].copy(), imu)


class Plant:
    """The simulated robot of the closed loop: a hybrid state, the command held on it, its sensors.

    Parameters
    ----------
    model : BipedModel
    state : HybridState
        Initial state (tick 0).
    dt : float
        Control period, s.
    options : SimOptions, optional
    noise : ImuNoise, optional
        IMU errors (ideal when omitted); the generator is seeded with ``noise.seed``.

    Attributes
    ----------
    state : HybridState
        State at the current tick.
    u_held : (6,) array
        N m. The command applied over the period that ended at :attr:`state` (zero at tick 0).
    ws : Workspace
        The plant's own scratch memory (nothing else writes into it between ticks).
    """

    def __init__(self, model: BipedModel, state: HybridState, dt: float, options: SimOptions | None = None, noise: ImuNoise | None = None):
        if not (np.isfinite(dt) and dt > 0):
            raise ParameterError(f"Plant: the control period must be a finite number > 0 s, got {dt!r}")
        self.model = model
        self.ws = model.create_workspace()
        self.state = state
        self.dt = float(dt)
        self.options = options or SimOptions()
        self.noise = noise or ImuNoise()
        self.rng = np.random.default_rng(self.noise.seed)
        self.u_held = np.zeros(NU)
        self._ddq: np.ndarray | None = None  # accelerations at (state.x, u_held) when the last step computed them

    def sense(self) -> SensorFrame:
        """The sensor frame of the current tick (noise drawn from the plant's generator)."""
        return sense(self.model, self.ws, self.state, self.u_held, self.noise, self.rng, ddq=self._ddq)

    def step(self, u: np.ndarray) -> PeriodResult:
        """Hold ``u`` (6,) (N m) over one period; the plant moves to the next tick (unless it fell)."""
        r = advance_period(self.model, self.ws, self.state, u, self.dt, self.options)  # checks u
        self.state, self.u_held, self._ddq = r.state, np.asarray(u, dtype=float), r.ddq
        return r


def prosthesis_measurement(frame: SensorFrame) -> ProsthesisMeasurement:
    """Sigma_2's measurement as the prosthesis builds it: its joints, the phase, and psi_2 from the two
    thigh IMU readings (:func:`biped_core.kinematics.thigh_angles_from_imu`)."""
    psi, dpsi = thigh_angles_from_imu(frame.imu[Stance.LEFT], frame.imu[Stance.RIGHT])
    return ProsthesisMeasurement(frame.prosthesis_q, frame.prosthesis_dq, psi, dpsi, frame.phase)


_U_IDX = {HUMAN.name: np.array(HUMAN.u_idx), PROSTHESIS.name: np.array(PROSTHESIS.u_idx)}


def combine_torques(human_u: np.ndarray, prosthesis_u: np.ndarray) -> np.ndarray:
    """The (6,) plant input from the two subsystems' (3,) torques (N m), in the layout's input order."""
    u = np.zeros(NU)
    u[_U_IDX[HUMAN.name]] = human_u
    u[_U_IDX[PROSTHESIS.name]] = prosthesis_u
    return u


@dataclass
class ControllerPair:
    """The controllers' side of a tick: each local controller on its own measurement of the frame.

    Attributes
    ----------
    human, prosthesis
        Objects with ``command(measurement) -> (3,) torques`` (N m), e.g.
        :class:`biped_core.controllers.LocalController`.
    """

    human: object
    prosthesis: object

    def command(self, frame: SensorFrame) -> np.ndarray:
        """(6,) torques, N m, for the tick of ``frame``."""
        return combine_torques(self.human.command(frame.human), self.prosthesis.command(prosthesis_measurement(frame)))


__all__ = ["ImuNoise", "SensorFrame", "sense", "Plant", "prosthesis_measurement", "combine_torques", "ControllerPair"]
