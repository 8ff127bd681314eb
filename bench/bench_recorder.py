"""Benchmark of the bag recorder: throughput, write latency, queue depth, drops and compression ratio.

Two parts:

1. Writer only (no ROS): :class:`biped_bag.writer.BagWriter` fed serialized JointState messages as
   fast as one thread can enqueue them, per compression: sustained messages/s and MB/s (enqueue to
   finalized file) and the compression ratio.
2. Live: ``biped-recorder`` in its own process records ``--topics N`` JointState topics that this
   process publishes at ``--rate`` Hz for ``--duration`` s (reliable, keep-last 10, like the node
   graph's publishers, ``--pub-depth``); prints published vs recorded counts (drops), the recorder's
   write latency (DDS reception -- or, with the EventsExecutor, which passes no message info, the
   callback -- to the message handed to the MCAP writer) p50/p99/max, its largest queue depth, its
   CPU use and the compression ratio. Run once per executor. Drops with keep-last 10 publishers are
   losses in the publisher: a reliable keep-last-10 writer descheduled for > 10 ms at 1 kHz (2 shared
   cores) overwrites samples not yet acknowledged; keep-last >= 100 removes them.

    python bench/bench_recorder.py [--rate 1000] [--topics 9] [--duration 5] [--executors single events]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def joint_state_payloads(n: int, n_joints: int = 9) -> list[bytes]:
    """``n`` serialized sensor_msgs/JointState of a smooth gait-like motion (realistic compressibility)."""
    from biped_bag.cdr import serialize as serialize_message  # exact bytes (rclpy pads with junk)
    from sensor_msgs.msg import JointState

    out = []
    msg = JointState(name=[f"joint_{j}" for j in range(n_joints)])
    for k in range(n):
        t = k * 1e-3
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int((t % 1) * 1e9)
        msg.position = [0.3 * math.sin(2 * math.pi * (t + 0.1 * j)) for j in range(n_joints)]
        msg.velocity = [0.6 * math.pi * math.cos(2 * math.pi * (t + 0.1 * j)) for j in range(n_joints)]
        msg.effort = [10.0 * math.sin(4 * math.pi * (t + 0.05 * j)) for j in range(n_joints)]
        out.append(serialize_message(msg))
    return out


def bench_writer(n_messages: int, n_topics: int) -> None:
    from biped_bag.writer import BagWriter

    payloads = joint_state_payloads(2000)
    print(f"== writer only: {n_messages} JointState messages ({len(payloads[0])} B each) on {n_topics} topics")
    for compression in ("zstd", "lz4", "none"):
        with tempfile.TemporaryDirectory() as tmp:
            w = BagWriter(Path(tmp) / "bag", compression=compression)
            keys = [w.add_topic(f"/bench/t{i}", "sensor_msgs/msg/JointState") for i in range(n_topics)]
            t0 = time.perf_counter()
            now = time.time_ns()
            for k in range(n_messages):
                w.write(keys[k % n_topics], now + k * 1000, payloads[k % len(payloads)])
            t_enqueue = time.perf_counter() - t0
            w.close()
            elapsed = time.perf_counter() - t0
            s = w.stats()
            print(
                f"  {compression:5s}: {n_messages / elapsed:9.0f} msg/s, {s.payload_bytes / elapsed / 1e6:6.1f} MB/s sustained "
                f"(enqueue alone {n_messages / t_enqueue:9.0f} msg/s), compression ratio {s.compression_ratio:5.2f}, "
                f"file {s.file_bytes / 1e6:.2f} MB"
            )


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_live(rate: float, n_topics: int, duration: float, executor: str, domain: int, pub_depth: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from biped_bag.bag import open_bag

    topics = [f"/bench/t{i}" for i in range(n_topics)]
    payloads = joint_state_payloads(1000)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    with tempfile.TemporaryDirectory() as tmp:
        bag_dir = Path(tmp) / "bag"
        rec = subprocess.Popen(
            [sys.executable, "-m", "biped_bag.recorder", "--bag", str(bag_dir), "--stats", "--executor", executor,
             "--topics", *topics, "--no-parameter-snapshot"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        node = Node("bench_publisher", context=ctx)
        try:
            pubs = [node.create_publisher(JointState, t, QoSProfile(depth=pub_depth)) for t in topics]
            t_wait = time.monotonic() + 20
            while any(p.get_subscription_count() < 1 for p in pubs):
                if time.monotonic() > t_wait or rec.poll() is not None:
                    raise RuntimeError("the recorder did not subscribe within 20 s: " + (rec.stderr.read() if rec.poll() is not None else ""))
                time.sleep(0.02)
            cpu0 = _cpu_seconds(rec.pid)
            n_ticks = int(rate * duration)
            t0 = time.perf_counter()
            late = 0
            for k in range(n_ticks):
                dt = t0 + k / rate - time.perf_counter()
                if dt > 0:
                    time.sleep(dt)
                elif dt < -0.005:
                    late += 1
                data = payloads[k % len(payloads)]
                for p in pubs:
                    p.publish(data)
            elapsed = time.perf_counter() - t0
            for p in pubs:
                p.wait_for_all_acked(Duration(seconds=5))
            cpu = _cpu_seconds(rec.pid) - cpu0
            rec.send_signal(signal.SIGINT)
            out, err = rec.communicate(timeout=60)
        finally:
            if rec.poll() is None:
                rec.kill()
                rec.wait()
            node.destroy_node()
            rclpy.shutdown(context=ctx)
        stats = json.loads(out.strip().splitlines()[-1])
        bag = open_bag(bag_dir)
        recorded = {t.name: t.message_count for t in bag.info.topics}
        drops = {t: n_ticks - recorded.get(t, 0) for t in topics}
        print(
            f"== live, executor {executor!r}: {n_topics} topics x {rate:.0f} Hz for {duration} s "
            f"(publishers keep-last {pub_depth}; published {n_ticks}/topic in {elapsed:.2f} s, {late} ticks > 5 ms late)"
        )
        print(f"  drops per topic: {drops}  (total {sum(drops.values())})")
        print(
            f"  recorder: {n_ticks * n_topics / elapsed:.0f} msg/s, {stats['payload_bytes'] / elapsed / 1e6:.2f} MB/s, "
            f"CPU {100 * cpu / elapsed:.0f} % of one core"
        )
        since = "DDS reception" if executor == "single" else "callback (no message info with EventsExecutor)"
        print(
            f"  write latency ({since} -> MCAP writer): p50 {stats['latency_p50_us']:.0f} us, "
            f"p99 {stats['latency_p99_us']:.0f} us, max {stats['latency_max_us']:.0f} us; "
            f"max queue depth {stats['max_queue_depth']}"
        )
        print(
            f"  compression ratio {stats['compression_ratio']:.2f} ({stats['payload_bytes'] / 1e6:.2f} MB -> "
            f"{stats['file_bytes'] / 1e6:.2f} MB), chunks closed by the flush timer: {stats['chunks_flushed']}"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--rate", type=float, default=1000.0, help="Hz per topic (1000)")
    p.add_argument("--topics", type=int, default=9, help="number of topics (9: the node graph's table)")
    p.add_argument("--duration", type=float, default=5.0, help="s of live publishing (5)")
    p.add_argument("--writer-messages", type=int, default=100_000, help="messages of the writer-only part")
    p.add_argument("--executors", nargs="+", default=["single", "events"], choices=["single", "events"])
    p.add_argument("--pub-depth", type=int, default=10, help="keep-last depth of the publishers (10, rclpy's usual)")
    p.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (random in 40..99 by default)")
    args = p.parse_args()
    bench_writer(args.writer_messages, args.topics)
    domain = args.domain if args.domain is not None else random.randint(40, 99)
    for ex in args.executors:
        bench_live(args.rate, args.topics, args.duration, ex, domain, args.pub_depth)


if __name__ == "__main__":
    main()
