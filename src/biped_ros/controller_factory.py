"""THE factory of the local controllers run by the controller nodes.

Both controller nodes build their control law through :func:`make_controller`, and validate a gain
set through :func:`validate_gains` (which builds a controller and throws it away, so any check the
controller's constructor makes is part of the validation). To run another control law -- the paper's
output-zeroing controller, which takes a :class:`~biped_core.gains.LocalGains` and a gait -- change the
body of :func:`make_controller` only; the nodes, the parameter handling and the tests of the wiring stay
as they are. :class:`ControllerSettings` carries what a controller needs besides the gains (the control
period; the gait file for the output-zeroing controller).

:func:`make_controller` builds the paper's local output-zeroing controller
(:class:`biped_core.controllers.OutputZeroingController`) on the gait of ``settings.gait_file`` (the
shipped gait when empty); the gait and its decoupling data are loaded once per process and shared.
:class:`biped_core.controllers.JointPDController` stays available as the joint-damping safe command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import functools

from biped_core.controllers import (
    JointPDController,
    LocalController,
    OutputZeroingController,
    check_feedback_torque_limit,
    orbit_decoupling,
)
from biped_core.errors import ParameterError
from biped_core.gains import LocalGains
from biped_core.layout import HUMAN, PROSTHESIS, Stance, Subsystem

#: Default initial posture (rad) of the simulator, right stance: stance leg nearly straight, swing
#: (left) hip flexed and knee bent so the swing foot starts above the ground.
INITIAL_POSTURE = (0.0, 0.0, 0.05, 0.0, 0.15, 0.05, 0.0, -0.35, 0.6)

#: Reference joint angles (hip roll, hip pitch, knee; rad) of the joint PD baseline: each
#: subsystem holds its leg in :data:`INITIAL_POSTURE`.
PD_POSTURE: dict[str, tuple[float, float, float]] = {
    HUMAN.name: tuple(INITIAL_POSTURE[i] for i in Stance.RIGHT.leg_idx),
    PROSTHESIS.name: tuple(INITIAL_POSTURE[i] for i in Stance.LEFT.leg_idx),
}

#: kg m^2. Converts the output-dynamics gains into joint PD gains for the baseline:
#: kp = k0 * I (N m/rad), kd = k1 * I (N m s/rad). Of the order of a shank (0.5) and a whole leg
#: (1.5) about the knee and the hip.
NOMINAL_JOINT_INERTIA = 0.5

#: The output dynamics ddy + k1 dy + k0 y = 0 must be resolved by the control period:
#: k1 * dt <= this and sqrt(k0) * dt <= this (a conservative bound for a zero-order-hold PD loop, which
#: loses stability near 2).
MAX_GAIN_PERIOD_PRODUCT = 1.0


@dataclass(frozen=True)
class ControllerSettings:
    """What a local controller needs besides its gains (fixed for the life of a node).

    Attributes
    ----------
    control_period : float
        s. The simulator's control period (the node's ``control_period`` parameter). Default 1e-3.
    gait_file : str
        Path of the gait (periodic orbit) file; used by the output-zeroing controller, ignored by
        the joint PD baseline. Default ``""``.
    subject_file : str
        Subject/device YAML (:mod:`biped_core.subject`) of the controller's model; the gait must have been
        designed for it. Default ``""`` (today's subject).
    feedback_torque_limit : float
        N m. Each joint's feedback torque is clipped at +-this (0: off, the paper's law; default);
        see :class:`biped_core.controllers.OutputZeroingController`. A property of the device, not of
        the gains: it stays the same across gain changes.
    """

    control_period: float = 1e-3
    gait_file: str = ""
    subject_file: str = ""
    feedback_torque_limit: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.control_period) and self.control_period > 0):
            raise ParameterError(f"control_period = {self.control_period!r} s must be a finite number > 0")
        object.__setattr__(self, "feedback_torque_limit", check_feedback_torque_limit(self.feedback_torque_limit))


def make_controller(subsystem: Subsystem, gains: LocalGains, settings: ControllerSettings) -> LocalController:
    """Build the local controller of ``subsystem`` for ``gains``. THE one place the control law is chosen.

    Parameters
    ----------
    subsystem : Subsystem
        ``layout.HUMAN`` or ``layout.PROSTHESIS``.
    gains : LocalGains
        Already validated for shape and bounds (its constructor does that).
    settings : ControllerSettings

    Returns
    -------
    LocalController
        Anything with ``.subsystem`` and ``.command(measurement) -> (3,)``.

    Raises
    ------
    biped_core.errors.ParameterError
        If the gains cannot be used by this controller (the node rejects the parameter set with
        the message as the reason).
    """
    if gains.subsystem != subsystem.name:
        raise ParameterError(f"gains are for the {gains.subsystem} controller, not the {subsystem.name} one")
    gait, decoupling = orbit_data(settings.gait_file, settings.subject_file)
    return OutputZeroingController(subsystem, gains, gait, decoupling, feedback_torque_limit=settings.feedback_torque_limit)


@functools.lru_cache(maxsize=4)
def orbit_data(gait_file: str = "", subject_file: str = ""):
    """(gait, decoupling splines) of a gait file on the model of a subject file, loaded once per process
    ("" = the shipped gait, today's subject).

    Raises
    ------
    biped_core.errors.GaitFileError
        If the file is missing or malformed (the node stops at start-up with that message).
    biped_core.subject.SubjectMismatchError
        If the gait was designed for another subject.
    """
    from biped_core.gait import Gait
    from biped_core.model import build_model
    from biped_core.subject import check_subject_match, subject_or_default

    gait = Gait.load(gait_file or None)
    subject = subject_or_default(subject_file or None)
    check_subject_match(gait.subject, subject, what="the controller's subject_file")
    return gait, orbit_decoupling(build_model(subject), gait)


def joint_pd_baseline(subsystem: Subsystem, gains: LocalGains) -> JointPDController:
    """The joint PD law on the subsystem's own joints towards :data:`PD_POSTURE` (not the paper's law)."""
    return JointPDController(
        subsystem,
        kp=gains.k0 * NOMINAL_JOINT_INERTIA,
        kd=gains.k1 * NOMINAL_JOINT_INERTIA,
        q_ref=PD_POSTURE[subsystem.name],
    )


def validate_gains(subsystem: Subsystem, gains: LocalGains, settings: ControllerSettings) -> None:
    """The controller-provided check of a gain set; no side effects.

    Checks that the output dynamics are resolved by the control period (see
    :data:`MAX_GAIN_PERIOD_PRODUCT`), then builds a controller with :func:`make_controller` and
    discards it, so every check of the controller's constructor applies.

    Raises
    ------
    biped_core.errors.ParameterError
        Naming the offending gain and the bound.
    """
    dt = settings.control_period
    if gains.k1 * dt > MAX_GAIN_PERIOD_PRODUCT:
        raise ParameterError(
            f"k1 = {gains.k1:g} 1/s is too fast for the control period {dt:g} s: "
            f"k1 * dt = {gains.k1 * dt:.3g} > {MAX_GAIN_PERIOD_PRODUCT:g}; use k1 <= {MAX_GAIN_PERIOD_PRODUCT / dt:g}"
        )
    if np.sqrt(gains.k0) * dt > MAX_GAIN_PERIOD_PRODUCT:
        raise ParameterError(
            f"k0 = {gains.k0:g} 1/s^2 is too stiff for the control period {dt:g} s: "
            f"sqrt(k0) * dt = {np.sqrt(gains.k0) * dt:.3g} > {MAX_GAIN_PERIOD_PRODUCT:g}; "
            f"use k0 <= {(MAX_GAIN_PERIOD_PRODUCT / dt) ** 2:g}"
        )
    make_controller(subsystem, gains, settings)
