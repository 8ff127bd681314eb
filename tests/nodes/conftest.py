"""Fixtures of the node tests: a private ROS domain per test, in-process rclpy contexts, child processes.

Every test draws its own ROS_DOMAIN_ID (and hands it to the processes it starts), with localhost-only
discovery, so tests never hear each other or another run on the machine.
"""

from __future__ import annotations

import os
import sys
import time

import pytest

from tests.domains import fresh_domain



@pytest.fixture()
def domain_id() -> int:
    return fresh_domain()


@pytest.fixture()
def ros_env(domain_id, tmp_path) -> dict:
    """Environment for child processes of this test (runs of ``biped-run`` record into ``tmp_path/bags``)."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env["BIPED_BAG_ROOT"] = str(tmp_path / "bags")
    return env


@pytest.fixture()
def ros_context(domain_id):
    """An initialised rclpy context on this test's domain (shut down afterwards)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture()
def processes(ros_env, tmp_path):
    """A :class:`biped_ros.launcher.ProcessGroup` on this test's domain; every child is stopped at teardown.

    ``processes.start_node(name, *ros_args)`` starts a node module with its output in ``tmp_path/NAME.log``.
    """
    from biped_ros.launcher import ProcessGroup
    from biped_ros.run_walking import NODE_MODULES

    group = ProcessGroup(ros_env, grace=3.0)

    def start_node(name, *ros_args):
        argv = [sys.executable, "-m", NODE_MODULES[name]]
        if ros_args:
            argv += ["--ros-args", *ros_args]
        return group.start(name, argv, log_path=str(tmp_path / f"{name}.log"))

    def log(name) -> str:
        path = tmp_path / f"{name}.log"
        return path.read_text() if path.exists() else ""

    group.start_node = start_node
    group.log = log
    yield group
    group.stop_all()


def spin_until(executor, predicate, timeout: float, poll: float = 0.02) -> bool:
    """Spin ``executor`` until ``predicate()`` or ``timeout`` s; return ``predicate()``."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=poll)
    return True


def wait_for_exit(child, timeout: float):
    """Wait for a :class:`biped_ros.launcher.Child`; return its exit code (None on timeout)."""
    import subprocess

    try:
        return child.process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
