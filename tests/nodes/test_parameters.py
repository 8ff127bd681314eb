"""(c) Gains as ROS parameters: a valid set is applied at the next stance change and not before; wrong
shape, NaN and a validation-hook failure are rejected with a reason and change nothing. Also: gains
from a YAML parameter file, the ``biped-set-gains`` command, and bad sensor messages.

The controller node runs in the test process (its own context on the test's domain); a driver node
publishes synthetic sensor ticks and calls the node's standard parameter services with
``AsyncParameterClient``.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading

import numpy as np
import pytest

from biped_core.gains import initial_gains
from biped_core.layout import HUMAN, Stance
from biped_core.measurements import PhaseMeasurement

from .conftest import spin_until

pytestmark = pytest.mark.ros

TIMEOUT = 10.0


def same(a, b) -> bool:
    """Two LocalGains are equal (their dataclass == compares arrays ambiguously)."""
    return a.to_parameters() == b.to_parameters()


class Rig:
    """A controller node, a driver node and one executor in one context."""

    def __init__(self, ctx, node_cls, **node_kwargs):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient

        from biped_ros import topics

        self.ctx = ctx
        self.node = node_cls(context=ctx, **node_kwargs)
        self.sub = self.node.subsystem
        self.driver = __import__("rclpy").create_node(f"driver_of_{self.node.get_name()}", context=ctx)
        self.pubs = {t.name: topics.create_publisher(self.driver, t) for t in topics.sensor_topics(self.node.get_name())}
        self.commands = {}
        self.statuses = {}  # stamp -> kind of the command-status message of that stamp ('control_law', 'safe', 'stale')
        self.diagnostics = []  # DiagnosticStatus messages received, in order
        topics.create_subscription(self.driver, topics.command_topic(self.sub), self._on_command)
        topics.create_subscription(self.driver, topics.command_status_topic(self.sub), self._on_status)
        topics.create_subscription(self.driver, topics.DIAGNOSTICS, lambda m: self.diagnostics.extend(m.status))
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.driver)
        self.client = AsyncParameterClient(self.driver, self.node.get_name())
        assert self.client.wait_for_services(timeout_sec=TIMEOUT)
        # both readers of each pinned input (biped_ros.pinned: data + wake-up) must have matched the driver
        assert spin_until(self.executor, lambda: all(p.get_subscription_count() >= 2 for p in self.pubs.values()), TIMEOUT)
        self.tick_ns = 0

    def spin(self, seconds: float) -> None:
        """Process callbacks for ``seconds`` (wall)."""
        spin_until(self.executor, lambda: False, seconds)

    def _on_command(self, msg):
        from biped_ros.conversions import effort_command_from_msg
        from biped_ros.stamps import ns_from_stamp

        ns = ns_from_stamp(msg.header.stamp)
        self.commands[ns] = effort_command_from_msg(self.sub, msg)
        assert msg.header.frame_id == "", msg.header.frame_id  # a command names no frame

    def _on_status(self, msg):
        from biped_ros.conversions import command_kind_from_status

        ns, kind = command_kind_from_status(msg)
        self.statuses[ns] = kind

    def kind(self, stamp_ns: int, wait: float = 0.3) -> str:
        """The kind of the command stamped ``stamp_ns``: its status's (published just before it), else the
        control law's. Waits up to ``wait`` s for a status still in flight."""
        spin_until(self.executor, lambda: stamp_ns in self.statuses, wait)
        return self.statuses.get(stamp_ns, "control_law")

    def kinds(self) -> dict:
        """``{stamp: kind}`` of every command received so far (see :meth:`kind`)."""
        return {ns: self.statuses.get(ns, "control_law") for ns in self.commands}

    def messages(self, stance: Stance, q=None):
        """Sensor messages of one tick with a fixed, plausible state."""
        from biped_core.kinematics import ImuReading
        from biped_ros import conversions as conv
        from biped_ros import topics

        ns = self.tick_ns
        q = np.linspace(0.1, 0.3, self.sub.nq) if q is None else q
        dq = np.linspace(-1.0, 1.0, self.sub.nq)
        imu = ImuReading(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.1, 0.2, 0.3]), np.zeros(3))
        out = {
            topics.GAIT_PHASE.name: conv.phase_to_msg(PhaseMeasurement(0.05, 1.0, stance), stamp_ns=ns),
            topics.IMU_LEFT_THIGH.name: conv.imu_to_msg(imu, stamp_ns=ns, frame_id="left_thigh"),
            topics.IMU_RIGHT_THIGH.name: conv.imu_to_msg(imu, stamp_ns=ns, frame_id="right_thigh"),
        }
        js = topics.HUMAN_JOINT_STATES if self.sub is HUMAN else topics.PROSTHESIS_JOINT_STATES
        out[js.name] = conv.local_joint_state_to_msg(self.sub, q, dq, stamp_ns=ns)
        return {name: msg for name, msg in out.items() if name in self.pubs}

    def tick(self, stance: Stance, msgs=None, expect_answer: bool = True):
        """Publish one sensor tick; return the command answering it (None when none came)."""
        msgs = msgs or self.messages(stance)
        ns = self.tick_ns
        for name, msg in msgs.items():
            self.pubs[name].publish(msg)
        self.tick_ns += 1_000_000
        timeout = TIMEOUT if expect_answer else 0.5
        spin_until(self.executor, lambda: ns in self.commands, timeout)
        return self.commands.get(ns)

    def expected(self, gains, stance=Stance.RIGHT):
        """The command the controller built from ``gains`` gives on :meth:`messages` (computed offline)."""
        from biped_ros.controller_factory import make_controller

        node_msgs = self.messages(stance)
        meas = self.node.to_measurement(node_msgs)
        return make_controller(self.sub, gains, self.node.settings).command(meas)

    def set(self, **params):
        """Set parameters through the node's set_parameters service; return the results."""
        from rclpy.parameter import Parameter

        plist = [Parameter(k, value=v) for k, v in params.items()]
        fut = self.client.set_parameters(plist)
        assert spin_until(self.executor, fut.done, TIMEOUT)
        return fut.result().results

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.driver.destroy_node()


@pytest.fixture()
def human_rig(ros_context):
    from human_controller_node.node import HumanControllerNode

    rig = Rig(ros_context, HumanControllerNode)
    yield rig
    rig.close()


@pytest.fixture()
def prosthesis_rig(ros_context):
    from prosthesis_controller_node.node import ProsthesisControllerNode

    rig = Rig(ros_context, ProsthesisControllerNode)
    yield rig
    rig.close()


def test_gain_parameters_are_declared_typed_and_documented(human_rig, prosthesis_rig):
    from rcl_interfaces.msg import ParameterType

    from biped_core.gains import LocalGains

    for rig, gains in ((human_rig, initial_gains()[0]), (prosthesis_rig, initial_gains()[1])):
        names = LocalGains.parameter_names(rig.sub.name)
        for name in names:
            d = rig.node.describe_parameter(name)
            assert d.description and d.additional_constraints, name
            want = (ParameterType.PARAMETER_DOUBLE if name in ("k0", "k1", "impact_correction") else
                    ParameterType.PARAMETER_INTEGER if name == "output_degree" else ParameterType.PARAMETER_DOUBLE_ARRAY)
            assert d.type == want, name
        values = {n: rig.node.get_parameter(n).value for n in names}
        assert same(LocalGains.from_parameters(rig.sub.name, values), gains)
    assert not human_rig.node.has_parameter("right_stance.H_imu")


def test_valid_set_is_staged_and_applied_at_the_next_stance_change_not_before(human_rig):
    rig = human_rig
    old = rig.node.gains.active
    u0 = rig.tick(Stance.RIGHT)
    np.testing.assert_array_equal(u0, rig.expected(old))

    # Two separate requests: both staged, applied together at the impact.
    assert all(r.successful for r in rig.set(k0=1600.0))
    assert all(r.successful for r in rig.set(k1=80.0))
    new = old.with_changes(k0=1600.0, k1=80.0)
    assert rig.node.get_parameter("k0").value == 1600.0  # the parameter shows the staged value ...
    assert same(rig.node.gains.active, old) and same(rig.node.gains.staged, new)  # ... the controller runs the old one

    for _ in range(3):  # the rest of the stance phase: still the old gains
        np.testing.assert_array_equal(rig.tick(Stance.RIGHT), rig.expected(old))
    assert same(rig.node.gains.active, old)

    u_impact = rig.tick(Stance.LEFT)  # the first tick of the new stance phase uses the new gains
    assert same(rig.node.gains.active, new) and rig.node.gains.staged is None
    np.testing.assert_array_equal(u_impact, rig.expected(new, Stance.LEFT))
    assert not np.array_equal(rig.expected(new, Stance.LEFT), rig.expected(old, Stance.LEFT))
    t_applied, applied = rig.node.gains.applied_log[-1]
    assert same(applied, new) and t_applied == pytest.approx(4e-3)


REJECTIONS = [
    ("wrong shape", {"right_stance.H": [0.0] * 17}, "3x6"),
    ("NaN in a matrix", {"left_stance.H": [math.nan] + [0.0] * 17}, "non-finite"),
    ("NaN gain", {"k0": math.nan}, "out of range"),  # the descriptor's range, checked by rclpy
    ("validation hook", {"k1": 1500.0}, "too fast for the control period"),
    ("wrong type", {"k0": "stiff"}, "Wrong parameter type"),  # static typing, checked by rclpy
]


@pytest.mark.parametrize("what, params, reason", REJECTIONS, ids=[r[0] for r in REJECTIONS])
def test_invalid_sets_are_rejected_with_a_reason_and_change_nothing(human_rig, what, params, reason):
    rig = human_rig
    rig.tick(Stance.RIGHT)
    before = {n: rig.node.get_parameter(n).value for n in rig.node.gains.names}
    active = rig.node.gains.active
    results = rig.set(**params)
    assert len(results) == 1 and not results[0].successful
    assert results[0].reason, "a rejection must say why"
    assert reason in results[0].reason
    after = {n: rig.node.get_parameter(n).value for n in rig.node.gains.names}
    assert {n: list(np.atleast_1d(v)) for n, v in after.items()} == {n: list(np.atleast_1d(v)) for n, v in before.items()}
    assert rig.node.gains.staged is None
    u = rig.tick(Stance.LEFT)  # an impact: nothing to apply
    assert same(rig.node.gains.active, active)
    np.testing.assert_array_equal(u, rig.expected(active, Stance.LEFT))


def test_prosthesis_imu_matrix_shape_is_checked(prosthesis_rig):
    rig = prosthesis_rig
    (bad,) = rig.set(**{"right_stance.H_imu": [0.0] * 11})
    assert not bad.successful and "3x4" in bad.reason
    (good,) = rig.set(**{"right_stance.H_imu": [0.5] + [0.0] * 11})
    assert good.successful and rig.node.gains.staged.right_stance.H_imu[0, 0] == 0.5


def test_bad_sensor_messages_are_answered_with_the_safe_command(prosthesis_rig):
    """(More in test_faults.py.) Each bad tick is answered with joint damping on the last valid rates."""
    from biped_ros import topics

    rig = prosthesis_rig
    assert rig.tick(Stance.RIGHT) is not None
    safe = -rig.node.safe_damping * np.linspace(-1.0, 1.0, 3)  # the rates of Rig.messages
    bad = rig.messages(Stance.RIGHT)
    bad[topics.PROSTHESIS_JOINT_STATES.name].position[1] = math.nan
    np.testing.assert_array_equal(rig.tick(Stance.RIGHT, bad), safe)
    bad = rig.messages(Stance.RIGHT)
    bad[topics.PROSTHESIS_JOINT_STATES.name].name = ["left_knee", "left_hip_pitch", "left_hip_roll"]
    np.testing.assert_array_equal(rig.tick(Stance.RIGHT, bad), safe)
    bad = rig.messages(Stance.RIGHT)
    bad[topics.IMU_LEFT_THIGH.name].orientation.w = 3.0
    np.testing.assert_array_equal(rig.tick(Stance.RIGHT, bad), safe)
    assert rig.node.shell.rejected == 3 and rig.node.shell.safe_ticks == 3
    assert rig.tick(Stance.RIGHT) is not None and rig.kind(rig.tick_ns - 1_000_000) == "control_law"  # still alive, control law again


def _write_params(path, node, **params):
    import yaml

    path.write_text(yaml.safe_dump({f"/{node}": {"ros__parameters": params}}))
    return str(path)


def test_gains_load_from_a_parameter_file(ros_context, tmp_path):
    from biped_core.errors import ParameterError
    from human_controller_node.node import HumanControllerNode

    # [0 | I] plus small torso weights: a non-singular decoupling matrix, unlike the defaults
    H = np.hstack([np.arange(9, dtype=float).reshape(3, 3) / 100, np.eye(3)])
    f = _write_params(tmp_path / "g.yaml", "human_controller", k0=400.0, **{"right_stance.H": H.ravel().tolist()})
    node = HumanControllerNode(context=ros_context, cli_args=["--ros-args", "--params-file", f])
    try:
        assert node.gains.active.k0 == 400.0
        np.testing.assert_array_equal(node.gains.active.right_stance.H, H)
    finally:
        node.destroy_node()
    f = _write_params(tmp_path / "bad.yaml", "human_controller", **{"right_stance.H": [1.0, 2.0]})
    with pytest.raises(ParameterError, match="3x6"):
        HumanControllerNode(context=ros_context, cli_args=["--ros-args", "--params-file", f])


def test_shipped_initial_gains_file_equals_the_core_initial_gains():
    from pathlib import Path

    from biped_core.gains import LocalGains
    from biped_ros.set_gains import load_parameter_file
    from rclpy.parameter import Parameter

    path = Path(__file__).resolve().parents[2] / "ros2_ws" / "params" / "initial_gains.yaml"
    for node, gains in (("human_controller", initial_gains()[0]), ("prosthesis_controller", initial_gains()[1])):
        msgs = load_parameter_file(str(path), node)
        values = {name: Parameter.from_parameter_msg(m).value for name, m in msgs.items()}
        assert LocalGains.from_parameters(gains.subsystem, values).to_parameters() == gains.to_parameters()


def test_set_gains_command_reports_each_parameter(human_rig, tmp_path, ros_env):
    """``biped-set-gains`` against the running node: accepted / rejected with the reason / node not found."""
    rig = human_rig
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            rig.executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        ok = _write_params(tmp_path / "ok.yaml", "human_controller", k0=1000, k1=70.0)  # an int: sent as a double
        run = subprocess.run([sys.executable, "-m", "biped_ros.set_gains", "human_controller", ok], env=ros_env, capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        assert "accepted k0" in run.stdout and "accepted k1" in run.stdout

        bad = _write_params(tmp_path / "bad.yaml", "human_controller", k1=65.0, **{"left_stance.H": [0.0] * 5})
        run = subprocess.run([sys.executable, "-m", "biped_ros.set_gains", "human_controller", bad], env=ros_env, capture_output=True, text=True, timeout=60)
        assert run.returncode == 1
        assert "accepted k1" in run.stdout and "rejected left_stance.H: left_stance.H must be a 3x6 matrix" in run.stdout

        wild = tmp_path / "wild.yaml"
        wild.write_text("/**:\n  ros__parameters:\n    k0: 1000.0\n")
        run = subprocess.run(
            [sys.executable, "-m", "biped_ros.set_gains", "no_such_node", str(wild), "--timeout", "1"], env=ros_env, capture_output=True, text=True, timeout=60
        )
        assert run.returncode == 2 and "node 'no_such_node' not found" in run.stderr
    finally:
        stop.set()
        thread.join()
    assert rig.node.gains.staged.k0 == 1000.0 and rig.node.gains.staged.k1 == 65.0
