"""A userspace netem for kernels built without ``sch_netem``: a point-to-point link between the root
network namespace and a named one (``ip netns add NS``), made of two TAP devices whose Ethernet frames
this process relays with a fixed one-way delay and independent random loss, in both directions.

    python bench/tap_netem.py --netns NS --dev0 bpt0 --dev1 bpt1 [--delay-ms 5] [--loss 0.01]
                              [--seed 0] [--stats FILE] [--rt-priority 10]

Why: ``tc qdisc add dev X root netem delay ...`` fails with "Specified qdisc kind is unknown" when the
kernel has ``# CONFIG_NET_SCH_NETEM is not set`` and no loadable modules (this sandbox's Firecracker
kernel). ``dev0`` is created in the root namespace, ``dev1`` inside ``NS`` (the /dev/net/tun file is
opened after ``setns`` into NS, so the device belongs there); both vanish when this process exits.
The caller assigns addresses and brings them up (``ip addr add``, ``ip link set up``) after the line
``ready`` appears on stdout.

Each frame read from one device is dropped with probability ``loss`` or written to the other device
``delay`` seconds after it was read (FIFO per direction, so no reordering: netem's ``delay X`` without
jitter). The relay runs at SCHED_FIFO priority ``--rt-priority`` when it can (netem runs in the
kernel's softirq context; a descheduled relay would add its own latency), and it measures what it
achieves: the lateness of every forwarded frame (write time - read time - delay), reported with the
frame and drop counts on SIGINT/SIGTERM (stdout and ``--stats`` JSON).
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import json
import os
import random
import select
import signal
import struct
import sys
import time
from collections import deque

TUNSETIFF = 0x400454CA
IFF_TAP = 0x0002
IFF_NO_PI = 0x1000
CLONE_NEWNET = 0x40000000
#: Frames read from one device per wake-up before the other gets a turn.
BURST = 64
MAX_FRAME = 65536

_libc = ctypes.CDLL("libc.so.6", use_errno=True)


def _setns(fd: int) -> None:
    if _libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns: {os.strerror(err)}")


def open_tap(name: str, netns: str | None = None) -> int:
    """A non-blocking fd of a new TAP device ``name`` (no packet-info header), inside ``netns`` if given."""
    if len(name.encode()) >= 16:
        raise ValueError(f"interface name {name!r} is longer than 15 bytes")
    saved = ns = None
    if netns:
        saved = os.open("/proc/self/ns/net", os.O_RDONLY)
        ns = os.open(f"/run/netns/{netns}", os.O_RDONLY)
        _setns(ns)
    try:
        fd = os.open("/dev/net/tun", os.O_RDWR)
        fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TAP | IFF_NO_PI))
    finally:
        if netns:
            _setns(saved)
            os.close(saved)
            os.close(ns)
    os.set_blocking(fd, False)
    return fd


class Direction:
    """One direction of the link: frames read from ``src``, written to ``dst`` after ``delay`` s."""

    def __init__(self, name: str, src: int, dst: int):
        self.name, self.src, self.dst = name, src, dst
        self.queue: deque = deque()
        self.read = self.forwarded = self.dropped = self.write_errors = 0
        self.late: list[float] = []  # s, per forwarded frame

    def stats(self) -> dict:
        late = sorted(self.late)

        def pct(p):
            return late[min(len(late) - 1, int(p / 100 * len(late)))] * 1e3 if late else None

        return {"read": self.read, "forwarded": self.forwarded, "dropped": self.dropped,
                "write_errors": self.write_errors, "queued_at_exit": len(self.queue),
                "late_ms": {"p50": pct(50), "p90": pct(90), "p99": pct(99), "max": late[-1] * 1e3 if late else None}}


def relay(fd0: int, fd1: int, delay: float, loss: float, rng: random.Random, stop) -> list[Direction]:
    """Relay until ``stop()`` is true; returns the two directions with their counts."""
    dirs = [Direction("root->ns", fd0, fd1), Direction("ns->root", fd1, fd0)]
    by_src = {d.src: d for d in dirs}

    def send(d: Direction, frame: bytes, t_read: float):
        try:
            os.write(d.dst, frame)
            d.forwarded += 1
            d.late.append(time.monotonic() - t_read - delay)
        except OSError:  # the device is down (no carrier yet) or its queue is full: the frame is lost
            d.write_errors += 1

    while not stop():
        now = time.monotonic()
        due = None
        for d in dirs:
            while d.queue and d.queue[0][0] <= now:
                _, t_read, frame = d.queue.popleft()
                send(d, frame, t_read)
            if d.queue:
                due = d.queue[0][0] if due is None else min(due, d.queue[0][0])
        timeout = 0.2 if due is None else max(0.0, due - time.monotonic())
        try:
            ready, _, _ = select.select([fd0, fd1], [], [], timeout)
        except InterruptedError:
            continue
        for fd in ready:
            d = by_src[fd]
            for _ in range(BURST):
                try:
                    frame = os.read(fd, MAX_FRAME)
                except BlockingIOError:
                    break
                except OSError:
                    break
                t_read = time.monotonic()
                d.read += 1
                if loss and rng.random() < loss:
                    d.dropped += 1
                elif delay <= 0:
                    send(d, frame, t_read)
                else:
                    d.queue.append((t_read + delay, t_read, frame))
    return dirs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/tap_netem.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--netns", required=True, help="network namespace of dev1 (ip netns add NS first)")
    ap.add_argument("--dev0", required=True, help="TAP device to create in the root namespace")
    ap.add_argument("--dev1", required=True, help="TAP device to create in NS")
    ap.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, ms (0)")
    ap.add_argument("--loss", type=float, default=0.0, help="drop probability per frame and direction, in [0, 1) (0)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stats", help="write the counts and lateness percentiles as JSON here at exit")
    ap.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO priority (0: normal scheduling)")
    args = ap.parse_args(argv)
    if not (0.0 <= args.loss < 1.0) or args.delay_ms < 0:
        print("tap_netem: need 0 <= --loss < 1 and --delay-ms >= 0", file=sys.stderr)
        return 2
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(1))
    fd0 = open_tap(args.dev0)
    fd1 = open_tap(args.dev1, args.netns)
    rt = "normal scheduling"
    if args.rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
            rt = f"SCHED_FIFO {args.rt_priority}"
        except OSError as err:
            rt = f"normal scheduling (SCHED_FIFO refused: {err})"
    print(f"ready: {args.dev0} (root) <-> {args.dev1} (netns {args.netns}), delay {args.delay_ms:g} ms, "
          f"loss {args.loss:g}, {rt}", flush=True)
    t0 = time.monotonic()
    dirs = relay(fd0, fd1, args.delay_ms / 1e3, args.loss, random.Random(args.seed), lambda: bool(stopping))
    out = {"delay_ms": args.delay_ms, "loss": args.loss, "scheduling": rt, "wall_s": time.monotonic() - t0,
           "cpu_s": sum(os.times()[:2]), **{d.name: d.stats() for d in dirs}}
    print("tap_netem: " + json.dumps(out), flush=True)
    if args.stats:
        with open(args.stats, "w") as fh:
            json.dump(out, fh, indent=1)
    os.close(fd0)
    os.close(fd1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
