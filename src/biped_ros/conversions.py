"""Lossless conversions between ROS messages and :mod:`biped_core` types.

Every float crosses the boundary as an IEEE float64 (``JointState`` and ``Imu`` fields are float64, and
the arrays are copied bit for bit), so a lockstep ROS run computes exactly what the offline loop
computes. Message layouts are the ones documented in :data:`biped_core.layout.TOPICS`; joint names come
from :mod:`biped_core.layout`.

Every ``*_from_msg`` function validates its message (joint names and their order, array lengths,
finiteness, the phase encoding) and raises :class:`MessageError` naming what is wrong. Nodes catch that
one exception type in one place and reject the message there.
"""

from __future__ import annotations

import array
import math

import numpy as np

from biped_core.errors import NonFiniteError, StateShapeError
from biped_core.kinematics import ImuReading, thigh_angles_from_imu
from biped_core.layout import COORDINATE_NAMES, NQ, NX, Stance, Subsystem
from biped_core.layout import HUMAN, PROSTHESIS
from biped_core.measurements import HumanMeasurement, PhaseMeasurement, ProsthesisMeasurement

from .stamps import stamp_from_ns

#: The one name of the phase message (``/gait/phase``), as documented in the topic table.
PHASE_NAME = "theta"
#: The pseudo-joint of ``/biped/state`` whose position is the stance code (0 right, 1 left): the stance is
#: data, in the message's arrays, not in ``header.frame_id`` (a frame id names a coordinate frame).
STANCE_NAME = "stance"
#: Joint names of ``/biped/state``: the 9 coordinates, then the stance.
STATE_NAMES = (*COORDINATE_NAMES, STANCE_NAME)
#: Maximum deviation of an IMU quaternion's norm from 1 that is accepted (it is normalised after).
QUATERNION_NORM_TOL = 1e-3


class MessageError(ValueError):
    """A message does not have the layout of its topic, or holds non-finite numbers.

    The message says what is wrong and what was expected; the node that receives it logs the text and
    drops the message.
    """


# --- float64 arrays in and out --------------------------------------------------------------------


def _f64(values) -> array.array:
    """A float64 ``array.array`` with exactly the bits of ``values`` (what ``float64[]`` fields take)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def _vec(what: str, values, length: int) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    if arr.shape != (length,):
        raise MessageError(f"{what} must have {length} entries, got {arr.size}")
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise MessageError(f"{what} has non-finite entries at indices {bad}")
    return arr


def _scalar(what: str, values) -> float:
    """The one finite float of a length-1 float64 array field (the checks and errors of :func:`_vec`)."""
    if len(values) == 1:
        v = values[0]
        if type(v) is float and math.isfinite(v):
            return v
    return float(_vec(what, values, 1)[0])


def _check_names(what: str, names, expected: tuple[str, ...]) -> None:
    got = tuple(names)
    if got != expected:
        raise MessageError(f"{what}: joint names {list(got)} are not the expected {list(expected)} (in this order)")


def stance_frame_id(stance: Stance) -> str:
    """``'right_stance'`` or ``'left_stance'``: the ``header.frame_id`` that carried the stance of
    ``/gait/phase`` and ``/biped/state`` in bags recorded before the stance moved into the data (read by
    :mod:`biped_bag.run_reader` for those bags; never written any more)."""
    return f"{Stance(stance).name.lower()}_stance"




def _set_stamp(header, ns: int) -> None:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    header.stamp.sec, header.stamp.nanosec = sec, nanosec


def joint_state_msg(names, position=(), velocity=(), effort=(), *, stamp_ns: int, frame_id: str = "", out=None):
    """A ``sensor_msgs/JointState`` with float64 arrays copied bit for bit.

    Parameters
    ----------
    out : JointState, optional
        A message from an earlier call with the same ``names`` to fill in place (about 8x cheaper than
        a new message; publishing serializes at once, so a published message may be reused). An array
        that is empty in both the message and the call is left as it is.
    """
    from sensor_msgs.msg import JointState

    if out is None:
        msg = JointState()
        msg.name = list(names)
        msg.header.stamp = stamp_from_ns(stamp_ns)
    else:
        msg = out
        _set_stamp(msg.header, stamp_ns)
    if msg.header.frame_id != frame_id:
        msg.header.frame_id = frame_id
    if len(position) or len(msg.position):
        msg.position = _f64(position)
    if len(velocity) or len(msg.velocity):
        msg.velocity = _f64(velocity)
    if len(effort) or len(msg.effort):
        msg.effort = _f64(effort)
    return msg


# --- local joint states --------------------------------------------------------------------------


def local_joint_state_to_msg(subsystem: Subsystem, q, dq, *, stamp_ns: int, out=None):
    """``/human/joint_states`` or ``/prosthesis/joint_states``: the subsystem's coordinates and rates.

    ``out``: a message of an earlier call to fill in place (see :func:`joint_state_msg`)."""
    return joint_state_msg(subsystem.coordinate_names, q, dq, stamp_ns=stamp_ns, out=out)


def local_joint_state_from_msg(subsystem: Subsystem, msg) -> tuple[np.ndarray, np.ndarray]:
    """(q, dq) of ``subsystem`` from its joint-state message.

    Raises
    ------
    MessageError
        Wrong joint names or order, wrong lengths, non-finite values.
    """
    what = f"{subsystem.name} joint states"
    _check_names(what, msg.name, subsystem.coordinate_names)
    q = _vec(f"{what} position", msg.position, subsystem.nq)
    dq = _vec(f"{what} velocity", msg.velocity, subsystem.nq)
    return q, dq


# --- phase -----------------------------------------------------------------------------------------


def phase_to_msg(phase: PhaseMeasurement, *, stamp_ns: int, out=None):
    """``/gait/phase``: name ``['theta']``, position ``[theta]``, velocity ``[dtheta]``, effort ``[stance]``
    (stance code 0 right, 1 left); ``header.frame_id`` empty (the phase is in no coordinate frame).

    ``out``: a message of an earlier call to fill in place (see :func:`joint_state_msg`)."""
    return joint_state_msg(
        (PHASE_NAME,),
        (phase.theta,),
        (phase.dtheta,),
        (float(int(phase.stance)),),
        stamp_ns=stamp_ns,
        out=out,
    )


def phase_from_msg(msg) -> PhaseMeasurement:
    """The phase measurement of a ``/gait/phase`` message.

    Raises
    ------
    MessageError
        Wrong name, lengths, non-finite values, a stance code other than 0 or 1.
    """
    _check_names("phase", msg.name, (PHASE_NAME,))
    theta = _scalar("phase position (theta)", msg.position)
    dtheta = _scalar("phase velocity (dtheta)", msg.velocity)
    code = _scalar("phase effort (stance code)", msg.effort)
    if code not in (0.0, 1.0):
        raise MessageError(f"phase stance code must be 0 (right) or 1 (left), got {code!r}")
    return PhaseMeasurement(float(theta), float(dtheta), Stance(int(code)))


# --- IMU -------------------------------------------------------------------------------------------


def imu_to_msg(
    reading: ImuReading, *, stamp_ns: int, frame_id: str, covariance: tuple[float, float, float] = (0.0, 0.0, 0.0), out=None
):
    """A ``sensor_msgs/Imu`` from a core :class:`~biped_core.kinematics.ImuReading`.

    Parameters
    ----------
    covariance : (3,) floats
        Variances of orientation (rad^2), angular velocity ((rad/s)^2) and linear acceleration
        ((m/s^2)^2), put on the diagonals. All 0 (the default: noise off) means "unknown", as in
        ``sensor_msgs/Imu``.
    out : Imu, optional
        A message of an earlier call to fill in place; its ``frame_id`` and covariances are kept.
    """
    from sensor_msgs.msg import Imu

    if out is None:
        msg = Imu()
        msg.header.frame_id = frame_id
        for field, var in zip(
            ("orientation_covariance", "angular_velocity_covariance", "linear_acceleration_covariance"), covariance
        ):
            setattr(msg, field, np.diag([float(var)] * 3).ravel())
    else:
        msg = out
    _set_stamp(msg.header, stamp_ns)
    x, y, z, w = _floats(reading.quaternion_xyzw)
    o = msg.orientation
    o.x, o.y, o.z, o.w = x, y, z, w
    wx, wy, wz = _floats(reading.angular_velocity)
    av = msg.angular_velocity
    av.x, av.y, av.z = wx, wy, wz
    ax, ay, az = _floats(reading.linear_acceleration)
    la = msg.linear_acceleration
    la.x, la.y, la.z = ax, ay, az
    return msg


def _floats(values) -> list:
    """Python floats of a float64 vector (``tolist`` gives the same doubles as ``float(v)`` per entry)."""
    if isinstance(values, np.ndarray) and values.dtype == np.float64:
        return values.tolist()
    return [float(v) for v in values]


def imu_from_msg(msg, *, what: str = "IMU") -> ImuReading:
    """A core :class:`~biped_core.kinematics.ImuReading` from a ``sensor_msgs/Imu``.

    Raises
    ------
    MessageError
        Non-finite values, or a quaternion whose norm is not 1 within :data:`QUATERNION_NORM_TOL`.
    """
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    values = np.array((o.x, o.y, o.z, o.w, w.x, w.y, w.z, a.x, a.y, a.z), dtype=np.float64)
    if values.shape == (10,) and np.isfinite(values).all():  # the usual case: one array, one check
        quat = values[:4]
        norm = math.sqrt(quat.dot(quat))  # np.linalg.norm of a 1-D float array, without its wrapper
        if abs(norm - 1.0) <= QUATERNION_NORM_TOL:
            return ImuReading(quat, values[4:7], values[7:])
    quat = _vec(f"{what} orientation", (o.x, o.y, o.z, o.w), 4)
    norm = math.sqrt(quat.dot(quat))  # np.linalg.norm of a 1-D float array, without its wrapper
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise MessageError(f"{what} orientation quaternion has norm {norm:.6g}; it must be a unit quaternion")
    omega = _vec(f"{what} angular_velocity", (w.x, w.y, w.z), 3)
    acc = _vec(f"{what} linear_acceleration", (a.x, a.y, a.z), 3)
    return ImuReading(quat, omega, acc)


# --- measurements of the two controllers ----------------------------------------------------------


def _measurement(build):
    try:
        return build()
    except (StateShapeError, NonFiniteError) as err:  # the core's own checks, as a message error
        raise MessageError(str(err)) from None


def human_measurement_from_msgs(joint_states, phase_msg) -> HumanMeasurement:
    """Sigma_1's measurement from ``/human/joint_states`` and ``/gait/phase``.

    Raises
    ------
    MessageError
    """
    q, dq = local_joint_state_from_msg(HUMAN, joint_states)
    phase = phase_from_msg(phase_msg)
    return _measurement(lambda: HumanMeasurement(q, dq, phase))


def prosthesis_measurement_from_msgs(joint_states, imu_left, imu_right, phase_msg) -> ProsthesisMeasurement:
    """Sigma_2's measurement from its joint states, the two thigh IMUs and ``/gait/phase``.

    The thigh roll/yaw angles and rates psi_2 are derived here from the IMU messages with
    :func:`biped_core.kinematics.thigh_angles_from_imu`, as the prosthesis would on board.

    Raises
    ------
    MessageError
    """
    q, dq = local_joint_state_from_msg(PROSTHESIS, joint_states)
    left = imu_from_msg(imu_left, what="left thigh IMU")
    right = imu_from_msg(imu_right, what="right thigh IMU")
    phase = phase_from_msg(phase_msg)
    psi, dpsi = thigh_angles_from_imu(left, right)
    return _measurement(lambda: ProsthesisMeasurement(q, dq, psi, dpsi, phase))


# --- effort commands -------------------------------------------------------------------------------


def effort_command_to_msg(subsystem: Subsystem, u, *, stamp_ns: int, out=None):
    """``/human/effort_command`` or ``/prosthesis/effort_command``: torques (N m) in ``effort``.

    ``out``: a message of an earlier call to fill in place (see :func:`joint_state_msg`). The header's
    ``frame_id`` is empty: what kind of command it is (control law, safe, stale) is on the subsystem's
    command-status topic (:func:`command_status_msg`)."""
    return joint_state_msg(subsystem.input_names, effort=u, stamp_ns=stamp_ns, out=out)


# --- command status ---------------------------------------------------------------------------------

#: Kinds of command, the value of the key :data:`COMMAND_KEY` of a command status.
COMMAND_LAW, COMMAND_SAFE, COMMAND_STALE = "control_law", "safe", "stale"
COMMAND_KINDS = (COMMAND_LAW, COMMAND_SAFE, COMMAND_STALE)
#: The key of the command status that names the kind of the command of the same stamp.
COMMAND_KEY = "command"
#: ``DiagnosticStatus`` level of each kind: the law OK, a safe answer WARN, a command held on stale inputs ERROR.
COMMAND_LEVELS = {COMMAND_LAW: b"\x00", COMMAND_SAFE: b"\x01", COMMAND_STALE: b"\x02"}


def command_status_msg(subsystem: Subsystem, kind: str, *, stamp_ns: int, node: str, message: str = ""):
    """``/human/command_status`` or ``/prosthesis/command_status``: what the command stamped ``stamp_ns`` is.

    A ``diagnostic_msgs/DiagnosticArray`` with the command's stamp and one ``DiagnosticStatus``: name
    ``'<node>: command'``, hardware id the subsystem, level OK / WARN / ERROR for ``kind``
    ``'control_law'`` / ``'safe'`` / ``'stale'``, and the key ``'command'`` = ``kind``. The controller nodes
    publish one with each command that is not the control law's and with the first law command after
    such (:mod:`biped_ros.controller_node`): the kind of any other command is the control law.

    Raises
    ------
    ValueError
        If ``kind`` is not one of :data:`COMMAND_KINDS`.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    if kind not in COMMAND_LEVELS:
        raise ValueError(f"command kind {kind!r} is not one of {COMMAND_KINDS}")
    msg = DiagnosticArray()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.status = [DiagnosticStatus(level=COMMAND_LEVELS[kind], name=f"{node}: command", message=message or kind,
                                   hardware_id=subsystem.name, values=[KeyValue(key=COMMAND_KEY, value=kind)])]  # fmt: skip
    return msg


def command_kind_from_status(msg) -> tuple[int, str]:
    """(stamp in ns, kind) of a command-status message (:func:`command_status_msg`).

    Raises
    ------
    MessageError
        If the message has not exactly one status with a ``'command'`` key naming a known kind.
    """
    from .stamps import ns_from_stamp

    if len(msg.status) != 1:
        raise MessageError(f"a command status must hold one DiagnosticStatus, got {len(msg.status)}")
    kinds = [kv.value for kv in msg.status[0].values if kv.key == COMMAND_KEY]
    if len(kinds) != 1 or kinds[0] not in COMMAND_KINDS:
        raise MessageError(f"a command status must have one key {COMMAND_KEY!r} in {COMMAND_KINDS}, got {kinds}")
    return ns_from_stamp(msg.header.stamp), kinds[0]


def effort_command_from_msg(subsystem: Subsystem, msg) -> np.ndarray:
    """The (3,) torques (N m) of an effort command of ``subsystem``.

    Raises
    ------
    MessageError
        Wrong joint names or order, wrong length, non-finite torques.
    """
    what = f"{subsystem.name} effort command"
    _check_names(what, msg.name, subsystem.input_names)
    return _vec(f"{what} effort", msg.effort, subsystem.nu)


_U_IDX = tuple((sub.name, np.array(sub.u_idx)) for sub in (HUMAN, PROSTHESIS))


def combine_commands(commands: dict) -> np.ndarray:
    """The (6,) input u of :func:`biped_core.simulate.advance` from ``{subsystem name: (3,) torques}``."""
    u = np.zeros(HUMAN.nu + PROSTHESIS.nu)
    for name, idx in _U_IDX:
        u[idx] = commands[name]
    return u


# --- ground truth ----------------------------------------------------------------------------------


def state_to_msg(x, stance: Stance, *, stamp_ns: int, out=None):
    """``/biped/state``: the 9 coordinates (position) and rates (velocity), then the pseudo-joint
    :data:`STANCE_NAME` with position = the stance code (0 right, 1 left) and velocity 0.

    ``out``: a message of an earlier call to fill in place (see :func:`joint_state_msg`)."""
    x = np.asarray(x, dtype=np.float64)
    q = np.empty(NQ + 1)
    q[:NQ] = x[:NQ]
    q[NQ] = float(int(stance))
    dq = np.zeros(NQ + 1)
    dq[:NQ] = x[NQ:]
    return joint_state_msg(STATE_NAMES, q, dq, stamp_ns=stamp_ns, out=out)


def state_from_msg(msg) -> tuple[np.ndarray, Stance]:
    """(x (18,), stance) of a ``/biped/state`` message.

    Raises
    ------
    MessageError
    """
    _check_names("biped state", msg.name, STATE_NAMES)
    q = _vec("biped state position", msg.position, NQ + 1)
    dq = _vec("biped state velocity", msg.velocity, NQ + 1)
    code = float(q[NQ])
    if code not in (0.0, 1.0):
        raise MessageError(f"biped state: the {STANCE_NAME} position must be 0 (right) or 1 (left), got {code!r}")
    stance = Stance(int(code))
    x = np.concatenate([q[:NQ], dq[:NQ]])
    assert x.shape == (NX,)
    return x, stance
