"""Fixtures of the bag tests: unique ROS domains, an rclpy context per test, recorder subprocesses."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.domains import fresh_domain

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture()
def domain_id() -> int:
    """A ROS domain of its own for this test (the recorder and the test's nodes meet there)."""
    return fresh_domain()


def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


class RosHarness:
    """rclpy context of the test process in one domain, with a background executor for its nodes."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.domain = domain
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list = []
        self._running = True
        self._thread = threading.Thread(target=self._spin, name="test-executor", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self._running and self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass

    def node(self, name: str, **kwargs):
        from rclpy.node import Node

        node = Node(name, context=self.context, **kwargs)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def close(self) -> None:
        import rclpy

        self._running = False
        self._thread.join(5)
        self.executor.shutdown(timeout_sec=1)
        for n in self.nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture()
def ros(domain_id):
    h = RosHarness(domain_id)
    try:
        yield h
    finally:
        h.close()


class ChildProcess:
    """A ``python -m ...`` child in a domain; stderr collected line by line; killed at teardown."""

    def __init__(self, args: list[str], domain: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, *args], env=ros_env(domain), cwd=REPO,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.lines: list[str] = []
        self.stdout = ""
        self._out: list[str] = []
        # one reader per pipe (communicate() would read stderr too, racing this reader for its lines)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._out_reader = threading.Thread(target=self._read_stdout, daemon=True)
        self._out_reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._out.append(line)

    @property
    def stderr(self) -> str:
        return "\n".join(self.lines)

    def wait_for_line(self, pattern: str, timeout: float = 20.0) -> str:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if rx.search(line):
                    return line
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r} within {timeout} s; stderr:\n{self.stderr}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        self.proc.wait(timeout)  # both pipes are drained by the readers, so the child cannot block on them
        self._reader.join(5)
        self._out_reader.join(5)
        self.stdout = "".join(self._out)
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        self._reader.join(5)
        self._out_reader.join(5)


@pytest.fixture()
def spawn(domain_id):
    """``spawn(args, domain=None)`` starts a child process; all are killed at teardown."""
    children: list[ChildProcess] = []

    def start(args: list[str], domain: int | None = None) -> ChildProcess:
        c = ChildProcess(args, domain_id if domain is None else domain)
        children.append(c)
        return c

    yield start
    for c in children:
        c.kill()


def wait_until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def publish_at_rate(publishers_and_msgs, rate: float, duration: float, stamp=None) -> int:
    """Publish every (publisher, message) pair at ``rate`` Hz for ``duration`` s; returns ticks.

    ``stamp(msg, k)`` may write the tick index into each message before it is published.
    """
    n = int(round(rate * duration))
    t0 = time.perf_counter()
    for k in range(n):
        dt = t0 + k / rate - time.perf_counter()
        if dt > 0:
            time.sleep(dt)
        for pub, msg in publishers_and_msgs:
            if stamp is not None:
                stamp(msg, k)
            pub.publish(msg)
    return n
