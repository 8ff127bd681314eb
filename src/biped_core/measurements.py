"""What each decentralized controller measures: the paper's information structure as types.

The human part (Sigma_1) sees its 12 local states (torso Euler angles from the vestibular sense and the
right leg joints) and the shared phase Theta. The prosthesis (Sigma_2) sees its 6 local states (left
leg joints), the shared phase and the roll/yaw angles and rates of both thighs from two IMUs (Psi_2).
A controller function takes exactly one of these types, so it cannot receive another subsystem's states.

:func:`measure_human`, :func:`measure_prosthesis` and :func:`measure_phase` produce them from the full
ground-truth state; the ROS simulator node publishes the same quantities as messages and the controller
nodes rebuild these types from the messages (:mod:`biped_core` never sees a message).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import check_vector
from .kinematics import phase, thigh_angles
from .layout import HUMAN, N_PSI, NQ, NX, PROSTHESIS, Stance
from .model import BipedModel, Workspace


@dataclass(frozen=True)
class PhaseMeasurement:
    """The shared phasing variable Theta = (theta, dtheta) and the stance leg.

    Attributes
    ----------
    theta : float
        Stance-leg sagittal angle, rad (:func:`biped_core.kinematics.phase`).
    dtheta : float
        rad/s.
    stance : Stance
    """

    theta: float
    dtheta: float
    stance: Stance

    def __post_init__(self):
        th, dth = self.theta, self.dtheta
        if not (type(th) is float and type(dth) is float and math.isfinite(th) and math.isfinite(dth)):
            check_vector("phase (theta, dtheta)", [th, dth], 2)  # the general check (and its errors)
        if type(self.stance) is not Stance:
            object.__setattr__(self, "stance", Stance(int(self.stance)))


@dataclass(frozen=True)
class HumanMeasurement:
    """Local measurements of Sigma_1 (human): x_1 and Theta.

    Attributes
    ----------
    q : (6,) array
        torso yaw, roll, pitch; right hip roll, hip pitch, knee; rad.
    dq : (6,) array
        rad/s.
    phase : PhaseMeasurement
    """

    q: np.ndarray
    dq: np.ndarray
    phase: PhaseMeasurement

    def __post_init__(self):
        object.__setattr__(self, "q", check_vector("human q", self.q, HUMAN.nq))
        object.__setattr__(self, "dq", check_vector("human dq", self.dq, HUMAN.nq))


@dataclass(frozen=True)
class ProsthesisMeasurement:
    """Local measurements of Sigma_2 (prosthesis): x_2, Theta and the thigh IMU angles Psi_2.

    Attributes
    ----------
    q : (3,) array
        left hip roll, hip pitch, knee; rad.
    dq : (3,) array
        rad/s.
    psi : (4,) array
        left thigh roll, left thigh yaw, right thigh roll, right thigh yaw; rad
        (:data:`biped_core.layout.IMU_ANGLE_NAMES`).
    dpsi : (4,) array
        rad/s.
    phase : PhaseMeasurement
    """

    q: np.ndarray
    dq: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray
    phase: PhaseMeasurement

    def __post_init__(self):
        object.__setattr__(self, "q", check_vector("prosthesis q", self.q, PROSTHESIS.nq))
        object.__setattr__(self, "dq", check_vector("prosthesis dq", self.dq, PROSTHESIS.nq))
        object.__setattr__(self, "psi", check_vector("thigh IMU angles psi", self.psi, N_PSI))
        object.__setattr__(self, "dpsi", check_vector("thigh IMU rates dpsi", self.dpsi, N_PSI))


def measure_phase(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance) -> PhaseMeasurement:
    """Theta from the full state (what the simulator publishes on ``/gait/phase``)."""
    return _phase_measurement(model, ws, check_vector("state x", x, NX), stance)


def _phase_measurement(model, ws, x, stance) -> PhaseMeasurement:
    th, dth, _ = phase(model, ws, x, stance)
    return PhaseMeasurement(th, dth, stance)


def measure_human(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance) -> HumanMeasurement:
    """Sigma_1's measurement from the full state."""
    x = check_vector("state x", x, NX)
    idx = list(HUMAN.q_idx)
    return HumanMeasurement(x[idx], x[NQ:][idx], _phase_measurement(model, ws, x, stance))


def measure_prosthesis(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance) -> ProsthesisMeasurement:
    """Sigma_2's measurement from the full state (ideal IMUs)."""
    x = check_vector("state x", x, NX)
    idx = list(PROSTHESIS.q_idx)
    psi, dpsi = thigh_angles(model, ws, x)
    return ProsthesisMeasurement(x[idx], x[NQ:][idx], psi, dpsi, _phase_measurement(model, ws, x, stance))
