"""(d) The lockstep simulator stops with a message naming the node that went silent (or never came)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from biped_core.layout import PROSTHESIS

from .conftest import wait_for_exit

pytestmark = pytest.mark.ros

EXIT_TIMEOUT = 3


def test_lockstep_timeout_names_the_controller_that_stops_answering(processes, ros_context):
    """A stand-in prosthesis controller answers the first ticks with zero torque, then goes silent."""
    from rclpy.executors import SingleThreadedExecutor

    from biped_ros.conversions import effort_command_to_msg
    from biped_ros.sync import StampSync
    from biped_ros.topics import HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE, command_topic, create_publisher, sensor_topics

    import rclpy

    answers = 5
    fake = rclpy.create_node(PROSTHESIS_NODE, context=ros_context)
    pub = create_publisher(fake, command_topic(PROSTHESIS))
    answered = []

    def on_tick(stamp_ns, _msgs):
        if len(answered) < answers:
            if not answered:  # a malformed command first: the simulator rejects it and keeps waiting
                pub.publish(effort_command_to_msg(PROSTHESIS, [0.0, np.nan, 0.0], stamp_ns=stamp_ns))
            pub.publish(effort_command_to_msg(PROSTHESIS, np.zeros(3), stamp_ns=stamp_ns))
            answered.append(stamp_ns)

    StampSync(fake, sensor_topics(PROSTHESIS_NODE), on_tick)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(fake)

    processes.start_node(HUMAN_NODE)
    sim = processes.start_node(SIM_NODE, "-p", "lockstep_timeout:=1.0", "-p", "startup_timeout:=30.0")
    deadline = time.monotonic() + 60
    while sim.returncode is None and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    fake.destroy_node()
    log = processes.log(SIM_NODE)
    assert sim.returncode == EXIT_TIMEOUT, log
    assert len(answered) == answers
    assert f"{PROSTHESIS_NODE} is silent" in log
    assert f"tick {answers}" in log and "still in the graph" in log
    assert f"({HUMAN_NODE} answered)" in log
    assert "run timeout" in log  # the summary is printed too
    assert "rejected a /prosthesis/effort_command message (1 so far): prosthesis effort command effort has non-finite entries at indices [1]" in log


def test_startup_timeout_names_the_missing_controller(processes, ros_context):
    """... and a missing ``wait_for_subscribers`` subscription (the tuner's, for ``--tune-after``)."""
    import rclpy

    from biped_ros.topics import HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE, TUNER_NODE

    processes.start_node(HUMAN_NODE)
    # the human controller is up before the simulator's 4 s start (on a loaded machine it can take longer)
    probe = rclpy.create_node("timeout_probe", context=ros_context)
    deadline = time.monotonic() + 60
    while HUMAN_NODE not in probe.get_node_names() and time.monotonic() < deadline:
        time.sleep(0.05)
    probe.destroy_node()
    sim = processes.start_node(SIM_NODE, "-p", "startup_timeout:=4.0", "-p", f"wait_for_subscribers:=['{TUNER_NODE}:/gait/phase']")
    assert wait_for_exit(sim, 60) == EXIT_TIMEOUT
    log = processes.log(SIM_NODE)
    assert f"{PROSTHESIS_NODE} (not in the graph): no subscription to /gait/phase" in log, log
    assert f"{TUNER_NODE} (not in the graph): no subscription to /gait/phase" in log, log
    assert f"publisher of /prosthesis/effort_command" in log
    assert f"{HUMAN_NODE} (" not in log.split("startup timeout")[1].split("\n")[0]  # the human is there


def test_simulator_rejects_bad_parameters_with_a_clear_message(processes):
    from biped_ros.topics import SIM_NODE

    sim = processes.start_node(SIM_NODE, "-p", "initial_state:=[0.0, 1.0]")
    assert wait_for_exit(sim, 60) == 2
    assert "initial_state = [0.0, 1.0] rad, rad/s must have 0 or 18 values, got 2" in processes.log(SIM_NODE)


def test_simulator_rejects_a_malformed_wait_for_subscribers_entry(processes):
    from biped_ros.topics import SIM_NODE

    sim = processes.start_node(SIM_NODE, "-p", "wait_for_subscribers:=['bmi_tuner']")
    assert wait_for_exit(sim, 60) == 2
    assert "wait_for_subscribers entry 'bmi_tuner' must be 'NODE:TOPIC'" in processes.log(SIM_NODE)
