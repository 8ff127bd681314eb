"""State layout, joint names, subsystem split and the ROS topic table.

This is the one place that defines how the 18 states of the biped are ordered, which coordinates belong
to the human part and which to the prosthesis, how the legs are mirrored, and which topics the node
graph uses. Every other module imports these names; none spells them out again.

Coordinates (all radians, rotations about the axes of the parent frame, x forward, y left, z up):

====  ===================  ==========================================================================
idx   name                 meaning
====  ===================  ==========================================================================
0     torso_yaw            world -> torso, first intrinsic rotation, about z (unactuated)
1     torso_roll           second intrinsic rotation, about x (unactuated)
2     torso_pitch          third intrinsic rotation, about y (unactuated); R = Rz(yaw) Rx(roll) Ry(pitch)
3     right_hip_roll       torso -> right thigh, about x (positive moves the foot to +y)
4     right_hip_pitch      right thigh, about y (positive moves the foot backward: hip extension)
5     right_knee           thigh -> shank, about y (positive = knee flexion)
6     left_hip_roll        as 3, left leg
7     left_hip_pitch       as 4, left leg
8     left_knee            as 5, left leg
====  ===================  ==========================================================================

The state is x = (q, dq) in R^18: x[0:9] = q, x[9:18] = dq.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from functools import cached_property

import numpy as np

COORDINATE_NAMES: tuple[str, ...] = (
    "torso_yaw",
    "torso_roll",
    "torso_pitch",
    "right_hip_roll",
    "right_hip_pitch",
    "right_knee",
    "left_hip_roll",
    "left_hip_pitch",
    "left_knee",
)
NQ = len(COORDINATE_NAMES)  # 9 configuration coordinates
NX = 2 * NQ  # 18 states
#: The 18 states by name: the coordinates, then their rates ('d' + coordinate), as x is laid out.
STATE_LABELS: tuple[str, ...] = COORDINATE_NAMES + tuple("d" + n for n in COORDINATE_NAMES)
NU = 6  # actuated joints (both hips 2-DOF, both knees)

TORSO_IDX = (0, 1, 2)
RIGHT_LEG_IDX = (3, 4, 5)
LEFT_LEG_IDX = (6, 7, 8)
ACTUATED_IDX = RIGHT_LEG_IDX + LEFT_LEG_IDX
ACTUATED_NAMES: tuple[str, ...] = tuple(COORDINATE_NAMES[i] for i in ACTUATED_IDX)

#: Input matrix of M(q) ddq + h(q, dq) = B u: u = (right hip roll, right hip pitch, right knee,
#: left hip roll, left hip pitch, left knee) torques in N m.
B_MATRIX = np.zeros((NQ, NU))
B_MATRIX[list(ACTUATED_IDX), range(NU)] = 1.0
B_MATRIX.setflags(write=False)


class Stance(enum.IntEnum):
    """Which foot is on the ground."""

    RIGHT = 0
    LEFT = 1

    @property
    def other(self) -> "Stance":
        return Stance.LEFT if self is Stance.RIGHT else Stance.RIGHT

    @property
    def leg_idx(self) -> tuple[int, int, int]:
        """Configuration indices (hip roll, hip pitch, knee) of this leg."""
        return RIGHT_LEG_IDX if self is Stance.RIGHT else LEFT_LEG_IDX


# --- the decentralized split (paper, section IV-A) ---------------------------------------------------


@dataclass(frozen=True)
class Subsystem:
    """Index sets of one subsystem Sigma_i of the decentralized controller.

    Attributes
    ----------
    name : str
        ``"human"`` or ``"prosthesis"``.
    q_idx : tuple of int
        Indices into q of the local configuration q_i.
    u_idx : tuple of int
        Indices into u (length 6) of the local inputs u_i.
    """

    name: str
    q_idx: tuple[int, ...]
    u_idx: tuple[int, ...]

    # Derived once per instance (the fields are frozen; cached_property writes the instance __dict__
    # directly, so it works on a frozen dataclass): these are read on every tick by the nodes.

    @cached_property
    def x_idx(self) -> tuple[int, ...]:
        """Indices into x of the local state x_i = (q_i, dq_i)."""
        return self.q_idx + tuple(NQ + i for i in self.q_idx)

    @cached_property
    def nq(self) -> int:
        return len(self.q_idx)

    @cached_property
    def nu(self) -> int:
        return len(self.u_idx)

    @cached_property
    def coordinate_names(self) -> tuple[str, ...]:
        return tuple(COORDINATE_NAMES[i] for i in self.q_idx)

    @cached_property
    def input_names(self) -> tuple[str, ...]:
        return tuple(ACTUATED_NAMES[i] for i in self.u_idx)


#: Sigma_1: torso (yaw, roll, pitch; the human's vestibular sense) + right leg. 12 states, 3 inputs.
HUMAN = Subsystem("human", TORSO_IDX + RIGHT_LEG_IDX, (0, 1, 2))
#: Sigma_2: the prosthetic left leg. 6 states, 3 inputs.
PROSTHESIS = Subsystem("prosthesis", LEFT_LEG_IDX, (3, 4, 5))
SUBSYSTEMS = (HUMAN, PROSTHESIS)

#: Measured global variables psi_2 of the prosthesis (two thigh IMUs), in this order.
IMU_ANGLE_NAMES: tuple[str, ...] = ("left_thigh_roll", "left_thigh_yaw", "right_thigh_roll", "right_thigh_yaw")
N_PSI = len(IMU_ANGLE_NAMES)


# --- mirror symmetry ---------------------------------------------------------------------------------

# Reflection y -> -y swaps the legs and flips every rotation about x or z (yaw and roll);
# rotations about y (pitch, knee) keep their sign.
_MIRROR_PERM = np.array([0, 1, 2, 6, 7, 8, 3, 4, 5])
_MIRROR_SIGN = np.array([-1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0])


def mirror_q(q: np.ndarray) -> np.ndarray:
    """Mirror a configuration through the sagittal plane (swap legs, negate yaw and roll).

    Parameters
    ----------
    q : (9,) or (..., 9) array
        Configuration(s), rad.

    Returns
    -------
    (9,) or (..., 9) array
        The mirrored configuration(s). ``mirror_q(mirror_q(q)) == q``.
    """
    q = np.asarray(q, dtype=float)
    return q[..., _MIRROR_PERM] * _MIRROR_SIGN


def mirror_x(x: np.ndarray) -> np.ndarray:
    """Mirror a state (q, dq) through the sagittal plane; see :func:`mirror_q`."""
    x = np.asarray(x, dtype=float)
    return np.concatenate([mirror_q(x[..., :NQ]), mirror_q(x[..., NQ:])], axis=-1)


def mirror_u(u: np.ndarray) -> np.ndarray:
    """Mirror joint torques (swap legs, negate hip roll torques)."""
    u = np.asarray(u, dtype=float)
    return u[..., [3, 4, 5, 0, 1, 2]] * np.array([-1.0, 1.0, 1.0, -1.0, 1.0, 1.0])


#: The mirror as a constant linear map: mirror_x(x) == MIRROR_X @ x.
MIRROR_X = mirror_x(np.eye(NX)).T
MIRROR_X.setflags(write=False)


# --- ROS topic table ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Topic:
    """One topic of the node graph: name, message type (``pkg/msg/Type``), publisher and purpose."""

    name: str
    msg_type: str
    publisher: str
    description: str


TOPICS: tuple[Topic, ...] = (
    Topic("/clock", "rosgraph_msgs/msg/Clock", "biped_sim", "simulation time"),
    Topic(
        "/human/joint_states",
        "sensor_msgs/msg/JointState",
        "biped_sim",
        "torso yaw/roll/pitch (vestibular) and right hip roll, hip pitch, knee: position (rad), velocity (rad/s)",
    ),
    Topic(
        "/prosthesis/joint_states",
        "sensor_msgs/msg/JointState",
        "biped_sim",
        "left hip roll, hip pitch, knee: position (rad), velocity (rad/s)",
    ),
    Topic("/imu/left_thigh", "sensor_msgs/msg/Imu", "biped_sim", "left thigh IMU (orientation, rates, acceleration)"),
    Topic("/imu/right_thigh", "sensor_msgs/msg/Imu", "biped_sim", "right thigh IMU"),
    Topic(
        "/gait/phase",
        "sensor_msgs/msg/JointState",
        "biped_sim",
        "phasing variable: name=['theta'], position=[theta (rad)], velocity=[dtheta (rad/s)], "
        "effort=[stance (0 right, 1 left)]; header.frame_id empty (no frame)",
    ),
    Topic("/human/effort_command", "sensor_msgs/msg/JointState", "human_controller", "right leg torques (N m) in effort"),
    Topic(
        "/prosthesis/effort_command",
        "sensor_msgs/msg/JointState",
        "prosthesis_controller",
        "left leg torques (N m) in effort",
    ),
    Topic(
        "/human/command_status",
        "diagnostic_msgs/msg/DiagnosticArray",
        "human_controller",
        "kind of the /human/effort_command of the same stamp when it is not the control law's: one status whose "
        "key 'command' is 'safe' (a tick answered with the safe command: rejected input, controller failure) or "
        "'stale' (the safe command held while the inputs are silent), and 'control_law' on the first law command "
        "after those; a command without a status of its stamp is the control law's",
    ),
    Topic(
        "/prosthesis/command_status",
        "diagnostic_msgs/msg/DiagnosticArray",
        "prosthesis_controller",
        "kind of the /prosthesis/effort_command of the same stamp, as /human/command_status",
    ),
    Topic(
        "/biped/state",
        "sensor_msgs/msg/JointState",
        "biped_sim",
        "ground truth, for logging: the 9 coordinates and rates, then the pseudo-joint 'stance' "
        "(position = stance code 0 right, 1 left; velocity 0)",
    ),
    Topic(
        "/biped/markers",
        "visualization_msgs/msg/MarkerArray",
        "biped_sim",
        "robot geometry for 3D viewers in frame 'world' (segments, joints, stance foot, ground, torso trace), "
        "stamped with sim time, parameter markers_rate (default 50 Hz of sim time)",
    ),
    Topic(
        "/diagnostics",
        "diagnostic_msgs/msg/DiagnosticArray",
        "any node",
        "rejected inputs, stale inputs and safe-command state of the controllers",
    ),
)
TOPIC_BY_NAME = {t.name: t for t in TOPICS}

#: What each controller node may subscribe to: the paper's information structure.
ALLOWED_SUBSCRIPTIONS: dict[str, frozenset[str]] = {
    "human_controller": frozenset({"/human/joint_states", "/gait/phase"}),
    "prosthesis_controller": frozenset(
        {"/prosthesis/joint_states", "/imu/left_thigh", "/imu/right_thigh", "/gait/phase"}
    ),
}

#: What the tuner node may subscribe to: the stance of /gait/phase (it counts steps, for
#: ``biped-run --tune-after N``) and nothing else. It is not part of either controller: it sets their
#: gains through their parameter services, which the controllers apply at the next impact.
TUNER_SUBSCRIPTIONS: dict[str, frozenset[str]] = {"bmi_tuner": frozenset({"/gait/phase"})}


def topic(name: str) -> Topic:
    """Look up a topic of the table by name.

    Raises
    ------
    KeyError
        If ``name`` is not a topic of the node graph (the message lists the known ones).
    """
    try:
        return TOPIC_BY_NAME[name]
    except KeyError:
        known = ", ".join(sorted(TOPIC_BY_NAME))
        raise KeyError(f"unknown topic {name!r}; the node graph has: {known}") from None
