"""Cost of ``/biped/markers`` in the simulator: geometry, refill, publish; per due tick and per tick.

Prints, in-process (one rclpy context, a real publisher with one subscriber in another node, so the
message is serialized and handed to the middleware as in a run):

1. ``robot_geometry`` (one Pinocchio FK pass), ``RobotMarkers.update`` (refill in place) and
   ``publish`` (conversion to C + CDR serialization + DDS write) per published array;
2. the amortized cost per tick at the default 50 Hz of a 1 kHz simulator, and the check on the
   ticks that are not due;
3. the simulator node's whole publishing side of a tick (``_publish_tick``: sensors, 7 topics, and the
   markers when due), in-process, with ``markers_rate`` 0 and 50 Hz, alternating.

Usage: ``python bench/bench_markers.py [--n 2000]`` (after ``source ros2_ws/bootstrap.sh``).
"""

from __future__ import annotations

import argparse
import os
import random
import time

import numpy as np

from biped_core.layout import NQ, Stance
from biped_core.model import build_model
from biped_core.visual import head_length, robot_geometry


def percentiles(samples) -> str:
    a = np.asarray(samples) * 1e6
    return f"p50 {np.percentile(a, 50):.1f} / p90 {np.percentile(a, 90):.1f} / p99 {np.percentile(a, 99):.1f} us"


def sim_publish_side(ctx, ticks: int = 4000, runs: int = 3) -> None:
    """Median over ``runs`` of the mean ``BipedSimNode._publish_tick`` time, markers off and on."""
    from rclpy.parameter import Parameter

    from biped_sim_node.node import BipedSimNode

    out: dict[float, list[float]] = {0.0: [], 50.0: []}
    for _ in range(runs):
        for rate in out:
            node = BipedSimNode(context=ctx, parameter_overrides=[Parameter("markers_rate", value=rate)])
            for k in range(200):  # warm-up (fills the trace)
                node._publish_tick(k)
            t0 = time.perf_counter()
            for k in range(ticks):
                node._publish_tick(k)
            out[rate].append((time.perf_counter() - t0) / ticks)
            node.destroy_node()
    print(f"\n== simulator publishing side per tick (in-process, {ticks} ticks, median of {runs})")
    for rate, v in out.items():
        print(f"  markers_rate {rate:g} Hz: {np.median(v) * 1e6:.1f} us per tick")


def main() -> None:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from biped_ros.markers import RobotMarkers
    from biped_ros.topics import BIPED_MARKERS, create_publisher, message_class

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="published arrays (2000)")
    args = ap.parse_args()
    print(f"load average (1, 5, 15 min): {os.getloadavg()}; cores: {os.cpu_count()}")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=random.randint(10, 101))
    try:
        node = rclpy.create_node("bench_markers", context=ctx)
        sub_node = rclpy.create_node("bench_markers_sub", context=ctx)
        received = []
        sub_node.create_subscription(
            message_class(BIPED_MARKERS.msg_type), BIPED_MARKERS.name, lambda m: received.append(1),
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
        )  # fmt: skip
        pub = create_publisher(node, BIPED_MARKERS)
        model = build_model()
        ws = model.create_workspace()
        rm = RobotMarkers(head_length(model))
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        rng = np.random.default_rng(0)
        q0 = np.array([0.0, 0.0, 0.05, 0.0, 0.15, 0.05, 0.0, -0.35, 0.6])
        t_geo, t_upd, t_pub = [], [], []
        for k in range(args.n + 200):  # the first 200 fill the trace and warm up
            x = np.concatenate([q0 + rng.normal(0, 0.01, NQ), np.zeros(NQ)])
            a = time.perf_counter()
            g = robot_geometry(model, ws, x, Stance(k // 30 % 2), np.array([0.01 * k, 0.0, 0.0]))
            b = time.perf_counter()
            msg = rm.update(g, stamp_ns=k * 20_000_000, step_index=k // 30, sim_time=k * 0.02)
            c = time.perf_counter()
            pub.publish(msg)
            d = time.perf_counter()
            if k >= 200:
                t_geo.append(b - a)
                t_upd.append(c - b)
                t_pub.append(d - c)
        total = np.array(t_geo) + np.array(t_upd) + np.array(t_pub)
        print(f"\n== per published MarkerArray (trace {len(rm.marker['torso_trace'].points)} points)")
        print(f"  robot_geometry: {percentiles(t_geo)}")
        print(f"  RobotMarkers.update: {percentiles(t_upd)}")
        print(f"  publish: {percentiles(t_pub)}")
        print(f"  total: {percentiles(total)}; mean {total.mean() * 1e6:.1f} us")
        print(f"\n== amortized at 50 Hz of a 1 kHz simulator: {total.mean() * 1e6 / 20:.1f} us per tick")
        every, n = 20, 1_000_000
        t0 = time.perf_counter()
        due = 0
        for tick in range(n):
            if every and tick % every == 0:
                due += 1
        print(f"  the check on a tick that is not due: {(time.perf_counter() - t0) / n * 1e9:.0f} ns")
        node.destroy_node()
        sub_node.destroy_node()
        sim_publish_side(ctx)
    finally:
        rclpy.try_shutdown(context=ctx)


if __name__ == "__main__":
    main()
