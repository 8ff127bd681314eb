"""The recorder in its own process against publisher nodes of the test: drops, parameters, SIGKILL, replay."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from tests.domains import fresh_domain
from mcap_ros2.decoder import DecoderFactory
from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

from biped_core.layout import TOPICS, topic
from biped_bag.bag import open_bag, parameter_history, parameters_at, scan_mcap
from biped_bag.format import PARAMETER_SNAPSHOT_TOPIC, import_message_class

from .conftest import REPO, publish_at_rate, ros_env, wait_until
from .test_bag_format import check_metadata_matches_summary

pytestmark = pytest.mark.ros

#: Publisher QoS of the tests: reliable, keep-last 100. With keep-last 10 a 1 kHz publisher that is
#: descheduled for > 10 ms (2 shared cores) overwrites samples before the reader acknowledged them:
#: those losses happen in the publisher, whatever the recorder does (see bench/bench_recorder.py).
PUB_QOS = QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE)
# topics of the node graph's table (biped_core.layout.TOPICS): three JointState topics and the clock
JOINT_TOPICS = tuple(t.name for t in TOPICS if t.msg_type == "sensor_msgs/msg/JointState")[:3]
CLOCK = next(t.name for t in TOPICS if t.msg_type == "rosgraph_msgs/msg/Clock")


def recorder_args(bag_dir, *extra):
    return ["-m", "biped_bag.recorder", "--bag", str(bag_dir), *extra]


def make_publishers(node, names, qos=PUB_QOS):
    pubs = {}
    for name in names:
        t = topic(name)
        pubs[name] = (node.create_publisher(import_message_class(t.msg_type), name, qos), import_message_class(t.msg_type)())
    return pubs


def stamp(msg, k):
    """Write the tick index into a JointState (header.stamp.sec) or a Clock (clock = k ms)."""
    if hasattr(msg, "header"):
        msg.header.stamp.sec = k
        msg.position = [float(k), 0.5 * k]
    else:
        msg.clock.sec, msg.clock.nanosec = k // 1000, (k % 1000) * 1_000_000


def wait_matched(pubs, rec, timeout=30.0):
    wait_until(lambda: all(p.get_subscription_count() > 0 for p, _ in pubs.values()) or rec.proc.poll() is not None,
               timeout, "the recorder to subscribe")
    assert rec.proc.poll() is None, rec.stderr


def test_zero_drops_at_1khz(ros, spawn, tmp_path):
    """Three JointState topics and /clock at 1 kHz for 2 s: the bag holds exactly what was published."""
    bag_dir = tmp_path / "run"
    rec = spawn(recorder_args(bag_dir, "--stats"))
    node = ros.node("sim_stand_in")
    pubs = make_publishers(node, (*JOINT_TOPICS, CLOCK))  # created after the recorder: topics appear later
    wait_matched(pubs, rec)
    n = publish_at_rate(list(pubs.values()), rate=1000.0, duration=2.0, stamp=stamp)
    for pub, _ in pubs.values():
        assert pub.wait_for_all_acked(Duration(seconds=5))
    assert rec.stop(signal.SIGINT) == 0, rec.stderr
    bag = open_bag(bag_dir)
    counts = {t.name: t.message_count for t in bag.info.topics}
    assert {name: counts.get(name) for name in pubs} == {name: n for name in pubs}, rec.stderr
    assert "/rosout" in counts and "/parameter_events" in counts  # the graph's own topics are recorded too
    check_metadata_matches_summary(bag)
    ticks: dict[str, list[int]] = {name: [] for name in pubs}
    for name, _t, msg in bag.messages(list(pubs)):  # every message deserializes
        ticks[name].append(msg.header.stamp.sec if name != CLOCK else msg.clock.sec * 1000 + msg.clock.nanosec // 1_000_000)
    for name in pubs:
        assert sorted(ticks[name]) == list(range(n)), name
    stats = json.loads(rec.stdout.strip().splitlines()[-1])
    assert stats["messages"] == sum(counts.values())
    print(f"\nrecorder at 4 x 1 kHz: latency p50 {stats['latency_p50_us']:.0f} us, p99 {stats['latency_p99_us']:.0f} us, "
          f"max queue {stats['max_queue_depth']}, compression {stats['compression_ratio']:.1f}")


def test_stop_records_what_the_readers_still_hold(ros, tmp_path):
    """Samples DDS has received and acknowledged but no executor has delivered (a recorder that lags
    under load, stopped right after the run) are recorded at stop: here the recorder is never spun, so
    every message reaches the bag only through :meth:`Recorder.drain`."""
    from biped_bag.recorder import Recorder, RecorderOptions
    from biped_bag.writer import BagWriter

    name = JOINT_TOPICS[0]
    pubs = make_publishers(ros.node("sim_stand_in"), (name,))
    (pub, msg), n = pubs[name], 50
    writer = BagWriter(tmp_path / "bag")
    rec = Recorder(writer, RecorderOptions(parameter_snapshot=False), context=ros.context, node_name="drained_recorder")
    try:
        wait_until(lambda: (rec._poll(), name in rec.recorded_topics)[1], 30.0, "the recorder to see the publisher")
        wait_until(lambda: pub.get_subscription_count() > 0, 30.0, "the recorder's reader to match")
        for k in range(n):
            stamp(msg, k)
            pub.publish(msg)
        assert pub.wait_for_all_acked(Duration(seconds=10))  # in the reader's history, not taken
        rec.stop()
    finally:
        rec.destroy_node()
        writer.close()
    bag = open_bag(tmp_path / "bag")
    assert [m.header.stamp.sec for _, _, m in bag.messages([name])] == list(range(n))


def test_initial_parameters_and_accepted_changes_recorded(ros, spawn, tmp_path):
    """The gains in effect: values at discovery (/recorder/parameters) + every accepted change."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.parameter import Parameter

    node = ros.node("gain_node")
    node.declare_parameter("kp", 100.0)
    node.declare_parameter("kd", 2.0)
    node.add_on_set_parameters_callback(
        lambda params: SetParametersResult(successful=all(p.value >= 0 for p in params), reason="gains must be >= 0"))
    bag_dir = tmp_path / "gains"
    rec = spawn(recorder_args(bag_dir))
    rec.wait_for_line(r"captured \d+ parameters of /gain_node", timeout=30)
    rec.wait_for_line(r"recording /parameter_events", timeout=10)
    wait_until(lambda: any(i.node_name == "recorder" for i in node.get_subscriptions_info_by_topic("/parameter_events")),
               10, "the recorder's /parameter_events subscription")
    assert node.set_parameters([Parameter("kp", value=150.0)])[0].successful
    assert not node.set_parameters([Parameter("kp", value=-1.0)])[0].successful  # rejected: not a change
    assert node.set_parameters([Parameter("kd", value=3.5)])[0].successful
    time.sleep(0.5)
    assert rec.stop(signal.SIGTERM) == 0, rec.stderr  # SIGTERM finalizes too
    bag = open_bag(bag_dir)
    check_metadata_matches_summary(bag)
    assert bag.info.topic(PARAMETER_SNAPSHOT_TOPIC).message_count >= 1
    hist = [c for c in parameter_history(bag) if c.node == "/gain_node" and c.name in ("kp", "kd")]
    assert [(c.name, c.value, c.source) for c in hist] == [
        ("kp", 100.0, "snapshot"), ("kd", 2.0, "snapshot"), ("kp", 150.0, "changed"), ("kd", 3.5, "changed")]
    first_change = hist[2].log_time_ns
    before = parameters_at(bag, first_change - 1)["/gain_node"]
    assert (before["kp"], before["kd"]) == (100.0, 2.0)
    assert parameters_at(bag)["/gain_node"]["kp"] == 150.0 and parameters_at(bag)["/gain_node"]["kd"] == 3.5


def test_sigkill_leaves_readable_chunks_and_recover(ros, spawn, tmp_path):
    """kill -9 mid-recording: a streaming reader decodes everything up to the fault; recover finalizes."""
    bag_dir = tmp_path / "killed"
    rec = spawn(recorder_args(bag_dir, "--flush-period", "0.2", "--topics", JOINT_TOPICS[0]))
    node = ros.node("sim_stand_in")
    pubs = make_publishers(node, [JOINT_TOPICS[0]])
    wait_matched(pubs, rec)
    n = publish_at_rate(list(pubs.values()), rate=1000.0, duration=1.2, stamp=stamp)
    rec.proc.send_signal(signal.SIGKILL)
    rec.proc.wait(10)
    assert not (bag_dir / "metadata.yaml").exists()
    scan = scan_mcap(bag_dir / "killed_0.mcap")
    assert not scan.complete
    decoders = DecoderFactory()
    ticks = []
    for m in scan.messages:
        ch = scan.channels[m.channel_id]
        if ch.topic == JOINT_TOPICS[0]:
            ticks.append(decoders.decoder_for("cdr", scan.schemas[ch.schema_id])(m.data).header.stamp.sec)
    # complete chunks hold a gap-free prefix of the stream; at most ~flush-period + chunk of it is lost
    assert ticks == list(range(len(ticks)))
    assert n - 600 <= len(ticks) <= n, (len(ticks), n)
    r = subprocess.run([sys.executable, "-m", "biped_bag.bag", "recover", str(bag_dir)],
                       capture_output=True, text=True, cwd=REPO, env=ros_env(ros.domain))
    assert r.returncode == 0, r.stderr
    bag = open_bag(bag_dir)
    check_metadata_matches_summary(bag)
    assert bag.info.topic(JOINT_TOPICS[0]).message_count == len(ticks)
    assert (bag_dir / "killed_0.mcap.truncated").is_file()


def test_replay_rate_2_into_fresh_recorder(ros, spawn, tmp_path, domain_id):
    """Record, replay at rate 2 (raw bytes, /clock included) into another recorder: same bytes, half the time."""
    src = tmp_path / "src"
    rec = spawn(recorder_args(src))
    node = ros.node("sim_stand_in")
    latched_qos = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    pubs = make_publishers(node, [JOINT_TOPICS[0], CLOCK])
    status = node.create_publisher(import_message_class("sensor_msgs/msg/JointState"), "/test/latched", latched_qos)
    wait_matched(pubs, rec)
    wait_until(lambda: status.get_subscription_count() > 0, 20, "the latched topic's subscription")
    status.publish(import_message_class("sensor_msgs/msg/JointState")(name=["latched"]))
    publish_at_rate(list(pubs.values()), rate=200.0, duration=1.0, stamp=stamp)
    for pub, _ in pubs.values():
        pub.wait_for_all_acked(Duration(seconds=5))
    assert rec.stop() == 0, rec.stderr
    original = open_bag(src)
    latched = original.info.topic("/test/latched")
    assert latched.offered_qos_profiles[0]["durability"] == "transient_local"

    replay_domain = fresh_domain()  # fresh graph: nothing of the first recording lingers
    out = tmp_path / "replayed"
    rec2 = spawn(recorder_args(out), domain=replay_domain)
    rec2.wait_for_line(r"recording to", timeout=20)
    topics = [JOINT_TOPICS[0], CLOCK, "/test/latched"]
    t0 = time.monotonic()
    play = subprocess.run(
        [str(REPO / "ros2_ws" / "replay.sh"), str(src), "--rate", "2", "--topics", *topics, "--wait-for-subscribers", "20"],
        capture_output=True, text=True, cwd=REPO, env=ros_env(replay_domain), timeout=90)
    assert play.returncode == 0, play.stderr
    assert time.monotonic() - t0 < 60
    time.sleep(0.3)
    assert rec2.stop() == 0, rec2.stderr
    replayed = open_bag(out)
    check_metadata_matches_summary(replayed)
    for name in topics:
        a = [(t, d) for _, t, d in original.messages([name], raw=True)]
        b = [(t, d) for _, t, d in replayed.messages([name], raw=True)]
        assert [d for _, d in b] == [d for _, d in a], name  # identical bytes, same order, none lost
        if len(a) > 10:
            span_a, span_b = a[-1][0] - a[0][0], b[-1][0] - b[0][0]
            assert span_b == pytest.approx(span_a / 2, rel=0.15), name  # rate 2
    # the replayed latched topic is still latched
    assert replayed.info.topic("/test/latched").offered_qos_profiles[0]["durability"] == "transient_local"


def test_recorder_cli_rejects_existing_bag(spawn, tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "x").write_text("x")
    rec = spawn(recorder_args(tmp_path / "old"))
    assert rec.proc.wait(30) == 2
    rec.kill()
    assert "BagExistsError" in rec.stderr and "old" in rec.stderr
