"""The raw-subscription decoders of :mod:`biped_bag.cdr` against rclpy's own deserializer: every field
bit for bit, for awkward floats, empty and odd-length arrays and strings; other bytes fall back to the
real message class."""

from __future__ import annotations

import random

import numpy as np
import pytest

pytestmark = pytest.mark.ros

cdr = pytest.importorskip("biped_bag.cdr")
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

AWKWARD = (float("nan"), float("inf"), -float("inf"), -0.0, 5e-324, 1.7976931348623157e308, np.pi / 7)
NAMES = ("", "x", "ab", "abc", "left_hip_roll", "theta", "é漢")


def _float(r):
    return r.choice(AWKWARD) if r.random() < 0.3 else r.uniform(-1e3, 1e3)


def _bits(values) -> bytes:
    return np.asarray(list(values), dtype=np.float64).tobytes()


def test_joint_state_views_equal_the_rclpy_messages():
    r = random.Random(7)
    for _ in range(1500):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = r.randint(0, 2**31 - 1), r.randint(0, 999_999_999)
        m.header.frame_id = r.choice(NAMES + ("safe", "right_stance"))
        # a few layouts recur (as a topic's messages do: the decoder's layout cache is hit), most do not
        m.name = list(NAMES[: r.randint(0, 3)]) if r.random() < 0.5 else [r.choice(NAMES) for _ in range(r.randint(0, 10))]
        for f in ("position", "velocity", "effort"):
            setattr(m, f, [_float(r) for _ in range(r.randint(0, 12))])
        raw = serialize_message(m)
        view, ref = cdr.decode_joint_state(raw), deserialize_message(raw, JointState)
        assert (view.header.stamp.sec, view.header.stamp.nanosec) == (ref.header.stamp.sec, ref.header.stamp.nanosec)
        assert view.header.frame_id == ref.header.frame_id
        assert list(view.name) == list(ref.name)
        for f in ("position", "velocity", "effort"):
            assert _bits(getattr(view, f)) == _bits(getattr(ref, f)), f


def test_imu_views_equal_the_rclpy_messages():
    r = random.Random(8)
    for _ in range(1500):
        m = Imu()
        m.header.stamp.sec, m.header.stamp.nanosec = r.randint(0, 2**31 - 1), r.randint(0, 999_999_999)
        m.header.frame_id = r.choice(NAMES + ("left_thigh",))
        m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (_float(r) for _ in range(4))
        for f in ("angular_velocity", "linear_acceleration"):
            v = getattr(m, f)
            v.x, v.y, v.z = (_float(r) for _ in range(3))
        for f in ("orientation_covariance", "angular_velocity_covariance", "linear_acceleration_covariance"):
            setattr(m, f, np.array([_float(r) for _ in range(9)]))
        raw = serialize_message(m)
        view, ref = cdr.decode_imu(raw), deserialize_message(raw, Imu)
        assert (view.header.stamp.sec, view.header.stamp.nanosec, view.header.frame_id) == (
            ref.header.stamp.sec, ref.header.stamp.nanosec, ref.header.frame_id)  # fmt: skip
        o, p = view.orientation, ref.orientation
        assert _bits((o.x, o.y, o.z, o.w)) == _bits((p.x, p.y, p.z, p.w))
        for f in ("angular_velocity", "linear_acceleration"):
            a, b = getattr(view, f), getattr(ref, f)
            assert _bits((a.x, a.y, a.z)) == _bits((b.x, b.y, b.z)), f
        for f in ("orientation_covariance", "angular_velocity_covariance", "linear_acceleration_covariance"):
            assert _bits(getattr(view, f)) == _bits(getattr(ref, f)), f


def test_other_bytes_give_the_real_message():
    m = JointState()
    m.name = ["a"]
    m.position = [1.0]
    raw = serialize_message(m)
    decode = cdr.decoder("sensor_msgs/msg/JointState", JointState)
    assert isinstance(decode(raw), cdr.JointStateView)
    with pytest.raises(Exception):  # noqa: B017 - truncated: the fast decoder refuses it
        cdr.decode_joint_state(raw[:-20])
    with pytest.raises(Exception):  # noqa: B017
        cdr.decode_joint_state(b"\x00\x00" + raw[2:])  # big-endian encapsulation: not decoded here
    assert cdr.decoder("rosgraph_msgs/msg/Clock", object) is None


def test_conversions_accept_the_views():
    """The parsers of :mod:`biped_ros.conversions` give the same results on a view as on the message."""
    from biped_core.kinematics import ImuReading
    from biped_core.layout import HUMAN
    from biped_core.measurements import PhaseMeasurement
    from biped_core.layout import Stance
    from biped_ros import conversions as conv

    rng = np.random.default_rng(3)
    js = conv.local_joint_state_to_msg(HUMAN, rng.normal(size=6), rng.normal(size=6), stamp_ns=123)
    ph = conv.phase_to_msg(PhaseMeasurement(0.1, -0.3, Stance.LEFT), stamp_ns=123)
    q = rng.normal(size=4)
    imu = conv.imu_to_msg(ImuReading(q / np.linalg.norm(q), rng.normal(size=3), rng.normal(size=3)), stamp_ns=123, frame_id="l")
    for a, b in zip(conv.local_joint_state_from_msg(HUMAN, cdr.decode_joint_state(serialize_message(js))), conv.local_joint_state_from_msg(HUMAN, js)):
        assert np.array_equal(a, b)
    assert conv.phase_from_msg(cdr.decode_joint_state(serialize_message(ph))) == conv.phase_from_msg(ph)
    a, b = conv.imu_from_msg(cdr.decode_imu(serialize_message(imu))), conv.imu_from_msg(imu)
    for f in ("quaternion_xyzw", "angular_velocity", "linear_acceleration"):
        assert np.array_equal(getattr(a, f), getattr(b, f))


def _canon(value):
    """A comparable form of an rclpy message: nested fields, float64 values as their bytes (NaN included)."""
    if hasattr(value, "get_fields_and_field_types"):
        return {f: _canon(getattr(value, f)) for f in value.get_fields_and_field_types()}
    if isinstance(value, float):
        return _bits([value])
    if isinstance(value, (str, int)):
        return value
    items = list(value)
    return _bits(items) if items and isinstance(items[0], float) else tuple(items)


def _same_message(a, b) -> bool:
    return _canon(a) == _canon(b)


def test_writers_give_the_messages_of_the_conversions():
    """The simulator's per-tick bytes (conversions.*_to_cdr on biped_bag.cdr writers, refilled every
    time) deserialize to exactly the messages of conversions.*_to_msg, for awkward floats and stamps."""
    from rosgraph_msgs.msg import Clock

    from biped_core.kinematics import ImuReading
    from biped_core.layout import HUMAN, NX, PROSTHESIS, Stance
    from biped_core.measurements import PhaseMeasurement
    from biped_ros import conversions as conv
    from biped_ros.stamps import clock_msg

    r = random.Random(11)
    js = {sub.name: conv.local_joint_state_writer(sub) for sub in (HUMAN, PROSTHESIS)}
    ph, st, clock = conv.phase_writer(), conv.state_writer(), cdr.ClockWriter()
    imu = {cov: conv.imu_writer("left_thigh", cov) for cov in ((0.0, 0.0, 0.0), (1e-4, 2.5e-3, 0.01))}
    cmd = {sub.name: conv.effort_command_writer(sub) for sub in (HUMAN, PROSTHESIS)}
    for _ in range(300):
        ns = r.randint(0, 2**31 * 10**9 - 1)
        for sub in (HUMAN, PROSTHESIS):
            q, dq = [_float(r) for _ in range(sub.nq)], [_float(r) for _ in range(sub.nq)]
            got = deserialize_message(conv.local_joint_state_to_cdr(js[sub.name], q, dq, stamp_ns=ns), JointState)
            assert _same_message(got, conv.local_joint_state_to_msg(sub, q, dq, stamp_ns=ns))
        phase = PhaseMeasurement(r.uniform(-1, 1), r.uniform(-5, 5), r.choice(list(Stance)))
        assert _same_message(deserialize_message(conv.phase_to_cdr(ph, phase, stamp_ns=ns), JointState), conv.phase_to_msg(phase, stamp_ns=ns))
        x, stance = np.array([_float(r) for _ in range(NX)]), r.choice(list(Stance))
        assert _same_message(deserialize_message(conv.state_to_cdr(st, x, stance, stamp_ns=ns), JointState), conv.state_to_msg(x, stance, stamp_ns=ns))
        reading = ImuReading(np.array([_float(r) for _ in range(4)]), np.array([_float(r) for _ in range(3)]), np.array([_float(r) for _ in range(3)]))
        for cov, w in imu.items():
            got = deserialize_message(conv.imu_to_cdr(w, reading, stamp_ns=ns), Imu)
            assert _same_message(got, conv.imu_to_msg(reading, stamp_ns=ns, frame_id="left_thigh", covariance=cov))
        assert deserialize_message(clock.to_bytes(ns), Clock) == clock_msg(ns)
        for sub in (HUMAN, PROSTHESIS):
            u = [_float(r) for _ in range(sub.nu)]
            got = deserialize_message(conv.effort_command_to_cdr(cmd[sub.name], u, stamp_ns=ns), JointState)
            assert _same_message(got, conv.effort_command_to_msg(sub, u, stamp_ns=ns))
