"""Per-tick cost of the pieces of a lockstep tick, in one process, without ROS transport.

The loop is the lockstep graph's (tuned gains, 4 steps from the perturbed x*, 1 kHz), with every
message built and read back as the nodes do it, so each line is the work one node does per tick:

* simulator: ``Plant.sense``, the sensor messages, ``/biped/state``, reading the two commands (decoding
  their bytes), ``Plant.step``;
* controllers: measurement from the messages (views decoded from their bytes, as the nodes' pinned
  inputs hand them on; the decoding is not timed) + ``command``, and the command message.

The messages are what the nodes publish at this commit: the CDR bytes of :mod:`biped_bag.cdr` writers,
or (before the writers) rclpy messages refilled in place, whose serialization happens at publish and is
not timed here (it costs more CPU than ``publish(bytes)``).

Publishing, taking and the wake-ups of the three processes are not in here (``bench/bench_floor.py``
measures those: the empty round trip), nor the cache misses of three processes sharing two cores (in
the graph each piece takes 2-3x these figures; see ``bench/bench_lockstep.py``).

``--clock cpu`` times each piece with the thread's CPU clock (``time.thread_time``) instead of the wall
clock: on a loaded machine that is the work itself, without the time spent waiting for a core.

Usage: ``python bench/bench_tick.py [--ticks 2000] [--clock wall|cpu] [--json FILE]`` (after
``source ros2_ws/bootstrap.sh``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TUNED = os.path.join(REPO, "ros2_ws", "config", "tuned.yaml")

PIECES = (
    ("sim: sense", "sense"),
    ("sim: sensor messages (5)", "to_msgs"),
    ("sim: /biped/state message", "state_msg"),
    ("sim: commands from messages", "from_cmd"),
    ("sim: advance", "advance"),
    ("human: measurement + command", "human"),
    ("prosthesis: measurement + command", "prosthesis"),
    ("controllers: command messages (2)", "cmd_msgs"),
)
#: The pieces the simulator does per tick.
SIM_KEYS = ("sense", "to_msgs", "state_msg", "from_cmd", "advance")


def run(ticks: int, clock=time.perf_counter) -> dict:
    from rclpy.serialization import deserialize_message, serialize_message  # noqa: F401 - message types load

    from biped_core.gains_io import load_gains_yaml
    from biped_core.gait import Gait
    from biped_core.layout import COORDINATE_NAMES, HUMAN, NQ, PROSTHESIS, Stance
    from biped_core.model import build_model
    from biped_core.loop import Plant
    from biped_core.simulate import HybridState
    from biped_ros import conversions as conv
    from biped_ros.controller_factory import ControllerSettings, make_controller

    model = build_model()
    gains = load_gains_yaml(TUNED)
    hc = make_controller(HUMAN, gains[0], ControllerSettings())
    pc = make_controller(PROSTHESIS, gains[1], ControllerSettings())
    x0 = Gait.load().x_star.copy()
    x0[NQ + COORDINATE_NAMES.index("torso_roll")] += np.deg2rad(-2.0)
    times = {key: [] for _, key in PIECES}

    def loop(n, record):
        plant, buf = Plant(model, HybridState(0.0, x0.copy(), Stance.RIGHT), 1e-3), {}
        for k in range(n):
            ns = k * 1_000_000
            state = plant.state
            t0 = clock()
            f = plant.sense()
            t1 = clock()
            out = sensor_out(f, ns, buf)
            buf.update(zip((10, 11, 12, 13, 14), out))
            t2 = clock()
            buf[15] = state_out(state, ns, buf)
            t3 = clock()
            # what the controllers receive: views of the published bytes (biped_bag.cdr), as their pinned inputs
            # decode them (the bytes of a message: rclpy serializes it at publish, not timed here)
            m = [decode(o if isinstance(o, bytes) else serialize_message(o)) for decode, o in zip(decoders, out)]
            t3b = clock()
            uh = hc.command(conv.human_measurement_from_msgs(m[0], m[1]))
            t4 = clock()
            up = pc.command(conv.prosthesis_measurement_from_msgs(m[2], m[3], m[4], m[1]))
            t5 = clock()
            ch, cp = command_out(uh, up, ns, buf)
            buf[16], buf[17] = ch, cp
            t6 = clock()
            raw = [c if isinstance(c, bytes) else serialize_message(c) for c in (ch, cp)]
            t6b = clock()
            u = conv.combine_commands({HUMAN.name: conv.effort_command_from_msg(HUMAN, cdr.decode_joint_state(raw[0])),
                                       PROSTHESIS.name: conv.effort_command_from_msg(PROSTHESIS, cdr.decode_joint_state(raw[1]))})  # fmt: skip
            t7 = clock()
            reason = plant.step(u).fall_reason
            t8 = clock()
            if record:
                for key, dt in (("sense", t1 - t0), ("to_msgs", t2 - t1), ("state_msg", t3 - t2), ("human", t4 - t3b),
                                ("prosthesis", t5 - t4), ("cmd_msgs", t6 - t5), ("from_cmd", t7 - t6b), ("advance", t8 - t7)):  # fmt: skip
                    times[key].append(dt)
            if reason:
                raise RuntimeError(f"the walk fell: {reason}")

    from biped_bag import cdr

    decoders = (cdr.decode_joint_state, cdr.decode_joint_state, cdr.decode_joint_state, cdr.decode_imu, cdr.decode_imu)
    if hasattr(conv, "local_joint_state_writer"):  # the nodes publish CDR bytes from writers (biped_bag.cdr)
        w = {"h": conv.local_joint_state_writer(HUMAN), "p": conv.local_joint_state_writer(PROSTHESIS), "ph": conv.phase_writer(),
             "l": conv.imu_writer("left_thigh"), "r": conv.imu_writer("right_thigh"), "st": conv.state_writer(),
             "uh": conv.effort_command_writer(HUMAN), "up": conv.effort_command_writer(PROSTHESIS)}  # fmt: skip

        def sensor_out(f, ns, buf):
            return [conv.local_joint_state_to_cdr(w["h"], f.human.q, f.human.dq, stamp_ns=ns), conv.phase_to_cdr(w["ph"], f.phase, stamp_ns=ns),
                    conv.local_joint_state_to_cdr(w["p"], f.prosthesis_q, f.prosthesis_dq, stamp_ns=ns),
                    conv.imu_to_cdr(w["l"], f.imu[Stance.LEFT], stamp_ns=ns), conv.imu_to_cdr(w["r"], f.imu[Stance.RIGHT], stamp_ns=ns)]  # fmt: skip

        def state_out(state, ns, buf):
            return conv.state_to_cdr(w["st"], state.x, state.stance, stamp_ns=ns)

        def command_out(uh, up, ns, buf):
            return conv.effort_command_to_cdr(w["uh"], uh, stamp_ns=ns), conv.effort_command_to_cdr(w["up"], up, stamp_ns=ns)
    else:  # before the writers: rclpy messages refilled in place
        def sensor_out(f, ns, buf):
            return [conv.local_joint_state_to_msg(HUMAN, f.human.q, f.human.dq, stamp_ns=ns, out=buf.get(10)),
                    conv.phase_to_msg(f.phase, stamp_ns=ns, out=buf.get(11)),
                    conv.local_joint_state_to_msg(PROSTHESIS, f.prosthesis_q, f.prosthesis_dq, stamp_ns=ns, out=buf.get(12)),
                    conv.imu_to_msg(f.imu[Stance.LEFT], stamp_ns=ns, frame_id="left_thigh", out=buf.get(13)),
                    conv.imu_to_msg(f.imu[Stance.RIGHT], stamp_ns=ns, frame_id="right_thigh", out=buf.get(14))]  # fmt: skip

        def state_out(state, ns, buf):
            return conv.state_to_msg(state.x, state.stance, stamp_ns=ns, out=buf.get(15))

        def command_out(uh, up, ns, buf):
            return (conv.effort_command_to_msg(HUMAN, uh, stamp_ns=ns, out=buf.get(16)),
                    conv.effort_command_to_msg(PROSTHESIS, up, stamp_ns=ns, out=buf.get(17)))  # fmt: skip
    loop(300, False)  # warm up
    loop(ticks, True)
    return {key: np.array(v) for key, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall", help="wall: time.perf_counter; cpu: time.thread_time")
    ap.add_argument("--json", metavar="FILE", help="write the p50 per piece (us), the commit and the load to FILE")
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"load average (1, 5, 15 min): {load}; cores: {os.cpu_count()}; clock: {args.clock}")
    t = run(args.ticks, time.thread_time if args.clock == "cpu" else time.perf_counter)
    print(f"{'piece':36s} {'p50 us':>8s} {'p90 us':>8s}")
    for label, key in PIECES:
        print(f"{label:36s} {np.median(t[key]) * 1e6:8.1f} {np.percentile(t[key], 90) * 1e6:8.1f}")
    sim = sum(np.median(t[k]) for k in SIM_KEYS)
    print(f"{'simulator, sum of p50':36s} {sim * 1e6:8.1f}")
    if args.json:
        import json

        from biped_core.provenance import run_meta

        p50 = {key: float(np.median(t[key]) * 1e6) for _, key in PIECES}
        p50["simulator"] = float(sim * 1e6)
        with open(args.json, "w") as fh:
            json.dump({**run_meta(command=" ".join(sys.argv)), "load_average": load, "cores": os.cpu_count(), "clock": args.clock,
                       "ticks": args.ticks, "p50_us": p50}, fh, indent=1)  # fmt: skip


if __name__ == "__main__":
    main()
