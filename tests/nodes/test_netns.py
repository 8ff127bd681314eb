"""The launcher's network-namespace hook: ``ip netns exec NS argv`` for one child, the ``--netns``
flag of biped-run (parsing, errors before anything starts), and -- where we are root and ``ip netns``
works -- a real child in a fresh namespace that is stopped like any other."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.domains import fresh_domain

from biped_ros.launcher import ProcessGroup, netns_argv
from biped_ros.run_walking import NETNS_ENV, netns_assignments

REPO = Path(__file__).resolve().parents[2]


def _can_make_netns() -> bool:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    name = f"biped_probe_{os.getpid()}"
    ok = subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode == 0
    if ok:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return ok


@pytest.fixture()
def netns():
    if not _can_make_netns():
        pytest.skip("needs root and a working `ip netns add`")
    name = f"biped_test_{os.getpid()}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    try:
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def test_netns_argv():
    assert netns_argv(None, ["python", "-m", "x"]) == ["python", "-m", "x"]
    for bad in ("", "no_such_namespace_biped", "../etc"):
        with pytest.raises(ValueError, match="no network namespace"):
            netns_argv(bad, ["true"])


@pytest.mark.parametrize(
    "spec, message",
    [
        ("prosthesis_controller", "expected NODE=NAMESPACE"),
        ("=ns", "expected NODE=NAMESPACE"),
        ("prosthesis_controller=", "expected NODE=NAMESPACE"),
        ("hip_controller=ns", "unknown node 'hip_controller'"),
        ("prosthesis_controller=no_such_namespace_biped", "no network namespace"),
    ],
)
def test_netns_flag_errors(spec, message):
    with pytest.raises(ValueError, match=message):
        netns_assignments([spec])


def test_netns_flag_fails_before_starting_anything():
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()))
    run = subprocess.run([sys.executable, "-m", "biped_ros.run_walking", "--no-bag", "--netns", "prosthesis_controller=no_such_namespace_biped"],
                         env=env, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert run.returncode == 2 and "no network namespace 'no_such_namespace_biped'" in run.stderr
    assert "started" not in run.stdout


def test_netns_env_crosses_the_link():
    assert NETNS_ENV == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}


def test_a_child_runs_in_the_namespace_and_stops_like_any_other(netns, tmp_path):
    assert netns_assignments([f"prosthesis_controller={netns}"]) == {"prosthesis_controller": netns}
    with pytest.raises(ValueError, match="given twice"):
        netns_assignments([f"prosthesis_controller={netns}", f"prosthesis_controller={netns}"])
    log = tmp_path / "child.log"
    # SIGINT handler set explicitly: a child of a shell's background job inherits SIGINT ignored
    code = ("import os, signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "print(os.readlink('/proc/self/ns/net'), flush=True); time.sleep(60)")
    with ProcessGroup(grace=2.0) as group:
        child = group.start("probe", [sys.executable, "-c", code], log_path=str(log), netns=netns)
        deadline = time.monotonic() + 10
        while not log.read_text().strip() and time.monotonic() < deadline:
            time.sleep(0.05)
        inside = log.read_text().split()[0]
        assert inside != os.readlink("/proc/self/ns/net")  # another network namespace
        assert inside == os.readlink(f"/proc/{child.pid}/ns/net")
        # `ip netns exec` exec'd the command in place: the child's pid is the Python process itself
        assert Path(f"/proc/{child.pid}/cmdline").read_bytes().split(b"\0")[0] == sys.executable.encode()
        t0 = time.monotonic()
        code_ = group.stop(child)
        assert code_ != 0 and time.monotonic() - t0 < 2.0  # SIGINT was enough
