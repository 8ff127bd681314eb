"""(e) The launcher: stops every child on SIGINT / SIGTERM and when a child dies, and the bag of the run
is finalized (or recovered) every time; a controller killed mid-run; a full short run through
``ros2_ws/run_walking.sh``; bad flags fail clearly before anything starts.

Runs record by default; ``ros_env`` points ``BIPED_BAG_ROOT`` at the test's temporary directory."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
NODES = ("recorder", "human_controller", "prosthesis_controller", "biped_sim")


def alive(pid: int) -> bool:
    """Whether ``pid`` is a running (not zombie) process."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def bag_line(out: str) -> str:
    lines = [line for line in out.splitlines() if line.startswith("biped-run: bag:")]
    assert len(lines) == 1, out
    return lines[0]


def the_bag(env):
    """The one bag directory written under ``BIPED_BAG_ROOT``, opened."""
    from biped_bag.bag import open_bag

    dirs = list(Path(env["BIPED_BAG_ROOT"]).iterdir())
    assert len(dirs) == 1, dirs
    assert re.fullmatch(r"\d{8}T\d{6}Z", dirs[0].name), dirs[0].name  # UTC time
    return open_bag(dirs[0])


def wait_in_graph(context, names, timeout: float = 60.0) -> set:
    """Wait until every node of ``names`` is in the ROS graph of ``context``'s domain; the names seen."""
    import rclpy

    probe = rclpy.create_node("launcher_probe", context=context)
    try:
        deadline = time.monotonic() + timeout
        seen: set = set()
        while time.monotonic() < deadline:
            seen = set(probe.get_node_names())
            if set(names) <= seen:
                break
            time.sleep(0.05)
        return seen
    finally:
        probe.destroy_node()


def start_launcher(env, context, *args, hold=True):
    """Start ``biped-run`` -- with the simulator held at startup (it waits for a node that never comes)
    unless ``hold`` is false -- and return (process, {node: pid}) once every node process runs and (held)
    every node is in the graph."""
    held = ["--wait-for", "nobody_comes"] if hold else []
    proc = subprocess.Popen(
        [sys.executable, "-m", "biped_ros.run_walking", *held, "--startup-timeout", "120", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    pids = {}
    deadline = time.monotonic() + 30
    while len(pids) < len(NODES) and time.monotonic() < deadline:
        line = proc.stdout.readline()
        m = re.match(r"biped-run: started (\w+) \(pid (\d+)\)", line)
        if m:
            pids[m.group(1)] = int(m.group(2))
    assert set(pids) == set(NODES), f"launcher did not start every node: {pids}"
    if hold:  # up: imported, built and discovered (unheld, the run may already be over)
        seen = wait_in_graph(context, NODES)
        assert set(NODES) <= seen, f"not every node joined the graph within 60 s: {sorted(seen)}"
    assert all(alive(p) for p in pids.values())
    return proc, pids


def finish(proc, timeout=30):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_launcher_stops_every_child_on_a_signal(ros_env, ros_context, sig):
    proc, pids = start_launcher(ros_env, ros_context)
    proc.send_signal(sig)
    code, out, err = finish(proc)
    assert code == 128 + sig, (out, err)
    assert f"{signal.Signals(sig).name} received; stopping every process" in err
    assert not any(alive(p) for p in pids.values()), {n: alive(p) for n, p in pids.items()}
    assert "finalized by the recorder" in bag_line(out)
    bag = the_bag(ros_env)  # the recorder got SIGINT last and finalized the bag
    assert str(bag.path) in bag_line(out)
    assert {t.name for t in bag.info.topics} >= {"/recorder/parameters", "/rosout"}


def test_launcher_notices_a_dead_child_and_stops_the_others(ros_env, ros_context):
    proc, pids = start_launcher(ros_env, ros_context)
    os.kill(pids["prosthesis_controller"], signal.SIGKILL)
    code, out, err = finish(proc)
    assert code == 2, (out, err)
    assert f"prosthesis_controller (pid {pids['prosthesis_controller']}) exited early (killed by SIGKILL)" in err
    assert "run aborted: prosthesis_controller died (killed by SIGKILL)" in err
    assert not any(alive(p) for p in pids.values())
    assert "finalized by the recorder" in bag_line(out)
    the_bag(ros_env).summary()


def test_a_killed_recorder_stops_the_run_and_its_bag_is_recovered(ros_env, ros_context):
    proc, pids = start_launcher(ros_env, ros_context)
    time.sleep(1.0)  # let it write a chunk (flush period 0.5 s)
    os.kill(pids["recorder"], signal.SIGKILL)
    code, out, err = finish(proc)
    assert code == 2 and "recorder" in err and "exited early (killed by SIGKILL)" in err, (out, err)
    assert "recovered by biped-run (the recorder killed by SIGKILL)" in bag_line(out)
    assert not any(alive(p) for p in pids.values())
    the_bag(ros_env).summary()  # readable


def test_a_controller_killed_mid_run_stops_the_run_and_the_bag_holds_everything_up_to_it(ros_env, ros_context):
    """A probe kills the prosthesis controller as soon as it hears a /clock of tick >= 5 of a lockstep
    run (keep-last 1: it always sees the newest tick, so it cannot lag behind the run): the launcher
    names the dead node, stops the others, exits 2, and the bag is finalized and holds every tick up to
    the fault."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from biped_ros.topics import CLOCK, PROSTHESIS_EFFORT_COMMAND, message_class

    probe = rclpy.create_node("kill_probe", context=ros_context)
    state = {"killed_at": None}
    proc, pids = start_launcher(ros_env, ros_context, "--steps", "50", hold=False)

    def on_clock(msg):
        tick = (msg.clock.sec * 1_000_000_000 + msg.clock.nanosec) // 1_000_000
        if tick >= 5 and state["killed_at"] is None:
            os.kill(pids["prosthesis_controller"], signal.SIGKILL)
            state["killed_at"] = tick

    probe.create_subscription(message_class(CLOCK.msg_type), CLOCK.name, on_clock, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    deadline = time.monotonic() + 90
    while proc.poll() is None and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    code, out, err = finish(proc)
    probe.destroy_node()
    info = (state, out, err)
    assert state["killed_at"] is not None, info
    assert code == 2, info
    assert f"prosthesis_controller (pid {pids['prosthesis_controller']}) exited early (killed by SIGKILL)" in err
    m = re.search(r"run aborted: prosthesis_controller died \(killed by SIGKILL\) after (\d+) ticks", err)
    assert m, info
    ticks = int(m.group(1))
    assert 5 <= ticks < 1000, info  # mid-run (a full 50-step run has ~25,000 ticks)
    print(f"\nprosthesis_controller killed on hearing tick {state['killed_at']}; the run stopped after {ticks} ticks")
    assert not any(alive(p) for p in pids.values())
    assert "finalized by the recorder" in bag_line(out)
    bag = the_bag(ros_env)
    counts = {t.name: t.message_count for t in bag.info.topics}
    assert counts[CLOCK.name] == ticks + 1, (counts, info)  # ticks 0..ticks published; tick `ticks` never answered
    assert ticks - 1 <= counts[PROSTHESIS_EFFORT_COMMAND.name] <= ticks + 1, (counts, info)
    n = sum(1 for _ in bag.messages())  # every message decodes
    assert n == bag.info.message_count
    stamps = [msg.clock.sec * 10**9 + msg.clock.nanosec for _t, _l, msg in bag.messages([CLOCK.name])]
    assert stamps == [k * 1_000_000 for k in range(ticks + 1)]


def test_run_walking_script_runs_a_short_walk(ros_env, tmp_path):
    """The README's command, with a gains file and a perturbation: one step, then the summary."""
    gains = REPO / "ros2_ws" / "params" / "initial_gains.yaml"
    run = subprocess.run(
        [str(REPO / "ros2_ws" / "run_walking.sh"), "--steps", "1", "--gains", str(gains), "--perturb-deg-s", "-2", "--log-dir", str(tmp_path)],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, (run.stdout, run.stderr, [p.read_text() for p in tmp_path.glob("*.log")])
    assert f"ROS_DOMAIN_ID={ros_env['ROS_DOMAIN_ID']}" in run.stdout  # the caller's domain is used
    assert "run completed" in run.stdout and "steps walked: 1 of 1" in run.stdout
    assert "final deviation from the initial state" in run.stdout and "impact 0 at t =" in run.stdout
    assert "human_controller: answered" in run.stdout and "with the safe command" in run.stdout
    bag = the_bag(ros_env)  # recorded by default, into BIPED_BAG_ROOT/<UTC time>
    assert f"bag: {bag.path} (" in bag_line(run.stdout) and "finalized by the recorder" in bag_line(run.stdout)
    assert bag.info.topic("/clock").message_count > 100


def test_no_bag_records_nothing(ros_env, tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "biped_ros.run_walking", "--steps", "1", "--no-bag", "--log-dir", str(tmp_path / "logs")],
        env=ros_env, capture_output=True, text=True, timeout=120, cwd=REPO,
    )
    assert run.returncode == 0, (run.stdout, run.stderr)
    assert "biped-run: bag: none (--no-bag)" in run.stdout and "started recorder" not in run.stdout
    assert not Path(ros_env["BIPED_BAG_ROOT"]).exists()


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    """One short realtime run paced at real time factor 0.5 (the tests below only read its summary)."""
    from biped_ros.summary import RunSummary

    from tests.domains import fresh_domain

    tmp = tmp_path_factory.mktemp("realtime")
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    summary = tmp / "summary.json"
    run = subprocess.run(
        [sys.executable, "-m", "biped_ros.run_walking", "--mode", "realtime", "--real-time-factor", "0.5", "--steps", "1",
         "--summary", str(summary), "--log-dir", str(tmp), "--no-bag"],
        env=env, capture_output=True, text=True, timeout=120, cwd=REPO,
    )  # fmt: skip
    assert run.returncode in (0, 1), (run.stdout, run.stderr)  # walked or fell: a late command may topple it
    return run, RunSummary.read(str(summary))


def test_realtime_mode_reports_command_ages(realtime_run):
    run, s = realtime_run
    assert s.mode == "realtime" and s.ticks > 0
    for sub in ("human", "prosthesis"):
        ages = s.command_age_ms[sub]
        assert ages["n"] + s.ticks_without_command[sub] == s.ticks
        assert s.ticks_without_command[sub] == 0  # the handshake: both answered tick 0 before the clock started
        assert ages["p50"] >= 1.0 - 1e-9  # a command answers an earlier tick: at least one period old
    assert "command age: p50" in run.stdout


def test_realtime_pacing_never_runs_ahead_of_the_real_time_factor(realtime_run):
    """At real time factor 0.5 tick k starts no earlier than k * 2 ms of wall time: the loop can fall
    behind (a slow machine) but never run ahead, so wall/sim >= 1 / 0.5 (up to the last tick's period)."""
    run, s = realtime_run
    assert s.real_time_factor == 0.5 and s.ticks > 100
    one_tick = s.control_period / 0.5 / s.sim_time  # the last tick's wall period, relative
    assert s.wall_per_sim >= 2.0 * (1 - one_tick)
    assert "paced at 0.5 sim s per wall s" in run.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tune-after", "5"], "--tune-after pushes the tuned gains (--tune-gains), which --gains tuned already starts with"),
        (["--gains", "robust", "--tune-after", "2", "--tune-gains", "robust"], "which --gains robust already starts with"),
        (["--gains", "initial", "--tune-after", "2", "--tune-gains", "/no/such/gains.yaml"],
         "the gains to push, /no/such/gains.yaml (--tune-gains /no/such/gains.yaml), are missing"),
        (["--gains", "initial", "--tune-after", "2", "--tune-gains", "initial"], "--tune-gains initial: the tuner pushes a tuned set"),
        (["--gains", "initial", "--tune-after", "2", "--tune-live", "--tune-gains", "robust"], "--tune-live runs the paper's BMI at start-up"),
        (["--tune-gains", "robust"], "--tune-gains robust needs --tune-after N"),
        (["--gains", "initial", "--tune-after", "0"], "--tune-after must be >= 1"),
        (["--gains", "initial", "--steps", "3", "--tune-after", "3"], "--tune-after 3 must be less than --steps 3"),
        (["--tune-live"], "--tune-live needs --tune-after N"),
        (["--perturb-component", "nose"], "argument --perturb-component: invalid choice: 'nose'"),
        (["--gains", "/no/such/file.yaml"], "no such parameter file"),
        (["--steps", "0"], "--steps must be >= 1"),
        (["--mode", "realtime", "--real-time-factor", "0"], "--real-time-factor: real time factor must be in (0, 100]"),
        (["--mode", "realtime", "--real-time-factor", "nan"], "--real-time-factor: real time factor must be in (0, 100]"),
        (["--real-time-factor", "0.5"], "--real-time-factor paces the realtime mode; add --mode realtime"),
        (["--best-effort"], "--best-effort needs --mode realtime"),
        (["--imu-filter-tau", "-0.1"], "--imu-filter-tau must be in [0, 10] s (0: off), got -0.1"),
        (["--imu-noise", "2", "nan"], "--imu-noise DEG DEG_S must be two finite numbers >= 0"),
        (["--feedback-torque-limit", "0.5"], "--feedback-torque-limit: feedback_torque_limit = 0.5 N m must be 0 (off)"),
    ],
)
def test_bad_flags_fail_before_starting_anything(ros_env, args, message):
    run = subprocess.run([sys.executable, "-m", "biped_ros.run_walking", *args], env=ros_env, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert run.returncode == 2 and message in run.stderr
    assert "started" not in run.stdout


@pytest.mark.parametrize("choice, want", [("tuned", "tuned.yaml"), ("robust", "robust.yaml"), ("ros2_ws/config/corrected.yaml", "corrected.yaml")])
def test_tune_gains_names_the_file_the_tuner_pushes(choice, want):
    """``--tune-gains``: the tuner node's gains_file parameter is the chosen set (the default: tuned.yaml)."""
    from biped_ros.run_walking import build_parser, check_arguments, tuner_command

    args = build_parser().parse_args(["--gains", "initial", "--tune-after", "2", "--tune-gains", choice])
    check_arguments(args)
    name, argv = tuner_command(args, "/tmp/tuner.json")
    (param,) = [a for a in argv if a.startswith("gains_file:=")]
    path = Path(param.split(":=", 1)[1])
    assert name == "bmi_tuner" and path.name == want and path.is_file()
