"""What a pinned input costs its node per message, against a plain raw subscription.

A publisher process sends ``--messages`` ``/human/joint_states`` messages (the simulator's CDR bytes) in
ticks of ``--burst`` at ``--rate`` ticks per wall second; a reader process receives them with the
nodes' executor (:func:`biped_ros.spin.make_executor`) and loop (:func:`biped_ros.spin.spin_for`),
either through a plain raw subscription decoded as the nodes decode (``plain``) or through the nodes'
pinned input (:class:`biped_ros.pinned.PinnedInputs`, ``pinned``), and reports its process CPU time
(all threads) per message from the first message to the last (a few may be lost under load: the plain
reader keeps the nodes' default depth). The variants alternate, ``--runs`` times.
Run it with ``PYTHONPATH`` of another checkout to measure that checkout's pinning.

Usage: ``python bench/bench_pinned.py [--runs 3] [--messages 10000] [--burst 5] [--rate 1000] [--json FILE]``
(after ``source ros2_ws/bootstrap.sh``). The load average is printed first: on a loaded machine the CPU
per message moves by tens of percent from run to run, so compare the medians of alternating runs.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time

VARIANTS = ("plain", "pinned")
PUBLISHER = "biped_sim"  # the expected publisher of the sensor topics: the pin takes it


def run_publisher(n: int, burst: int, rate: float) -> None:
    import numpy as np
    import rclpy

    from biped_core.layout import HUMAN
    from biped_ros import conversions as conv
    from biped_ros import topics as T

    rclpy.init()
    node = rclpy.create_node(PUBLISHER)
    pub = T.create_publisher(node, T.HUMAN_JOINT_STATES)
    w = conv.local_joint_state_writer(HUMAN)
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)
    t0 = time.monotonic()
    for k in range(0, n, burst):
        for j in range(min(burst, n - k)):
            pub.publish(conv.local_joint_state_to_cdr(w, np.zeros(6), np.zeros(6), stamp_ns=(k + j) * 1000))
        wait = t0 + (k // burst + 1) / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.try_shutdown()


def run_reader(variant: str, n: int, out: str) -> None:
    import rclpy

    from biped_ros import topics as T
    from biped_ros.spin import make_executor

    try:
        from biped_ros.spin import spin_for
    except ImportError:  # a checkout before spin_for: its nodes loop on spin_once
        def spin_for(ex, timeout, until=None):
            ex.spin_once(timeout_sec=timeout)

    rclpy.init()
    node = rclpy.create_node("human_controller")
    got = []
    cpu = []

    last = [0.0]

    def on_msg(*_args):  # CPU from the first message to the last (a reader of depth 10 may lose a few under load)
        got.append(1)
        c = time.process_time()
        cpu[1:] = [c] if cpu else [c, c]
        last[0] = time.monotonic()

    if variant == "pinned":
        from biped_ros.pinned import PinnedInputs

        inputs = PinnedInputs(node, [T.HUMAN_JOINT_STATES], lambda _t, msg: on_msg(msg), expected={T.HUMAN_JOINT_STATES.name: PUBLISHER},
                              allow_sole=True)  # fmt: skip
        if hasattr(inputs, "poll"):  # a checkout whose pinned readers owe samples: its controllers' watchdog polls
            node.create_timer(0.01, inputs.poll)
    else:
        T.create_subscription(node, T.HUMAN_JOINT_STATES, on_msg, fast_decode=True)
    ex = make_executor()
    ex.add_node(node)
    deadline = time.monotonic() + 120
    while len(got) < n and time.monotonic() < deadline and not (got and time.monotonic() - last[0] > 1.0):
        spin_for(ex, 0.1)
    with open(out, "w") as fh:
        json.dump({"received": len(got), "cpu_s": cpu[1] - cpu[0] if len(got) > 1 else None}, fh)
    node.destroy_node()
    rclpy.try_shutdown()


def one_run(variant: str, args, tmp: str) -> dict:
    from biped_ros.launcher import ProcessGroup

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(10, 101)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = os.path.join(tmp, f"{variant}.json")
    me = os.path.abspath(__file__)
    with ProcessGroup(env, grace=3.0) as group:
        reader = group.start("reader", [sys.executable, me, "--role", "reader", "--variant", variant, "--messages", str(args.messages), "--out", out],
                             log_path=os.path.join(tmp, "reader.log"))  # fmt: skip
        group.start("publisher", [sys.executable, me, "--role", "publisher", "--messages", str(args.messages), "--burst", str(args.burst),
                                  "--rate", repr(args.rate)], log_path=os.path.join(tmp, "publisher.log"))  # fmt: skip
        reader.process.wait(timeout=180)
    with open(out) as fh:
        res = json.load(fh)
    if res["received"] < args.messages // 2 or res["cpu_s"] is None:
        raise SystemExit(f"{variant}: received {res['received']} of {args.messages} messages (see {tmp}/reader.log)")
    return res


def main() -> None:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--messages", type=int, default=10000)
    ap.add_argument("--burst", type=int, default=5, help="messages per tick (5: a controller's sensor topics)")
    ap.add_argument("--rate", type=float, default=1000.0, help="ticks per wall second")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--role", choices=("publisher", "reader"), help=argparse.SUPPRESS)
    ap.add_argument("--variant", choices=VARIANTS, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "publisher":
        run_publisher(args.messages, args.burst, args.rate)
        return
    if args.role == "reader":
        run_reader(args.variant, args.messages, args.out)
        return
    print(f"load average (1, 5, 15 min): {os.getloadavg()}; cores: {os.cpu_count()}")
    rows: dict[str, list] = {v: [] for v in VARIANTS}
    with tempfile.TemporaryDirectory(prefix="bench-pinned-") as tmp:
        for r in range(args.runs):
            for v in VARIANTS:
                res = one_run(v, args, tmp)
                us = res["cpu_s"] / (res["received"] - 1) * 1e6
                rows[v].append(us)
                print(f"run {r + 1}, {v}: reader process CPU {us:.1f} us per message ({res['received']} received)", flush=True)
    med = {v: float(np.median(x)) for v, x in rows.items()}
    print(f"median reader CPU per message: plain {med['plain']:.1f} us, pinned {med['pinned']:.1f} us "
          f"(pinned - plain {med['pinned'] - med['plain']:.1f} us); load average now {os.getloadavg()}")
    if args.json:
        from biped_core.provenance import run_meta

        with open(args.json, "w") as fh:
            json.dump({**run_meta(command=" ".join(sys.argv)), "load_average": os.getloadavg(), "messages": args.messages, "burst": args.burst,
                       "rate": args.rate, "us_per_message": rows, "median_us_per_message": med}, fh, indent=1)  # fmt: skip


if __name__ == "__main__":
    main()
