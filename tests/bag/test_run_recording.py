"""Every run recorded: a lockstep run of the whole graph through ``biped-run`` loses no message (counts
published by each node == counts in the bag, per topic), the gains in effect are in the bag (initial
values and a change made with ``biped-set-gains`` during the run), and ``replay.sh --compare``
reproduces a controller's commands from the bag (identical gains: <= 1e-9; another k0: different)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import pytest

from tests.domains import fresh_domain

from biped_bag.bag import open_bag, parameter_history, parameters_at

from .conftest import REPO, ros_env

pytestmark = pytest.mark.ros

STEPS = 50
#: The initial gains (xi0, rho 19) with reading (b) of the paper's perturbation (-2 deg/s on all nine
#: rates): one step, a fall in the second; about a thousand ticks at 1 kHz (the default, tuned gains
#: would walk all 50 steps).
SHORT_RUN = ["--gains", "initial", "--perturb-component", "all"]


def biped_run(args, domain, timeout=180):
    return subprocess.run([sys.executable, "-m", "biped_ros.run_walking", *args], env=ros_env(domain), cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def replay_compare(bag_dir, node, domain, *extra):
    return subprocess.run([str(REPO / "ros2_ws" / "replay.sh"), str(bag_dir), "--compare", node, *extra],
                          env=ros_env(domain), cwd=REPO, capture_output=True, text=True, timeout=180)


def compare_figures(out: str):
    """(ticks compared, [max |diff| per joint]) from the report of ``replay.sh --compare``."""
    m = re.search(r"compared (\d+) ticks of \w+; max \|u_replay - u_recorded\|: (.*) N m", out)
    assert m, out
    diffs = [float(part.rsplit(" ", 1)[1]) for part in m.group(2).split(", ")]
    return int(m.group(1)), diffs


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recorded")
    domain = fresh_domain()
    bag_dir, logs, summary = tmp / "bag", tmp / "logs", tmp / "summary.json"
    run = biped_run(["--steps", str(STEPS), *SHORT_RUN, "--bag", str(bag_dir), "--log-dir", str(logs), "--summary", str(summary)], domain)
    assert run.returncode in (0, 1), (run.stdout, run.stderr)  # walked or fell
    from biped_ros.summary import RunSummary

    stats = {n: json.loads((logs / f"{n}.stats.json").read_text()) for n in ("human_controller", "prosthesis_controller")}
    return {"bag": bag_dir, "summary": RunSummary.read(str(summary)), "stats": stats, "stdout": run.stdout, "domain": domain}


def test_zero_drops_every_published_message_is_in_the_bag(recorded_run):
    """Per topic, the messages the simulator and the controllers counted as published (summary / stats
    JSON) equal the messages in the bag, exactly."""
    s, stats = recorded_run["summary"], recorded_run["stats"]
    bag = open_bag(recorded_run["bag"])
    in_bag = {t.name: t.message_count for t in bag.info.topics}
    published: dict[str, int] = dict(s.published)
    for st in stats.values():
        for topic, n in st["published"].items():
            published[topic] = published.get(topic, 0) + n
    assert s.ticks >= 150 and published["/clock"] == s.ticks  # about a thousand ticks
    assert {"/human/effort_command", "/prosthesis/effort_command", "/diagnostics", "/biped/state"} <= set(published)
    assert {t: in_bag.get(t) for t in published} == published
    print(f"\n{s.ticks} ticks, {sum(published.values())} messages of the graph published and recorded: {published}")


def test_the_run_ends_without_a_stale_input_event(recorded_run):
    """The simulator's end-of-run flush (the recorder acknowledging the tail) takes less than the
    controllers' input_timeout, so each controller sees its inputs end when the simulator leaves the graph
    (``inputs_ended``), none goes stale (it did once per run with Fast DDS's 3 s heartbeat; tests/bag/test_run_end.py)."""
    for name, st in recorded_run["stats"].items():
        # no stale event; "inputs ended" is seen at most once, and only if the launcher has not stopped the
        # controller first (it stops them right after the simulator exits: a race the run does not care about)
        assert st["stale_events"] == 0 and st["inputs_ended"] in (0, 1), (name, st)


def test_commands_name_no_frame_and_each_status_names_a_recorded_command(recorded_run):
    """The kind of a command is on its controller's command-status topic, stamped like the command; the
    commands' frame ids stay empty (a frame id names a coordinate frame)."""
    from biped_bag.replay_compare import command_kinds, recorded_commands
    from biped_core.layout import SUBSYSTEMS
    from biped_ros.stamps import ns_from_stamp
    from biped_ros.topics import command_status_topic, command_topic

    bag = open_bag(recorded_run["bag"])
    present = {t.name for t in bag.info.topics}
    for sub in SUBSYSTEMS:
        stamps = [ns_from_stamp(m.header.stamp) for _t, _l, m in bag.messages([command_topic(sub).name]) if m.header.frame_id == ""]
        assert len(stamps) == next(t.message_count for t in bag.info.topics if t.name == command_topic(sub).name)
        status = command_status_topic(sub).name
        assert status in present  # the recorder subscribed before tick 0, whether or not a status came
        kinds = command_kinds(m for _t, _l, m in bag.messages([status]))
        assert set(kinds) <= set(stamps)  # each status names a command of the bag
        law = recorded_commands(bag, command_topic(sub).publisher)
        # the ticks of the run were answered by the law (the end of the run: stale commands, left out)
        assert sum(1 for _u, kind in law.values() if kind == "control_law") == recorded_run["summary"].ticks


def test_initial_gains_are_in_the_bag(recorded_run):
    """Each controller's parameters are in the bag before the first impact (gains change only at impacts, so
    that is the set the run started with). The recorder's snapshot of a node may land a few ticks after
    tick 0 on a loaded machine (it asks the node's parameter services once it sees it), so the values are
    read at the later of tick 0 and the node's first record."""
    from biped_core.gains import initial_gains

    bag = open_bag(recorded_run["bag"])
    first_tick = next(t for _topic, t, _m in bag.messages(["/clock"]))
    first_impact_ns = round(recorded_run["summary"].impacts[0]["t_impact"] * 1e9)
    history = parameter_history(bag)
    for node, gains in (("/human_controller", initial_gains()[0]), ("/prosthesis_controller", initial_gains()[1])):
        first = min(c.log_time_ns for c in history if c.node == node)
        assert first < first_impact_ns, (node, first, first_impact_ns)
        values = parameters_at(bag, max(first_tick, first))[node]
        for name, v in gains.to_parameters().items():
            assert values[name] == v, (node, name)
        assert values["safe_damping"] == 5.0 and values["input_timeout"] == 0.5


@pytest.mark.parametrize("node", ["human_controller", "prosthesis_controller"])
def test_replay_compare_reproduces_the_recorded_commands(recorded_run, node):
    r = replay_compare(recorded_run["bag"], node, recorded_run["domain"])
    assert r.returncode == 0, (r.stdout, r.stderr)
    ticks, diffs = compare_figures(r.stdout)
    assert ticks == recorded_run["summary"].ticks
    assert max(diffs) <= 1e-9
    assert "result: identical" in r.stdout


def test_replay_compare_with_another_k0_differs(recorded_run, tmp_path):
    params = tmp_path / "k0.yaml"
    params.write_text("/prosthesis_controller:\n  ros__parameters:\n    k0: 1600.0\n")
    r = replay_compare(recorded_run["bag"], "prosthesis_controller", recorded_run["domain"], "--params", str(params))
    assert r.returncode == 1, (r.stdout, r.stderr)
    ticks, diffs = compare_figures(r.stdout)
    assert ticks == recorded_run["summary"].ticks and min(diffs) > 1e-3
    assert "result: DIFFERENT" in r.stdout


def test_gain_change_during_a_recorded_run_is_in_the_bag_when_applied(tmp_path):
    """``biped-set-gains`` on a running graph (held before tick 0 by a gate node, so the change lands
    before the one impact): the bag says k0 = 900 before the change and 1600 from it on; the controller
    applies it at the impact (its stats and a /diagnostics status in the bag say when); and a replay
    (which sets the recorded change again) reproduces the run. On wall time (--bag-clock wall): the change is
    made before tick 0, which a sim-time bag logs at t = 0 with everything else before the first tick."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from biped_ros.topics import DIAGNOSTICS, GRAPH_PUBLISHED, message_class

    domain = fresh_domain()
    bag_dir, logs = tmp_path / "bag", tmp_path / "logs"
    # The initial gains, with input_timeout 5 s instead of 0.5: staleness is wall time, and on a loaded CI
    # machine a lockstep stall of one controller over 0.5 s once faulted a tick of the other in the run
    # (a safe command the replay, which this test compares, did not give). Not what this test is about.
    quiet = tmp_path / "initial_slow_timeout.yaml"
    quiet.write_text("/**:\n  ros__parameters:\n    input_timeout: 5.0\n")
    run_args = [a if a != "initial" else str(quiet) for a in SHORT_RUN]
    proc = subprocess.Popen(
        [sys.executable, "-m", "biped_ros.run_walking", "--steps", str(STEPS), *run_args, "--bag", str(bag_dir), "--bag-clock", "wall", "--log-dir", str(logs),
         "--summary", str(tmp_path / "summary.json"), "--wait-for", "gate"],
        env=ros_env(domain), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    ctx = None
    try:
        deadline = time.monotonic() + 60
        rec_log = logs / "recorder.log"
        while not (rec_log.exists() and "captured" in rec_log.read_text() and rec_log.read_text().count("captured") >= 3):
            assert time.monotonic() < deadline and proc.poll() is None, "the recorder did not snapshot the nodes"
            time.sleep(0.1)
        gains = tmp_path / "k0.yaml"
        gains.write_text("/prosthesis_controller:\n  ros__parameters:\n    k0: 1600\n")
        t0 = time.time_ns()
        sg = subprocess.run([sys.executable, "-m", "biped_ros.set_gains", "prosthesis_controller", str(gains)],
                            env=ros_env(domain), cwd=REPO, capture_output=True, text=True, timeout=60)
        t1 = time.time_ns()
        assert sg.returncode == 0 and "accepted k0" in sg.stdout, (sg.stdout, sg.stderr)

        ctx = rclpy.Context()  # open the gate: the simulator starts once this node hears every topic
        rclpy.init(context=ctx, domain_id=domain)
        gate = rclpy.create_node("gate", context=ctx)
        for t in GRAPH_PUBLISHED:
            gate.create_subscription(message_class(t.msg_type), t.name, lambda _m: None, 10)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(gate)
        while proc.poll() is None and time.monotonic() < deadline + 60:
            executor.spin_once(timeout_sec=0.02)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        if ctx is not None:
            rclpy.try_shutdown(context=ctx)
    assert proc.returncode in (0, 1), (out, err)

    bag = open_bag(bag_dir)
    change = next(c for c in parameter_history(bag) if c.node == "/prosthesis_controller" and c.name == "k0" and c.source == "changed")
    assert change.value == 1600.0 and t0 <= change.log_time_ns <= t1
    assert parameters_at(bag, change.log_time_ns - 1)["/prosthesis_controller"]["k0"] == 900.0
    assert parameters_at(bag, change.log_time_ns - 1)["/human_controller"]["input_timeout"] == 5.0
    assert parameters_at(bag, change.log_time_ns)["/prosthesis_controller"]["k0"] == 1600.0
    assert parameters_at(bag, change.log_time_ns)["/human_controller"]["k0"] == 900.0

    # applied at the impact, not before: the controller's stats and its /diagnostics status in the bag
    stats = json.loads((logs / "prosthesis_controller.stats.json").read_text())
    from biped_ros.summary import RunSummary

    t_impact = RunSummary.read(str(tmp_path / "summary.json")).impacts[0]["t_impact"]
    (applied,) = stats["gains_applied"]
    assert applied["changes"] == "k0 900 -> 1600" and 0 <= applied["t"] - t_impact <= 1e-3
    statuses = [(t, s) for _topic, t, msg in bag.messages([DIAGNOSTICS.name]) for s in msg.status]
    log_t, st = next((t, s) for t, s in statuses if s.message.startswith("gains applied at the impact"))
    assert f"t = {applied['t']:.4f} s: k0 900 -> 1600" in st.message
    assert parameters_at(bag, log_t)["/prosthesis_controller"]["k0"] == 1600.0

    # the replay starts the node with the snapshot (900) and sets the recorded change again: same commands
    r = replay_compare(bag_dir, "prosthesis_controller", domain)
    assert r.returncode == 0, (r.stdout, r.stderr)
    ticks, diffs = compare_figures(r.stdout)
    assert ticks > 150 and max(diffs) <= 1e-9


def test_replayed_node_counts_a_topic_stale_only_after_a_long_pause_yet_before_the_tick_times_out():
    """The replay's stale threshold: a feeder pause shorter than it is no sensor failure (under load a
    0.5 s pause faulted a tick once), and a topic dead in the run still goes stale before the player
    stops waiting for the tick's answer (so the run's faulted ticks replay); 0 (never stale) stays 0."""
    from biped_bag.replay_compare import DEFAULT_TICK_TIMEOUT, replay_input_timeout
    from biped_core.controller_shell import FAULT_GRACE

    t = replay_input_timeout(0.5, DEFAULT_TICK_TIMEOUT)
    assert 2.0 <= t and t + FAULT_GRACE < DEFAULT_TICK_TIMEOUT
    assert replay_input_timeout(None, DEFAULT_TICK_TIMEOUT) == t  # the node's default when none was recorded
    assert replay_input_timeout(10.0, 30.0) == 18.0 and replay_input_timeout(20.0, 30.0) == 20.0
    assert replay_input_timeout(0.0, DEFAULT_TICK_TIMEOUT) == 0.0


def test_recorded_run_reads_in_rosbags_and_mcap_ros2(recorded_run, tmp_path):
    """Every message of a ``biped-run`` bag (the recorder's parameter snapshot included) deserializes with
    rosbags and mcap_ros2, and the file carries rosbag2's metadata record; the same after the file was cut
    (a killed recorder) and ``biped-bag recover``ed."""

    from .readers import check_bag_reads_everywhere

    bag = open_bag(recorded_run["bag"])
    from biped_bag.cdr import decode_joint_state

    # a lockstep bag is on sim time: each message logged at its stamp, so the duration is sim time
    stamps = [(log, decode_joint_state(data).header.stamp) for _t, log, data in bag.messages(["/biped/state"], raw=True)]
    assert stamps and all(log == st.sec * 1_000_000_000 + st.nanosec for log, st in stamps[1:])  # tick 0: stamp 0 -> log 0
    assert bag.info.starting_time_ns == 0 and bag.info.duration_ns >= stamps[-1][0]
    assert bag.info.custom_data == {"biped.log_clock": "sim"}  # and metadata.yaml says so (biped-bag info)
    n = check_bag_reads_everywhere(recorded_run["bag"])
    assert n > 1000 and open_bag(recorded_run["bag"]).info.topic("/recorder/parameters").message_count >= 3
    print(f"\nrosbags and mcap_ros2 read all {n} messages of the run's bag")
    cut = tmp_path / "cut"
    cut.mkdir()
    (src,) = recorded_run["bag"].glob("*.mcap")
    data = src.read_bytes()
    (cut / src.name).write_bytes(data[: len(data) * 2 // 3])  # no summary, no metadata.yaml: a SIGKILL
    r = subprocess.run([sys.executable, "-m", "biped_bag.bag", "recover", str(cut)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    m = check_bag_reads_everywhere(cut)
    assert 0 < m < n


def test_tick_order_undoes_a_lagging_reader_and_keeps_each_topics_own_order():
    """A wall-clock bag where the recorder got tick 2's phase before tick 1's IMU: the replay plays tick 1
    whole first; a mis-stamped message (stamp 1 again, delivered after tick 2) stays after tick 2's."""
    from biped_bag.replay_compare import SensorMessage, tick_order

    def m(topic, log, stamp):
        return SensorMessage(topic, log, stamp, b"")

    logged = [m("phase", 1, 1), m("phase", 3, 2), m("imu", 4, 1), m("imu", 5, 2), m("imu", 6, 1)]
    out = [(x.topic, x.stamp_ns) for x in tick_order(logged)]
    assert out == [("phase", 1), ("imu", 1), ("phase", 2), ("imu", 2), ("imu", 1)]
