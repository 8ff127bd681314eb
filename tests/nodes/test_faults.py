"""Bad input and faults at a controller node: each case is answered with the safe command (joint damping
on the last valid joint rates), reported on /diagnostics, counted, and the node keeps running.

The controller node runs in the test process with a driver node that plays the simulator's lockstep
role (:class:`tests.nodes.test_parameters.Rig`: publish tick k, wait for the command stamped k).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from biped_core.layout import HUMAN, PROSTHESIS, Stance

from .conftest import spin_until
from .test_parameters import TIMEOUT, Rig

pytestmark = pytest.mark.ros

MS = 1_000_000
OK, WARN, ERROR = b"\x00", b"\x01", b"\x02"


class FakeClock:
    """A wall clock the test moves by hand (the node's stale-input watchdog reads it)."""

    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def make_rig(ctx, subsystem, **kwargs):
    from human_controller_node.node import HumanControllerNode
    from prosthesis_controller_node.node import ProsthesisControllerNode

    return Rig(ctx, HumanControllerNode if subsystem is HUMAN else ProsthesisControllerNode, **kwargs)


@pytest.fixture(params=[HUMAN, PROSTHESIS], ids=["human", "prosthesis"])
def rig(request, ros_context):
    r = make_rig(ros_context, request.param)
    yield r
    r.close()


def joint_topic(rig):
    from biped_ros import topics

    return topics.JOINT_STATES_TOPIC[rig.sub.name].name


def with_rates(rig, dq, stance=Stance.RIGHT):
    """Messages of the next tick whose joint states carry the rates ``dq`` (local coordinates)."""
    msgs = rig.messages(stance)
    msgs[joint_topic(rig)].velocity = [float(v) for v in dq]
    return msgs


def expected_safe(rig, dq_local) -> np.ndarray:
    return -rig.node.safe_damping * np.asarray(dq_local, dtype=float)[-3:]  # the actuated joints: last three


def last_status(rig, timeout=TIMEOUT):
    n = len(rig.diagnostics)
    spin_until(rig.executor, lambda: len(rig.diagnostics) > n, timeout)
    assert rig.diagnostics, "no /diagnostics status was published"
    return rig.diagnostics[-1]


def wait_for_status(rig, predicate, timeout=TIMEOUT):
    assert spin_until(rig.executor, lambda: any(predicate(s) for s in rig.diagnostics), timeout), [
        (s.level, s.message) for s in rig.diagnostics
    ]
    return next(s for s in reversed(rig.diagnostics) if predicate(s))


def _nan_position(rig, msgs):
    msgs[joint_topic(rig)].position[1] = math.nan
    return joint_topic(rig), "non-finite entries at indices [1]"


def _inf_velocity(rig, msgs):
    msgs[joint_topic(rig)].velocity[0] = math.inf
    return joint_topic(rig), "velocity has non-finite entries at indices [0]"


def _swapped_names(rig, msgs):
    m = msgs[joint_topic(rig)]
    m.name = list(reversed(m.name))
    return joint_topic(rig), "are not the expected"


def _short_position(rig, msgs):
    m = msgs[joint_topic(rig)]
    m.position = list(m.position)[:2]
    return joint_topic(rig), "position must have"


def _phase_nan(rig, msgs):
    from biped_ros.topics import GAIT_PHASE

    msgs[GAIT_PHASE.name].position = [math.nan]
    return GAIT_PHASE.name, "phase position (theta) has non-finite entries"


def _phase_stance_code(rig, msgs):
    from biped_ros.topics import GAIT_PHASE

    msgs[GAIT_PHASE.name].effort = [7.0]
    return GAIT_PHASE.name, "stance code must be 0 (right) or 1 (left)"


BAD_INPUT = {
    "nan position": _nan_position,
    "inf velocity": _inf_velocity,
    "wrong joint names": _swapped_names,
    "wrong length": _short_position,
    "nan phase": _phase_nan,
    "bad stance code": _phase_stance_code,
}


@pytest.mark.parametrize("case", list(BAD_INPUT), ids=list(BAD_INPUT))
def test_bad_input_is_answered_with_the_safe_command_and_reported(rig, case):
    n = rig.sub.nq
    dq_valid = np.linspace(-2.0, 2.0, n)
    dq_now = np.linspace(3.0, 1.0, n)
    assert rig.tick(Stance.RIGHT, with_rates(rig, dq_valid)) is not None
    msgs = with_rates(rig, dq_now)
    topic, problem = BAD_INPUT[case](rig, msgs)
    stamp = rig.tick_ns
    u = rig.tick(Stance.RIGHT, msgs)

    # the tick is answered, with its stamp, by the safe command: damping on the last VALID rates (this
    # tick's when its own joint states are valid, the previous tick's otherwise)
    assert u is not None and rig.kind(stamp) == "safe"
    own_joint_states_bad = topic == joint_topic(rig)
    np.testing.assert_array_equal(u, expected_safe(rig, dq_valid if own_joint_states_bad else dq_now))

    st = wait_for_status(rig, lambda s: s.level == WARN)
    assert st.name == f"{rig.node.get_name()}: inputs and command"
    assert f"rejected {topic}" in st.message and problem in st.message and "safe command" in st.message
    kv = values(st)
    assert kv[f"rejected {topic}"] == "1" and kv["safe_ticks"] == "1" and kv["rejected_ticks"] == "1"
    assert kv["answered"] == "1"

    # the node is alive and back to the control law, and says so
    u2 = rig.tick(Stance.RIGHT)
    assert u2 is not None and rig.kind(rig.tick_ns - MS) == "control_law"
    np.testing.assert_array_equal(u2, rig.expected(rig.node.gains.active))
    st = wait_for_status(rig, lambda s: s.level == OK and "after 1 safe ticks" in s.message)
    assert rig.node.stats()["safe_ticks"] == 1 and rig.node.stats()["rejected_by_topic"][topic] == 1


def test_prosthesis_bad_imu_is_rejected_naming_the_imu_topic(ros_context):
    from biped_ros.topics import IMU_RIGHT_THIGH

    rig = make_rig(ros_context, PROSTHESIS)
    try:
        msgs = rig.messages(Stance.RIGHT)
        msgs[IMU_RIGHT_THIGH.name].angular_velocity.y = math.inf
        u = rig.tick(Stance.RIGHT, msgs)
        np.testing.assert_array_equal(u, expected_safe(rig, np.linspace(-1.0, 1.0, 3)))  # joint states valid: used
        st = wait_for_status(rig, lambda s: s.level == WARN)
        assert "rejected /imu/right_thigh: right thigh IMU angular_velocity has non-finite entries at indices [1]" in st.message
    finally:
        rig.close()


def test_safe_command_is_zero_torque_without_valid_rates(rig):
    msgs = rig.messages(Stance.RIGHT)
    msgs[joint_topic(rig)].velocity[0] = math.nan  # the very first tick is bad: no valid rates yet
    u = rig.tick(Stance.RIGHT, msgs)
    np.testing.assert_array_equal(u, np.zeros(3))
    assert rig.kind(0) == "safe"


def test_out_of_order_stamps_are_rejected_and_the_tick_still_answered(ros_context):
    """Lockstep: tick 2 arrives with its joint states stamped as tick 1 -- the controller answers tick 2
    with the safe command (so the simulator would go on); a whole old tick is rejected without an answer."""
    from biped_ros.topics import GAIT_PHASE

    rig = make_rig(ros_context, HUMAN)
    try:
        for _ in range(2):
            assert rig.tick(Stance.RIGHT) is not None
        msgs = rig.messages(Stance.RIGHT)  # tick 2
        js = joint_topic(rig)
        msgs[js].header.stamp.nanosec = 1 * MS  # ... but its joint states say tick 1
        u = rig.tick(Stance.RIGHT, msgs)
        assert u is not None and rig.kind(2 * MS) == "safe"
        np.testing.assert_array_equal(u, expected_safe(rig, np.linspace(-1.0, 1.0, 6)))  # the rates of tick 1
        st = wait_for_status(rig, lambda s: "with the safe command" in s.message and values(s)["stamp"] == "0.002000")
        assert st.level == WARN and f"{js}: stamp not after the last tick answered (out of order or duplicate)" in st.message
        assert values(st)[f"rejected {js}"] == "1"
        st = next(s for s in rig.diagnostics if s.message.startswith(f"rejected {js}: stamp not after"))
        assert values(st)["stamp"] == "0.001000" and values(st)["last_answered"] == "0.001000"

        # a complete tick with an old stamp (1 ms): every message rejected, nothing answered
        n_commands = len(rig.commands)
        old = rig.messages(Stance.RIGHT)
        for m in old.values():
            m.header.stamp.nanosec = 1 * MS
        for name, m in old.items():
            rig.pubs[name].publish(m)
        wait_for_status(rig, lambda s: s.level == WARN and GAIT_PHASE.name in s.message and "out of order" in s.message)
        rig.spin(0.2)
        assert len(rig.commands) == n_commands
        assert rig.node.stats()["out_of_order"] == {GAIT_PHASE.name: 1, js: 2}

        # the next tick (3) is valid and answered by the control law
        u = rig.tick(Stance.RIGHT)
        assert u is not None and rig.kind(3 * MS) == "control_law"
    finally:
        rig.close()


def test_a_failing_control_law_gives_the_safe_command_and_an_error(ros_context):
    rig = make_rig(ros_context, PROSTHESIS)
    try:
        assert rig.tick(Stance.RIGHT) is not None
        real = rig.node.gains.controller

        class Raises:
            subsystem = PROSTHESIS

            def command(self, meas):
                raise np.linalg.LinAlgError("Singular matrix")

        class ReturnsNaN(Raises):
            def command(self, meas):
                return np.array([0.0, math.nan, 0.0])

        for stub, text in ((Raises(), "LinAlgError: Singular matrix"), (ReturnsNaN(), "not 3 finite torques")):
            rig.node.gains.controller = stub
            stamp = rig.tick_ns
            u = rig.tick(Stance.RIGHT)
            np.testing.assert_array_equal(u, expected_safe(rig, np.linspace(-1.0, 1.0, 3)))
            assert rig.kind(stamp) == "safe"
            st = wait_for_status(rig, lambda s, text=text: s.level == ERROR and text in s.message)
            assert "the controller failed at t = " in st.message
        rig.node.gains.controller = real
        assert rig.tick(Stance.RIGHT) is not None and rig.kind(rig.tick_ns - MS) == "control_law"
        assert rig.node.shell.controller_failures == 2
    finally:
        rig.close()


def test_stale_inputs_hold_the_safe_command_and_recover(ros_context):
    clock = FakeClock()
    rig = make_rig(ros_context, HUMAN, clock=clock)
    try:
        dq = np.linspace(0.5, -0.5, 6)
        for _ in range(3):
            assert rig.tick(Stance.RIGHT, with_rates(rig, dq)) is not None
        last = rig.tick_ns - MS
        clock.t += 0.3  # below input_timeout (0.5 s): nothing happens
        rig.spin(0.1)
        assert not any(s.level == ERROR for s in rig.diagnostics) and len(rig.commands) == 3
        clock.t += 0.3  # 0.6 s without input
        st = wait_for_status(rig, lambda s: s.level == ERROR)
        assert "stale input: no message on /gait/phase, /human/joint_states for 0.6 s (input_timeout 0.5 s)" in st.message
        assert "holding the safe command" in st.message and values(st)["stale_events"] == "1"
        assert spin_until(rig.executor, lambda: "stale" in rig.statuses.values(), TIMEOUT)
        stamp = next(k for k, f in rig.statuses.items() if f == "stale")
        assert stamp == last + 600 * MS  # the sim time extrapolated from the last tick, in whole periods
        assert spin_until(rig.executor, lambda: stamp in rig.commands, TIMEOUT)  # the command follows its status
        np.testing.assert_array_equal(rig.commands[stamp], expected_safe(rig, dq))

        # inputs come back: the control law answers again, and the status says so
        rig.tick_ns = last + MS
        u = rig.tick(Stance.RIGHT)
        assert u is not None and rig.kind(last + MS) == "control_law"
        wait_for_status(rig, lambda s: s.level == OK and "running" in s.message and values(s)["stale_commands"] == "1")
        assert rig.node.stats()["stale_events"] == 1
    finally:
        rig.close()


def test_a_silent_topic_makes_the_ticks_safe_until_it_comes_back(ros_context):
    """Lockstep with one dead sensor topic: the first tick without it waits input_timeout (this controller's
    own wait: not a pause of the stream, so it counts), then every tick is answered after the fault grace
    with the safe command (the run goes on instead of the simulator timing out)."""
    from biped_ros.topics import IMU_LEFT_THIGH

    clock = FakeClock()
    rig = make_rig(ros_context, PROSTHESIS, clock=clock)
    try:
        assert rig.tick(Stance.RIGHT) is not None
        for i in range(3):
            msgs = rig.messages(Stance.RIGHT)
            del msgs[IMU_LEFT_THIGH.name]
            stamp = rig.tick_ns
            for name, m in msgs.items():
                rig.pubs[name].publish(m)
            rig.tick_ns += MS
            rig.spin(0.05)
            assert stamp not in rig.commands  # the tick waits for the missing topic ...
            clock.t += 0.6 if i == 0 else 0.03  # ... input_timeout until it is stale, then FAULT_GRACE
            assert spin_until(rig.executor, lambda: stamp in rig.commands, TIMEOUT)  # ... then is answered
            assert rig.kind(stamp) == "safe"
            np.testing.assert_array_equal(rig.commands[stamp], expected_safe(rig, np.linspace(-1.0, 1.0, 3)))
        st = wait_for_status(rig, lambda s: s.level == ERROR and "(stale)" in s.message)
        assert f"rejected {IMU_LEFT_THIGH.name}: no message for more than 0.5 s (stale)" in st.message
        assert rig.tick(Stance.RIGHT) is not None and rig.kind(rig.tick_ns - MS) == "control_law"  # the IMU is back
        assert rig.node.shell.safe_ticks == 3
    finally:
        rig.close()


def test_a_repeating_fault_is_reported_at_the_diagnostics_rate_with_growing_counts(ros_context, tmp_path):
    stats = tmp_path / "stats.json"
    rig = make_rig(ros_context, HUMAN, cli_args=["--ros-args", "-p", f"stats_file:={stats}", "-p", "safe_damping:=2.5"])
    try:
        for _ in range(40):
            msgs = rig.messages(Stance.RIGHT)
            msgs[joint_topic(rig)].position[0] = math.nan
            assert rig.tick(Stance.RIGHT, msgs) is not None
        rig.spin(0.1)
        warns = [s for s in rig.diagnostics if s.level == WARN]
        assert 1 <= len(warns) <= 3, len(warns)  # not one per tick
        rig.node.finish()
        data = json.loads(stats.read_text())
        assert data["safe_ticks"] == 40 and data["rejected_by_topic"][joint_topic(rig)] == 40
        assert data["published"]["/human/effort_command"] == 40
        assert data["published"]["/diagnostics"] == rig.node.diagnostics.published == len(rig.diagnostics)
        assert rig.node.safe_damping == 2.5
    finally:
        rig.close()


@pytest.mark.parametrize(
    "args, message",
    [
        # outside the descriptor's range: rclpy refuses the declaration, naming the range
        (["-p", "safe_damping:=-1.0"], "safe_damping out of range Min: 0.0, Max: 1000.0"),
        (["-p", "input_timeout:=1000.0"], "input_timeout out of range Min: 0.0, Max: 60.0"),
        (["-p", "safe_damping:=5"], "parameter 'safe_damping' of human_controller"),
        (["-p", "use_sim_time:=true"], "use_sim_time must be false"),
        (["-p", "gait_file:=/no/such/gait.npz", "-p", "control_period:=0.0"], "control_period"),
        # inside the descriptor's range [0, 1e4] but below the smallest non-zero limit: the core's check
        (["-p", "feedback_torque_limit:=0.5"], "human_controller: feedback_torque_limit = 0.5 N m must be 0 .off."),
        (["-p", "feedback_torque_limit:=-3.0"], "feedback_torque_limit out of range"),
    ],
)
def test_bad_node_settings_are_typed_errors(ros_context, args, message):
    from biped_core.errors import ParameterError
    from human_controller_node.node import HumanControllerNode

    with pytest.raises(ParameterError, match=message.replace("[", r"\[").replace("]", r"\]")):
        HumanControllerNode(context=ros_context, cli_args=["--ros-args", *args])
