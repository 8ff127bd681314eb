"""``/biped/markers``: the MarkerArray carries the core geometry exactly, and the simulator publishes it
at its markers_rate (stamped with sim time, frame world), validated like every other parameter."""

from __future__ import annotations

import numpy as np
import pytest

from biped_core.errors import ParameterError
from biped_core.layout import NQ, Stance
from biped_core.visual import COLORS, SEGMENT_INDEX, SEGMENTS, WORLD_FRAME, head_length, robot_geometry

from .conftest import spin_until

pytestmark = pytest.mark.ros

markers = pytest.importorskip("biped_ros.markers")

POSTURE = np.array([0.0, 0.02, 0.05, 0.01, 0.15, 0.05, -0.02, -0.35, 0.6])


def _xyz(p):
    return np.array([p.x, p.y, p.z])


def _rgba(c):
    return (c.r, c.g, c.b, c.a)


def test_marker_array_carries_the_geometry_and_marks_the_stance_leg(model, ws):
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    rm = markers.RobotMarkers(head_length(model), trace_length=3, footprints=2)
    feet = [np.zeros(3), np.zeros(3), np.array([0.4, 0.1, 0.0]), np.array([0.8, 0.0, 0.0])]
    for k, (foot, stance) in enumerate(zip(feet, (Stance.RIGHT, Stance.RIGHT, Stance.LEFT, Stance.RIGHT))):
        x = np.concatenate([POSTURE + 0.01 * k, np.zeros(NQ)])
        g = robot_geometry(model, ws, x, stance, foot)
        arr = rm.update(g, stamp_ns=1_500_000_000 + k, step_index=k, sim_time=1.5)
    arr = deserialize_message(serialize_message(arr), MarkerArray)  # what a subscriber sees
    by_ns = {m.ns: m for m in arr.markers}
    assert list(by_ns) == list(markers.NAMESPACES)
    assert len({m.id for m in arr.markers}) == len(arr.markers)
    for m in arr.markers:
        assert m.header.frame_id == WORLD_FRAME and (m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_003)
        assert m.action == Marker.ADD and m.pose.orientation.w == 1.0
    seg = by_ns["segments"]
    assert seg.type == Marker.LINE_LIST and len(seg.points) == 2 * len(SEGMENT_INDEX) == len(seg.colors)
    ends = g.segment_endpoints().reshape(-1, 3)
    assert np.array_equal(np.array([_xyz(p) for p in seg.points]), ends)  # float64 end to end
    # right stance: the right leg in the stance colour, the left in the swing colour, the torso grey
    expected = {"right": "stance", "left": "swing"}
    for (name, _a, _b), c0, c1 in zip(SEGMENTS, seg.colors[::2], seg.colors[1::2]):
        key = expected.get(name.split("_")[0], "torso")
        assert _rgba(c0) == _rgba(c1) == pytest.approx(COLORS[key]), name
    joints = by_ns["joints"]
    got = {name: _xyz(p) for name, p in zip(markers.SPHERE_POINTS, joints.points)}
    for name, p in got.items():
        assert np.array_equal(p, g[name])
    colors = dict(zip(markers.SPHERE_POINTS, joints.colors))
    assert _rgba(colors["right_foot"]) == pytest.approx(COLORS["stance"])
    assert _rgba(colors["left_foot"]) == pytest.approx(COLORS["swing"])
    assert np.array_equal(got["right_foot"], feet[-1])
    # the trace keeps the last 3 pelvis positions, the footprints the last 2 distinct stance feet
    trace = by_ns["torso_trace"]
    assert trace.type == Marker.LINE_STRIP and len(trace.points) == 3
    assert np.array_equal(_xyz(trace.points[-1]), g.pelvis)
    prints = [_xyz(p)[:2] for p in by_ns["footprints"].points]
    assert np.allclose(prints, [feet[2][:2], feet[3][:2]])
    ground = by_ns["ground"]
    assert ground.pose.position.z + 0.5 * ground.scale.z == pytest.approx(feet[-1][2] - markers.GROUND_CLEARANCE)
    assert by_ns["label"].text == "step 3, t = 1.500 s"


def test_trace_starts_with_a_valid_line_strip(model, ws):
    rm = markers.RobotMarkers(head_length(model))
    g = robot_geometry(model, ws, np.concatenate([POSTURE, np.zeros(NQ)]), Stance.RIGHT, np.zeros(3))
    arr = rm.update(g, stamp_ns=0, step_index=0, sim_time=0.0)
    assert len(arr.markers[list(markers.NAMESPACES).index("torso_trace")].points) == 2
    with pytest.raises(ValueError, match="trace_length"):
        markers.RobotMarkers(0.2, trace_length=1)


@pytest.fixture()
def sim_node(ros_context):
    from biped_sim_node.node import BipedSimNode

    created = []

    def make(**params):
        from rclpy.parameter import Parameter

        node = BipedSimNode(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        created.append(node)
        return node

    yield make
    for n in created:
        n.destroy_node()


def test_simulator_publishes_markers_at_its_rate_stamped_with_sim_time(ros_context, sim_node):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from biped_ros.stamps import ns_from_stamp
    from biped_ros.topics import BIPED_MARKERS, SIM_PUBLISHED, message_class

    assert BIPED_MARKERS in SIM_PUBLISHED
    node = sim_node(markers_rate=100.0)  # every 10th tick at 1 kHz
    assert node.marker_every == 10
    probe = rclpy.create_node("marker_probe", context=ros_context)
    got = []
    probe.create_subscription(
        message_class(BIPED_MARKERS.msg_type), BIPED_MARKERS.name, got.append, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    )
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    try:
        assert spin_until(ex, lambda: node._pubs[BIPED_MARKERS.name].get_subscription_count() >= 1, 10)
        for tick in range(25):  # ticks 0, 10, 20 are due
            node._publish_tick(tick)
        assert spin_until(ex, lambda: len(got) >= 3, 10)
        ex.spin_once(timeout_sec=0.2)
        assert [ns_from_stamp(a.markers[0].header.stamp) for a in got] == [0, 10_000_000, 20_000_000]
        seg = got[-1].markers[0]
        g = robot_geometry(node.model, node.model.create_workspace(), node.state.x, node.state.stance, node.state.stance_foot_world)
        assert np.array_equal(np.array([_xyz(p) for p in seg.points]), g.segment_endpoints().reshape(-1, 3))
    finally:
        ex.shutdown()
        probe.destroy_node()


@pytest.mark.parametrize(
    "params, match",
    [({"markers_rate": -1.0}, "markers_rate out of range Min: 0.0"), ({"markers_trace_length": 1}, "markers_trace_length out of range. Min: 2"),
     ({"real_time_factor": 0.0}, r"real_time_factor = 0.0 sim s per wall s must be a finite number in \(0, 100\]"),
     ({"real_time_factor": float("nan")}, "real_time_factor"),
     ({"real_time_factor": 1e3}, "real_time_factor out of range .*Max: 100.0")]
)
def test_bad_simulator_parameters_are_rejected(sim_node, params, match):
    """Out of the descriptor's range: rclpy refuses the declaration; an excluded bound (real_time_factor
    0): the spec's validation. Either way a ParameterError naming the parameter."""
    with pytest.raises(ParameterError, match=match):
        sim_node(**params)


def test_markers_can_be_switched_off(sim_node):
    node = sim_node(markers_rate=0.0)
    assert node.marker_every == 0 and node._markers is None


def test_simulator_parameters_carry_their_ranges(sim_node):
    """``ros2 param describe`` shows the spec table's ranges (FloatingPointRange / IntegerRange)."""
    node = sim_node()
    rate = node.describe_parameter("markers_rate")
    assert rate.read_only and (rate.floating_point_range[0].from_value, rate.floating_point_range[0].to_value) == (0.0, 1e6)
    assert "Hz" in rate.description
    steps = node.describe_parameter("steps")
    assert steps.integer_range[0].from_value == 1
    assert "one of lockstep | realtime" in node.describe_parameter("mode").additional_constraints
