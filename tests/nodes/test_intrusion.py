"""Nobody else commands the prosthesis: a rogue process on the domain (zero-torque commands stamped like
each tick, a rogue left-thigh IMU with a 20 deg roll) changes nothing in the walk, and is reported by
name in the run summary, the controller's stats and on /diagnostics; ``gains_locked`` refuses gains."""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
import pytest

from tests.domains import fresh_domain

from biped_core.layout import Stance

from .conftest import spin_until
from .offline import default_controllers, offline_lockstep
from .rogue import COMMANDER, IMU_NODE

pytestmark = pytest.mark.ros

STEPS = 1  # the initial gains with -2 deg/s on every rate walk one step (see test_lockstep)
PERTURB_DEG_S = -2.0
#: The ROS run against the offline loop: the same calls in the same order, so 0 in fact; 1e-9 required.
TOL = 1e-9


def _walk_with_a_rogue(tmp_path, mode: str, extra=()):
    """Start the rogue, then the graph (the simulator waits until the rogue and the probe hear /gait/phase:
    the probe's endpoints then are in the simulator's graph, so its /diagnostics reader is matched
    before the first ERROR, which a reader matched later never gets), with a probe on /diagnostics; return the summary, the prosthesis stats and the diagnostic statuses."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from biped_ros import graph
    from biped_ros.diagnostics import level_name, status_values
    from biped_ros.launcher import ProcessGroup
    from biped_ros.run_walking import NODE_MODULES
    from biped_ros.summary import RunSummary
    from biped_ros.topics import DIAGNOSTICS, GAIT_PHASE, HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE, message_class

    dom = fresh_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=dom)
    probe = rclpy.create_node("intrusion_probe", context=ctx)
    statuses = []
    probe.create_subscription(
        message_class(DIAGNOSTICS.msg_type), DIAGNOSTICS.name,
        lambda m: statuses.extend((s.name, level_name(s.level), s.message, status_values(s)) for s in m.status),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
    )  # fmt: skip
    probe.create_subscription(message_class(GAIT_PHASE.msg_type), GAIT_PHASE.name, lambda _m: None, 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)
    group = ProcessGroup(env, grace=3.0)
    try:
        group.start("rogue", [sys.executable, "-m", "tests.nodes.rogue", "commands", "imu"], log_path=str(tmp_path / "rogue.log"))
        assert spin_until(executor, lambda: {COMMANDER, IMU_NODE} <= graph.node_names(probe), 60), "the rogue did not start"
        stats = tmp_path / "prosthesis.json"
        group.start(HUMAN_NODE, [sys.executable, "-m", NODE_MODULES[HUMAN_NODE]], log_path=str(tmp_path / "human.log"))
        group.start(PROSTHESIS_NODE, [sys.executable, "-m", NODE_MODULES[PROSTHESIS_NODE], "--ros-args", "-p", f"stats_file:={stats}"],
                    log_path=str(tmp_path / "prosthesis.log"))  # fmt: skip
        summary_file = tmp_path / "summary.json"
        sim = group.start(
            SIM_NODE,
            [sys.executable, "-m", NODE_MODULES[SIM_NODE], "--ros-args", "-p", f"mode:={mode}", "-p", f"steps:={STEPS}",
             "-p", f"perturb_deg_s:=[{PERTURB_DEG_S}]", "-p", f"summary_file:={summary_file}", "-p", "startup_timeout:=90.0",
             "-p", f"wait_for_subscribers:=['{COMMANDER}:/gait/phase', '{IMU_NODE}:/gait/phase', 'intrusion_probe:{GAIT_PHASE.name}']",
             *extra],
            log_path=str(tmp_path / "sim.log"),
        )  # fmt: skip
        deadline = time.monotonic() + 240
        while sim.returncode is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        spin_until(executor, lambda: False, 0.5)
        sim_log = (tmp_path / "sim.log").read_text()
        assert sim.returncode == 0, f"simulator exited with {sim.returncode}:\n{sim_log}"
        group.stop_all()  # the controllers write their stats at exit
        assert stats.exists(), (tmp_path / "prosthesis.log").read_text()
        return RunSummary.read(str(summary_file)), json.loads(stats.read_text()), statuses, sim_log
    finally:
        group.stop_all()
        probe.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _assert_reported(summary, prosthesis_stats, statuses):
    cmd = summary.intrusions["/prosthesis/effort_command"]
    assert cmd["pinned"] == ["prosthesis_controller"] and COMMANDER in cmd["foreign_publishers"]
    assert cmd["dropped"].get(COMMANDER, 0) > 0, cmd  # the rogue did answer ticks: all of it was dropped
    imu = prosthesis_stats["intrusions"]["/imu/left_thigh"]
    # the rogue, on the domain first, stood in until the simulator appeared (it sends only after tick 0)
    assert imu["pinned"][-1] == "biped_sim" and imu["dropped"].get(IMU_NODE, 0) > 0, imu
    assert "INTRUSION on /prosthesis/effort_command" in summary.format()
    sim_status = [s for s in statuses if s[0] == "biped_sim: publisher pinning"]
    pro_status = [s for s in statuses if s[0] == "prosthesis_controller: publisher pinning"]
    assert sim_status and all(s[1] == "ERROR" for s in sim_status)
    assert any(COMMANDER in s[2] and "/prosthesis/effort_command" in s[2] for s in sim_status), sim_status
    assert any(IMU_NODE in s[2] and "/imu/left_thigh" in s[2] for s in pro_status), pro_status


def test_lockstep_walk_with_a_rogue_equals_the_offline_loop_and_reports_it(tmp_path, model):
    summary, stats, statuses, log = _walk_with_a_rogue(tmp_path, "lockstep")
    assert summary.status == "completed" and summary.steps_walked == STEPS, log
    xs, impacts, reason = offline_lockstep(model, summary.start_state, Stance.RIGHT, *default_controllers(), steps=STEPS)
    assert reason == "" and summary.ticks == len(xs)
    err = np.abs(summary.impact_states - np.array([r.x_plus for r in impacts])).max()
    print(f"max |x+_ros - x+_offline| with the rogue = {err:.3g}")
    assert err <= TOL
    _assert_reported(summary, stats, statuses)
    assert stats["safe_ticks"] == 0 and stats["rejected"] == 0  # the rogue IMU never reached the control law


def test_realtime_walk_with_a_rogue_completes_and_reports_it(tmp_path):
    # paced at 0.1 (10 ms of wall time per tick): at 0.5 a loaded machine (two test workers, each with a
    # graph) let commands age to 100 ms and the walk fell, which is lateness, not the rogue
    summary, stats, statuses, log = _walk_with_a_rogue(tmp_path, "realtime", ("-p", "real_time_factor:=0.1"))
    assert summary.status == "completed" and summary.steps_walked == STEPS, log
    _assert_reported(summary, stats, statuses)


def test_gains_locked_rejects_a_valid_gain_set_with_its_reason(ros_context):
    from rclpy.parameter import Parameter

    from biped_core.gains import DEFAULT_K0
    from biped_ros.controller_node import LOCKED_REASON
    from human_controller_node.node import HumanControllerNode

    locked = HumanControllerNode(context=ros_context, parameter_overrides=[Parameter("gains_locked", value=True)])
    free = HumanControllerNode(context=ros_context, cli_args=["--ros-args", "-r", "__node:=human_controller_free"])
    try:
        valid = [Parameter("k0", value=1600.0)]  # inside the bounds (test_parameters stages the same set)
        assert free.set_parameters(valid)[0].successful  # the same set is valid ...
        result = locked.set_parameters(valid)[0]
        assert not result.successful and result.reason == LOCKED_REASON  # ... but refused with gains_locked
        assert locked.get_parameter("k0").value == DEFAULT_K0 and locked.gains.staged is None
        assert locked.describe_parameter("gains_locked").read_only
    finally:
        locked.destroy_node()
        free.destroy_node()
