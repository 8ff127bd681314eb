"""Phase-scheduled gains (output_degree D > 0) over ROS: declared, loaded from a parameter file, set
atomically with their matrices, staged and applied at the next impact; a lone degree change is rejected
with a reason that says how to do it; ``biped-set-gains`` sends a degree-changing file atomically."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading

import numpy as np
import pytest

from biped_core.gains import elevate_xi, gains_from_xi, initial_gains, xi_from_gains
from biped_core.layout import Stance

from .conftest import spin_until
from .test_parameters import TIMEOUT, human_rig, same  # noqa: F401 - human_rig is a fixture

pytestmark = pytest.mark.ros


def degree_3_gains(seed=3):
    """Both controllers' gains at degree 3: xi0 elevated, every coefficient perturbed (non-singular D)."""
    xi = elevate_xi(xi_from_gains(*initial_gains()), 3)
    return gains_from_xi(xi + 0.05 * np.random.default_rng(seed).standard_normal(xi.size))


def test_output_degree_is_declared_as_an_integer_with_a_range(human_rig):
    from rcl_interfaces.msg import ParameterType

    d = human_rig.node.describe_parameter("output_degree")
    assert d.type == ParameterType.PARAMETER_INTEGER and d.integer_range[0].from_value == 0
    assert "atomic" in d.additional_constraints and human_rig.node.get_parameter("output_degree").value == 0


def test_degree_3_set_atomically_is_applied_at_the_impact(human_rig):
    from rclpy.parameter import Parameter

    rig = human_rig
    old = rig.node.gains.active
    rig.tick(Stance.RIGHT)
    (alone,) = rig.set(output_degree=3)  # the matrices still have 18 entries: rejected, and says how
    assert not alone.successful
    assert "output_degree + 1 = 4" in alone.reason and "atomic" in alone.reason
    assert rig.node.gains.staged is None

    new = degree_3_gains()[0]
    params = [Parameter(k, value=v) for k, v in new.to_parameters().items()]
    fut = rig.client.set_parameters_atomically(params)
    assert spin_until(rig.executor, fut.done, TIMEOUT)
    assert fut.result().result.successful, fut.result().result.reason
    assert same(rig.node.gains.staged, new) and rig.node.get_parameter("output_degree").value == 3

    np.testing.assert_array_equal(rig.tick(Stance.RIGHT), rig.expected(old))  # not before the impact
    u = rig.tick(Stance.LEFT)
    assert same(rig.node.gains.active, new) and rig.node.gains.active.output_degree == 3
    np.testing.assert_array_equal(u, rig.expected(new, Stance.LEFT))
    assert not np.array_equal(rig.expected(new, Stance.LEFT), rig.expected(old, Stance.LEFT))


def test_degree_3_gains_load_from_a_parameter_file(ros_context, tmp_path):
    from biped_core.gains_io import write_gains_yaml
    from human_controller_node.node import HumanControllerNode

    hum, pro = degree_3_gains()
    f = write_gains_yaml(tmp_path / "d3.yaml", hum, pro)
    node = HumanControllerNode(context=ros_context, cli_args=["--ros-args", "--params-file", str(f)])
    try:
        assert same(node.gains.active, hum) and node.gains.active.right_stance.H.shape == (4, 3, 6)
    finally:
        node.destroy_node()


@contextlib.contextmanager
def serving(rig):
    """Spin the rig's executor in a thread while a child process talks to the node."""
    stop = threading.Event()
    thread = threading.Thread(target=lambda: [rig.executor.spin_once(timeout_sec=0.02) for _ in iter(stop.is_set, True)], daemon=True)
    thread.start()
    yield
    stop.set()
    thread.join()


def test_set_gains_sends_a_degree_change_atomically(human_rig, tmp_path, ros_env):
    from biped_core.gains_io import write_gains_yaml

    hum, pro = degree_3_gains()
    f = write_gains_yaml(tmp_path / "d3.yaml", hum, pro)
    with serving(human_rig):
        run = subprocess.run([sys.executable, "-m", "biped_ros.set_gains", "human_controller", str(f)], env=ros_env,
                             capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "accepted output_degree" in run.stdout and "accepted right_stance.H" in run.stdout
    assert same(human_rig.node.gains.staged, hum)
