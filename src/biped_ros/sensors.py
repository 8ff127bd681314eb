"""What the simulator measures each tick, computed from the core (no ROS here).

:func:`sense` is the simulator node's measurement step: the human's local states and the phase from
:func:`biped_core.measurements.measure_human`, the prosthesis joint states by index from
:data:`biped_core.layout.PROSTHESIS`, and both thigh IMUs from :func:`biped_core.kinematics.imu_readings`.
Offline reference loops call the same function, so a lockstep ROS run and the offline loop see the same
numbers.

(Candidate for :mod:`biped_core.measurements` when the core is next edited: it only combines core calls.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from biped_core.dynamics import stance_acceleration
from biped_core.errors import ParameterError
from biped_core.kinematics import ImuReading, imu_readings
from biped_core.layout import NQ, PROSTHESIS, Stance
from biped_core.measurements import HumanMeasurement, PhaseMeasurement, measure_human
from biped_core.model import BipedModel, Workspace
from biped_core.simulate import HybridState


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


def sense(
    model: BipedModel,
    ws: Workspace,
    state: HybridState,
    u_held: np.ndarray,
    noise: ImuNoise | None = None,
    rng: np.random.Generator | None = None,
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

    Returns
    -------
    SensorFrame
    """
    noisy = noise is not None and not noise.is_ideal
    if noisy and rng is None:
        raise ValueError("sense: IMU noise is on but no random generator was given")
    x, stance = state.x, Stance(state.stance)
    human = measure_human(model, ws, x, stance)
    idx = list(PROSTHESIS.q_idx)
    ddq = stance_acceleration(model, ws, x, u_held, stance, validate=False, reuse=True)  # computed by advance
    imu = imu_readings(model, ws, x, ddq, stance)
    if noisy:
        imu = {leg: noise.corrupt(imu[leg], rng) for leg in (Stance.LEFT, Stance.RIGHT)}
    return SensorFrame(x, stance, human.phase, human, x[idx].copy(), x[NQ:][idx].copy(), imu)
