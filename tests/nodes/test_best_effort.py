"""Best-effort readers for realtime runs over lossy links: the controllers' sensor subscriptions and the
simulator's command subscriptions switch to BEST_EFFORT on request (reliable by default), and lockstep
refuses them (it waits for every message)."""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy

from biped_core.errors import ParameterError

pytestmark = pytest.mark.ros


def _reliabilities(subscriptions):
    return {s.topic_name: s.qos_profile.reliability for s in subscriptions}


@pytest.mark.parametrize("best_effort", [False, True])
def test_simulator_command_subscriptions(ros_context, best_effort):
    from biped_sim_node.node import BipedSimNode

    node = BipedSimNode(
        context=ros_context,
        parameter_overrides=[Parameter("mode", value="realtime"), Parameter("best_effort_commands", value=best_effort)],
    )
    try:
        want = ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE
        rel = _reliabilities(node._command_subs)
        assert set(rel) == {"/human/effort_command", "/prosthesis/effort_command"} and set(rel.values()) == {want}
        # its publishers stay reliable: a recorder still gets every message
        assert all(p.publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in node._pubs.values())
    finally:
        node.destroy_node()


def test_lockstep_refuses_best_effort_commands(ros_context):
    from biped_sim_node.node import BipedSimNode

    with pytest.raises(ParameterError, match="best_effort_commands needs mode realtime"):
        BipedSimNode(context=ros_context, parameter_overrides=[Parameter("best_effort_commands", value=True)])


@pytest.mark.parametrize("best_effort", [False, True])
def test_controller_sensor_subscriptions(ros_context, best_effort):
    from biped_core.layout import PROSTHESIS
    from biped_ros.controller_node import LocalControllerNode

    node = LocalControllerNode(
        PROSTHESIS, context=ros_context, parameter_overrides=[Parameter("best_effort_inputs", value=best_effort)]
    )
    try:
        want = ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE
        rel = _reliabilities(node._subscriptions_in)
        assert len(rel) == 4 and set(rel.values()) == {want}, rel
    finally:
        node.destroy_node()


def test_realtime_simulator_takes_a_future_stamped_command_as_the_answer_to_its_newest_tick(ros_context):
    """A command can only answer a tick that was published. One stamped later (a controller's stale-input
    command, extrapolated from the wall clock while the simulator ran slower) is the controller's current
    command, so it is applied, but as the answer to the newest tick: it must not shadow later answers."""
    import numpy as np

    from biped_core.layout import HUMAN
    from biped_ros.conversions import effort_command_to_msg
    from biped_sim_node.node import BipedSimNode

    node = BipedSimNode(context=ros_context, parameter_overrides=[Parameter("mode", value="realtime")])
    try:
        period = node.period_ns
        node._on_command(HUMAN, effort_command_to_msg(HUMAN, np.ones(3), stamp_ns=400 * period))
        assert node.scheduler.commands["human"][0] == 0 and np.array_equal(node.scheduler.commands["human"][1], np.ones(3))
        node.scheduler.tick = 1  # tick 1 published: its answer replaces the stale one
        node._on_command(HUMAN, effort_command_to_msg(HUMAN, np.full(3, 2.0), stamp_ns=period))
        assert node.scheduler.commands["human"][0] == period and np.array_equal(node.scheduler.commands["human"][1], np.full(3, 2.0))
        assert node.rejected == 0
    finally:
        node.destroy_node()
