"""The three node processes in lockstep: the information structure read from the ROS graph, and a run
that reproduces the offline loop bit for bit.

One graph is started for the module (simulator, human and prosthesis controller as processes, plus an
in-test probe node that the simulator waits for, so the probe hears tick 0).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest

from tests.domains import fresh_domain

from biped_core.layout import ALLOWED_SUBSCRIPTIONS, NQ, Stance
from biped_core.simulate import simulate_sampled

from .offline import default_controllers, offline_lockstep, sampled_controller

pytestmark = pytest.mark.ros

PROBE = "lockstep_probe"
STEPS = 1  # the initial gains (xi0) with -2 deg/s on every rate walk one step and fall in the second
PERTURB_DEG_S = -2.0
#: Tolerance of the ROS run against the offline loops. The conversions are bit exact and the same
#: core calls run in the same order, so the actual difference is 0; 1e-9 is the requirement.
TOL = 1e-9

#: Topics rclpy itself publishes on every node (not part of the node's code).
RCLPY_PUBLISHED = {"/rosout", "/parameter_events"}


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from biped_ros.conversions import state_from_msg
    from biped_ros.launcher import ProcessGroup
    from biped_ros.run_walking import NODE_MODULES
    from biped_ros.stamps import ns_from_stamp
    from biped_ros.summary import RunSummary
    from biped_ros.topics import BIPED_STATE, GRAPH_PUBLISHED, HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE, message_class
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    tmp = tmp_path_factory.mktemp("lockstep")
    dom = fresh_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=dom)
    probe = rclpy.create_node(PROBE, context=ctx)
    samples = {}

    def on_state(msg):
        samples[ns_from_stamp(msg.header.stamp)] = state_from_msg(msg)

    # The simulator waits until the probe hears every topic of the graph. A deep history, so that the
    # probe (a slower reader than the controllers: 10 topics, one executor) loses nothing.
    deep = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE)
    for t in GRAPH_PUBLISHED:
        probe.create_subscription(message_class(t.msg_type), t.name, on_state if t.name == BIPED_STATE.name else (lambda _m: None), deep)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)

    summary_file = tmp / "summary.json"
    group = ProcessGroup(env, grace=3.0)
    for name in (HUMAN_NODE, PROSTHESIS_NODE):
        group.start(name, [sys.executable, "-m", NODE_MODULES[name]], log_path=str(tmp / f"{name}.log"))
    sim = group.start(
        SIM_NODE,
        [
            sys.executable, "-m", NODE_MODULES[SIM_NODE], "--ros-args",
            "-p", f"steps:={STEPS}",
            "-p", f"perturb_deg_s:=[{PERTURB_DEG_S}]",
            "-p", f"summary_file:={summary_file}",
            "-p", f"wait_for_nodes:=['{PROBE}']",
            "-p", "startup_timeout:=30.0",
        ],
        log_path=str(tmp / "sim.log"),
    )  # fmt: skip
    deadline = time.monotonic() + 90
    while sim.returncode is None and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    sim_log = (tmp / "sim.log").read_text()
    assert sim.returncode == 0, f"simulator exited with {sim.returncode}:\n{sim_log}"
    # drain what is still in the probe's reader history: every tick's /biped/state (ticks + 1 samples,
    # the last one unanswered), then 0.2 s more for anything else; a loaded machine can take seconds
    ticks = RunSummary.read(str(summary_file)).ticks
    t_end = time.monotonic() + 20.0
    while len(samples) < ticks + 1 and time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.01)
    t_end = time.monotonic() + 0.2
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.01)
    yield {"samples": samples, "summary": RunSummary.read(str(summary_file)), "probe": probe, "executor": executor, "sim_log": sim_log}
    group.stop_all()
    probe.destroy_node()
    rclpy.try_shutdown(context=ctx)


def test_controller_subscriptions_read_from_the_graph_are_exactly_the_allowed_ones(lockstep_run):
    """(a) The paper's information structure, as the ROS graph sees it.

    rclpy adds no subscription of its own to a node (``/parameter_events`` is only published, ``/clock``
    is subscribed only with ``use_sim_time``, which the controllers do not use), so nothing is
    filtered out of the subscription lists. Publishers: rclpy adds ``/rosout`` and ``/parameter_events``.
    """
    from biped_ros.graph import subscriptions_of_node
    from biped_ros.topics import COMMAND_STATUS_TOPIC, COMMAND_TOPIC, NODE_OF_SUBSYSTEM

    from biped_ros.topics import DIAGNOSTICS

    from .conftest import spin_until

    probe, executor = lockstep_run["probe"], lockstep_run["executor"]
    for node_name, allowed in ALLOWED_SUBSCRIPTIONS.items():
        # the graph cache of the probe can briefly miss a node (discovery traffic after the simulator left)
        spin_until(executor, lambda: subscriptions_of_node(probe, node_name) == set(allowed), 5.0)
        subs = subscriptions_of_node(probe, node_name)
        assert subs == set(allowed), f"{node_name} subscribes to {sorted(subs)}, allowed: {sorted(allowed)}"
    for sub_name, t in COMMAND_TOPIC.items():
        pubs = {name for name, _ in probe.get_publisher_names_and_types_by_node(NODE_OF_SUBSYSTEM[sub_name], "/")}
        assert pubs - RCLPY_PUBLISHED == {t.name, COMMAND_STATUS_TOPIC[sub_name].name, DIAGNOSTICS.name}
    executor.spin_once(timeout_sec=0.0)


def test_lockstep_run_reproduces_the_offline_loop_sample_by_sample(lockstep_run, model):
    """(b) /biped/state of every tick equals the offline sense -> measurement -> command -> advance loop."""
    s = lockstep_run["summary"]
    assert s.status == "completed" and s.steps_walked == STEPS, lockstep_run["sim_log"]
    x0 = s.start_state
    # the summary's start state is the one the simulator published at tick 0 (x* plus the perturbation)
    np.testing.assert_array_equal(lockstep_run["samples"][0][0], x0)
    ref0 = np.asarray(s.initial_state).copy()
    ref0[NQ:] += np.deg2rad(PERTURB_DEG_S)
    np.testing.assert_array_equal(x0, ref0)
    xs, impacts, reason = offline_lockstep(model, x0, Stance.RIGHT, *default_controllers(), steps=STEPS)
    assert reason == ""
    n = len(xs)
    assert s.ticks == n
    samples = lockstep_run["samples"]
    period = 1_000_000
    assert sorted(samples) == [k * period for k in range(n + 1)], "missing or extra /biped/state samples"
    ros = np.array([samples[k * period][0] for k in range(n)])
    err = np.abs(ros - xs).max()
    print(f"max |x_ros - x_offline| = {err:.3g}")
    assert err <= TOL, f"max |x_ros - x_offline| = {err:.3g}"
    assert all(samples[k * period][1] is Stance.RIGHT for k in range(n))  # one step: all right stance
    np.testing.assert_allclose(s.impact_states, [r.x_plus for r in impacts], rtol=0, atol=TOL)


def test_lockstep_impact_states_match_simulate_sampled(lockstep_run, model):
    """The requirement on the simulator: the post-impact states equal the core's simulate_sampled with
    the same sampled controllers to 1e-9."""
    s = lockstep_run["summary"]
    ref = simulate_sampled(model, s.start_state, sampled_controller(model, *default_controllers()), STEPS, dt=s.control_period)
    assert ref.n_steps == s.steps_walked == STEPS
    np.testing.assert_allclose(s.impact_states, ref.impact_states, rtol=0, atol=TOL)
    assert s.final_deviation is not None and np.isfinite(s.final_deviation)
