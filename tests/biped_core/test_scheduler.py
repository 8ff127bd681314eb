"""The tick scheduler without ROS: fake clock, fake controllers answering through ``spin_once``."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from biped_core.scheduler import HANDSHAKE_REPUBLISH, LockstepTimeout, StartupTimeout, TickScheduler

PERIOD_NS = 1_000_000
NU = {"human": 3, "prosthesis": 3}
NODES = {"human": "human_controller", "prosthesis": "prosthesis_controller"}
TOPICS = {"human": "/human/effort_command", "prosthesis": "/prosthesis/effort_command"}


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Rig:
    """A scheduler whose ``step`` counts ticks and records the torques, and controllers that answer
    each published tick with (tick, tick, tick) after ``delay`` s of fake wall time."""

    def __init__(self, mode, ticks=5, answer=("human", "prosthesis"), **kw):
        self.clock = FakeClock()
        self.published, self.applied, self.inbox = [], [], []
        self.answer = answer
        self.ticks = ticks
        self.s = TickScheduler(mode, PERIOD_NS, NU, self.publish, self.step, node_of=NODES, topic_of=TOPICS,
                               clock=self.clock, present=lambda: {"human_controller"}, **kw)  # fmt: skip

    def publish(self, tick):
        self.published.append(tick)
        for sub in self.answer:
            self.inbox.append((sub, tick * PERIOD_NS, np.full(3, float(tick))))

    def step(self, torques):
        self.applied.append({k: v.copy() for k, v in torques.items()})
        return "completed" if len(self.applied) >= self.ticks else ""

    def spin_once(self, timeout):
        if self.inbox:
            sub, stamp, u = self.inbox.pop(0)
            self.s.on_command(sub, stamp, u)
        else:
            self.clock.t += timeout


def test_lockstep_runs_each_tick_on_the_commands_stamped_with_it():
    rig = Rig("lockstep", ticks=4)
    assert rig.s.run(rig.spin_once) == "completed"
    assert rig.published == [0, 1, 2, 3]  # tick 4 is not published: the run ended
    assert [a["human"][0] for a in rig.applied] == [0, 1, 2, 3]
    assert rig.s.tick == 4 and rig.s.tick_compute.count == 4


def test_lockstep_ignores_duplicates_and_stragglers():
    rig = Rig("lockstep", ticks=3)
    rig.s._publish_tick()
    rig.s.on_command("human", 0, np.zeros(3))
    rig.s.on_command("human", 5 * PERIOD_NS, np.ones(3))  # not the tick's stamp: ignored
    assert rig.applied == []
    rig.s.on_command("prosthesis", 0, np.zeros(3))
    assert len(rig.applied) == 1 and rig.s.tick == 1
    rig.s.on_command("human", 0, np.ones(3))  # a straggler of tick 0
    assert rig.s.commands["human"] is None


def test_lockstep_timeout_names_the_silent_controller():
    rig = Rig("lockstep", answer=("human",), lockstep_timeout=0.3)
    with pytest.raises(LockstepTimeout, match=r"prosthesis_controller is silent: no /prosthesis/effort_command stamped t = 0.0000 s \(tick 0\), no longer in the graph \(human_controller answered\)"):
        rig.s.run(rig.spin_once)
    assert rig.clock.t > 0.3 and rig.s.status == "timeout"


def test_realtime_paces_ticks_by_the_clock_and_reports_command_ages():
    """A tick is integrated right after it is published, on the newest command at hand: at tick 0 the
    handshake's answer to tick 0 itself (age 0), later the answer to the previous tick, which the
    controllers sent during the wait for the deadline (age one period, 1 ms of sim time)."""
    rig = Rig("realtime", ticks=6, real_time_factor=0.5)  # 2 ms of wall time per 1 ms tick
    assert rig.s.run(rig.spin_once) == "completed"
    assert rig.published[0] == 0 and rig.published[1:] == [1, 2, 3, 4, 5]
    assert rig.s.without_command == {"human": 0, "prosthesis": 0}
    ages = rig.s.command_age["human"].values
    np.testing.assert_array_equal(ages, [0.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    # the loop waited for each deadline: 6 ticks at 2 ms of wall time (the last one starts at 10 ms)
    assert rig.clock.t == pytest.approx(0.010, abs=1e-9)


def test_realtime_applies_the_newest_command_and_zero_before_the_first():
    rig = Rig("realtime", ticks=3)
    rig.s.commands = {"human": (0, np.ones(3)), "prosthesis": None}
    rig.s._realtime_tick(publish=False)
    assert rig.s.without_command == {"human": 0, "prosthesis": 1}
    assert np.array_equal(rig.applied[0]["prosthesis"], np.zeros(3))
    rig.inbox.clear()
    rig.s._realtime_tick(publish=False)  # tick 1 with tick 0's command: 1 ms old
    assert rig.s.command_age["human"].values[-1] == pytest.approx(1.0)


def test_realtime_future_stamp_answers_the_newest_tick():
    rig = Rig("realtime")
    assert rig.s.on_command("human", 400 * PERIOD_NS, np.ones(3)) is False
    assert rig.s.commands["human"][0] == 0 and rig.s.future_stamped == 1
    rig.s.tick = 1
    assert rig.s.on_command("human", PERIOD_NS, np.full(3, 2.0)) is True
    assert rig.s.commands["human"][0] == PERIOD_NS


def test_realtime_handshake_republishes_tick_zero_and_times_out_naming_the_silent_node():
    rig = Rig("realtime", answer=("human",), startup_timeout=1.0)
    with pytest.raises(StartupTimeout, match="no command for tick 0 from prosthesis_controller within 1 s"):
        rig.s.handshake(rig.spin_once)
    # republished every HANDSHAKE_REPUBLISH s of (fake) wall time while waiting
    assert rig.published.count(0) == pytest.approx(1.0 / HANDSHAKE_REPUBLISH, abs=1)


def test_bad_mode_is_rejected():
    with pytest.raises(ValueError, match="mode must be one of"):
        TickScheduler("fast", PERIOD_NS, NU, lambda t: None, lambda u: "", node_of=NODES, topic_of=TOPICS)


def test_scheduler_and_shell_do_not_import_rclpy():
    """The ROS-free modules load in a fresh interpreter without pulling in rclpy."""
    import subprocess

    code = "import sys, biped_core.scheduler, biped_core.controller_shell, biped_core.loop; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"
