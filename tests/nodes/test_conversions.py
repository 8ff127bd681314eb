"""Message <-> core conversions: lossless both ways, and every malformed message rejected with a reason."""

from __future__ import annotations

import numpy as np
import pytest

from biped_core.kinematics import ImuReading, thigh_angles_from_imu
from biped_core.layout import COORDINATE_NAMES, HUMAN, PROSTHESIS, Stance
from biped_core.measurements import PhaseMeasurement
from biped_core.simulate import HybridState

pytestmark = pytest.mark.ros

conv = pytest.importorskip("biped_ros.conversions")
from biped_ros.conversions import MessageError  # noqa: E402
from biped_ros.stamps import ns_from_stamp, period_ns, stamp_from_ns  # noqa: E402


def awkward(rng, n):
    """Floats that a lossy path (float32, decimal printing) would change."""
    return rng.normal(0, 1, n) * np.exp(rng.uniform(-30, 30, n)) + np.pi / 7


def test_stamps_are_exact_integer_nanoseconds():
    p = period_ns(1e-3)
    assert p == 1_000_000
    for k in (0, 1, 999, 1000, 123_456_789):
        assert ns_from_stamp(stamp_from_ns(k * p)) == k * p
    with pytest.raises(ValueError, match="whole number of nanoseconds"):
        period_ns(1.5e-10)
    with pytest.raises(ValueError, match="> 0"):
        period_ns(0.0)


def test_joint_state_round_trip_is_bit_exact(rng):
    for sub in (HUMAN, PROSTHESIS):
        q, dq = awkward(rng, sub.nq), awkward(rng, sub.nq)
        msg = conv.local_joint_state_to_msg(sub, q, dq, stamp_ns=42)
        assert tuple(msg.name) == sub.coordinate_names
        q2, dq2 = conv.local_joint_state_from_msg(sub, msg)
        assert q2.tobytes() == q.tobytes() and dq2.tobytes() == dq.tobytes()
        assert ns_from_stamp(msg.header.stamp) == 42


def test_state_effort_phase_imu_round_trips_are_bit_exact(rng):
    x = awkward(rng, 18)
    x2, st = conv.state_from_msg(conv.state_to_msg(x, Stance.LEFT, stamp_ns=7))
    assert x2.tobytes() == x.tobytes() and st is Stance.LEFT
    msg = conv.state_to_msg(x, Stance.LEFT, stamp_ns=7)
    assert tuple(msg.name) == (*COORDINATE_NAMES, "stance") and msg.position[-1] == 1.0 and msg.velocity[-1] == 0.0
    assert msg.header.frame_id == ""  # the stance is data; a frame id names a frame

    u = awkward(rng, 3)
    assert conv.effort_command_from_msg(PROSTHESIS, conv.effort_command_to_msg(PROSTHESIS, u, stamp_ns=1)).tobytes() == u.tobytes()

    ph = PhaseMeasurement(float(awkward(rng, 1)[0]), float(awkward(rng, 1)[0]), Stance.LEFT)
    msg = conv.phase_to_msg(ph, stamp_ns=3)
    assert msg.header.frame_id == "" and list(msg.effort) == [1.0]
    assert conv.phase_from_msg(msg) == ph

    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    reading = ImuReading(quat, awkward(rng, 3), awkward(rng, 3))
    back = conv.imu_from_msg(conv.imu_to_msg(reading, stamp_ns=0, frame_id="left_thigh"))
    for a, b in zip((back.quaternion_xyzw, back.angular_velocity, back.linear_acceleration), (quat, reading.angular_velocity, reading.linear_acceleration)):
        assert a.tobytes() == np.asarray(b, float).tobytes()


def test_prosthesis_measurement_from_messages_matches_the_core(model, ws):
    """psi_2 derived from the IMU messages equals the core's thigh_angles on the same state."""
    from biped_ros.controller_factory import INITIAL_POSTURE
    from biped_core.loop import sense
    from biped_core.measurements import measure_prosthesis

    rng = np.random.default_rng(3)
    x = np.concatenate([INITIAL_POSTURE, rng.normal(0, 1, 9)])
    frame = sense(model, ws, HybridState(0.0, x, Stance.RIGHT), np.zeros(6))
    msgs = (
        conv.local_joint_state_to_msg(PROSTHESIS, frame.prosthesis_q, frame.prosthesis_dq, stamp_ns=0),
        conv.imu_to_msg(frame.imu[Stance.LEFT], stamp_ns=0, frame_id="left_thigh"),
        conv.imu_to_msg(frame.imu[Stance.RIGHT], stamp_ns=0, frame_id="right_thigh"),
        conv.phase_to_msg(frame.phase, stamp_ns=0),
    )
    meas = conv.prosthesis_measurement_from_msgs(*msgs)
    psi, dpsi = thigh_angles_from_imu(frame.imu[Stance.LEFT], frame.imu[Stance.RIGHT])
    assert meas.psi.tobytes() == psi.tobytes() and meas.dpsi.tobytes() == dpsi.tobytes()
    ref = measure_prosthesis(model, ws, x, Stance.RIGHT)
    # The quaternion round trip R -> q -> R costs a few ulps, nothing more.
    np.testing.assert_allclose(meas.psi, ref.psi, rtol=0, atol=1e-14)
    np.testing.assert_allclose(meas.dpsi, ref.dpsi, rtol=0, atol=1e-13)
    assert meas.phase == ref.phase


def _js(names, position, velocity=(), effort=(), frame_id=""):
    return conv.joint_state_msg(names, position, velocity, effort, stamp_ns=0, frame_id=frame_id)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda n, q, dq: (list(reversed(n)), q, dq), "joint names"),
        (lambda n, q, dq: (n[:-1], q, dq), "joint names"),
        (lambda n, q, dq: (n, q[:-1], dq), "6 entries"),
        (lambda n, q, dq: (n, q, []), "6 entries"),
        (lambda n, q, dq: (n, np.r_[q[:-1], np.nan], dq), "non-finite"),
        (lambda n, q, dq: (n, q, np.r_[np.inf, dq[1:]]), "non-finite"),
    ],
)
def test_bad_joint_states_are_rejected(mutate, match):
    names, q, dq = mutate(list(HUMAN.coordinate_names), np.zeros(6), np.zeros(6))
    phase = conv.phase_to_msg(PhaseMeasurement(0.1, 1.0, Stance.RIGHT), stamp_ns=0)
    with pytest.raises(MessageError, match=match):
        conv.human_measurement_from_msgs(_js(names, q, dq), phase)


@pytest.mark.parametrize(
    "msg, match",
    [
        (dict(names=["phi"], position=[0.1], velocity=[1.0], effort=[0.0], frame_id="right_stance"), "joint names"),
        (dict(names=["theta"], position=[0.1], velocity=[1.0], effort=[2.0], frame_id="right_stance"), "stance code"),
        (dict(names=["theta"], position=[0.1], velocity=[1.0], effort=[0.5], frame_id="right_stance"), "stance code"),
        (dict(names=["theta"], position=[np.nan], velocity=[1.0], effort=[0.0], frame_id="right_stance"), "non-finite"),
        (dict(names=["theta"], position=[0.1], velocity=[], effort=[0.0], frame_id="right_stance"), "1 entries"),
    ],
)
def test_bad_phase_messages_are_rejected(msg, match):
    with pytest.raises(MessageError, match=match):
        conv.phase_from_msg(_js(msg["names"], msg["position"], msg["velocity"], msg["effort"], msg["frame_id"]))


def test_bad_imu_and_effort_messages_are_rejected():
    good = ImuReading(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))
    msg = conv.imu_to_msg(good, stamp_ns=0, frame_id="left_thigh")
    msg.orientation.w = 0.5
    with pytest.raises(MessageError, match="unit quaternion"):
        conv.imu_from_msg(msg)
    msg = conv.imu_to_msg(good, stamp_ns=0, frame_id="left_thigh")
    msg.angular_velocity.y = float("nan")
    with pytest.raises(MessageError, match="angular_velocity has non-finite"):
        conv.imu_from_msg(msg)
    cmd = conv.effort_command_to_msg(HUMAN, [1.0, 2.0, 3.0], stamp_ns=0)
    with pytest.raises(MessageError, match="joint names"):
        conv.effort_command_from_msg(PROSTHESIS, cmd)
    cmd.effort = [1.0, 2.0]
    with pytest.raises(MessageError, match="3 entries"):
        conv.effort_command_from_msg(HUMAN, cmd)


def test_combine_commands_places_each_subsystem_on_its_inputs():
    u = conv.combine_commands({"human": np.array([1.0, 2.0, 3.0]), "prosthesis": np.array([4.0, 5.0, 6.0])})
    assert u.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_topics_and_node_names_come_from_the_layout_table():
    from biped_core.layout import ALLOWED_SUBSCRIPTIONS, TOPICS
    from biped_ros import topics

    assert {t.name for t in topics.SIM_PUBLISHED} == {t.name for t in TOPICS if t.publisher == topics.SIM_NODE}
    for node in topics.CONTROLLER_NODES:
        assert {t.name for t in topics.sensor_topics(node)} == ALLOWED_SUBSCRIPTIONS[node]
    with pytest.raises(KeyError, match="not a controller node"):
        topics.sensor_topics("biped_sim")


@pytest.mark.parametrize("kind", ["control_law", "safe", "stale"])
def test_command_status_round_trip_names_the_kind_and_leaves_the_command_frameless(kind):
    from biped_ros import diagnostics as diag
    from biped_ros import topics

    u = np.array([0.5, -1.0, 2.0])
    cmd = conv.effort_command_to_msg(PROSTHESIS, u, stamp_ns=7_000_000)
    assert cmd.header.frame_id == ""  # a frame id names a coordinate frame; the kind is on the status topic
    msg = conv.command_status_msg(PROSTHESIS, kind, stamp_ns=7_000_000, node="prosthesis_controller")
    assert conv.command_kind_from_status(msg) == (7_000_000, kind)
    (st,) = msg.status
    assert st.level == conv.COMMAND_LEVELS[kind] and st.hardware_id == "prosthesis" and diag.status_values(st) == {"command": kind}
    # the topic table gives each controller one status topic next to its command topic, in the graph's published set
    t = topics.command_status_topic(PROSTHESIS)
    assert t.publisher == topics.command_topic(PROSTHESIS).publisher and t.msg_type == "diagnostic_msgs/msg/DiagnosticArray"
    assert t in topics.GRAPH_PUBLISHED and topics.command_status_topic(HUMAN) in topics.GRAPH_PUBLISHED


def test_bad_command_statuses_are_rejected():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    with pytest.raises(ValueError, match="command kind 'unsafe' is not one of"):
        conv.command_status_msg(HUMAN, "unsafe", stamp_ns=0, node="human_controller")
    with pytest.raises(MessageError, match="one DiagnosticStatus, got 0"):
        conv.command_kind_from_status(DiagnosticArray())
    bad = DiagnosticArray(status=[DiagnosticStatus(values=[KeyValue(key="command", value="maybe")])])
    with pytest.raises(MessageError, match="one key 'command'"):
        conv.command_kind_from_status(bad)
