"""The live view, both ways ``biped-run --foxglove`` serves it: from the recorder (``biped-recorder
--foxglove``, when the run records a bag) and as a bridge (``python -m biped_bag.live_view``, ``--no-bag``).
A real WebSocket client speaking the Foxglove protocol (``websockets``) connects, finds /biped/state and
/biped/markers advertised with their ros2msg schemas, subscribes, and decodes the CDR payloads it receives,
stamped with the messages' sim time. The recorder's live view adds no DDS reader and never costs the bag a
message (a sink that raises or blocks included). The bridge subscribes on demand, as foxglove_bridge does:
every topic is advertised, but a topic has the bridge's ROS subscription only while a client is subscribed
to its channel."""

from __future__ import annotations

import asyncio
import json
import re
import struct
import threading
import time

import pytest

from biped_bag.cdr import decode_joint_state
from biped_bag.format import message_definition
from tests.bag.conftest import wait_until

pytestmark = pytest.mark.ros

#: Foxglove WebSocket protocol: the subprotocol foxglove-sdk's server speaks, and the opcode of a
#: binary message-data frame (then u32 subscription id, u64 log time, payload).
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def _serve(spawn, args: list[str]):
    """Start a live-view server (``python ARGS``) and wait for its port: returns (child, port)."""
    child = spawn(args)
    port = int(re.search(r"ws://127\.0\.0\.1:(\d+)", child.wait_for_line(r"serving the graph on ws://", 30)).group(1))
    return child, port


def _messages(port: int, topics: list[str], want: int, timeout: float, arrivals: dict | None = None,
              done=None) -> tuple[dict, dict]:
    """Connect, subscribe to ``topics`` and collect ``want`` message frames per topic (or, with ``done``,
    until ``done(got)`` holds): returns ({topic: advertised channel}, {topic: [(log_time_ns, payload), ...]});
    ``arrivals`` (if given) gets {topic: [wall time of arrival, s, ...]}."""
    import websockets

    if done is None:
        def done(got):
            return all(len(v) >= want for v in got.values())

    async def run():
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            channels: dict[str, dict] = {}
            got: dict[str, list] = {t: [] for t in topics}
            by_sub: dict[int, str] = {}
            loop = asyncio.get_running_loop()
            end = loop.time() + timeout
            while not done(got):
                assert loop.time() < end, f"timed out after {timeout} s; got {({t: len(v) for t, v in got.items()})}"
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except asyncio.TimeoutError:
                    continue  # re-check done(): it may depend on more than the frames
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise":
                        subs = []
                        for ch in msg["channels"]:
                            if ch["topic"] in got and ch["topic"] not in channels:
                                channels[ch["topic"]] = ch
                                sub_id = len(by_sub) + 1
                                by_sub[sub_id] = ch["topic"]
                                subs.append({"id": sub_id, "channelId": ch["id"]})
                        if subs:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    continue
                assert frame[0] == MESSAGE_DATA
                sub_id, log_ns = struct.unpack_from("<IQ", frame, 1)
                got[by_sub[sub_id]].append((log_ns, bytes(frame[13:])))
                if arrivals is not None:
                    arrivals.setdefault(by_sub[sub_id], []).append(loop.time())
            return channels, got

    return asyncio.run(run())


def test_client_subscribes_and_decodes_state_and_markers(ros, spawn):
    import os

    bridge, port = _serve(spawn, ["-m", "biped_bag.live_view", "--port", "0"])
    # the bridge yields the CPU to the graph: its niceness is the test's + 10 (--nice default)
    with open(f"/proc/{bridge.proc.pid}/stat") as fh:
        assert int(fh.read().rsplit(")", 1)[1].split()[16]) == min(19, os.nice(0) + 10)
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import Marker, MarkerArray

    node = ros.node("sim_stand_in")
    state_pub = node.create_publisher(JointState, "/biped/state", 10)
    marker_pub = node.create_publisher(MarkerArray, "/biped/markers", 10)
    bridge.wait_for_line(r"offering /biped/markers", 30)
    bridge.wait_for_line(r"offering /biped/state", 30)
    assert state_pub.get_subscription_count() == 0 and marker_pub.get_subscription_count() == 0  # no client yet

    import threading

    stop = threading.Event()

    def publish():
        k = 0
        while not stop.is_set():
            k += 1
            js = JointState(name=["q0", "q1"], position=[0.1 * k, 2.0], velocity=[0.0, -1.0])
            js.header.stamp.sec, js.header.stamp.nanosec = 5, 1_000_000 * k  # sim time 5 s + k ms
            state_pub.publish(js)
            m = Marker(ns="segments", id=k, type=Marker.LINE_STRIP)
            m.header.frame_id = "world"
            m.header.stamp = js.header.stamp
            marker_pub.publish(MarkerArray(markers=[m]))
            stop.wait(0.02)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    try:
        channels, got = _messages(port, ["/biped/state", "/biped/markers"], want=5, timeout=60)
    finally:
        stop.set()
        t.join(5)
    assert channels["/biped/state"]["schemaEncoding"] == "ros2msg" and channels["/biped/state"]["encoding"] == "cdr"
    assert channels["/biped/state"]["schema"] == message_definition("sensor_msgs/msg/JointState")
    assert channels["/biped/markers"]["schemaName"] == "visualization_msgs/msg/MarkerArray"
    assert len(got["/biped/state"]) >= 5 and len(got["/biped/markers"]) >= 5
    for log_ns, payload in got["/biped/state"]:
        view = decode_joint_state(payload)
        k = round(view.position[0] / 0.1)
        assert view.name == ["q0", "q1"] and list(view.velocity) == [0.0, -1.0]
        assert log_ns == 5_000_000_000 + 1_000_000 * k  # the message's sim time, not the wall clock
    from mcap_ros2._dynamic import generate_dynamic

    decode = generate_dynamic("visualization_msgs/msg/MarkerArray", channels["/biped/markers"]["schema"])["visualization_msgs/MarkerArray"]
    for log_ns, payload in got["/biped/markers"]:
        arr = decode(payload)
        assert arr.markers[0].ns == "segments" and arr.markers[0].header.frame_id == "world"
        stamp = arr.markers[0].header.stamp
        assert log_ns == stamp.sec * 1_000_000_000 + stamp.nanosec
    assert bridge.stop() == 0, bridge.stderr


def test_max_rate_samples_the_newest_message(ros, spawn):
    """--max-rate 20 on a topic published at up to 500 Hz: the client gets about one message per 50 ms,
    each newer than the last (the newest sample, never a backlog), and most messages are skipped."""
    import threading
    import time

    from sensor_msgs.msg import JointState

    bridge, port = _serve(spawn, ["-m", "biped_bag.live_view", "--port", "0", "--max-rate", "20"])
    node = ros.node("sim_stand_in")
    pub = node.create_publisher(JointState, "/biped/state", 10)
    bridge.wait_for_line(r"offering /biped/state", 30)
    stop = threading.Event()

    def publish():
        k = 0
        while not stop.is_set():
            k += 1
            js = JointState(name=["q0"], position=[float(k)])
            js.header.stamp.sec, js.header.stamp.nanosec = 1, 1000 * k
            pub.publish(js)
            time.sleep(0.002)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    arrivals: dict = {}
    try:
        _, got = _messages(port, ["/biped/state"], want=12, timeout=60, arrivals=arrivals)
    finally:
        stop.set()
        t.join(5)
    ks = [round(decode_joint_state(payload).position[0]) for _, payload in got["/biped/state"]]
    assert len(ks) == 12 and all(b > a for a, b in zip(ks, ks[1:])), ks
    # sampled, not streamed: at most one message per period (timer jitter: 0.5 of the 50 ms period) ...
    gaps = [b - a for a, b in zip(arrivals["/biped/state"], arrivals["/biped/state"][1:])]
    assert sorted(gaps)[len(gaps) // 2] >= 0.5 * 0.05, gaps
    # ... so most of what was published never went out
    assert len(ks) - 1 < 0.5 * (ks[-1] - ks[0]), ks
    # the sampling reader keeps only the newest sample (depth 1; a bag's recorder or --max-rate 0: 100)
    assert "depth 1," in bridge.wait_for_line(r"recording /biped/state", 5)
    assert bridge.stop() == 0, bridge.stderr


def _graph_subscriptions(node, topic: str) -> int:
    """Subscriptions to ``topic`` the ROS graph knows of (the bridge's, as no other node subscribes)."""
    return len(node.get_subscriptions_info_by_topic(topic))


def test_subscriptions_follow_the_clients(ros, spawn):
    """A channel no client subscribes to has no ROS subscription; subscribing creates it, unsubscribing or
    disconnecting removes it, the channel stays advertised, and a second client keeps it alive."""
    import websockets
    from sensor_msgs.msg import Imu, JointState

    bridge, port = _serve(spawn, ["-m", "biped_bag.live_view", "--port", "0"])
    node = ros.node("sim_stand_in")
    state_pub = node.create_publisher(JointState, "/biped/state", 10)
    imu_pub = node.create_publisher(Imu, "/biped/imu", 10)
    bridge.wait_for_line(r"offering /biped/state", 30)
    bridge.wait_for_line(r"offering /biped/imu", 30)
    #: s; the bridge polls every 0.1 s, DDS discovery of a new reader takes up to a few seconds under load
    settle = 30.0

    async def connect():
        ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
        channels = {}
        while not {"/biped/state", "/biped/imu"} <= set(channels):
            msg = json.loads(await asyncio.wait_for(ws.recv(), settle))
            if msg["op"] == "advertise":
                channels.update({ch["topic"]: ch["id"] for ch in msg["channels"]})
        return ws, channels

    async def run():
        a, channels = await connect()
        await asyncio.sleep(1.0)  # several polls of the bridge with a client connected but not subscribed
        assert _graph_subscriptions(node, "/biped/state") == 0 and _graph_subscriptions(node, "/biped/imu") == 0
        await a.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/biped/state"]}]}))
        await _until(lambda: state_pub.get_subscription_count() == 1, "the bridge's /biped/state subscription")
        await asyncio.sleep(1.0)
        assert _graph_subscriptions(node, "/biped/imu") == 0, "a channel nobody subscribed to got a ROS subscription"
        # a second client on the same channel, then the first leaves: the subscription stays
        b, _ = await connect()
        await b.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/biped/state"]}]}))
        await asyncio.sleep(0.5)
        await a.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1]}))
        await asyncio.sleep(1.0)
        assert state_pub.get_subscription_count() == 1, "unsubscribing one of two clients dropped the subscription"
        # the last client unsubscribes: the subscription goes
        await b.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [7]}))
        await _until(lambda: _graph_subscriptions(node, "/biped/state") == 0, "the bridge to drop /biped/state")
        # ... and a disconnect counts as unsubscribing
        await a.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 2, "channelId": channels["/biped/imu"]}]}))
        await _until(lambda: imu_pub.get_subscription_count() == 1, "the bridge's /biped/imu subscription")
        await a.close()
        await _until(lambda: _graph_subscriptions(node, "/biped/imu") == 0, "the bridge to drop /biped/imu on disconnect")
        # the channels stay advertised to a new client
        c, channels_again = await connect()
        assert channels_again["/biped/state"] == channels["/biped/state"]
        await c.close()
        await b.close()

    asyncio.run(run())
    out = bridge.stderr
    assert bridge.stop() == 0, out


def test_a_stampless_topic_brings_clock_along(ros, spawn):
    """In sim-time mode a message without a stamp of its own (/parameter_events) is logged at the latest
    /clock: while a client watches it, the bridge subscribes to /clock too, and drops it with the client."""
    import websockets
    from rosgraph_msgs.msg import Clock

    bridge, port = _serve(spawn, ["-m", "biped_bag.live_view", "--port", "0"])
    node = ros.node("clock_stand_in")
    clock_pub = node.create_publisher(Clock, "/clock", 10)
    bridge.wait_for_line(r"offering /clock", 30)
    bridge.wait_for_line(r"offering /parameter_events", 30)

    async def run():
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
            channels = {}
            while "/parameter_events" not in channels:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
                if msg["op"] == "advertise":
                    channels.update({ch["topic"]: ch["id"] for ch in msg["channels"]})
            await asyncio.sleep(1.0)
            assert clock_pub.get_subscription_count() == 0
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/parameter_events"]}]}))
            await _until(lambda: clock_pub.get_subscription_count() == 1, "/clock subscribed for /parameter_events")
            await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1]}))
            await _until(lambda: _graph_subscriptions(node, "/clock") == 0, "/clock dropped with its client")

    asyncio.run(run())
    assert bridge.stop() == 0, bridge.stderr


async def _until(predicate, what, timeout=30.0):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not predicate():
        assert loop.time() < end, f"timed out waiting for {what}"
        await asyncio.sleep(0.05)


class _FakeChannel:
    """A channel with one subscribed client, recording what is logged to it."""

    def __init__(self):
        self.logged: list[int] = []

    def has_sinks(self) -> bool:
        return True

    def log(self, data: bytes, log_time: int) -> None:
        self.logged.append(log_time)

    def close(self) -> None:
        pass


@pytest.mark.parametrize("max_rate, sent", [(100.0, list(range(0, 100, 10))), (0.0, list(range(100)))])
def test_max_rate_sends_the_first_message_of_each_interval(max_rate, sent):
    """--max-rate 100: of a 1 kHz topic (wall time) the first message of each 10 ms goes out; 0: all."""
    from biped_bag.live_view import FoxgloveSink

    sink = FoxgloveSink(port=0, max_rate=max_rate)
    try:
        ch = _FakeChannel()
        sink._channels.append(ch)
        sink._next_ns.append(0)
        for k in range(100):  # 0.1 s at 1 kHz; the log time (sim time) is k, the reception k ms
            sink.write(0, k, b"\x00", receive_ns=k * 1_000_000)
        assert ch.logged == sent and sink.messages == len(sent) and sink.throttled == 100 - len(sent)
    finally:
        sink.close()


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_a_bad_max_rate_is_refused_before_the_server_starts(bad):
    from biped_bag.live_view import FoxgloveSink, LiveViewError

    with pytest.raises(LiveViewError, match="--max-rate must be a finite number >= 0 Hz"):
        FoxgloveSink(port=0, max_rate=bad)


# --- the live view served by the recorder (biped-recorder --foxglove) ------------------------------------------


def test_the_recorder_serves_the_live_view_and_the_bag_stays_complete(ros, spawn, tmp_path):
    """``biped-recorder --use-sim-time --foxglove 0 --max-rate 20``: a client gets /biped/state and
    /biped/markers (schemas, decoded payloads, sim-time log times), the newest message of each channel a few
    times a second and in the end the very last one; the topic has one reader, the recorder's (the live view
    adds none); and the bag of the same run holds every message published."""
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import Marker, MarkerArray

    from biped_bag.bag import open_bag

    bag_dir = tmp_path / "bag"
    rec, port = _serve(spawn, ["-m", "biped_bag.recorder", "--bag", str(bag_dir), "--use-sim-time", "--foxglove", "0", "--max-rate", "20"])
    node = ros.node("sim_stand_in")
    state_pub = node.create_publisher(JointState, "/biped/state", 100)
    marker_pub = node.create_publisher(MarkerArray, "/biped/markers", 100)
    rec.wait_for_line(r"recording /biped/state", 30)
    rec.wait_for_line(r"recording /biped/markers", 30)
    # the recorder is subscribed before the first message, so the bag must hold every one of them
    wait_until(lambda: state_pub.get_subscription_count() == 1 and marker_pub.get_subscription_count() == 1, 30,
               "the recorder's subscriptions to match")

    stop, finished = threading.Event(), threading.Event()
    published = {"state": 0, "markers": 0}
    readers_seen: list[int] = []

    def publish():
        k = 0
        while not stop.is_set():
            k += 1
            js = JointState(name=["q0", "q1"], position=[float(k), 2.0], velocity=[0.0, -1.0])
            js.header.stamp.sec, js.header.stamp.nanosec = 5, 1_000_000 * k  # sim time 5 s + k ms
            state_pub.publish(js)
            published["state"] = k
            if k % 10 == 0:
                m = Marker(ns="segments", id=k, type=Marker.LINE_STRIP)
                m.header.frame_id = "world"
                m.header.stamp = js.header.stamp
                marker_pub.publish(MarkerArray(markers=[m]))
                published["markers"] = k
            time.sleep(0.002)
        finished.set()

    t = threading.Thread(target=publish, daemon=True)
    t.start()

    def done(got):
        if not stop.is_set():
            if len(got["/biped/state"]) >= 5 and len(got["/biped/markers"]) >= 3:
                readers_seen.append(state_pub.get_subscription_count())  # while a client watches
                stop.set()
            return False
        if not finished.is_set() or not got["/biped/state"] or not got["/biped/markers"]:
            return False
        last_state = decode_joint_state(got["/biped/state"][-1][1]).position[0]
        last_marker = (got["/biped/markers"][-1][0] - 5_000_000_000) // 1_000_000
        return round(last_state) == published["state"] and last_marker == published["markers"]

    try:
        channels, got = _messages(port, ["/biped/state", "/biped/markers"], want=0, timeout=120, done=done)
    finally:
        stop.set()
        t.join(5)
    assert readers_seen == [1], "the live view added a reader to /biped/state"
    assert channels["/biped/state"]["schema"] == message_definition("sensor_msgs/msg/JointState")
    assert channels["/biped/markers"]["schemaName"] == "visualization_msgs/msg/MarkerArray"
    ks = []
    for log_ns, payload in got["/biped/state"]:
        view = decode_joint_state(payload)
        k = round(view.position[0])
        assert view.name == ["q0", "q1"] and list(view.velocity) == [0.0, -1.0]
        assert log_ns == 5_000_000_000 + 1_000_000 * k  # the sim time the recorder logs, not the wall clock
        ks.append(k)
    assert all(b > a for a, b in zip(ks, ks[1:])), ks  # newest wins: never an older message after a newer one
    n = published["state"]
    # at 20 Hz of a topic published at up to 500 Hz, most messages do not go to the viewer (they all go to the bag)
    assert len(ks) < 0.5 * n, (len(ks), n)
    from mcap_ros2._dynamic import generate_dynamic

    decode = generate_dynamic("visualization_msgs/msg/MarkerArray", channels["/biped/markers"]["schema"])["visualization_msgs/MarkerArray"]
    for log_ns, payload in got["/biped/markers"]:
        stamp = decode(payload).markers[0].header.stamp
        assert log_ns == stamp.sec * 1_000_000_000 + stamp.nanosec
    assert rec.stop() == 0, rec.stderr
    assert re.search(r"live view: \d+ messages sent", rec.stderr), rec.stderr
    bag = open_bag(bag_dir)
    in_bag = [round(decode_joint_state(m.message).position[0]) for m in bag.messages(topics=["/biped/state"], raw=True)]
    assert sorted(in_bag) == list(range(1, n + 1)), f"the bag lacks {sorted(set(range(1, n + 1)) - set(in_bag))[:10]}"
    markers = [m.log_time_ns for m in bag.messages(topics=["/biped/markers"], raw=True)]
    assert len(markers) == published["markers"] // 10


def test_the_recorder_refuses_a_bad_live_view_port_before_creating_the_bag(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "biped_bag.recorder", "--bag", str(tmp_path / "b"), "--foxglove", "70000"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--foxglove PORT must be 0..65535" in r.stderr
    assert not (tmp_path / "b").exists()


class _RecordingSink:
    """A stand-in for :class:`FoxgloveSink`: every channel watched; ``write`` may raise or block."""

    def __init__(self, fail: bool = False, block=None):
        self.watched: frozenset[int] = frozenset()
        self.sent: list[tuple[int, int]] = []
        self.fail, self.block, self.closed = fail, block, False
        self.entered = threading.Event()  # set by the first write
        self._n = 0

    def add_topic(self, name, type_name):
        self._n += 1
        self.watched = frozenset(range(self._n))
        return self._n - 1

    def write(self, key, log_time_ns, data):
        self.entered.set()
        if self.block is not None:
            self.block.wait()
        if self.fail:
            raise ConnectionResetError("viewer went away")
        self.sent.append((key, log_time_ns))

    def close(self):
        self.closed = True


def _feed_a_bag(tmp_path, sink, n=3000, max_rate=100.0):
    """Write ``n`` JointState messages (log time = k) through a LiveFeed into a fresh bag; returns
    (feed, reports, the log times in the bag)."""
    from sensor_msgs.msg import JointState

    from biped_bag.bag import open_bag
    from biped_bag.cdr import serialize
    from biped_bag.live_view import LiveFeed
    from biped_bag.writer import BagWriter

    writer = BagWriter(tmp_path / "bag")
    reports: list[str] = []
    feed = LiveFeed(writer, sink, max_rate, report=reports.append)
    key = feed.add_topic("/biped/state", "sensor_msgs/msg/JointState")
    data = serialize(JointState(name=["q0"], position=[0.0]), "sensor_msgs/msg/JointState")
    for k in range(n):
        feed.write(key, k, data)
    return feed, reports, writer, lambda: [m.log_time_ns for m in open_bag(tmp_path / "bag").messages(raw=True)]


def test_a_failing_viewer_costs_the_bag_nothing_and_is_reported_once(tmp_path):
    sink = _RecordingSink(fail=True)
    feed, reports, writer, logged = _feed_a_bag(tmp_path, sink, n=3000)
    wait_until(lambda: feed.errors >= 1, 10, "the feed to try the sink")
    for k in range(3000, 3200):  # more messages while the sink keeps failing
        feed.write(0, k, b"\x00\x01\x00\x00")
        if k % 50 == 0:
            wait_until(lambda: not feed._newest, 10, "the feed to try again")
    feed.close()
    writer.close()
    assert logged() == list(range(3200))  # every message in the bag, in order
    assert feed.errors > 1 and feed.sent == 0
    assert len(reports) == 1 and "ConnectionResetError: viewer went away" in reports[0], reports
    assert sink.closed


def test_a_blocked_viewer_does_not_hold_up_the_recording(tmp_path):
    from biped_bag.live_view import CLOSE_TIMEOUT

    gate = threading.Event()
    sink = _RecordingSink(block=gate)
    feed, reports, writer, logged = _feed_a_bag(tmp_path, sink, n=10)
    assert sink.entered.wait(10), "the feed never called the sink"
    t0 = time.monotonic()
    for k in range(10, 5000):  # the feed's thread is stuck in the sink meanwhile
        feed.write(0, k, b"\x00\x01\x00\x00")
    writing = time.monotonic() - t0
    t1 = time.monotonic()
    feed.close()  # its thread is stuck in the sink: close gives up after CLOSE_TIMEOUT
    assert time.monotonic() - t1 < CLOSE_TIMEOUT + 1.0
    writer.close()
    assert logged() == list(range(5000))
    assert any("did not return" in r for r in reports), reports
    # 5000 writes while the sink is blocked: nothing waits on it (generous bound: a loaded 2-core machine)
    assert writing < 10.0, writing
    gate.set()


def test_the_feed_sends_the_newest_message_of_watched_channels_only(tmp_path):
    """Newest wins: what the sink gets of a channel is increasing and ends with the last message; an unwatched
    channel sends nothing; at max_rate 0 every message goes."""
    sink = _RecordingSink()
    feed, _, writer, logged = _feed_a_bag(tmp_path, sink, n=2000, max_rate=100.0)
    other = feed.add_topic("/biped/imu", "sensor_msgs/msg/Imu")
    sink.watched = frozenset({0})  # nobody watches /biped/imu
    for k in range(2000, 2100):
        feed.write(other, k, b"\x00\x01\x00\x00")
    wait_until(lambda: sink.sent and sink.sent[-1] == (0, 1999), 10, "the last state message to reach the sink")
    feed.close()
    writer.close()
    times = [t for key, t in sink.sent]
    assert all(key == 0 for key, _ in sink.sent) and all(b > a for a, b in zip(times, times[1:]))
    assert len(logged()) == 2100

    every = _RecordingSink()
    feed, _, writer, _ = _feed_a_bag(tmp_path / "every", every, n=500, max_rate=0.0)
    wait_until(lambda: len(every.sent) == 500, 10, "every message to reach the sink at max_rate 0")
    feed.close()
    writer.close()
    assert [t for _, t in every.sent] == list(range(500))


def test_biped_run_serves_the_live_view_from_the_recorder_unless_there_is_no_bag():
    from biped_ros.run_walking import LIVE_VIEW_MODULE, RECORDER_MODULE, build_parser, extra_processes

    def argv_of(*cli):
        args = build_parser().parse_args(list(cli))
        return {name: argv for name, argv in extra_processes(args)}

    with_bag = argv_of("--bag", "/tmp/b", "--foxglove", "8790")
    assert list(with_bag) == ["recorder"]
    assert with_bag["recorder"][2] == RECORDER_MODULE and with_bag["recorder"][-2:] == ["--foxglove", "8790"]
    no_bag = argv_of("--no-bag", "--foxglove")
    assert list(no_bag) == ["foxglove_bridge"] and no_bag["foxglove_bridge"][2] == LIVE_VIEW_MODULE
    assert argv_of("--bag", "/tmp/b")["recorder"][-1] != "--foxglove" and argv_of("--no-bag") == {}
