"""What a pinned input costs its node per message, against a plain raw subscription.

One process holds a publisher node (``biped_sim``) and a reader node (``human_controller``) on
``/human/joint_states`` with the nodes' executor (:func:`biped_ros.spin.make_executor`); it publishes the
simulator's CDR bytes one message at a time and spins until the reader has handed the message on, and
reports the process CPU time (all threads: the DDS write, the delivery, the executor, the reader's
Python) and the wall time per message. The reader is, in turn:

* ``plain``: a raw subscription decoded as the nodes decode (:func:`biped_ros.topics.create_subscription`);
* ``pinned``: the nodes' pinned input (:class:`biped_ros.pinned.PinnedInputs`: a data reader taken with
  its writer's GID through ``ctypes``, and a raw wake-up subscription), as the code being measured has it;
* ``one_reader`` (``--one-reader``): the alternative of ONE reader per pinned topic, handed to the
  executor as a ``rclpy.waitable.Waitable`` whose ``take_data`` takes the samples with their GIDs
  (:class:`OneReader`, kept here to measure it: the EventsExecutor runs a task for every waitable event).

The variants alternate, ``--runs`` times. Run it with ``PYTHONPATH`` of another checkout to measure that
checkout's pinning (``bench/speed_ab.py`` does so for both sides).

Usage: ``python bench/bench_pinned.py [--runs 3] [--messages 4000] [--one-reader] [--json FILE]`` (after
``source ros2_ws/bootstrap.sh``). The load average is printed first.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import random
import sys
import time

PUBLISHER = "biped_sim"  # the expected publisher of the sensor topics: the pin takes it


def one_reader_class():
    """:class:`OneReader` (built on first use: it needs rclpy)."""
    from rclpy.waitable import NumberOfEntities, Waitable

    from biped_ros import pinned as P

    class OneReader(Waitable):
        """One rcl subscription as a waitable of the executor: ``take_data`` takes every sample with its
        writer's GID (``rcl_take_serialized_message``) and hands the decoded message on with it."""

        def __init__(self, node, topic, callback, decode):
            from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

            super().__init__(node.default_callback_group)
            self._rcl, cu = P._rcl()
            cls = P.message_class(topic.msg_type)
            with node.handle:
                self._data = _rclpy.Subscription(node.handle, cls, topic.name, P.qos(P.PINNED_DEPTH).get_c_qos_profile())
            with self._data:
                ptr = ctypes.c_void_p(self._data.pointer)
            self._buf, self._info = P._Bytes(), P._Info()
            self._args = (ptr, ctypes.byref(self._buf), ctypes.byref(self._info), None)
            self._gid = self._info.publisher_gid.data
            alloc = cu.rcutils_get_default_allocator()
            cu.rcutils_uint8_array_init(ctypes.byref(self._buf), 1024, ctypes.byref(alloc))
            self._callback, self._decode, self._index = callback, decode, None
            node.add_waitable(self)

        def get_publisher_count(self):
            with self._data:
                return self._data.get_publisher_count()

        def get_num_entities(self):
            return NumberOfEntities(num_subs=1)

        def add_to_wait_set(self, wait_set):
            with self._data:
                self._index = wait_set.add_subscription(self._data)

        def is_ready(self, wait_set):
            return self._index is not None and wait_set.is_ready("subscription", self._index)

        def take_data(self):  # hand the samples on at once (execute would run as a later task)
            take, buf = self._rcl.rcl_take_serialized_message, self._buf
            while take(*self._args) == P._OK:
                self._callback(self._decode(ctypes.string_at(buf.buffer, buf.buffer_length)), bytes(self._gid))

        async def execute(self, _data):
            return None

        def __enter__(self):
            self._data.__enter__()

        def __exit__(self, t, v, tb):
            self._data.__exit__(t, v, tb)

    return OneReader


def run_variant(variant: str, n: int, warmup: int = 300) -> dict:
    """Process CPU and wall us per message of ``variant`` (a fresh context and domain)."""
    import numpy as np
    import rclpy

    from biped_core.layout import HUMAN
    from biped_ros import conversions as conv
    from biped_ros import topics as T
    from biped_ros.spin import make_executor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=random.randint(10, 101))
    pub_node = rclpy.create_node(PUBLISHER, context=ctx)
    node = rclpy.create_node("human_controller", context=ctx)
    pub = T.create_publisher(pub_node, T.HUMAN_JOINT_STATES)
    got = [0]

    def on_msg(*_args):
        got[0] += 1

    topic = T.HUMAN_JOINT_STATES
    poll = lambda: None  # noqa: E731
    if variant == "pinned":
        from biped_ros.pinned import PinnedInputs

        inputs = PinnedInputs(node, [topic], lambda _t, msg: on_msg(msg), expected={topic.name: PUBLISHER}, allow_sole=True)
        readers, poll = inputs.subs, getattr(inputs, "poll", poll)  # the nodes' loops poll for samples a wake-up missed
    elif variant == "one_reader":
        from biped_bag.cdr import decoder
        from biped_core.pinning import PublisherPins

        lookup = lambda t: [(i.node_name, bytes(i.endpoint_gid)[:16]) for i in node.get_publishers_info_by_topic(t)]  # noqa: E731
        pins = PublisherPins({topic.name: PUBLISHER}, lookup, lambda *_a: None, allow_sole=True)
        decode = decoder(topic.msg_type, T.message_class(topic.msg_type))
        readers = [one_reader_class()(node, topic, lambda msg, gid: pins.accept(topic.name, gid) and on_msg(msg), decode)]
    else:
        readers = [T.create_subscription(node, topic, on_msg, fast_decode=True)]
    ex = make_executor(context=ctx)
    ex.add_node(node)
    w = conv.local_joint_state_writer(HUMAN)
    q = np.zeros(HUMAN.nq)
    deadline = time.monotonic() + 20
    while not (pub.get_subscription_count() >= 1 and all(r.get_publisher_count() >= 1 for r in readers)) and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    if variant == "one_reader":
        pins.update(topic.name)

    def send(count: int, k0: int) -> None:
        for k in range(k0, k0 + count):
            want = got[0] + 1
            pub.publish(conv.local_joint_state_to_cdr(w, q, q, stamp_ns=k * 1000))
            t_end = time.monotonic() + 2.0
            while got[0] < want:
                ex.spin_once(timeout_sec=0.05)
                poll()
                if time.monotonic() > t_end:
                    raise SystemExit(f"{variant}: message {k} not delivered")

    send(warmup, 0)
    c0, t0 = time.process_time(), time.perf_counter()
    send(n, warmup)
    cpu_us, wall_us = (time.process_time() - c0) / n * 1e6, (time.perf_counter() - t0) / n * 1e6
    ex.shutdown()
    node.destroy_node()
    pub_node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return {"cpu_us": cpu_us, "wall_us": wall_us}


def main() -> None:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--messages", type=int, default=4000)
    ap.add_argument("--one-reader", action="store_true", help="also the one-reader waitable (OneReader)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"load average (1, 5, 15 min): {os.getloadavg()}; cores: {os.cpu_count()}")
    variants = ("plain", "pinned", *(("one_reader",) if args.one_reader else ()))
    rows: dict[str, list] = {v: [] for v in variants}
    for r in range(args.runs):
        for v in variants:
            res = run_variant(v, args.messages)
            rows[v].append(res)
            print(f"run {r + 1}, {v}: process CPU {res['cpu_us']:.1f} us, wall {res['wall_us']:.1f} us per message", flush=True)
    med = {v: float(np.median([x["cpu_us"] for x in rows[v]])) for v in variants}
    print("median process CPU per message: " + ", ".join(f"{v} {m:.1f} us" for v, m in med.items()) + f"; load average now {os.getloadavg()}")
    if args.json:
        from biped_core.provenance import run_meta

        with open(args.json, "w") as fh:
            json.dump({**run_meta(command=" ".join(sys.argv)), "load_average": os.getloadavg(), "messages": args.messages,
                       "us_per_message": {v: [x["cpu_us"] for x in rows[v]] for v in variants},
                       "wall_us_per_message": {v: [x["wall_us"] for x in rows[v]] for v in variants}, "median_us_per_message": med}, fh, indent=1)  # fmt: skip


if __name__ == "__main__":
    main()
