"""A stall of one controller in the lockstep graph (what a loaded machine does to a process): the other
controller sees every input go silent for longer than its input_timeout, holds the safe command meanwhile
(its inputs stopped), and when the stream resumes answers the next tick with the law, not as a stale fault;
the walk is the offline sampled simulation's, as without the stall.

Before the pause rule of :mod:`biped_core.controller_shell` this failed only when one message of the
tick after the pause came more than FAULT_GRACE late (a loaded machine); the rule itself is pinned by the
shell's unit tests (tests/biped_core/test_controller_shell.py), this test is the graph's end-to-end check."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from biped_core.gains_io import load_gains_yaml

from .test_tuned_walk import TUNED, assert_walk_matches_offline, biped_run

pytestmark = pytest.mark.ros

#: s of wall time the human controller is stopped (SIGSTOP): longer than the default input_timeout 0.5 s.
STALL_S = 0.8


def _child_pid(parent: int, module: str) -> int | None:
    """PID of the child of ``parent`` whose command line runs ``module`` (None while it is not there)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and module.encode() in cmd:
            return int(entry.name)
    return None


@pytest.mark.slow  # a graph launch (~15 s)
def test_a_stalled_controller_does_not_fault_the_other_or_change_the_walk(ros_env, tmp_path, model):
    """SIGSTOP the human controller for STALL_S once the prosthesis has answered ticks, then SIGCONT: the
    prosthesis counts a stale event and holds the safe command during the pause (it cannot know why its
    inputs stopped), but answers every tick of the walk with the law (no safe tick), and the run equals the
    offline sampled simulation to TOL (the held command is not a tick's answer)."""
    state = {"stalled": False, "lockstep_since": None}
    logs = tmp_path / "logs"

    def during(proc):
        if state["stalled"]:
            return
        sim_log = logs / "biped_sim.log"
        if state["lockstep_since"] is None:
            if sim_log.is_file() and "running lockstep" in sim_log.read_text():
                state["lockstep_since"] = time.monotonic()
            return
        pid = _child_pid(proc.pid, "human_controller_node")
        if pid is None or time.monotonic() - state["lockstep_since"] < 0.5:
            return  # stall mid-walk: half a wall second into the lockstep (the walk takes several)
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(STALL_S)
        finally:
            os.kill(pid, signal.SIGCONT)
        state["stalled"] = True

    proc, s = biped_run(ros_env, tmp_path, during=during)
    assert state["stalled"], "the walk ended before the stall could be made: " + str(sorted(p.name for p in logs.iterdir()))
    stats = json.loads((logs / "prosthesis_controller.stats.json").read_text())
    assert stats["stale_events"] >= 1 and stats["stale_commands"] >= 1, stats  # the pause was seen, mid-run
    assert stats["safe_ticks"] == 0 and stats["rejected"] == 0, stats
    assert_walk_matches_offline(s, model, load_gains_yaml(TUNED), "tuned, with a 0.8 s stall of the human controller")
