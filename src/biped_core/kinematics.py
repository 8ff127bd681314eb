"""Kinematic quantities of the biped: foot and hip positions, the phasing variable theta, the
swing-foot height (switching function) and the thigh orientations the prosthesis IMUs measure.

All positions are relative (differences of frame positions), so they do not depend on where the
pelvis is; orientation angles are absolute (the torso Euler angles are coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .dynamics import pin_q
from .layout import NQ, Stance
from .model import BipedModel, Workspace

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_NB = 3


def frame_positions(model: BipedModel, ws: Workspace, q: np.ndarray) -> dict[str, np.ndarray]:
    """World-axis positions (pelvis at the origin) of both feet and hips, m."""
    pm, data = model.pin_model, ws.data
    pin.framesForwardKinematics(pm, data, pin_q(q))
    out = {}
    for leg, name in ((Stance.RIGHT, "right"), (Stance.LEFT, "left")):
        out[f"{name}_foot"] = data.oMf[model.foot_frame[leg]].translation.copy()
        out[f"{name}_hip"] = data.oMf[model.hip_frame[leg]].translation.copy()
    return out


def _pos_jac(model, ws, q_pin, frame):
    """Position (3,) and translational Jacobian (3, 9) w.r.t. q of a frame (pelvis fixed)."""
    J = pin.computeFrameJacobian(model.pin_model, ws.data, q_pin, frame, _LWA)[:3, _NB:]
    # computeFrameJacobian updates the kinematics of the frame's support only; read that frame alone.
    p = pin.updateFramePlacement(model.pin_model, ws.data, frame).translation.copy()
    return p, J


# --- switching function ------------------------------------------------------------------------------


def swing_height(model: BipedModel, ws: Workspace, q: np.ndarray, stance: Stance, ground: float = 0.0) -> float:
    """Switching function s(q): swing-foot height above the ground patch it will land on, m.

    ``ground`` is the height of that patch relative to the stance foot (0 on flat ground).
    """
    pm, data = model.pin_model, ws.data
    pin.forwardKinematics(pm, data, pin_q(q))
    z_sw = pin.updateFramePlacement(pm, data, model.foot_frame[stance.other]).translation[2]
    z_st = pin.updateFramePlacement(pm, data, model.foot_frame[stance]).translation[2]
    return float(z_sw - z_st - ground)


def swing_height_gradient(model: BipedModel, ws: Workspace, q: np.ndarray, stance: Stance) -> np.ndarray:
    """ds/dq (9,) of :func:`swing_height` (independent of ``ground``)."""
    qp = pin_q(q)
    _, J_sw = _pos_jac(model, ws, qp, model.foot_frame[stance.other])
    _, J_st = _pos_jac(model, ws, qp, model.foot_frame[stance])
    return J_sw[2] - J_st[2]


def swing_foot_velocity(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance) -> np.ndarray:
    """Velocity (3,) of the swing foot relative to the (still) stance foot, world axes, m/s."""
    qp = pin_q(x[:NQ])
    _, J_sw = _pos_jac(model, ws, qp, model.foot_frame[stance.other])
    _, J_st = _pos_jac(model, ws, qp, model.foot_frame[stance])
    return (J_sw - J_st) @ x[NQ:]


def step_vector(model: BipedModel, ws: Workspace, q: np.ndarray, stance: Stance) -> np.ndarray:
    """Swing foot minus stance foot position (3,), world axes, m (step length = x, width = |y|)."""
    pos = frame_positions(model, ws, q)
    sw, st = ("left", "right") if stance is Stance.RIGHT else ("right", "left")
    return pos[f"{sw}_foot"] - pos[f"{st}_foot"]


# --- phasing variable --------------------------------------------------------------------------------


def theta(model: BipedModel, ws: Workspace, q: np.ndarray, stance: Stance) -> float:
    """Phasing variable: the absolute sagittal angle of the stance leg, rad.

    theta = atan2(dx, dz) with (dx, dz) the forward and vertical components of the stance hip joint
    centre relative to the stance foot. It is zero with the hip straight above the foot and grows as the
    hip passes over the foot, so it increases monotonically through a forward step.
    """
    return phase(model, ws, np.concatenate([q, np.zeros(NQ)]), stance)[0]


def phase(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance):
    """Theta = (theta, dtheta) and the gradient dtheta/dq.

    Returns
    -------
    theta : float
        rad.
    dtheta : float
        rad/s.
    grad : (9,) array
        d theta / d q (so dtheta = grad @ dq).
    """
    qp = pin_q(x[:NQ])
    p_h, J_h = _pos_jac(model, ws, qp, model.hip_frame[stance])
    p_f, J_f = _pos_jac(model, ws, qp, model.foot_frame[stance])
    d = p_h - p_f
    Jd = J_h - J_f
    r2 = d[0] ** 2 + d[2] ** 2
    grad = (d[2] * Jd[0] - d[0] * Jd[2]) / r2
    return float(np.arctan2(d[0], d[2])), float(grad @ x[NQ:]), grad


def phase_hessian_term(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance, eps: float = 1e-7):
    """d(dtheta)/dq (9,) at fixed dq, by central differences of the analytic gradient.

    ``dtheta = grad(q) @ dq``; its q-derivative is ``dq^T d grad/dq``. Central differences of an analytic
    gradient are accurate to ~eps^2 * |third derivative| (~1e-12 here), far below every tolerance that
    uses it.
    """
    q, dq = x[:NQ], x[NQ:]
    out = np.zeros(NQ)
    for i in range(NQ):
        e = np.zeros(NQ)
        e[i] = eps
        gp = phase(model, ws, np.concatenate([q + e, dq]), stance)[2]
        gm = phase(model, ws, np.concatenate([q - e, dq]), stance)[2]
        out[i] = (gp - gm) @ dq / (2 * eps)
    return out


# --- thigh orientation (what the thigh IMUs measure) ---------------------------------------------------


def euler_zxy(R: np.ndarray) -> np.ndarray:
    """Angles (yaw, roll, pitch) with R = Rz(yaw) Rx(roll) Ry(pitch), the torso's convention, rad."""
    s = R[2, 1]  # np.clip(s, -1, 1) of a scalar, without the ufunc machinery (NaN passes through)
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    roll = np.arcsin(s)
    pitch = np.arctan2(-R[2, 0], R[2, 2])
    yaw = np.arctan2(-R[0, 1], R[1, 1])
    return np.array([yaw, roll, pitch])


def rot_zxy(yaw: float, roll: float, pitch: float) -> np.ndarray:
    """Rotation matrix Rz(yaw) Rx(roll) Ry(pitch)."""
    cz, sz, cx, sx, cy, sy = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
    Rx = np.array([[1.0, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1.0, 0], [-sy, 0, cy]])
    return Rz @ Rx @ Ry


def euler_zxy_rates(angles: np.ndarray, omega_body: np.ndarray) -> np.ndarray:
    """Rates (dyaw, droll, dpitch) of ZXY Euler angles from the body-frame angular velocity.

    With R = Rz(a) Rx(b) Ry(c): omega_body = Ry(c)^T [Rx(b)^T (0, 0, da) + (db, 0, 0)] + (0, dc, 0).
    Solved for (da, db, dc); singular only at roll = +-90 deg.
    """
    return np.linalg.solve(_euler_rate_matrix(angles), omega_body)


def _euler_rate_matrix(angles) -> list:
    """E of :func:`euler_zxy_rates` (omega_body = E (dyaw, droll, dpitch)) as nested lists of floats."""
    _, b, c = angles
    cb, sb, cc, sc = float(np.cos(b)), float(np.sin(b)), float(np.cos(c)), float(np.sin(c))
    # Columns: contribution of da, db, dc to omega_body.
    return [
        [-cb * sc, cc, 0.0],
        [sb, 0.0, 1.0],
        [cb * cc, sc, 0.0],
    ]


def thigh_orientation(model: BipedModel, ws: Workspace, q: np.ndarray, leg: Stance) -> np.ndarray:
    """World rotation matrix (3, 3) of a thigh frame (the IMU mount)."""
    pm, data = model.pin_model, ws.data
    pin.forwardKinematics(pm, data, pin_q(q))
    return pin.updateFramePlacement(pm, data, model.thigh_frame[leg]).rotation.copy()


@dataclass(frozen=True)
class ImuReading:
    """One thigh IMU sample, in the thigh frame (the sensor frame).

    Attributes
    ----------
    quaternion_xyzw : (4,) array
        Orientation of the thigh in the world.
    angular_velocity : (3,) array
        rad/s, thigh frame.
    linear_acceleration : (3,) array
        Specific force (acceleration minus gravity), m/s^2, thigh frame.
    """

    quaternion_xyzw: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray


def imu_readings(model: BipedModel, ws: Workspace, x: np.ndarray, ddq: np.ndarray, stance: Stance) -> dict:
    """Ideal readings of both thigh IMUs at state x with joint accelerations ddq.

    Returns
    -------
    dict
        ``{Stance.LEFT: ImuReading, Stance.RIGHT: ImuReading}``.
    """
    pm, data = model.pin_model, ws.data
    qp = pin_q(x[:NQ])
    J = pin.computeFrameJacobian(pm, data, qp, model.foot_frame[stance], _LWA)[:3]
    dq = x[NQ:]
    v = np.concatenate([-J[:, _NB:] @ dq, dq])  # biped_core.dynamics.pin_velocity, with this J
    # Pelvis acceleration from the stance constraint: J_b a_b + J_r ddq + dJ v = 0 with J_b = I.
    pin.forwardKinematics(pm, data, qp, v, np.zeros(_NB + NQ))
    drift = pin.getFrameClassicalAcceleration(pm, data, model.foot_frame[stance], _LWA).linear
    a = np.concatenate([-(J[:, _NB:] @ ddq) - drift, ddq])
    pin.forwardKinematics(pm, data, qp, v, a)
    out = {}
    g_world = np.array([0.0, 0.0, -9.81])
    for leg in (Stance.LEFT, Stance.RIGHT):
        fid = model.thigh_frame[leg]
        M = pin.updateFramePlacement(pm, data, fid)
        R = M.rotation
        w = pin.getFrameVelocity(pm, data, fid, pin.ReferenceFrame.LOCAL).angular
        acc = pin.getFrameClassicalAcceleration(pm, data, fid, pin.ReferenceFrame.LOCAL).linear
        quat = pin.Quaternion(R).coeffs()  # (x, y, z, w)
        out[leg] = ImuReading(np.array(quat), np.array(w), np.array(acc) - R.T @ g_world)
    return out


def thigh_angles(model: BipedModel, ws: Workspace, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """psi_2 and its rate: (left roll, left yaw, right roll, right yaw) of the thigh frames, rad, rad/s.

    The angles are the roll and yaw of each thigh frame in the torso's ZXY convention
    (:func:`euler_zxy`); their rates come from the frame angular velocities, as the prosthesis would
    derive them from its IMUs.
    """
    pm, data = model.pin_model, ws.data
    qp = pin_q(x[:NQ])
    v = np.concatenate([np.zeros(_NB), x[NQ:]])  # angular velocities do not depend on the pelvis velocity
    pin.forwardKinematics(pm, data, qp, v)
    psi = np.zeros(4)
    dpsi = np.zeros(4)
    for k, leg in enumerate((Stance.LEFT, Stance.RIGHT)):
        fid = model.thigh_frame[leg]
        R = pin.updateFramePlacement(pm, data, fid).rotation
        w = pin.getFrameVelocity(pm, data, fid, pin.ReferenceFrame.LOCAL).angular
        ang = euler_zxy(R)
        rates = euler_zxy_rates(ang, w)
        psi[2 * k : 2 * k + 2] = (ang[1], ang[0])
        dpsi[2 * k : 2 * k + 2] = (rates[1], rates[0])
    return psi, dpsi


def thigh_angles_from_imu(left: ImuReading, right: ImuReading) -> tuple[np.ndarray, np.ndarray]:
    """psi_2 and its rate from two IMU readings: what the prosthesis computes on board.

    Returns the same quantities as :func:`thigh_angles`.
    """
    psi = np.zeros(4)
    E = np.empty((2, 3, 3))
    omega = np.empty((2, 3, 1))
    for k, imu in enumerate((left, right)):
        R = pin.Quaternion(np.asarray(imu.quaternion_xyzw, float)).normalized().toRotationMatrix()
        ang = euler_zxy(R)
        E[k] = _euler_rate_matrix(ang)
        omega[k, :, 0] = imu.angular_velocity
        psi[2 * k] = ang[1]
        psi[2 * k + 1] = ang[0]
    # euler_zxy_rates of both IMUs in one call (a stacked solve runs the same LAPACK solve per matrix)
    rates = np.linalg.solve(E, omega)
    dpsi = np.array([rates[0, 1, 0], rates[0, 0, 0], rates[1, 1, 0], rates[1, 0, 0]])
    return psi, dpsi


def thigh_angle_jacobian(model: BipedModel, ws: Workspace, q: np.ndarray) -> np.ndarray:
    """d psi / d q (4, 9): derivatives of (left roll, left yaw, right roll, right yaw) of the thighs.

    The ZXY angles depend on the rotation only, and dR = R [omega_body]x, so
    d(yaw, roll, pitch)/dq = E(angles)^-1 J_omega,local with E from :func:`euler_zxy_rates`.
    """
    pm, data = model.pin_model, ws.data
    qp = pin_q(q)
    out = np.zeros((4, NQ))
    # computeFrameJacobian does not refresh data.oMi: run the forward kinematics for the rotations.
    pin.forwardKinematics(pm, data, qp)
    for k, leg in enumerate((Stance.LEFT, Stance.RIGHT)):
        fid = model.thigh_frame[leg]
        R = pin.updateFramePlacement(pm, data, fid).rotation
        J = pin.computeFrameJacobian(pm, data, qp, fid, pin.ReferenceFrame.LOCAL)[3:, _NB:]
        ang = euler_zxy(R)
        # euler_zxy_rates of every column of J at once (one LU of E, nine right-hand sides): rows yaw, roll, pitch
        dang = np.linalg.solve(_euler_rate_matrix(ang), J)
        out[2 * k] = dang[1]
        out[2 * k + 1] = dang[0]
    return out
